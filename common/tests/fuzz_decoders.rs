//! Property tests for every decoder of untrusted bytes in `falcon-common`: each wire message through the codec,
//! the ROS 2 Image CDR decoder, introspection JSON, config TOML, teleop scripts and key parsing.
//!
//! Inputs: arbitrary bytes, valid encodings of generated values (which must round-trip), every truncation of
//! them (which must be refused) and bit-flipped ones. The decoders must never panic and never allocate much more
//! than their input: a counting allocator measures each decode.
//!
//! Case counts are small so this runs in a few seconds under `cargo test`; set `FALCON_FUZZ_CASES=100000` to
//! run longer. The same entry points drive the libfuzzer targets in `fuzz/` (see fuzz/README.md).

#[path = "../../fuzz/src/decoders.rs"]
mod decoders;
#[path = "../../fuzz/src/heap.rs"]
mod heap;

use falcon_common::codec::{decode, encode, DecodeError, WireMessage, HEADER_LEN, SCHEMA_VERSION};
use falcon_common::msg::*;
use falcon_common::FalconConfig;
use heap::peak_heap;
use proptest::prelude::*;
use proptest::test_runner::Config as ProptestConfig;

// ---- allocation accounting (the counting allocator is in fuzz/src/heap.rs) --------------------------------

/// The heap a decoder may use for `len` input bytes: a few times the input (a mono8 image triples into RGB,
/// the round-trip check re-encodes), plus 1 MiB for serde's capped preallocation of sequences.
fn heap_budget(len: usize) -> usize {
    8 * len + (1 << 20) + (64 << 10)
}

fn check_heap(name: &str, bytes: &[u8], f: impl FnOnce(&[u8]) -> bool) -> bool {
    let (accepted, peak) = peak_heap(|| f(bytes));
    assert!(
        peak <= heap_budget(bytes.len()),
        "{name}: {peak} heap bytes for a {}-byte input (budget {})",
        bytes.len(),
        heap_budget(bytes.len())
    );
    accepted
}

