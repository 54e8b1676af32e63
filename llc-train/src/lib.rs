//! Training the low-level locomotion controller (paper Sec. IV-C, V-B): a locomotion environment on the
//! legged simulation whose actions go through the deployed controller ([`env`]), run vectorised over the
//! cores ([`vec_env`]), and PPO in candle ([`ppo`], [`trainer`]) with GAE, the clipped objective, a value loss,
//! an entropy bonus and observation normalisation. [`evaluate`] scores a checkpoint the way it is deployed.

pub mod bench;
pub mod commands;
pub mod curves;
pub mod env;
pub mod evaluate;
pub mod gae;
pub mod network;
pub mod normalizer;
pub mod ppo;
pub mod reward;
pub mod trainer;
pub mod vec_env;

pub use commands::CommandRanges;
pub use env::{EnvConfig, LocomotionEnv};
pub use reward::{RewardTerms, RewardWeights};
pub use trainer::{train, TrainLlcOptions, TrainLlcReport};
