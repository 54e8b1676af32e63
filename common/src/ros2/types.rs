//! Each wire message's ROS 2 layout (a serde struct in the field order of its `.msg` file) and the lossless
//! conversions both ways. CDR itself is `cdr-encoding`'s.

use byteorder::LittleEndian;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

use super::CDR_LE_HEADER;
use crate::codec::DecodeError;
use crate::msg::*;

/// A message with a ROS 2 layout.
pub trait RosMessage: Sized {
    /// CDR bytes, encapsulation header included (little endian).
    fn to_cdr(&self) -> Vec<u8>;
    /// From CDR bytes of either byte order; the whole payload must be the message (up to 3 bytes of padding).
    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError>;
}

fn encode<R: Serialize>(ros: &R) -> Vec<u8> {
    let mut out = CDR_LE_HEADER.to_vec();
    cdr_encoding::to_writer::<R, LittleEndian, _>(&mut out, ros).expect("every ROS layout here serialises");
    out
}

fn decode<R: DeserializeOwned>(bytes: &[u8]) -> Result<R, DecodeError> {
    let malformed = |why: String| DecodeError::Malformed(format!("CDR: {why}"));
    let (header, body) = bytes.split_at_checked(4).ok_or(DecodeError::Truncated(bytes.len()))?;
    let (value, used) = match header[..2] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<R, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<R, byteorder::BigEndian>(body),
        _ => return Err(malformed(format!("encapsulation {:02x}{:02x} is not plain CDR", header[0], header[1]))),
    }
    .map_err(|e| malformed(e.to_string()))?;
    match body.len() - used {
        0..=3 => Ok(value),
        extra => Err(DecodeError::TrailingBytes(extra)),
    }
}

fn enum_value<T: Copy>(all: &[T], index: u8, field: &str) -> Result<T, DecodeError> {
    all.get(index as usize).copied().ok_or_else(|| {
        DecodeError::Malformed(format!("field `{field}`: {index} is not one of the {} defined values", all.len()))
    })
}

const SOURCES: [CommandSource; 3] = [CommandSource::Policy, CommandSource::Teleop, CommandSource::SafetyHold];
const HOLDERS: [ControlHolder; 4] =
    [ControlHolder::Policy, ControlHolder::Operator, ControlHolder::HandingBack, ControlHolder::Teleop];
const AXES: [Axis; 6] = [Axis::LeftX, Axis::LeftY, Axis::RightX, Axis::RightY, Axis::DPadX, Axis::DPadY];

fn index_of<T: PartialEq>(all: &[T], value: &T) -> u8 {
    all.iter().position(|v| v == value).expect("every variant is listed") as u8
}

// ---------------------------------------------------------------------------------------------------------
// geometry_msgs/Pose

#[derive(Serialize, Deserialize)]
struct RosPose {
    position: [f64; 3],
    orientation: [f64; 4],
}

impl From<&Pose> for RosPose {
    fn from(p: &Pose) -> Self {
        Self { position: p.position.map(f64::from), orientation: p.orientation.map(f64::from) }
    }
}

impl From<&RosPose> for Pose {
    fn from(p: &RosPose) -> Self {
        Self { position: p.position.map(|v| v as f32), orientation: p.orientation.map(|v| v as f32) }
    }
}

/// Implements [`RosMessage`] through a ROS layout type and two conversions.
macro_rules! ros_message {
    ($msg:ty, $ros:ty, |$m:ident| $to:expr, |$r:ident| $from:expr) => {
        impl RosMessage for $msg {
            fn to_cdr(&self) -> Vec<u8> {
                let $m = self;
                encode::<$ros>(&$to)
            }
            fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
                let $r: $ros = decode(bytes)?;
                $from
            }
        }
    };
}

// ---------------------------------------------------------------------------------------------------------
// sensor_msgs/Image: the hardened reader and writer the ROS camera input already uses (`msg::ros_image`).

impl RosMessage for CameraFrame {
    fn to_cdr(&self) -> Vec<u8> {
        let image = RosImage {
            stamp: RosTime {
                sec: (self.stamp_ns / 1_000_000_000) as i32,
                nanosec: (self.stamp_ns % 1_000_000_000) as u32,
            },
            frame_id: self.camera.name(),
            height: self.height,
            width: self.width,
            encoding: "rgb8",
            is_bigendian: 0,
            step: self.width * 3,
            data: &self.rgb8,
        };
        encode_ros_image(&image, CdrEndian::Little)
    }

    fn from_cdr(bytes: &[u8]) -> Result<Self, DecodeError> {
        let image = parse_ros_image(bytes)?;
        let camera = Camera::parse(image.frame_id)
            .ok_or_else(|| DecodeError::Malformed(format!("field `frame_id`: `{}` is no camera", image.frame_id)))?;
        Ok(image.to_camera_frame(camera)?)
    }
}