fn cases(default: u32) -> ProptestConfig {
    let n = std::env::var("FALCON_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default);
    ProptestConfig { cases: n, failure_persistence: None, ..ProptestConfig::default() }
}

// ---- generated valid messages ------------------------------------------------------------------------------

fn finite() -> impl Strategy<Value = f32> {
    -1e4f32..1e4f32
}

fn text() -> impl Strategy<Value = String> {
    "[ -~]{0,40}"
}

fn pose() -> impl Strategy<Value = Pose> {
    (proptest::array::uniform3(finite()), proptest::array::uniform4(-1.0f32..1.0))
        .prop_filter("quaternion too short to normalise", |(_, q)| q.iter().map(|v| v * v).sum::<f32>() > 0.01)
        .prop_map(|(position, q)| {
            let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            Pose { position, orientation: q.map(|v| v / n) }
        })
}

fn source() -> impl Strategy<Value = CommandSource> {
    prop_oneof![Just(CommandSource::Policy), Just(CommandSource::Teleop), Just(CommandSource::SafetyHold)]
}

fn camera() -> impl Strategy<Value = Camera> {
    prop_oneof![Just(Camera::Wrist), Just(Camera::Body), Just(Camera::Head)]
}

fn latent() -> impl Strategy<Value = Latent> {
    (
        any::<(u64, u64)>(),
        text(),
        "[0-9a-f]{0,64}",
        proptest::collection::vec(finite(), LATENT_DIM),
        proptest::collection::vec(0.01f32..1.0, 1..=MAX_PHASES),
        0.0f32..=1.0,
    )
        .prop_map(|((seq, stamp_ns), task_id, model_hash, h, rho, progress)| {
            let sum: f32 = rho.iter().sum();
            Latent { seq, stamp_ns, task_id, model_hash, h, rho: rho.iter().map(|r| r / sum).collect(), progress }
        })
}

fn camera_frame() -> impl Strategy<Value = CameraFrame> {
    (camera(), any::<(u64, u64)>(), 1u32..24, 1u32..24).prop_flat_map(|(camera, (seq, stamp_ns), width, height)| {
        proptest::collection::vec(any::<u8>(), (width * height * 3) as usize).prop_map(move |rgb8| CameraFrame {
            camera,
            seq,
            stamp_ns,
            width,
            height,
            rgb8,
        })
    })
}

fn arm_state() -> impl Strategy<Value = ArmState> {
    (any::<(u64, u64)>(), pose(), proptest::array::uniform6(finite()), finite()).prop_map(
        |((seq, stamp_ns), ee_pose, joint_positions, gripper)| ArmState {
            seq,
            stamp_ns,
            ee_pose,
            joint_positions,
            gripper,
        },
    )
}

fn base_state() -> impl Strategy<Value = BaseState> {
    (
        any::<(u64, u64)>(),
        proptest::array::uniform3(finite()),
        (finite(), finite()),
        proptest::array::uniform3(finite()),
        proptest::array::uniform3(finite()),
        proptest::array::uniform12(finite()),
        proptest::array::uniform12(finite()),
    )
        .prop_map(|((seq, stamp_ns), velocity, (pitch, height), g, w, q, qd)| BaseState {
            seq,
            stamp_ns,
            velocity,
            pitch,
            height,
            projected_gravity: g,
            angular_velocity: w,
            joint_positions: q,
            joint_velocities: qd,
        })
}

fn base_command() -> impl Strategy<Value = BaseCommand> {
    (any::<(u64, u64)>(), source(), proptest::array::uniform5(finite())).prop_map(|((seq, stamp_ns), source, a)| {
        BaseCommand { seq, stamp_ns, source, vx: a[0], vy: a[1], wz: a[2], pitch: a[3], height: a[4] }
    })
}

fn arm_target() -> impl Strategy<Value = ArmTarget> {
    (any::<(u64, u64)>(), source(), pose(), finite()).prop_map(|((seq, stamp_ns), source, pose, gripper)| ArmTarget {
        seq,
        stamp_ns,
        source,
        pose,
        gripper,
    })
}

fn arm_joint_command() -> impl Strategy<Value = ArmJointCommand> {
    (any::<(u64, u64)>(), proptest::array::uniform6(finite()), finite())
        .prop_map(|((seq, stamp_ns), positions, gripper)| ArmJointCommand { seq, stamp_ns, positions, gripper })
}

fn leg_joint_command() -> impl Strategy<Value = LegJointCommand> {
    (any::<(u64, u64)>(), proptest::array::uniform12(finite()), 0.0f32..1e3, 0.0f32..1e2)
        .prop_map(|((seq, stamp_ns), positions, kp, kd)| LegJointCommand { seq, stamp_ns, positions, kp, kd })
}

fn estop() -> impl Strategy<Value = EStop> {
    (any::<u64>(), any::<bool>(), text(), text()).prop_map(|(stamp_ns, engaged, source, reason)| EStop {
        stamp_ns,
        engaged,
        source,
        reason,
    })
}

fn episode_control() -> impl Strategy<Value = EpisodeControl> {
    let stage =
        (text(), any::<bool>(), finite()).prop_map(|(stage, success, at_s)| StageResult { stage, success, at_s });
    prop_oneof![
        (any::<u64>(), text(), any::<u64>(), text()).prop_map(|(episode_id, task_id, seed, region)| {
            EpisodeControl::Reset { episode_id, task_id, seed, region }
        }),
        any::<u64>().prop_map(|episode_id| EpisodeControl::Start { episode_id }),
        (any::<u64>(), text()).prop_map(|(episode_id, reason)| EpisodeControl::Stop { episode_id, reason }),
        (any::<u64>(), any::<bool>(), text(), proptest::collection::vec(stage, 0..=32), 0.0f32..1e5).prop_map(
            |(episode_id, success, reason, stages, duration_s)| EpisodeControl::Result {
                episode_id,
                success,
                reason,
                stages,
                duration_s
            }
        ),
    ]
}

fn clock_tick() -> impl Strategy<Value = ClockTick> {
    any::<(u64, u64)>().prop_map(|(sim_time_ns, step)| ClockTick { sim_time_ns, step })
}

/// A valid encoding of any wire type, with the decoder that must accept it.
fn any_valid_wire() -> impl Strategy<Value = (&'static str, Vec<u8>)> {
    fn enc<T: WireMessage>(name: &'static str) -> impl Fn(T) -> (&'static str, Vec<u8>) {
        move |m| (name, encode(&m).expect("generated messages are valid"))
    }
    prop_oneof![
        latent().prop_map(enc("latent")),
        camera_frame().prop_map(enc("camera_frame")),
        arm_state().prop_map(enc("arm_state")),
        base_state().prop_map(enc("base_state")),
        base_command().prop_map(enc("base_command")),
        arm_target().prop_map(enc("arm_target")),
        arm_joint_command().prop_map(enc("arm_joint_command")),
        leg_joint_command().prop_map(enc("leg_joint_command")),
        estop().prop_map(enc("estop")),
        episode_control().prop_map(enc("episode_control")),
        clock_tick().prop_map(enc("clock_tick")),
    ]
}

fn wire_by_name(name: &str, bytes: &[u8]) -> bool {
    use decoders::wire;
    match name {
        "latent" => wire::<Latent>(bytes),
        "camera_frame" => wire::<CameraFrame>(bytes),
        "arm_state" => wire::<ArmState>(bytes),
        "base_state" => wire::<BaseState>(bytes),
        "base_command" => wire::<BaseCommand>(bytes),
        "arm_target" => wire::<ArmTarget>(bytes),
        "arm_joint_command" => wire::<ArmJointCommand>(bytes),
        "leg_joint_command" => wire::<LegJointCommand>(bytes),
        "estop" => wire::<EStop>(bytes),
        "episode_control" => wire::<EpisodeControl>(bytes),
        "clock_tick" => wire::<ClockTick>(bytes),
        other => unreachable!("no wire type {other}"),
    }
}

/// A valid ROS image: any supported encoding, either byte order, frame ids of every length residue, row padding.
#[derive(Debug, Clone)]
struct RosCase {
    frame_id: String,
    encoding: RosEncoding,
    width: u32,
    height: u32,
    step: u32,
    data: Vec<u8>,
    endian: CdrEndian,
    stamp: RosTime,
}

impl RosCase {
    fn image(&self) -> RosImage<'_> {
        RosImage {
            stamp: self.stamp,
            frame_id: &self.frame_id,
            height: self.height,
            width: self.width,
            encoding: self.encoding.name(),
            is_bigendian: u8::from(self.endian == CdrEndian::Big),
            step: self.step,
            data: &self.data,
        }
    }

    fn bytes(&self) -> Vec<u8> {
        encode_ros_image(&self.image(), self.endian)
    }

    /// The RGB8 pixels the decoder must produce, computed pixel by pixel.
    fn expected_rgb(&self) -> Vec<u8> {
        let bpp = self.encoding.bytes_per_pixel();
        let mut out = Vec::new();
        for y in 0..self.height as usize {
            for x in 0..self.width as usize {
                let p = &self.data[y * self.step as usize + x * bpp..][..bpp];
                out.extend_from_slice(&match self.encoding {
                    RosEncoding::Rgb8 | RosEncoding::Rgba8 => [p[0], p[1], p[2]],
                    RosEncoding::Bgr8 | RosEncoding::Bgra8 => [p[2], p[1], p[0]],
                    RosEncoding::Mono8 => [p[0]; 3],
                });
            }
        }
        out
    }
}

