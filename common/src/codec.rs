//! The versioned, bounded codec: `[magic "FZ"][schema version u16 LE][kind u8][bincode 2 payload]`.
//!
//! This is the only module that knows the byte layout, so the serialisation can change in one place.
//! Decoding never trusts its input: the length is bounded per message kind before bincode sees it, bincode
//! itself runs with an allocation limit, trailing bytes are refused and every decoded value is validated.

use bincode::de::read::Reader;
use bincode::de::{Decode, Decoder, DecoderImpl};
use bincode::serde::Compat;
use serde::{de::DeserializeOwned, Serialize};

use crate::msg::{
    ArmJointCommand, ArmState, ArmTarget, BaseCommand, BaseState, CameraFrame, ClockTick, EStop, EpisodeControl,
    Latent, LegJointCommand, OperatorInput, SideStatus, MAX_IMAGE_BYTES,
};

/// Bumped whenever any wire type changes shape; peers on another version are refused, never misread.
pub const SCHEMA_VERSION: u16 = 1;
const MAGIC: [u8; 2] = *b"FZ";
pub const HEADER_LEN: usize = 5;
/// Hard ceiling on any payload bincode may allocate for, whatever the message kind.
const BINCODE_LIMIT: usize = MAX_IMAGE_BYTES + (64 << 10);

type Config = bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<BINCODE_LIMIT>,
>;

fn config() -> Config {
    bincode::config::standard().with_limit::<BINCODE_LIMIT>()
}

/// One byte on the wire that says which type follows, so a payload on the wrong key is caught.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum MessageKind {
    Latent = 1,
    CameraFrame = 2,
    ArmState = 3,
    BaseState = 4,
    BaseCommand = 5,
    ArmTarget = 6,
    ArmJointCommand = 7,
    LegJointCommand = 8,
    EStop = 9,
    Episode = 10,
    Clock = 11,
    OperatorInput = 12,
    SideStatus = 13,
}

impl MessageKind {
    pub const ALL: [MessageKind; 13] = [
        MessageKind::Latent,
        MessageKind::CameraFrame,
        MessageKind::ArmState,
        MessageKind::BaseState,
        MessageKind::BaseCommand,
        MessageKind::ArmTarget,
        MessageKind::ArmJointCommand,
        MessageKind::LegJointCommand,
        MessageKind::EStop,
        MessageKind::Episode,
        MessageKind::Clock,
        MessageKind::OperatorInput,
        MessageKind::SideStatus,
    ];

    /// The kind whose wire byte is `byte`.
    pub fn from_byte(byte: u8) -> Option<MessageKind> {
        Self::ALL.into_iter().find(|k| *k as u8 == byte)
    }
}

/// A type that may cross the wire.
pub trait WireMessage: Serialize + DeserializeOwned + Send + 'static {
    const KIND: MessageKind;
    /// Largest encoded size accepted, header included.
    const MAX_BYTES: usize;
    fn validate(&self) -> Result<(), ValidationError>;
}

/// A value that decoded but is not acceptable; names the offending field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("field `{field}`: {reason}")]
pub struct ValidationError {
    pub field: String,
    pub reason: String,
}

impl ValidationError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { field: field.into(), reason: reason.into() }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("payload of {len} bytes exceeds the {max}-byte limit for this key")]
    Oversized { len: usize, max: usize },
    #[error("payload of {0} bytes is shorter than the header")]
    Truncated(usize),
    #[error("not a FALCON payload (bad magic)")]
    BadMagic,
    #[error("schema version {got}, this build speaks {expected}: upgrade the older peer")]
    Version { got: u16, expected: u16 },
    #[error("message kind {got} where kind {expected} was expected")]
    WrongKind { got: u8, expected: u8 },
    #[error("malformed payload: {0}")]
    Malformed(String),
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
    #[error("invalid value: {0}")]
    Invalid(#[from] ValidationError),
}

/// Coarse class of a decode failure, used for drop counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DropReason {
    Oversized,
    Malformed,
    Version,
    Invalid,
}