// ---------------------------------------------------------------------------------------------------------
// falcon_msgs

#[derive(Serialize, Deserialize)]
struct RosArmState {
    seq: u64,
    stamp_ns: u64,
    ee_pose: RosPose,
    joint_positions: [f32; ARM_JOINTS],
    gripper: f32,
}

ros_message!(
    ArmState,
    RosArmState,
    |m| RosArmState {
        seq: m.seq,
        stamp_ns: m.stamp_ns,
        ee_pose: (&m.ee_pose).into(),
        joint_positions: m.joint_positions,
        gripper: m.gripper
    },
    |r| Ok(ArmState {
        seq: r.seq,
        stamp_ns: r.stamp_ns,
        ee_pose: (&r.ee_pose).into(),
        joint_positions: r.joint_positions,
        gripper: r.gripper
    })
);

#[derive(Serialize, Deserialize)]
struct RosBaseState {
    seq: u64,
    stamp_ns: u64,
    velocity: [f32; 3],
    pitch: f32,
    height: f32,
    projected_gravity: [f32; 3],
    angular_velocity: [f32; 3],
    joint_positions: [f32; LEG_JOINTS],
    joint_velocities: [f32; LEG_JOINTS],
}

ros_message!(
    BaseState,
    RosBaseState,
    |m| RosBaseState {
        seq: m.seq,
        stamp_ns: m.stamp_ns,
        velocity: m.velocity,
        pitch: m.pitch,
        height: m.height,
        projected_gravity: m.projected_gravity,
        angular_velocity: m.angular_velocity,
        joint_positions: m.joint_positions,
        joint_velocities: m.joint_velocities,
    },
    |r| Ok(BaseState {
        seq: r.seq,
        stamp_ns: r.stamp_ns,
        velocity: r.velocity,
        pitch: r.pitch,
        height: r.height,
        projected_gravity: r.projected_gravity,
        angular_velocity: r.angular_velocity,
        joint_positions: r.joint_positions,
        joint_velocities: r.joint_velocities,
    })
);

#[derive(Serialize, Deserialize)]
struct RosBaseCommand {
    seq: u64,
    stamp_ns: u64,
    source: u8,
    vx: f32,
    vy: f32,
    wz: f32,
    pitch: f32,
    height: f32,
}

ros_message!(
    BaseCommand,
    RosBaseCommand,
    |m| RosBaseCommand {
        seq: m.seq,
        stamp_ns: m.stamp_ns,
        source: index_of(&SOURCES, &m.source),
        vx: m.vx,
        vy: m.vy,
        wz: m.wz,
        pitch: m.pitch,
        height: m.height,
    },
    |r| Ok(BaseCommand {
        seq: r.seq,
        stamp_ns: r.stamp_ns,
        source: enum_value(&SOURCES, r.source, "source")?,
        vx: r.vx,
        vy: r.vy,
        wz: r.wz,
        pitch: r.pitch,
        height: r.height,
    })
);

#[derive(Serialize, Deserialize)]
struct RosArmTarget {
    seq: u64,
    stamp_ns: u64,
    source: u8,
    pose: RosPose,
    gripper: f32,
}

ros_message!(
    ArmTarget,
    RosArmTarget,
    |m| RosArmTarget {
        seq: m.seq,
        stamp_ns: m.stamp_ns,
        source: index_of(&SOURCES, &m.source),
        pose: (&m.pose).into(),
        gripper: m.gripper,
    },
    |r| Ok(ArmTarget {
        seq: r.seq,
        stamp_ns: r.stamp_ns,
        source: enum_value(&SOURCES, r.source, "source")?,
        pose: (&r.pose).into(),
        gripper: r.gripper,
    })
);

#[derive(Serialize, Deserialize)]
struct RosArmJointCommand {
    seq: u64,
    stamp_ns: u64,
    positions: [f32; ARM_JOINTS],
    gripper: f32,
}

ros_message!(
    ArmJointCommand,
    RosArmJointCommand,
    |m| RosArmJointCommand { seq: m.seq, stamp_ns: m.stamp_ns, positions: m.positions, gripper: m.gripper },
    |r| Ok(ArmJointCommand { seq: r.seq, stamp_ns: r.stamp_ns, positions: r.positions, gripper: r.gripper })
);

#[derive(Serialize, Deserialize)]
struct RosLegJointCommand {
    seq: u64,
    stamp_ns: u64,
    positions: [f32; LEG_JOINTS],
    kp: f32,
    kd: f32,
}

