//! ROS 2 representations of the wire messages, so recordings open in Foxglove and ROS 2 tools: each message
//! kind's ROS type, its `ros2msg` schema (the definition with its dependencies, as rosbag2 stores it in MCAP)
//! and its CDR encoding.
//!
//! Cameras are `sensor_msgs/msg/Image` (rgb8, `frame_id` the camera's name); every other kind has its own type
//! in the `falcon_msgs` package, whose `.msg` files (`common/ros2/falcon_msgs`, a buildable ROS 2 package) are
//! the definitions used here. Conversions are lossless: a message turned into CDR and back is the same
//! message, except a camera frame's `seq`, which `sensor_msgs/msg/Image` has no field for (recordings keep it in
//! the MCAP message's sequence number).

mod standard;
mod types;

use crate::codec::{self, DecodeError, MessageKind};

pub use types::RosMessage;

/// Encapsulation header of little-endian plain CDR (what ROS 2 rmw implementations send).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Message encoding of a CDR channel in MCAP.
pub const MESSAGE_ENCODING: &str = "cdr";
/// Schema encoding of a ROS 2 message definition in MCAP.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// The package of FALCON's own message types.
pub const PACKAGE: &str = "falcon_msgs";

/// Separator rosbag2 puts between a definition and each of its dependencies.
const SEPARATOR: &str = "================================================================================";

/// The `.msg` files of `falcon_msgs`, by type name.
const FALCON_MSGS: &[(&str, &str)] = &[
    ("ArmJointCommand", include_str!("../../ros2/falcon_msgs/msg/ArmJointCommand.msg")),
    ("ArmState", include_str!("../../ros2/falcon_msgs/msg/ArmState.msg")),
    ("ArmTarget", include_str!("../../ros2/falcon_msgs/msg/ArmTarget.msg")),
    ("BaseCommand", include_str!("../../ros2/falcon_msgs/msg/BaseCommand.msg")),
    ("BaseState", include_str!("../../ros2/falcon_msgs/msg/BaseState.msg")),
    ("ClockTick", include_str!("../../ros2/falcon_msgs/msg/ClockTick.msg")),
    ("EStop", include_str!("../../ros2/falcon_msgs/msg/EStop.msg")),
    ("EpisodeControl", include_str!("../../ros2/falcon_msgs/msg/EpisodeControl.msg")),
    ("Latent", include_str!("../../ros2/falcon_msgs/msg/Latent.msg")),
    ("LegJointCommand", include_str!("../../ros2/falcon_msgs/msg/LegJointCommand.msg")),
    ("OperatorEvent", include_str!("../../ros2/falcon_msgs/msg/OperatorEvent.msg")),
    ("OperatorInput", include_str!("../../ros2/falcon_msgs/msg/OperatorInput.msg")),
    ("SideStatus", include_str!("../../ros2/falcon_msgs/msg/SideStatus.msg")),
    ("StageResult", include_str!("../../ros2/falcon_msgs/msg/StageResult.msg")),
];

/// Every `falcon_msgs` type name with its `.msg` text (for tools that write the package out).
pub fn falcon_msg_files() -> &'static [(&'static str, &'static str)] {
    FALCON_MSGS
}

/// The definition text of a type named as in a `MSG:` line (`pkg/Type`).
fn definition(name: &str) -> &'static str {
    match name {
        "builtin_interfaces/Time" => standard::BUILTIN_TIME,
        "std_msgs/Header" => standard::STD_HEADER,
        "geometry_msgs/Point" => standard::GEOMETRY_POINT,
        "geometry_msgs/Quaternion" => standard::GEOMETRY_QUATERNION,
        "geometry_msgs/Pose" => standard::GEOMETRY_POSE,
        "sensor_msgs/Image" => standard::SENSOR_IMAGE,
        _ => {
            let short = name.strip_prefix("falcon_msgs/").unwrap_or_else(|| panic!("unknown ROS type {name}"));
            FALCON_MSGS.iter().find(|(n, _)| *n == short).map(|(_, t)| *t).unwrap_or_else(|| panic!("no {name}"))
        }
    }
}

/// A message kind's ROS type (`pkg/msg/Type`) and the types its definition uses, in the order rosbag2 lists
/// them (depth first).
fn type_and_dependencies(kind: MessageKind) -> (&'static str, &'static [&'static str]) {
    const POSE: &[&str] = &["geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion"];
    match kind {
        MessageKind::CameraFrame => ("sensor_msgs/msg/Image", &["std_msgs/Header", "builtin_interfaces/Time"]),
        MessageKind::Latent => ("falcon_msgs/msg/Latent", &[]),
        MessageKind::ArmState => ("falcon_msgs/msg/ArmState", POSE),
        MessageKind::BaseState => ("falcon_msgs/msg/BaseState", &[]),
        MessageKind::BaseCommand => ("falcon_msgs/msg/BaseCommand", &[]),
        MessageKind::ArmTarget => ("falcon_msgs/msg/ArmTarget", POSE),
        MessageKind::ArmJointCommand => ("falcon_msgs/msg/ArmJointCommand", &[]),
        MessageKind::LegJointCommand => ("falcon_msgs/msg/LegJointCommand", &[]),
        MessageKind::EStop => ("falcon_msgs/msg/EStop", &[]),
        MessageKind::Episode => ("falcon_msgs/msg/EpisodeControl", &["falcon_msgs/StageResult"]),
        MessageKind::Clock => ("falcon_msgs/msg/ClockTick", &[]),
        MessageKind::OperatorInput => ("falcon_msgs/msg/OperatorInput", &["falcon_msgs/OperatorEvent"]),
        MessageKind::SideStatus => ("falcon_msgs/msg/SideStatus", &[]),
    }
}

/// The ROS type of a message kind, e.g. `falcon_msgs/msg/Latent`.
pub fn ros_type(kind: MessageKind) -> &'static str {
    type_and_dependencies(kind).0
}

