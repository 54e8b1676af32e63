//! Codec round trips, refusal of bad values, and a property test that arbitrary bytes never panic a decoder.

use falcon_common::codec::{decode, encode, DecodeError, WireMessage, SCHEMA_VERSION};
use falcon_common::msg::*;
use proptest::prelude::*;

fn latent() -> Latent {
    Latent {
        seq: 7,
        stamp_ns: 123,
        task_id: "t1".into(),
        model_hash: "abc123".into(),
        h: (0..LATENT_DIM).map(|i| i as f32 * 1e-3).collect(),
        rho: vec![0.25; 4],
        progress: 0.5,
    }
}

fn base_state() -> BaseState {
    BaseState {
        seq: 1,
        stamp_ns: 2,
        velocity: [0.1, 0.0, 0.0],
        pitch: 0.0,
        height: 0.3,
        projected_gravity: [0.0, 0.0, -1.0],
        angular_velocity: [0.0; 3],
        joint_positions: [0.1; LEG_JOINTS],
        joint_velocities: [0.0; LEG_JOINTS],
    }
}

fn frame() -> CameraFrame {
    CameraFrame { camera: Camera::Wrist, seq: 3, stamp_ns: 4, width: 4, height: 2, rgb8: vec![9; 24] }
}

/// One valid encoding of every wire type.
fn samples() -> Vec<(&'static str, Vec<u8>)> {
    let pose = Pose { position: [0.3, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] };
    vec![
        ("latent", encode(&latent()).unwrap()),
        ("camera", encode(&frame()).unwrap()),
        ("base_state", encode(&base_state()).unwrap()),
        (
            "arm_state",
            encode(&ArmState { seq: 0, stamp_ns: 0, ee_pose: pose, joint_positions: [0.0; ARM_JOINTS], gripper: 0.04 })
                .unwrap(),
        ),
        (
            "base_cmd",
            encode(&BaseCommand {
                seq: 0,
                stamp_ns: 0,
                source: CommandSource::Policy,
                vx: 0.1,
                vy: 0.0,
                wz: 0.0,
                pitch: 0.0,
                height: 0.3,
            })
            .unwrap(),
        ),
        (
            "arm_target",
            encode(&ArmTarget { seq: 0, stamp_ns: 0, source: CommandSource::Teleop, pose, gripper: 0.02 }).unwrap(),
        ),
        (
            "arm_joint_cmd",
            encode(&ArmJointCommand { seq: 0, stamp_ns: 0, positions: [0.0; ARM_JOINTS], gripper: 0.0 }).unwrap(),
        ),
        (
            "leg_joint_cmd",
            encode(&LegJointCommand { seq: 0, stamp_ns: 0, positions: [0.0; LEG_JOINTS], kp: 20.0, kd: 0.5 }).unwrap(),
        ),
        ("estop", encode(&EStop { stamp_ns: 0, engaged: true, source: "op".into(), reason: "test".into() }).unwrap()),
        (
            "episode",
            encode(&EpisodeControl::Result {
                episode_id: 1,
                success: true,
                reason: "done".into(),
                stages: vec![StageResult { stage: "Navigation".into(), success: true, at_s: 3.0 }],
                duration_s: 10.0,
            })
            .unwrap(),
        ),
        ("clock", encode(&ClockTick { sim_time_ns: 5, step: 1 }).unwrap()),
    ]
}

/// Runs every decoder on the bytes; the property is simply that none panics.
fn decode_all(bytes: &[u8]) -> usize {
    let ok = [
        decode::<Latent>(bytes).is_ok(),
        decode::<CameraFrame>(bytes).is_ok(),
        decode::<ArmState>(bytes).is_ok(),
        decode::<BaseState>(bytes).is_ok(),
        decode::<BaseCommand>(bytes).is_ok(),
        decode::<ArmTarget>(bytes).is_ok(),
        decode::<ArmJointCommand>(bytes).is_ok(),
        decode::<LegJointCommand>(bytes).is_ok(),
        decode::<EStop>(bytes).is_ok(),
        decode::<EpisodeControl>(bytes).is_ok(),
        decode::<ClockTick>(bytes).is_ok(),
    ];
    ok.iter().filter(|x| **x).count()
}