fn ros_case() -> impl Strategy<Value = RosCase> {
    let encoding = prop_oneof![
        Just(RosEncoding::Rgb8),
        Just(RosEncoding::Bgr8),
        Just(RosEncoding::Rgba8),
        Just(RosEncoding::Bgra8),
        Just(RosEncoding::Mono8),
    ];
    let endian = prop_oneof![Just(CdrEndian::Little), Just(CdrEndian::Big)];
    (("[a-z_/]{0,13}", encoding, endian), 1u32..20, 1u32..20, 0u32..9, (0i32..i32::MAX, 0u32..1_000_000_000))
        .prop_flat_map(|((frame_id, encoding, endian), width, height, pad, (sec, nanosec))| {
            let step = width * encoding.bytes_per_pixel() as u32 + pad;
            proptest::collection::vec(any::<u8>(), (step * height) as usize).prop_map(move |data| RosCase {
                frame_id: frame_id.clone(),
                encoding,
                width,
                height,
                step,
                data,
                endian,
                stamp: RosTime { sec, nanosec },
            })
        })
}

/// Applies (position, xor mask) flips; a zero mask still changes the byte.
fn flip(bytes: &mut [u8], flips: &[(usize, u8)]) {
    for &(pos, mask) in flips {
        let i = pos % bytes.len();
        bytes[i] ^= if mask == 0 { 0x80 } else { mask };
    }
}

