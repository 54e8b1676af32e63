//! Fuzz entry points for every decoder in `falcon-common`, shared by the proptest suite
//! (`common/tests/fuzz_decoders.rs`, which includes this file) and the libfuzzer targets in `fuzz/fuzz_targets`.
//!
//! Each takes untrusted bytes, runs one decoder and panics only when the decoder breaks its contract: a decoder
//! may refuse anything, but what it accepts must be valid and must survive a re-encode unchanged. A panic inside
//! a decoder is a failure by itself. Each returns whether the input was accepted, so callers can check
//! that valid inputs are accepted and mangled ones refused.

use std::fmt::Debug;

use falcon_agent::teleop::ScriptInput;
use falcon_common::codec::{decode, encode, WireMessage};
use falcon_common::msg::*;
use falcon_common::transport::Introspection;
use falcon_common::{FalconConfig, Keys};

/// One wire type through `codec::decode`: an accepted message validates, re-encodes and decodes to itself.
pub fn wire<T: WireMessage + PartialEq + Debug>(bytes: &[u8]) -> bool {
    let Ok(msg) = decode::<T>(bytes) else { return false };
    if let Err(e) = msg.validate() {
        panic!("decode accepted an invalid {:?}: {e}", T::KIND);
    }
    let again = encode(&msg).unwrap_or_else(|e| panic!("an accepted {:?} does not re-encode: {e}", T::KIND));
    assert_eq!(decode::<T>(&again).as_ref(), Ok(&msg), "{:?} changed across a re-encode", T::KIND);
    true
}

/// Every wire type's decoder on the same bytes; the kind byte means at most one may accept them.
pub fn wire_any(bytes: &[u8]) -> usize {
    let accepted = [
        wire::<Latent>(bytes),
        wire::<CameraFrame>(bytes),
        wire::<ArmState>(bytes),
        wire::<BaseState>(bytes),
        wire::<BaseCommand>(bytes),
        wire::<ArmTarget>(bytes),
        wire::<ArmJointCommand>(bytes),
        wire::<LegJointCommand>(bytes),
        wire::<EStop>(bytes),
        wire::<EpisodeControl>(bytes),
        wire::<ClockTick>(bytes),
    ];
    let n = accepted.iter().filter(|a| **a).count();
    assert!(n <= 1, "bytes accepted as {n} message kinds");
    n
}

/// A ROS 2 `sensor_msgs/Image` CDR payload: an accepted image converts to a consistent RGB8 frame, and its
/// parsed form survives a re-encode in the same byte order.
pub fn ros_image(bytes: &[u8]) -> bool {
    let Ok(image) = parse_ros_image(bytes) else { return false };
    let endian = if bytes[1] == 0x01 { CdrEndian::Little } else { CdrEndian::Big };
    let again = encode_ros_image(&image, endian);
    assert_eq!(parse_ros_image(&again).as_ref(), Ok(&image), "image changed across a re-encode");
    let Ok(frame) = image.to_camera_frame(Camera::Wrist) else { return false };
    if let Err(e) = frame.validate() {
        panic!("converted an image into an invalid frame: {e}");
    }
    assert_eq!((frame.width, frame.height), (image.width, image.height));
    assert_eq!(frame.rgb8.len(), image.width as usize * image.height as usize * 3);
    true
}

/// An introspection reply (JSON from any peer on the robot's namespace).
pub fn introspection_json(bytes: &[u8]) -> bool {
    let Ok(report) = serde_json::from_slice::<Introspection>(bytes) else { return false };
    serde_json::to_vec(&report).expect("an accepted report serialises again");
    true
}

/// A FALCON config file: an accepted config validates and its printed form parses back to the same value.
pub fn config_toml(bytes: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(bytes) else { return false };
    let Ok(config) = FalconConfig::parse(text, std::path::Path::new("fuzz.toml")) else { return false };
    let printed = config.to_toml();
    let back = FalconConfig::parse(&printed, std::path::Path::new("printed.toml"))
        .unwrap_or_else(|e| panic!("printed config does not parse: {e}\n{printed}"));
    assert_eq!(back, config, "config changed across print and parse");
    true
}

/// A teleop script (`SECONDS name=value ...` lines).
pub fn teleop_script(bytes: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(bytes) else { return false };
    ScriptInput::parse(text, "fuzz").is_ok()
}

/// A Zenoh key seen by the recorder: a key with a message kind is one of the robot's data keys.
pub fn key_kind(bytes: &[u8]) -> bool {
    let Ok(key) = std::str::from_utf8(bytes) else { return false };
    let keys = Keys::new("fuzz").expect("valid robot name");
    let Some(kind) = keys.kind_of(key) else { return false };
    assert!(keys.data_keys().iter().any(|k| k == key), "{key:?} has kind {kind:?} but is no data key");
    true
}