ros_message!(
    LegJointCommand,
    RosLegJointCommand,
    |m| RosLegJointCommand { seq: m.seq, stamp_ns: m.stamp_ns, positions: m.positions, kp: m.kp, kd: m.kd },
    |r| Ok(LegJointCommand { seq: r.seq, stamp_ns: r.stamp_ns, positions: r.positions, kp: r.kp, kd: r.kd })
);

#[derive(Serialize, Deserialize)]
struct RosLatent {
    seq: u64,
    stamp_ns: u64,
    task_id: String,
    model_hash: String,
    h: Vec<f32>,
    rho: Vec<f32>,
    progress: f32,
}

ros_message!(
    Latent,
    RosLatent,
    |m| RosLatent {
        seq: m.seq,
        stamp_ns: m.stamp_ns,
        task_id: m.task_id.clone(),
        model_hash: m.model_hash.clone(),
        h: m.h.clone(),
        rho: m.rho.clone(),
        progress: m.progress,
    },
    |r| Ok(Latent {
        seq: r.seq,
        stamp_ns: r.stamp_ns,
        task_id: r.task_id,
        model_hash: r.model_hash,
        h: r.h,
        rho: r.rho,
        progress: r.progress
    })
);

#[derive(Serialize, Deserialize)]
struct RosEStop {
    stamp_ns: u64,
    engaged: bool,
    source: String,
    reason: String,
}

ros_message!(
    EStop,
    RosEStop,
    |m| RosEStop { stamp_ns: m.stamp_ns, engaged: m.engaged, source: m.source.clone(), reason: m.reason.clone() },
    |r| Ok(EStop { stamp_ns: r.stamp_ns, engaged: r.engaged, source: r.source, reason: r.reason })
);

#[derive(Serialize, Deserialize)]
struct RosClockTick {
    sim_time_ns: u64,
    step: u64,
}

ros_message!(ClockTick, RosClockTick, |m| RosClockTick { sim_time_ns: m.sim_time_ns, step: m.step }, |r| Ok(
    ClockTick { sim_time_ns: r.sim_time_ns, step: r.step }
));

#[derive(Serialize, Deserialize, Default)]
struct RosStageResult {
    stage: String,
    success: bool,
    at_s: f32,
}

#[derive(Serialize, Deserialize, Default)]
struct RosEpisodeControl {
    kind: u8,
    episode_id: u64,
    task_id: String,
    seed: u64,
    region: String,
    reason: String,
    success: bool,
    stages: Vec<RosStageResult>,
    duration_s: f32,
    side: String,
    to: u8,
    stamp_ns: u64,
}

fn episode_to_ros(m: &EpisodeControl) -> RosEpisodeControl {
    match m.clone() {
        EpisodeControl::Reset { episode_id, task_id, seed, region } => {
            RosEpisodeControl { kind: 0, episode_id, task_id, seed, region, ..Default::default() }
        }
        EpisodeControl::Start { episode_id } => RosEpisodeControl { kind: 1, episode_id, ..Default::default() },
        EpisodeControl::Stop { episode_id, reason } => {
            RosEpisodeControl { kind: 2, episode_id, reason, ..Default::default() }
        }
        EpisodeControl::Result { episode_id, success, reason, stages, duration_s } => RosEpisodeControl {
            kind: 3,
            episode_id,
            success,
            reason,
            stages: stages
                .into_iter()
                .map(|s| RosStageResult { stage: s.stage, success: s.success, at_s: s.at_s })
                .collect(),
            duration_s,
            ..Default::default()
        },
        EpisodeControl::Handover { side, to, reason, stamp_ns } => {
            RosEpisodeControl { kind: 4, side, to: index_of(&HOLDERS, &to), reason, stamp_ns, ..Default::default() }
        }
    }
}

fn episode_from_ros(r: RosEpisodeControl) -> Result<EpisodeControl, DecodeError> {
    Ok(match r.kind {
        0 => EpisodeControl::Reset { episode_id: r.episode_id, task_id: r.task_id, seed: r.seed, region: r.region },
        1 => EpisodeControl::Start { episode_id: r.episode_id },
        2 => EpisodeControl::Stop { episode_id: r.episode_id, reason: r.reason },
        3 => EpisodeControl::Result {
            episode_id: r.episode_id,
            success: r.success,
            reason: r.reason,
            stages: r
                .stages
                .into_iter()
                .map(|s| StageResult { stage: s.stage, success: s.success, at_s: s.at_s })
                .collect(),
            duration_s: r.duration_s,
        },
        4 => EpisodeControl::Handover {
            side: r.side,
            to: enum_value(&HOLDERS, r.to, "to")?,
            reason: r.reason,
            stamp_ns: r.stamp_ns,
        },
        other => return Err(DecodeError::Malformed(format!("field `kind`: {other} is no episode control kind"))),
    })
}