// ---- properties ---------------------------------------------------------------------------------------------

proptest! {
    #![proptest_config(cases(1024))]

    #[test]
    fn arbitrary_bytes_are_refused_by_every_wire_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        check_heap("wire_any", &bytes, |b| decoders::wire_any(b) <= 1);
    }

    #[test]
    fn arbitrary_bodies_behind_a_valid_header_never_panic(kind in 0u8..=12, body in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let mut bytes = vec![b'F', b'Z'];
        bytes.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
        bytes.push(kind);
        bytes.extend_from_slice(&body);
        check_heap("wire_any", &bytes, |b| decoders::wire_any(b) <= 1);
    }

    #[test]
    fn valid_wire_messages_round_trip_as_exactly_their_kind((name, bytes) in any_valid_wire()) {
        prop_assert!(check_heap(name, &bytes, |b| wire_by_name(name, b)), "{} refused its own encoding", name);
        prop_assert_eq!(decoders::wire_any(&bytes), 1);
    }

    #[test]
    fn every_truncation_of_a_valid_wire_message_is_refused((name, bytes) in any_valid_wire(), cut in any::<prop::sample::Index>()) {
        let len = cut.index(bytes.len());
        let prefix = &bytes[..len];
        prop_assert!(!check_heap(name, prefix, |b| wire_by_name(name, b)), "{} accepted a {}-byte prefix", name, len);
    }

    #[test]
    fn bit_flipped_wire_messages_never_panic((name, mut bytes) in any_valid_wire(), flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        flip(&mut bytes, &flips);
        // Accepting is allowed (a flipped float is still a float); `wire` checks what was accepted is valid.
        check_heap(name, &bytes, |b| wire_by_name(name, b));
        check_heap("wire_any", &bytes, |b| decoders::wire_any(b) <= 1);
    }

    #[test]
    fn arbitrary_bytes_as_ros_images_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1024)) {
        check_heap("ros_image", &bytes, decoders::ros_image);
    }

    #[test]
    fn arbitrary_cdr_bodies_never_panic(little in any::<bool>(), body in proptest::collection::vec(any::<u8>(), 0..1024)) {
        let mut bytes = vec![0x00, u8::from(little), 0, 0];
        bytes.extend_from_slice(&body);
        check_heap("ros_image", &bytes, decoders::ros_image);
    }

    #[test]
    fn valid_ros_images_convert_exactly(case in ros_case()) {
        let bytes = case.bytes();
        prop_assert!(check_heap("ros_image", &bytes, decoders::ros_image), "valid image refused: {:?}", case.image());
        let frame = decode_ros_image(&bytes, Camera::Body).unwrap();
        prop_assert_eq!(frame.rgb8, case.expected_rgb());
        prop_assert_eq!(frame.stamp_ns, case.stamp.sec as u64 * 1_000_000_000 + case.stamp.nanosec as u64);
        prop_assert_eq!(parse_ros_image(&bytes).unwrap().frame_id, case.frame_id.as_str());
    }

    #[test]
    fn every_truncation_of_a_valid_ros_image_is_refused(case in ros_case(), cut in any::<prop::sample::Index>()) {
        let bytes = case.bytes();
        let len = cut.index(bytes.len());
        prop_assert!(!check_heap("ros_image", &bytes[..len], decoders::ros_image), "accepted a {}-byte prefix", len);
    }

    #[test]
    fn bit_flipped_ros_images_never_panic(case in ros_case(), flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        let mut bytes = case.bytes();
        flip(&mut bytes, &flips);
        check_heap("ros_image", &bytes, decoders::ros_image);
    }

    #[test]
    fn introspection_replies_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1024), flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4)) {
        check_heap("introspection_json", &bytes, decoders::introspection_json);
        let mut valid = VALID_INTROSPECTION.as_bytes().to_vec();
        flip(&mut valid, &flips);
        check_heap("introspection_json", &valid, decoders::introspection_json);
    }

    #[test]
    fn config_files_never_panic(text in "[ -~\n]{0,400}", cut in any::<prop::sample::Index>(), flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..4)) {
        check_heap("config_toml", text.as_bytes(), decoders::config_toml);
        let valid = valid_config_text();
        check_heap("config_toml", &valid.as_bytes()[..cut.index(valid.len())], decoders::config_toml);
        let mut flipped = valid.into_bytes();
        flip(&mut flipped, &flips);
        check_heap("config_toml", &flipped, decoders::config_toml);
    }

    #[test]
    fn teleop_scripts_never_panic(text in "([0-9eE.+-]{0,12}( [a-z]{1,6}=[0-9eE.+-]{0,10}){0,3}\n){0,6}") {
        check_heap("teleop_script", text.as_bytes(), decoders::teleop_script);
    }

    #[test]
    fn teleop_script_times_of_any_size_never_panic(t in any::<f64>(), v in any::<f32>()) {
        let text = format!("0 vx=0\n{t} vx={v}\n{t:e} estop=1\n");
        check_heap("teleop_script", text.as_bytes(), decoders::teleop_script);
    }

    #[test]
    fn lying_lengths_in_wire_messages_are_not_allocated((name, bytes) in any_valid_wire(), at in any::<prop::sample::Index>(), claim in (2u32 << 20)..(8 << 20)) {
        // Cut a valid message and append a varint u32 that claims megabytes which are not there: wherever a
        // string or buffer length is read, the decoder must not allocate the claim.
        let mut bytes = bytes[..at.index(bytes.len()).max(HEADER_LEN)].to_vec();
        bytes.push(0xFC);
        bytes.extend_from_slice(&claim.to_le_bytes());
        check_heap(name, &bytes, |b| wire_by_name(name, b));
    }

    #[test]
    fn keys_never_panic(text in "(falcon/fuzz/)?[a-z_/*]{0,24}") {
        check_heap("key_kind", text.as_bytes(), decoders::key_kind);
    }
}