/// The `ros2msg` schema of a message kind: its definition, then each dependency after a separator line and
/// `MSG: pkg/Type`, as rosbag2 writes it.
pub fn schema(kind: MessageKind) -> String {
    let (name, deps) = type_and_dependencies(kind);
    let mut text = definition(&name.replace("/msg/", "/")).to_string();
    for dep in deps {
        text.push_str(&format!("{SEPARATOR}\nMSG: {dep}\n{}", definition(dep)));
    }
    text
}

/// Why a payload could not be turned into or out of CDR.
#[derive(Debug, thiserror::Error)]
pub enum RosError {
    #[error("not a FALCON wire message: {0}")]
    Wire(#[from] DecodeError),
    #[error("CDR: {0}")]
    Cdr(String),
}

/// A wire payload (the codec's bytes) of `kind` as CDR, with the message's own sequence number when it has one
/// that its ROS type cannot carry (a camera frame's `seq`).
pub fn wire_to_cdr(kind: MessageKind, wire: &[u8]) -> Result<(Vec<u8>, Option<u64>), RosError> {
    use crate::msg::*;
    fn cdr<T: codec::WireMessage + RosMessage>(wire: &[u8]) -> Result<Vec<u8>, RosError> {
        Ok(codec::decode::<T>(wire)?.to_cdr())
    }
    Ok(match kind {
        MessageKind::CameraFrame => {
            let frame = codec::decode::<CameraFrame>(wire)?;
            (frame.to_cdr(), Some(frame.seq))
        }
        MessageKind::Latent => (cdr::<Latent>(wire)?, None),
        MessageKind::ArmState => (cdr::<ArmState>(wire)?, None),
        MessageKind::BaseState => (cdr::<BaseState>(wire)?, None),
        MessageKind::BaseCommand => (cdr::<BaseCommand>(wire)?, None),
        MessageKind::ArmTarget => (cdr::<ArmTarget>(wire)?, None),
        MessageKind::ArmJointCommand => (cdr::<ArmJointCommand>(wire)?, None),
        MessageKind::LegJointCommand => (cdr::<LegJointCommand>(wire)?, None),
        MessageKind::EStop => (cdr::<EStop>(wire)?, None),
        MessageKind::Episode => (cdr::<EpisodeControl>(wire)?, None),
        MessageKind::Clock => (cdr::<ClockTick>(wire)?, None),
        MessageKind::OperatorInput => (cdr::<OperatorInput>(wire)?, None),
        MessageKind::SideStatus => (cdr::<SideStatus>(wire)?, None),
    })
}

/// A CDR payload of `kind` back as the codec's wire bytes; `sequence` restores a camera frame's `seq`. The
/// message is validated as if it had come over the wire.
pub fn cdr_to_wire(kind: MessageKind, cdr: &[u8], sequence: u64) -> Result<Vec<u8>, RosError> {
    use crate::msg::*;
    fn wire<T: codec::WireMessage + RosMessage>(cdr: &[u8]) -> Result<Vec<u8>, RosError> {
        let msg = T::from_cdr(cdr)?;
        msg.validate().map_err(DecodeError::from)?;
        codec::encode(&msg).map_err(|e| RosError::Cdr(e.to_string()))
    }
    match kind {
        MessageKind::CameraFrame => {
            let mut frame = CameraFrame::from_cdr(cdr)?;
            frame.seq = sequence;
            frame.validate().map_err(DecodeError::from)?;
            codec::encode(&frame).map_err(|e| RosError::Cdr(e.to_string()))
        }
        MessageKind::Latent => wire::<Latent>(cdr),
        MessageKind::ArmState => wire::<ArmState>(cdr),
        MessageKind::BaseState => wire::<BaseState>(cdr),
        MessageKind::BaseCommand => wire::<BaseCommand>(cdr),
        MessageKind::ArmTarget => wire::<ArmTarget>(cdr),
        MessageKind::ArmJointCommand => wire::<ArmJointCommand>(cdr),
        MessageKind::LegJointCommand => wire::<LegJointCommand>(cdr),
        MessageKind::EStop => wire::<EStop>(cdr),
        MessageKind::Episode => wire::<EpisodeControl>(cdr),
        MessageKind::Clock => wire::<ClockTick>(cdr),
        MessageKind::OperatorInput => wire::<OperatorInput>(cdr),
        MessageKind::SideStatus => wire::<SideStatus>(cdr),
    }
}
