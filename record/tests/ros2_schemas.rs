//! Every message kind as ROS 2 CDR: it decodes field by field with nothing but the schema text a recording
//! carries (the generic `Ros2Schema`, which knows no FALCON type), the values land in the fields the `.msg`
//! files name, and CDR converts back to the very same wire bytes.

use falcon_common::codec::{self, MessageKind, WireMessage};
use falcon_common::msg::*;
use falcon_common::ros2;
use falcon_record::Ros2Schema;
use serde_json::{json, Value};

fn pose() -> Pose {
    Pose { position: [0.25, -0.5, 0.75], orientation: [0.0, 0.0, 0.6, 0.8] }
}

/// A message's kind, its wire bytes, and (field path, value) pairs the schema decoder must find.
type Sample = (MessageKind, Vec<u8>, Vec<(&'static str, Value)>);

/// One message of every kind, each value distinct, with what the schema decoder must find in chosen fields.
fn samples() -> Vec<Sample> {
    fn wire<T: WireMessage>(m: &T) -> Vec<u8> {
        codec::encode(m).unwrap()
    }
    let frame = CameraFrame {
        camera: Camera::Head,
        seq: 41,
        stamp_ns: 3_250_000_001,
        width: 2,
        height: 1,
        rgb8: vec![1, 2, 3, 4, 5, 6],
    };
    let latent = Latent {
        seq: 7,
        stamp_ns: 9,
        task_id: "t1".into(),
        model_hash: "abc".into(),
        h: (0..LATENT_DIM).map(|i| i as f32 / 512.0).collect(),
        rho: vec![0.25, 0.75],
        progress: 0.5,
    };
    let arm = ArmState { seq: 3, stamp_ns: 4, ee_pose: pose(), joint_positions: [0.5; 6], gripper: 0.04 };
    let base = BaseState {
        seq: 5,
        stamp_ns: 6,
        velocity: [0.25, 0.0, -0.5],
        pitch: 0.125,
        height: 0.3,
        projected_gravity: [0.0, 0.0, -1.0],
        angular_velocity: [0.0; 3],
        joint_positions: [0.5; 12],
        joint_velocities: [-0.25; 12],
    };
    let cmd = BaseCommand {
        seq: 1,
        stamp_ns: 2,
        source: CommandSource::SafetyHold,
        vx: 0.5,
        vy: 0.0,
        wz: -0.25,
        pitch: 0.0,
        height: 0.3,
    };
    let target = ArmTarget { seq: 8, stamp_ns: 9, source: CommandSource::Teleop, pose: pose(), gripper: 0.02 };
    let joints = ArmJointCommand { seq: 10, stamp_ns: 11, positions: [0.25; 6], gripper: 0.5 };
    let legs = LegJointCommand { seq: 12, stamp_ns: 13, positions: [0.75; 12], kp: 20.0, kd: 0.5 };
    let estop = EStop { stamp_ns: 14, engaged: true, source: "pendant".into(), reason: "test".into() };
    let result = EpisodeControl::Result {
        episode_id: 2,
        success: true,
        reason: "done".into(),
        stages: vec![StageResult { stage: "navigation".into(), success: true, at_s: 4.5 }],
        duration_s: 12.5,
    };
    let handover = EpisodeControl::Handover {
        side: "base".into(),
        to: ControlHolder::HandingBack,
        reason: "operator let go".into(),
        stamp_ns: 77,
    };
    let tick = ClockTick { sim_time_ns: 1_000_000, step: 500 };
    let input = OperatorInput {
        session: 99,
        seq: 15,
        stamp_ns: 16,
        engaged: true,
        events: vec![
            OperatorEvent::Key('w'),
            OperatorEvent::Axis(Axis::RightY, -0.5),
            OperatorEvent::Set("vx".into(), 0.25),
        ],
    };
    let status = SideStatus {
        seq: 17,
        stamp_ns: 18,
        control: ControlHolder::Operator,
        holding: true,
        reasons: vec!["z_t stale".into()],
        command: vec![0.0, 0.5],
        command_source: Some(CommandSource::Policy),
        latent_age_ms: None,
        phase: Some((2, 0.75)),
        progress: Some(0.5),
        switches: 3,
        operator_alive: true,
    };
    vec![
        (
            MessageKind::CameraFrame,
            wire(&frame),
            vec![
                ("header.stamp.sec", json!(3)),
                ("header.stamp.nanosec", json!(250_000_001)),
                ("header.frame_id", json!("head")),
                ("encoding", json!("rgb8")),
                ("step", json!(6)),
                ("data", json!([1, 2, 3, 4, 5, 6])),
            ],
        ),
        (
            MessageKind::Latent,
            wire(&latent),
            vec![
                ("task_id", json!("t1")),
                ("h.511", json!(511.0 / 512.0)),
                ("rho.1", json!(0.75)),
                ("progress", json!(0.5)),
            ],
        ),
        (
            MessageKind::ArmState,
            wire(&arm),
            vec![
                ("ee_pose.position.y", json!(-0.5)),
                ("ee_pose.orientation.w", json!(0.800000011920929)),
                ("gripper", json!(0.03999999910593033)),
            ],
        ),
        (MessageKind::BaseState, wire(&base), vec![("velocity.2", json!(-0.5)), ("joint_velocities.11", json!(-0.25))]),
        (MessageKind::BaseCommand, wire(&cmd), vec![("source", json!(2)), ("wz", json!(-0.25))]),
        (MessageKind::ArmTarget, wire(&target), vec![("source", json!(1)), ("pose.position.z", json!(0.75))]),
        (MessageKind::ArmJointCommand, wire(&joints), vec![("positions.5", json!(0.25)), ("gripper", json!(0.5))]),
        (MessageKind::LegJointCommand, wire(&legs), vec![("kp", json!(20.0)), ("kd", json!(0.5))]),
        (MessageKind::EStop, wire(&estop), vec![("engaged", json!(true)), ("source", json!("pendant"))]),
        (
            MessageKind::Episode,
            wire(&result),
            vec![
                ("kind", json!(3)),
                ("stages.0.stage", json!("navigation")),
                ("stages.0.at_s", json!(4.5)),
                ("duration_s", json!(12.5)),
            ],
        ),
        (MessageKind::Episode, wire(&handover), vec![("kind", json!(4)), ("to", json!(2)), ("side", json!("base"))]),
        (MessageKind::Clock, wire(&tick), vec![("sim_time_ns", json!(1_000_000)), ("step", json!(500))]),
        (
            MessageKind::OperatorInput,
            wire(&input),
            vec![
                ("events.0.key", json!('w' as u32)),
                ("events.1.kind", json!(1)),
                ("events.1.axis", json!(3)),
                ("events.2.name", json!("vx")),
            ],
        ),
        (
            MessageKind::SideStatus,
            wire(&status),
            vec![
                ("control", json!(1)),
                ("reasons.0", json!("z_t stale")),
                ("command_source", json!([0])),
                ("latent_age_ms", json!([])),
                ("phase", json!([2])),
                ("phase_belief", json!([0.75])),
            ],
        ),
    ]
}

fn field<'a>(value: &'a Value, path: &str) -> &'a Value {
    path.split('.').fold(value, |v, part| match part.parse::<usize>() {
        Ok(i) => &v[i],
        Err(_) => &v[part],
    })
}

