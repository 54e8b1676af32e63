//! Joint training of the FALCON pair and its coordinator (paper Sec. IV-D): one objective, three checkpoints.

pub mod act;
pub mod centralized;
pub mod joint;
pub mod joint_data;
pub mod latent_tom;
pub mod replay;
pub mod scene_aux;

pub use joint::{replot, train, JointJob, JointSummary};
pub use scene_aux::{ArmSceneAux, SceneStart, SceneStartOf};