ros_message!(EpisodeControl, RosEpisodeControl, |m| episode_to_ros(m), |r| episode_from_ros(r));

#[derive(Serialize, Deserialize, Default)]
struct RosOperatorEvent {
    kind: u8,
    key: u32,
    axis: u8,
    name: String,
    value: f32,
}

#[derive(Serialize, Deserialize)]
struct RosOperatorInput {
    session: u64,
    seq: u64,
    stamp_ns: u64,
    engaged: bool,
    events: Vec<RosOperatorEvent>,
}

fn event_to_ros(e: &OperatorEvent) -> RosOperatorEvent {
    match e {
        OperatorEvent::Key(c) => RosOperatorEvent { kind: 0, key: *c as u32, ..Default::default() },
        OperatorEvent::Axis(a, v) => {
            RosOperatorEvent { kind: 1, axis: index_of(&AXES, a), value: *v, ..Default::default() }
        }
        OperatorEvent::Set(name, v) => {
            RosOperatorEvent { kind: 2, name: name.clone(), value: *v, ..Default::default() }
        }
    }
}

fn event_from_ros(e: RosOperatorEvent) -> Result<OperatorEvent, DecodeError> {
    Ok(match e.kind {
        0 => OperatorEvent::Key(
            char::from_u32(e.key)
                .ok_or_else(|| DecodeError::Malformed(format!("field `events.key`: {:#x} is no character", e.key)))?,
        ),
        1 => OperatorEvent::Axis(enum_value(&AXES, e.axis, "events.axis")?, e.value),
        2 => OperatorEvent::Set(e.name, e.value),
        other => return Err(DecodeError::Malformed(format!("field `events.kind`: {other} is no event kind"))),
    })
}

ros_message!(
    OperatorInput,
    RosOperatorInput,
    |m| RosOperatorInput {
        session: m.session,
        seq: m.seq,
        stamp_ns: m.stamp_ns,
        engaged: m.engaged,
        events: m.events.iter().map(event_to_ros).collect(),
    },
    |r| Ok(OperatorInput {
        session: r.session,
        seq: r.seq,
        stamp_ns: r.stamp_ns,
        engaged: r.engaged,
        events: r.events.into_iter().map(event_from_ros).collect::<Result<_, _>>()?,
    })
);

#[derive(Serialize, Deserialize)]
struct RosSideStatus {
    seq: u64,
    stamp_ns: u64,
    control: u8,
    holding: bool,
    reasons: Vec<String>,
    command: Vec<f32>,
    command_source: Vec<u8>,
    latent_age_ms: Vec<f32>,
    phase: Vec<u8>,
    phase_belief: Vec<f32>,
    progress: Vec<f32>,
    switches: u64,
    operator_alive: bool,
}

/// A bounded sequence of at most one value back as an optional field.
fn optional<T>(field: &str, mut values: Vec<T>) -> Result<Option<T>, DecodeError> {
    match values.len() {
        0 | 1 => Ok(values.pop()),
        n => Err(DecodeError::Malformed(format!("field `{field}`: {n} values in a sequence of at most 1"))),
    }
}

ros_message!(
    SideStatus,
    RosSideStatus,
    |m| RosSideStatus {
        seq: m.seq,
        stamp_ns: m.stamp_ns,
        control: index_of(&HOLDERS, &m.control),
        holding: m.holding,
        reasons: m.reasons.clone(),
        command: m.command.clone(),
        command_source: m.command_source.iter().map(|s| index_of(&SOURCES, s)).collect(),
        latent_age_ms: m.latent_age_ms.into_iter().collect(),
        phase: m.phase.iter().map(|p| p.0).collect(),
        phase_belief: m.phase.iter().map(|p| p.1).collect(),
        progress: m.progress.into_iter().collect(),
        switches: m.switches,
        operator_alive: m.operator_alive,
    },
    |r| {
        let phase = match (optional("phase", r.phase)?, optional("phase_belief", r.phase_belief)?) {
            (Some(k), Some(belief)) => Some((k, belief)),
            (None, None) => None,
            _ => return Err(DecodeError::Malformed("fields `phase` and `phase_belief`: one without the other".into())),
        };
        Ok(SideStatus {
            seq: r.seq,
            stamp_ns: r.stamp_ns,
            control: enum_value(&HOLDERS, r.control, "control")?,
            holding: r.holding,
            reasons: r.reasons,
            command: r.command,
            command_source: optional("command_source", r.command_source)?
                .map(|s| enum_value(&SOURCES, s, "command_source"))
                .transpose()?,
            latent_age_ms: optional("latent_age_ms", r.latent_age_ms)?,
            phase,
            progress: optional("progress", r.progress)?,
            switches: r.switches,
            operator_alive: r.operator_alive,
        })
    }
);
