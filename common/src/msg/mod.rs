//! Wire types: every payload that crosses a process boundary.
//!
//! Each type implements [`WireMessage`](crate::codec::WireMessage): a message kind, a size bound and a
//! validation that rejects non-finite numbers, wrong dimensions and out-of-range values before anything
//! downstream (policy, driver) sees the value.

mod camera;
mod command;
mod control;
mod latent;
mod operator;
mod pose;
mod ros_image;
mod state;

pub use camera::{Camera, CameraFrame, MAX_IMAGE_BYTES, MAX_IMAGE_SIDE};
pub use command::{ArmJointCommand, ArmTarget, BaseCommand, CommandSource, LegJointCommand, ARM_JOINTS, LEG_JOINTS};
pub use control::{ClockTick, EStop, EpisodeControl, StageResult};
pub use latent::{Latent, LATENT_DIM, MAX_PHASES};
pub use operator::{
    Axis, ControlHolder, OperatorEvent, OperatorInput, SideStatus, MAX_OPERATOR_EVENTS, MAX_STATUS_REASONS,
};
pub use pose::Pose;
pub use ros_image::{
    decode_ros_image, encode_ros_image, parse_ros_image, rmw_zenoh_image_key, ros2dds_key, CdrEndian, RosEncoding,
    RosImage, RosImageError, RosTime, MAX_ROS_IMAGE_BYTES, ROS_IMAGE_TYPE,
};
pub use state::{ArmState, BaseState};