const VALID_INTROSPECTION: &str = r#"{"role":"agent-arm","zid":"a1b2","subscriptions":["falcon/r/latent"],"publications":["falcon/r/arm/target"],"counters":{"falcon/r/latent":[10,1,2,0,0]},"status":{"safety":"Running","loop":{"p50":1.5}}}"#;

fn valid_config_text() -> String {
    let mut c = FalconConfig::default();
    c.cameras.wrist.source = falcon_common::config::CameraSourceKind::Ros2;
    c.cameras.wrist.topic = Some("/robot1/wrist/image_raw".into());
    c.cameras.head.source = falcon_common::config::CameraSourceKind::Ros2;
    c.cameras.head.key = Some("0/robot1/head/image_raw/sensor_msgs::msg::dds_::Image_/*".into());
    c.to_toml()
}

// ---- regressions and targeted cases ---------------------------------------------------------------------

#[test]
fn the_shared_samples_are_accepted_so_the_properties_can_fail() {
    assert!(decoders::introspection_json(VALID_INTROSPECTION.as_bytes()));
    assert!(decoders::config_toml(valid_config_text().as_bytes()));
    assert!(decoders::teleop_script(b"0.0 vx=0.3\n1.5 estop=1\n"));
    assert!(decoders::key_kind(b"falcon/fuzz/cam/wrist"));
    assert!(!decoders::key_kind(b"falcon/fuzz/cam/tail"));
}

