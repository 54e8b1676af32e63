//! Scripted experts with privileged state: a base expert and an arm expert, separate controllers that
//! coordinate only through the privileged task phase (the current stage). They produce the demonstrations and
//! stand in for human operators in the teleoperation experiments.

pub mod arm;
pub mod base;
pub mod operator;
pub mod perturbation;

pub use arm::ArmExpert;
pub use base::BaseExpert;
pub use operator::{Operator, OperatorProfile};
pub use perturbation::{ArmPerturbation, ArmPerturber, BasePerturbation, Perturber};
