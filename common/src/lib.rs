//! FALCON common: the wire types, the codec, key expressions, configuration, clocks, rate loops and
//! watchdogs shared by every program. No ML lives here.

pub mod cli;
pub mod clock;
pub mod codec;
pub mod config;
pub mod keys;
pub mod limits;
pub mod msg;
pub mod pace;
pub mod rate;
pub mod ros2;
pub mod safety;
pub mod transport;

pub use clock::Clock;
pub use codec::{decode, encode, WireMessage};
pub use config::FalconConfig;
pub use keys::{Keys, Role};