impl DecodeError {
    pub fn drop_reason(&self) -> DropReason {
        match self {
            DecodeError::Oversized { .. } => DropReason::Oversized,
            DecodeError::Version { .. } => DropReason::Version,
            DecodeError::Invalid(_) => DropReason::Invalid,
            _ => DropReason::Malformed,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("refusing to send an invalid message: {0}")]
    Invalid(#[from] ValidationError),
    #[error("encoding failed: {0}")]
    Bincode(String),
    #[error("encoded message is {len} bytes, over the {max}-byte limit")]
    Oversized { len: usize, max: usize },
}

/// Validates and encodes a message. Invalid values are refused at the sender too, so bad data has one origin.
pub fn encode<T: WireMessage>(msg: &T) -> Result<Vec<u8>, EncodeError> {
    msg.validate()?;
    // One allocation for the common case (z_t is ~2.1 KB): growing a small vector costs more than the codec.
    let mut out = Vec::with_capacity(T::MAX_BYTES.min(16 << 10));
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
    out.push(T::KIND as u8);
    bincode::serde::encode_into_std_write(msg, &mut out, config()).map_err(|e| EncodeError::Bincode(e.to_string()))?;
    if out.len() > T::MAX_BYTES {
        return Err(EncodeError::Oversized { len: out.len(), max: T::MAX_BYTES });
    }
    Ok(out)
}

/// Decodes and validates bytes of unknown origin. Never panics, never allocates beyond the kind's bound.
pub fn decode<T: WireMessage>(bytes: &[u8]) -> Result<T, DecodeError> {
    if bytes.len() > T::MAX_BYTES {
        return Err(DecodeError::Oversized { len: bytes.len(), max: T::MAX_BYTES });
    }
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::Truncated(bytes.len()));
    }
    if bytes[0..2] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    let version = u16::from_le_bytes([bytes[2], bytes[3]]);
    if version != SCHEMA_VERSION {
        return Err(DecodeError::Version { got: version, expected: SCHEMA_VERSION });
    }
    if bytes[4] != T::KIND as u8 {
        return Err(DecodeError::WrongKind { got: bytes[4], expected: T::KIND as u8 });
    }
    let body = &bytes[HEADER_LEN..];
    let malformed = |e: bincode::error::DecodeError| DecodeError::Malformed(e.to_string());
    let mut decoder = DecoderImpl::new(BodyReader(body), config(), ());
    // bincode allocates a claimed string or byte-buffer length before reading it, bounded only by the limit. A
    // valid body claims at most 8 bytes of the limit per byte it holds (a 1-byte varint u64 claims 8), so
    // charge the rest of the limit now: a lying length fails before anything is allocated for it.
    decoder.claim_bytes_read(BINCODE_LIMIT - (8 * body.len() + 64).min(BINCODE_LIMIT)).map_err(malformed)?;
    let Compat(msg) = <Compat<T> as Decode<()>>::decode(&mut decoder).map_err(malformed)?;
    let left = decoder.reader().0.len();
    if left != 0 {
        return Err(DecodeError::TrailingBytes(left));
    }
    msg.validate()?;
    Ok(msg)
}

/// The message body for bincode; unlike bincode's own slice reader it tells how many bytes are left.
struct BodyReader<'a>(&'a [u8]);

impl Reader for BodyReader<'_> {
    fn read(&mut self, out: &mut [u8]) -> Result<(), bincode::error::DecodeError> {
        if out.len() > self.0.len() {
            return Err(bincode::error::DecodeError::UnexpectedEnd { additional: out.len() - self.0.len() });
        }
        let (head, rest) = self.0.split_at(out.len());
        out.copy_from_slice(head);
        self.0 = rest;
        Ok(())
    }

    fn peek_read(&mut self, n: usize) -> Option<&[u8]> {
        self.0.get(..n)
    }

    fn consume(&mut self, n: usize) {
        self.0 = &self.0[n.min(self.0.len())..];
    }
}

/// Rejects NaN and infinities, naming the field.
pub fn check_finite(field: &'static str, values: &[f32]) -> Result<(), ValidationError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(ValidationError::new(field, format!("element {i} is {} (not finite)", values[i]))),
        None => Ok(()),
    }
}

/// Short identifiers and reasons only: bounded length, no control characters.
pub fn check_text(field: &'static str, text: &str) -> Result<(), ValidationError> {
    const MAX_TEXT: usize = 256;
    if text.len() > MAX_TEXT {
        return Err(ValidationError::new(field, format!("{} bytes, limit {MAX_TEXT}", text.len())));
    }
    if text.chars().any(char::is_control) {
        return Err(ValidationError::new(field, "contains control characters"));
    }
    Ok(())
}

macro_rules! wire {
    ($ty:ty, $kind:ident, $max:expr) => {
        impl WireMessage for $ty {
            const KIND: MessageKind = MessageKind::$kind;
            const MAX_BYTES: usize = $max;
            fn validate(&self) -> Result<(), ValidationError> {
                <$ty>::validate(self)
            }
        }
    };
}

const SMALL: usize = 4 << 10;
wire!(Latent, Latent, 16 << 10);
wire!(CameraFrame, CameraFrame, BINCODE_LIMIT);
wire!(ArmState, ArmState, SMALL);
wire!(BaseState, BaseState, SMALL);
wire!(BaseCommand, BaseCommand, SMALL);
wire!(ArmTarget, ArmTarget, SMALL);
wire!(ArmJointCommand, ArmJointCommand, SMALL);
wire!(LegJointCommand, LegJointCommand, SMALL);
wire!(EStop, EStop, SMALL);
wire!(EpisodeControl, Episode, 16 << 10);
wire!(OperatorInput, OperatorInput, SMALL);
wire!(SideStatus, SideStatus, SMALL);

impl WireMessage for ClockTick {
    const KIND: MessageKind = MessageKind::Clock;
    const MAX_BYTES: usize = 64;
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

/// Serde adapter that puts a `Vec<f32>` on the wire as one little-endian byte string: the 512-float `h_t`
/// decodes with one bounds check and a copy instead of 512 element visits.
pub mod f32_bytes {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(values: &[f32], s: S) -> Result<S::Ok, S::Error> {
        let mut bytes = Vec::with_capacity(values.len() * 4);
        for v in values {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        s.serialize_bytes(&bytes)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        let bytes: serde_bytes::ByteBuf = Deserialize::deserialize(d)?;
        if !bytes.len().is_multiple_of(4) {
            return Err(serde::de::Error::custom(format!("{} bytes is not a whole number of f32", bytes.len())));
        }
        Ok(bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
}