/// Found by `teleop_scripts_never_panic`: a finite but huge time made `Duration::from_secs_f64` panic.
#[test]
fn a_teleop_script_time_beyond_duration_is_refused_not_a_panic() {
    for text in ["1e30 vx=1\n", "0 vx=1\n2e19 vx=0\n"] {
        let Err(err) = falcon_agent::teleop::ScriptInput::parse(text, "regression") else {
            panic!("{text:?} accepted")
        };
        assert!(err.to_string().contains("line"), "{err}");
    }
}

/// Found by the heap check: a tiny payload that claims a huge string made bincode allocate the claimed length
/// (up to the 8 MiB codec limit) before noticing the bytes were not there.
#[test]
fn a_claimed_huge_string_does_not_allocate_its_claim() {
    // An EStop header, stamp 0, engaged false, then a source string claiming 8,000,000 bytes (varint u32 form).
    let mut bytes = encode(&EStop { stamp_ns: 0, engaged: false, source: String::new(), reason: String::new() })
        .unwrap()[..7]
        .to_vec();
    bytes.push(0xFC);
    bytes.extend_from_slice(&8_000_000u32.to_le_bytes());
    let (result, peak) = peak_heap(|| decode::<EStop>(&bytes));
    assert!(matches!(result, Err(DecodeError::Malformed(_))), "{result:?}");
    assert!(peak < 64 << 10, "{peak} heap bytes to refuse a {}-byte payload", bytes.len());
    // The same for a camera frame's pixel buffer, the one message allowed megabytes.
    let frame = CameraFrame { camera: Camera::Wrist, seq: 0, stamp_ns: 0, width: 1, height: 1, rgb8: vec![0; 3] };
    let mut bytes = encode(&frame).unwrap();
    bytes.truncate(bytes.len() - 4);
    bytes.push(0xFC);
    bytes.extend_from_slice(&(MAX_IMAGE_BYTES as u32).to_le_bytes());
    let (result, peak) = peak_heap(|| decode::<CameraFrame>(&bytes));
    assert!(result.is_err());
    assert!(peak < 64 << 10, "{peak} heap bytes to refuse a {}-byte frame", bytes.len());
}

#[test]
fn a_ros_image_claiming_a_huge_buffer_allocates_nothing_of_it() {
    let case = RosCase {
        frame_id: "cam".into(),
        encoding: RosEncoding::Mono8,
        width: 4096,
        height: 2048,
        step: 4096,
        data: vec![],
        endian: CdrEndian::Little,
        stamp: RosTime { sec: 1, nanosec: 2 },
    };
    let mut bytes = case.bytes();
    // Claim 8 MiB of pixels that are not there.
    let n = bytes.len();
    bytes[n - 4..].copy_from_slice(&(4096u32 * 2048).to_le_bytes());
    let (result, peak) = peak_heap(|| decode_ros_image(&bytes, Camera::Wrist));
    assert!(matches!(result, Err(RosImageError::Truncated { field: "data", .. })), "{result:?}");
    assert!(peak < 4096, "{peak} heap bytes");
}