#[test]
fn every_type_round_trips_and_decodes_as_exactly_one_kind() {
    assert_eq!(decode::<Latent>(&encode(&latent()).unwrap()).unwrap(), latent());
    assert_eq!(decode::<CameraFrame>(&encode(&frame()).unwrap()).unwrap(), frame());
    assert_eq!(decode::<BaseState>(&encode(&base_state()).unwrap()).unwrap(), base_state());
    for (name, bytes) in samples() {
        assert_eq!(decode_all(&bytes), 1, "{name} decoded as {} kinds", decode_all(&bytes));
    }
}

#[test]
fn latent_payload_is_about_two_kilobytes() {
    let n = encode(&latent()).unwrap().len();
    assert!((2048..2300).contains(&n), "{n} bytes");
}

#[test]
fn other_schema_version_is_refused_with_both_versions() {
    let mut bytes = encode(&latent()).unwrap();
    bytes[2..4].copy_from_slice(&(SCHEMA_VERSION + 1).to_le_bytes());
    let err = decode::<Latent>(&bytes).unwrap_err();
    assert_eq!(err, DecodeError::Version { got: SCHEMA_VERSION + 1, expected: SCHEMA_VERSION });
    assert!(err.to_string().contains("schema version"));
}

#[test]
fn invalid_values_are_refused_on_both_sides() {
    let mut z = latent();
    z.h[10] = f32::NAN;
    assert!(encode(&z).is_err(), "sender refuses NaN");
    let mut z = latent();
    z.rho = vec![0.9, 0.9];
    assert!(encode(&z).unwrap_err().to_string().contains("rho"));
    let mut z = latent();
    z.h.truncate(100);
    assert!(encode(&z).unwrap_err().to_string().contains("`h`"));
    let mut f = frame();
    f.rgb8.pop();
    assert!(encode(&f).unwrap_err().to_string().contains("rgb8"));
}

#[test]
fn trailing_and_truncated_bytes_are_refused() {
    let mut bytes = encode(&base_state()).unwrap();
    bytes.push(0);
    assert!(matches!(decode::<BaseState>(&bytes), Err(DecodeError::TrailingBytes(1))));
    bytes.truncate(bytes.len() - 10);
    assert!(matches!(decode::<BaseState>(&bytes), Err(DecodeError::Malformed(_))));
}

#[test]
fn a_claimed_huge_length_does_not_allocate_or_panic() {
    // Header for a camera frame, then varint fields claiming an enormous buffer.
    let mut bytes = encode(&frame()).unwrap()[..5].to_vec();
    bytes.extend_from_slice(&[0, 1, 1, 4, 2]);
    bytes.push(0xfd); // u64 varint marker
    bytes.extend_from_slice(&u64::MAX.to_le_bytes());
    assert!(decode::<CameraFrame>(&bytes).is_err());
    let oversized = vec![0u8; Latent::MAX_BYTES + 1];
    assert!(matches!(decode::<Latent>(&oversized), Err(DecodeError::Oversized { .. })));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
        decode_all(&bytes);
    }

    #[test]
    fn arbitrary_bytes_behind_a_valid_header_never_panic(kind in 1u8..=12, body in proptest::collection::vec(any::<u8>(), 0..3000)) {
        let mut bytes = vec![b'F', b'Z'];
        bytes.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
        bytes.push(kind);
        bytes.extend_from_slice(&body);
        decode_all(&bytes);
    }

    #[test]
    fn mutated_valid_messages_never_panic(which in 0usize..11, flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8)) {
        let mut bytes = samples()[which].1.clone();
        for (pos, val) in flips {
            let i = pos % bytes.len();
            bytes[i] = val;
        }
        decode_all(&bytes);
    }
}