#[test]
fn every_kind_decodes_from_its_schema_alone_and_converts_back_to_the_same_wire_bytes() {
    let mut kinds_seen = std::collections::BTreeSet::new();
    for (kind, wire, expected) in samples() {
        kinds_seen.insert(kind as u8);
        let (cdr, own_seq) = ros2::wire_to_cdr(kind, &wire).unwrap();
        assert_eq!(&cdr[..4], &ros2::CDR_LE_HEADER, "{kind:?}");
        let schema = Ros2Schema::parse(ros2::ros_type(kind), &ros2::schema(kind))
            .unwrap_or_else(|e| panic!("{kind:?}: schema does not parse: {e}"));
        let decoded = schema.decode(&cdr).unwrap_or_else(|e| panic!("{kind:?}: {e}"));
        for (path, want) in expected {
            assert_eq!(field(&decoded, path), &want, "{kind:?} field {path}: {decoded}");
        }
        let back = ros2::cdr_to_wire(kind, &cdr, own_seq.unwrap_or(0)).unwrap();
        assert_eq!(back, wire, "{kind:?}: CDR and back changed the message");
    }
    assert_eq!(kinds_seen.len(), MessageKind::ALL.len(), "a kind without a sample");
}

#[test]
fn the_schemas_field_lists_are_the_msg_files_and_name_the_standard_types() {
    let latent = Ros2Schema::parse("falcon_msgs/msg/Latent", &ros2::schema(MessageKind::Latent)).unwrap();
    assert_eq!(latent.field_names(), ["seq", "stamp_ns", "task_id", "model_hash", "h", "rho", "progress"]);
    assert_eq!(ros2::ros_type(MessageKind::CameraFrame), "sensor_msgs/msg/Image");
    let image = ros2::schema(MessageKind::CameraFrame);
    assert!(image.starts_with("std_msgs/Header header\n"), "{image}");
    assert!(image.contains("\nMSG: builtin_interfaces/Time\n"), "{image}");
    let cmake = include_str!("../../common/ros2/falcon_msgs/CMakeLists.txt");
    for (name, _) in ros2::falcon_msg_files() {
        assert!(cmake.contains(&format!("\"msg/{name}.msg\"")), "{name}.msg is not built by the ROS 2 package");
    }
}

#[test]
fn corrupt_cdr_is_refused_naming_the_field_never_panics() {
    let status = samples().into_iter().find(|s| s.0 == MessageKind::SideStatus).unwrap();
    let (cdr, _) = ros2::wire_to_cdr(MessageKind::SideStatus, &status.1).unwrap();
    // `control` (after seq and stamp_ns) set to a value no ControlHolder has.
    let mut bad = cdr.clone();
    bad[4 + 16] = 9;
    let err = ros2::cdr_to_wire(MessageKind::SideStatus, &bad, 0).unwrap_err().to_string();
    assert!(err.contains("control"), "{err}");
    // Every truncation and every single-byte change is an error or a valid message, never a panic.
    for len in 0..cdr.len() {
        let _ = ros2::cdr_to_wire(MessageKind::SideStatus, &cdr[..len], 0);
    }
    for i in 0..cdr.len() {
        let mut flipped = cdr.clone();
        flipped[i] ^= 0xff;
        let _ = ros2::cdr_to_wire(MessageKind::SideStatus, &flipped, 0);
        let schema = Ros2Schema::parse("falcon_msgs/msg/SideStatus", &ros2::schema(MessageKind::SideStatus)).unwrap();
        let _ = schema.decode(&flipped);
    }
}
