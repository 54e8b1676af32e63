//! ROS 2 `sensor_msgs/msg/Image` in CDR, as zenoh-bridge-ros2dds and rmw_zenoh carry it on Zenoh, turned into
//! our RGB8 [`CameraFrame`].
//!
//! Layout (XCDR1 / plain CDR, what every ROS 2 rmw sends): a 4-byte encapsulation header `[0x00, 0x01]`
//! (little-endian) or `[0x00, 0x00]` (big-endian) plus two option bytes, then
//!
//! ```text
//! std_msgs/Header header   { builtin_interfaces/Time stamp { int32 sec; uint32 nanosec }; string frame_id }
//! uint32 height; uint32 width; string encoding; uint8 is_bigendian; uint32 step; sequence<uint8> data
//! ```
//!
//! Primitives are aligned to their size relative to the first byte after the encapsulation header; a string is
//! a uint32 length counting its NUL terminator, then the bytes. Nothing here trusts a length: every one is
//! checked against the bytes actually present before it is used, and the only allocation is the converted
//! frame, whose size is bounded by [`MAX_IMAGE_BYTES`] and checked against the pixel data first.

use super::{Camera, CameraFrame, MAX_IMAGE_BYTES, MAX_IMAGE_SIDE};
use crate::codec::{DecodeError, ValidationError};

/// The DDS type name of `sensor_msgs/msg/Image`, as rmw_zenoh puts it in its key expressions.
pub const ROS_IMAGE_TYPE: &str = "sensor_msgs::msg::dds_::Image_";
/// Largest accepted payload: a 4-byte-per-pixel image of the largest accepted frame, plus header room.
pub const MAX_ROS_IMAGE_BYTES: usize = 4 * MAX_IMAGE_BYTES + (64 << 10);
/// `frame_id` and `encoding` are short identifiers; anything longer is corrupt.
const MAX_STRING_BYTES: usize = 256;
/// Serialisers may pad the payload to a multiple of 4 bytes after the last field.
const MAX_TRAILING_PADDING: usize = 3;
const ENCAPSULATION_CDR_BE: u16 = 0x0000;
const ENCAPSULATION_CDR_LE: u16 = 0x0001;

/// Key of a ROS topic bridged by zenoh-bridge-ros2dds: the topic name without its leading slash.
pub fn ros2dds_key(topic: &str) -> String {
    topic.trim_start_matches('/').to_string()
}

/// Key expression matching a ROS topic of `sensor_msgs/msg/Image` published through rmw_zenoh in a domain:
/// `<domain_id>/<topic>/sensor_msgs::msg::dds_::Image_/<type hash>`, with a wildcard for the hash so a
/// rebuilt message package (new hash) still matches.
pub fn rmw_zenoh_image_key(domain_id: u32, topic: &str) -> String {
    format!("{domain_id}/{}/{ROS_IMAGE_TYPE}/*", topic.trim_start_matches('/'))
}

/// Byte order of a CDR payload, from its encapsulation header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CdrEndian {
    Little,
    Big,
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosTime {
    pub sec: i32,
    pub nanosec: u32,
}

/// A parsed `sensor_msgs/msg/Image` that borrows its strings and pixels from the payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosImage<'a> {
    pub stamp: RosTime,
    pub frame_id: &'a str,
    pub height: u32,
    pub width: u32,
    pub encoding: &'a str,
    pub is_bigendian: u8,
    pub step: u32,
    pub data: &'a [u8],
}

/// Why a payload is not an acceptable ROS image. Every variant names the field or the rule it broke.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RosImageError {
    #[error("ROS image payload of {len} bytes exceeds the {max}-byte limit")]
    Oversized { len: usize, max: usize },
    #[error("payload of {0} bytes is shorter than the 4-byte CDR encapsulation header")]
    NoEncapsulation(usize),
    #[error(
        "CDR encapsulation {0:#06x} is not supported: only plain CDR, 0x0000 (big-endian) or 0x0001 (little-endian)"
    )]
    Encapsulation(u16),
    #[error("field `{field}`: payload ends at body byte {offset}, {needed} more bytes needed")]
    Truncated { field: &'static str, offset: usize, needed: usize },
    #[error("field `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error("field `encoding`: `{0}` is not supported (use rgb8, bgr8, rgba8, bgra8 or mono8)")]
    UnsupportedEncoding(String),
    #[error("{0} trailing bytes after the image data")]
    TrailingBytes(usize),
}

fn invalid(field: &'static str, reason: impl Into<String>) -> RosImageError {
    RosImageError::Invalid { field, reason: reason.into() }
}

/// Maps onto the codec's error classes, so a ROS source counts drops exactly like a native one.
impl From<RosImageError> for DecodeError {
    fn from(e: RosImageError) -> Self {
        match e {
            RosImageError::Oversized { len, max } => DecodeError::Oversized { len, max },
            RosImageError::Invalid { field, reason } => DecodeError::Invalid(ValidationError::new(field, reason)),
            RosImageError::UnsupportedEncoding(_) => {
                DecodeError::Invalid(ValidationError::new("encoding", e.to_string()))
            }
            other => DecodeError::Malformed(other.to_string()),
        }
    }
}

/// A pixel encoding we convert, with its bytes per pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RosEncoding {
    Rgb8,
    Bgr8,
    Rgba8,
    Bgra8,
    Mono8,
}

impl RosEncoding {
    pub fn parse(name: &str) -> Result<Self, RosImageError> {
        Ok(match name {
            "rgb8" => RosEncoding::Rgb8,
            "bgr8" => RosEncoding::Bgr8,
            "rgba8" => RosEncoding::Rgba8,
            "bgra8" => RosEncoding::Bgra8,
            "mono8" => RosEncoding::Mono8,
            other => return Err(RosImageError::UnsupportedEncoding(other.to_string())),
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            RosEncoding::Rgb8 => "rgb8",
            RosEncoding::Bgr8 => "bgr8",
            RosEncoding::Rgba8 => "rgba8",
            RosEncoding::Bgra8 => "bgra8",
            RosEncoding::Mono8 => "mono8",
        }
    }

    pub fn bytes_per_pixel(self) -> usize {
        match self {
            RosEncoding::Rgb8 | RosEncoding::Bgr8 => 3,
            RosEncoding::Rgba8 | RosEncoding::Bgra8 => 4,
            RosEncoding::Mono8 => 1,
        }
    }

    /// Appends one row of `width` pixels as RGB8.
    fn convert_row(self, row: &[u8], out: &mut Vec<u8>) {
        match self {
            RosEncoding::Rgb8 => out.extend_from_slice(row),
            RosEncoding::Bgr8 => row.chunks_exact(3).for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            RosEncoding::Rgba8 => row.chunks_exact(4).for_each(|p| out.extend_from_slice(&p[..3])),
            RosEncoding::Bgra8 => row.chunks_exact(4).for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            RosEncoding::Mono8 => row.iter().for_each(|&v| out.extend_from_slice(&[v, v, v])),
        }
    }
}

/// Reads CDR primitives from the body (the bytes after the encapsulation header), aligning each to its size.
struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    endian: CdrEndian,
}

impl<'a> CdrReader<'a> {
    fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], RosImageError> {
        let left = self.body.len() - self.pos;
        if n > left {
            return Err(RosImageError::Truncated { field, offset: self.body.len(), needed: n - left });
        }
        let bytes = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    fn align(&mut self, field: &'static str, to: usize) -> Result<(), RosImageError> {
        let pad = (to - self.pos % to) % to;
        self.take(field, pad).map(|_| ())
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, RosImageError> {
        Ok(self.take(field, 1)?[0])
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, RosImageError> {
        self.align(field, 4)?;
        let b: [u8; 4] = self.take(field, 4)?.try_into().expect("took 4 bytes");
        Ok(match self.endian {
            CdrEndian::Little => u32::from_le_bytes(b),
            CdrEndian::Big => u32::from_be_bytes(b),
        })
    }

    fn i32(&mut self, field: &'static str) -> Result<i32, RosImageError> {
        self.u32(field).map(|v| v as i32)
    }

    /// A CDR string: uint32 length including the NUL terminator, the bytes, the NUL. Length 0 (sent by some
    /// serialisers for an empty string) reads as empty.
    fn string(&mut self, field: &'static str) -> Result<&'a str, RosImageError> {
        let len = self.u32(field)? as usize;
        if len == 0 {
            return Ok("");
        }
        if len > MAX_STRING_BYTES + 1 {
            return Err(invalid(field, format!("string of {len} bytes, limit {MAX_STRING_BYTES}")));
        }
        let bytes = self.take(field, len)?;
        let (text, nul) = bytes.split_at(len - 1);
        if nul != [0] {
            return Err(invalid(field, "string is not NUL-terminated"));
        }
        let text = std::str::from_utf8(text).map_err(|e| invalid(field, format!("not UTF-8: {e}")))?;
        if text.chars().any(char::is_control) {
            return Err(invalid(field, "contains control characters"));
        }
        Ok(text)
    }

    /// `sequence<uint8>`: uint32 count, then the bytes (borrowed, never copied).
    fn byte_sequence(&mut self, field: &'static str) -> Result<&'a [u8], RosImageError> {
        let len = self.u32(field)? as usize;
        self.take(field, len)
    }
}

/// Parses the CDR payload of a `sensor_msgs/msg/Image` without converting or copying the pixels.
pub fn parse_ros_image(payload: &[u8]) -> Result<RosImage<'_>, RosImageError> {
    if payload.len() > MAX_ROS_IMAGE_BYTES {
        return Err(RosImageError::Oversized { len: payload.len(), max: MAX_ROS_IMAGE_BYTES });
    }
    if payload.len() < 4 {
        return Err(RosImageError::NoEncapsulation(payload.len()));
    }
    // The representation identifier is big-endian on the wire; the two option bytes that follow are ignored.
    let endian = match u16::from_be_bytes([payload[0], payload[1]]) {
        ENCAPSULATION_CDR_LE => CdrEndian::Little,
        ENCAPSULATION_CDR_BE => CdrEndian::Big,
        other => return Err(RosImageError::Encapsulation(other)),
    };
    let mut r = CdrReader { body: &payload[4..], pos: 0, endian };
    let image = RosImage {
        stamp: RosTime { sec: r.i32("header.stamp.sec")?, nanosec: r.u32("header.stamp.nanosec")? },
        frame_id: r.string("header.frame_id")?,
        height: r.u32("height")?,
        width: r.u32("width")?,
        encoding: r.string("encoding")?,
        is_bigendian: r.u8("is_bigendian")?,
        step: r.u32("step")?,
        data: r.byte_sequence("data")?,
    };
    let trailing = r.body.len() - r.pos;
    if trailing > MAX_TRAILING_PADDING {
        return Err(RosImageError::TrailingBytes(trailing));
    }
    Ok(image)
}

impl RosImage<'_> {
    /// Frame stamp in nanoseconds: the ROS header stamp taken as nanoseconds since the Unix epoch (or since the
    /// start of simulated time, under `use_sim_time`), the same epoch as our own clock.
    pub fn stamp_ns(&self) -> Result<u64, RosImageError> {
        if self.stamp.sec < 0 {
            return Err(invalid("header.stamp.sec", format!("{} is before the epoch", self.stamp.sec)));
        }
        if self.stamp.nanosec >= 1_000_000_000 {
            return Err(invalid("header.stamp.nanosec", format!("{} is not below 1e9", self.stamp.nanosec)));
        }
        Ok(self.stamp.sec as u64 * 1_000_000_000 + self.stamp.nanosec as u64)
    }

    /// Checks the geometry against the data, then converts to an RGB8 frame of `camera` (seq 0: the subscriber
    /// numbers frames, ROS 2 headers carry no sequence number).
    pub fn to_camera_frame(&self, camera: Camera) -> Result<CameraFrame, RosImageError> {
        let encoding = RosEncoding::parse(self.encoding)?;
        for (field, side) in [("width", self.width), ("height", self.height)] {
            if side == 0 || side > MAX_IMAGE_SIDE {
                return Err(invalid(field, format!("{side} outside 1..={MAX_IMAGE_SIDE}")));
            }
        }
        if self.is_bigendian > 1 {
            return Err(invalid("is_bigendian", format!("{} is not 0 or 1", self.is_bigendian)));
        }
        let (width, height, step) = (self.width as usize, self.height as usize, self.step as usize);
        let row_bytes = width * encoding.bytes_per_pixel();
        if step < row_bytes {
            return Err(invalid(
                "step",
                format!(
                    "{step} bytes is less than width {width} x {} bytes per pixel of {}",
                    encoding.bytes_per_pixel(),
                    encoding.name()
                ),
            ));
        }
        // Sides are at most 4096, so the RGB size fits in usize; height x step is computed in u64 (step is any u32).
        let out_len = width * height * 3;
        if out_len > MAX_IMAGE_BYTES {
            return Err(invalid(
                "width/height",
                format!("{width}x{height} RGB is {out_len} bytes, limit {MAX_IMAGE_BYTES}"),
            ));
        }
        let needed = height as u64 * step as u64;
        if needed > self.data.len() as u64 {
            return Err(invalid(
                "data",
                format!("{} bytes, height {height} x step {step} needs {needed}", self.data.len()),
            ));
        }
        let stamp_ns = self.stamp_ns()?;
        let mut rgb8 = Vec::with_capacity(out_len);
        for row in self.data.chunks_exact(step).take(height) {
            encoding.convert_row(&row[..row_bytes], &mut rgb8);
        }
        let frame = CameraFrame { camera, seq: 0, stamp_ns, width: self.width, height: self.height, rgb8 };
        frame.validate().map_err(|e| RosImageError::Invalid { field: "frame", reason: e.to_string() })?;
        Ok(frame)
    }
}

/// Decodes a ROS 2 Image payload of unknown origin into a frame of `camera`. Never panics; allocates only the
/// converted frame, after every length was checked.
pub fn decode_ros_image(payload: &[u8], camera: Camera) -> Result<CameraFrame, RosImageError> {
    parse_ros_image(payload)?.to_camera_frame(camera)
}

/// Serialises an image as plain CDR with its encapsulation header: what a ROS 2 camera driver publishes. Used
/// by tests and by tools that stand in for a ROS camera.
pub fn encode_ros_image(image: &RosImage<'_>, endian: CdrEndian) -> Vec<u8> {
    let mut w = CdrWriter { out: Vec::with_capacity(64 + image.data.len()), endian };
    let id = match endian {
        CdrEndian::Little => ENCAPSULATION_CDR_LE,
        CdrEndian::Big => ENCAPSULATION_CDR_BE,
    };
    w.out.extend_from_slice(&id.to_be_bytes());
    w.out.extend_from_slice(&[0, 0]);
    w.u32(image.stamp.sec as u32);
    w.u32(image.stamp.nanosec);
    w.string(image.frame_id);
    w.u32(image.height);
    w.u32(image.width);
    w.string(image.encoding);
    w.out.push(image.is_bigendian);
    w.u32(image.step);
    w.u32(image.data.len() as u32);
    w.out.extend_from_slice(image.data);
    w.out
}

struct CdrWriter {
    out: Vec<u8>,
    endian: CdrEndian,
}

impl CdrWriter {
    fn u32(&mut self, v: u32) {
        // Alignment is relative to the body, which starts after the 4-byte header: same residue mod 4.
        while !(self.out.len() - 4).is_multiple_of(4) {
            self.out.push(0);
        }
        let bytes = match self.endian {
            CdrEndian::Little => v.to_le_bytes(),
            CdrEndian::Big => v.to_be_bytes(),
        };
        self.out.extend_from_slice(&bytes);
    }

    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds CDR bytes field by field with explicit padding, independently of [`encode_ros_image`].
    struct Bytes {
        body: Vec<u8>,
        big: bool,
    }

    impl Bytes {
        fn new(big: bool) -> Self {
            Self { body: Vec::new(), big }
        }
        fn pad_to4(&mut self) -> &mut Self {
            while !self.body.len().is_multiple_of(4) {
                self.body.push(0xEE); // padding content is unspecified: make it non-zero to catch misreads
            }
            self
        }
        fn u32(&mut self, v: u32) -> &mut Self {
            self.pad_to4();
            let b = if self.big { v.to_be_bytes() } else { v.to_le_bytes() };
            self.body.extend_from_slice(&b);
            self
        }
        fn string(&mut self, s: &str) -> &mut Self {
            self.u32(s.len() as u32 + 1);
            self.body.extend_from_slice(s.as_bytes());
            self.body.push(0);
            self
        }
        fn u8(&mut self, v: u8) -> &mut Self {
            self.body.push(v);
            self
        }
        fn raw(&mut self, b: &[u8]) -> &mut Self {
            self.body.extend_from_slice(b);
            self
        }
        fn payload(&self) -> Vec<u8> {
            let mut p = if self.big { vec![0x00, 0x00, 0, 0] } else { vec![0x00, 0x01, 0, 0] };
            p.extend_from_slice(&self.body);
            p
        }
    }

    fn image_bytes(
        big: bool,
        frame_id: &str,
        (width, height): (u32, u32),
        encoding: &str,
        step: u32,
        data: &[u8],
    ) -> Vec<u8> {
        let mut b = Bytes::new(big);
        b.u32(1_700_000_000).u32(250_000_000).string(frame_id);
        b.u32(height).u32(width).string(encoding).u8(0).u32(step).u32(data.len() as u32).raw(data);
        b.payload()
    }

    #[test]
    fn a_hand_built_little_endian_payload_matches_the_documented_layout() {
        // frame_id "cam" is 4 bytes with its NUL: no padding before height. "rgb8" + NUL is 5 bytes (body
        // 28..33), is_bigendian follows at 33, then 2 padding bytes align step to body offset 36.
        let p = image_bytes(false, "cam", (1, 1), "rgb8", 3, &[10, 20, 30]);
        let expected: Vec<u8> = [
            &[0x00, 0x01, 0x00, 0x00][..],   // encapsulation CDR_LE
            &1_700_000_000u32.to_le_bytes(), // stamp.sec
            &250_000_000u32.to_le_bytes(),   // stamp.nanosec
            &4u32.to_le_bytes(),             // frame_id length incl. NUL
            b"cam\0",                        // frame_id
            &1u32.to_le_bytes(),             // height
            &1u32.to_le_bytes(),             // width
            &5u32.to_le_bytes(),             // encoding length
            b"rgb8\0",                       // encoding
            &[0x00],                         // is_bigendian
            &[0xEE, 0xEE],                   // pad to 36
            &3u32.to_le_bytes(),             // step
            &3u32.to_le_bytes(),             // data length
            &[10, 20, 30],                   // data
        ]
        .concat();
        assert_eq!(p, expected);
        let img = parse_ros_image(&p).unwrap();
        assert_eq!(img.stamp, RosTime { sec: 1_700_000_000, nanosec: 250_000_000 });
        assert_eq!((img.frame_id, img.encoding, img.width, img.height, img.step), ("cam", "rgb8", 1, 1, 3));
        assert_eq!(img.data, &[10, 20, 30]);
        // Our encoder writes zero padding, otherwise the same bytes.
        let ours = encode_ros_image(&img, CdrEndian::Little);
        let zeroed: Vec<u8> = expected.iter().map(|&b| if b == 0xEE { 0 } else { b }).collect();
        assert_eq!(ours, zeroed);
    }

    #[test]
    fn both_endiannesses_and_odd_string_lengths_decode_alike() {
        let data: Vec<u8> = (0..2 * 3 * 3).map(|i| i as u8).collect();
        // frame_id lengths 0..=8 move every later field through all four alignment residues.
        for frame_id in ["", "a", "ab", "abc", "abcd", "wrist_cam", "camera_link", "x/y/z", "optical_frame0"] {
            for big in [false, true] {
                let p = image_bytes(big, frame_id, (3, 2), "rgb8", 9, &data);
                let img = parse_ros_image(&p).unwrap_or_else(|e| panic!("{frame_id:?} big={big}: {e}"));
                assert_eq!(img.frame_id, frame_id);
                let frame = img.to_camera_frame(Camera::Head).unwrap();
                assert_eq!((frame.width, frame.height, frame.camera), (3, 2, Camera::Head));
                assert_eq!(frame.rgb8, data);
                assert_eq!(frame.stamp_ns, 1_700_000_000_250_000_000);
                let endian = if big { CdrEndian::Big } else { CdrEndian::Little };
                assert_eq!(parse_ros_image(&encode_ros_image(&img, endian)).unwrap(), img);
            }
        }
    }

    #[test]
    fn encoding_strings_of_every_length_residue_align_step() {
        // Encodings that are refused still parse: the alignment after `encoding` must be right for all lengths.
        for encoding in ["mono8", "rgb8", "bgra8", "16UC1", "bayer_rggb8", "yuv422"] {
            let p = image_bytes(false, "f", (1, 1), encoding, 4, &[1, 2, 3, 4]);
            let img = parse_ros_image(&p).unwrap();
            assert_eq!((img.encoding, img.step, img.data.len()), (encoding, 4, 4));
        }
    }

    #[test]
    fn every_supported_encoding_converts_to_rgb() {
        // Two pixels, red then blue, in each encoding.
        let cases: [(&str, Vec<u8>, Vec<u8>); 5] = [
            ("rgb8", vec![255, 0, 0, 0, 0, 255], vec![255, 0, 0, 0, 0, 255]),
            ("bgr8", vec![0, 0, 255, 255, 0, 0], vec![255, 0, 0, 0, 0, 255]),
            ("rgba8", vec![255, 0, 0, 7, 0, 0, 255, 9], vec![255, 0, 0, 0, 0, 255]),
            ("bgra8", vec![0, 0, 255, 7, 255, 0, 0, 9], vec![255, 0, 0, 0, 0, 255]),
            ("mono8", vec![40, 200], vec![40, 40, 40, 200, 200, 200]),
        ];
        for (encoding, data, rgb) in cases {
            let p = image_bytes(false, "cam", (2, 1), encoding, data.len() as u32, &data);
            let frame = decode_ros_image(&p, Camera::Wrist).unwrap_or_else(|e| panic!("{encoding}: {e}"));
            assert_eq!(frame.rgb8, rgb, "{encoding}");
        }
    }

    #[test]
    fn padded_rows_are_cropped_to_the_width() {
        // 2x2 bgr8 with a step of 8 (2 padding bytes per row, as drivers aligning rows to 4 or 8 bytes send).
        let data = [1, 2, 3, 4, 5, 6, 0xAA, 0xAA, 7, 8, 9, 10, 11, 12, 0xBB, 0xBB];
        let frame = decode_ros_image(&image_bytes(true, "c", (2, 2), "bgr8", 8, &data), Camera::Body).unwrap();
        assert_eq!(frame.rgb8, vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
        // The last row's padding may be absent: height * step is then more than the data. Refused by rule.
        let err = decode_ros_image(&image_bytes(false, "c", (2, 2), "bgr8", 8, &data[..14]), Camera::Body);
        assert!(err.unwrap_err().to_string().contains("`data`"));
    }

    #[test]
    fn unsupported_encodings_are_refused_by_name() {
        for encoding in ["16UC1", "bayer_rggb8", "yuv422", "32FC1", "RGB8"] {
            let err =
                decode_ros_image(&image_bytes(false, "c", (1, 1), encoding, 4, &[0; 4]), Camera::Wrist).unwrap_err();
            let text = err.to_string();
            assert!(text.contains(encoding) && text.contains("encoding"), "{text}");
            assert!(matches!(DecodeError::from(err), DecodeError::Invalid(v) if v.field == "encoding"));
        }
    }

    #[test]
    fn geometry_that_does_not_fit_the_data_is_refused_naming_the_field() {
        let cases: [(&str, (u32, u32), u32, usize); 6] = [
            ("step", (4, 1), 11, 12), // rgb8 width 4 needs 12 bytes per row
            ("data", (2, 3), 6, 17),  // 3 rows of 6 need 18
            ("width", (0, 1), 0, 0),  // empty image
            ("height", (1, 0), 3, 0), // empty image
            ("width", (MAX_IMAGE_SIDE + 1, 1), (MAX_IMAGE_SIDE + 1) * 3, 0),
            ("width/height", (4096, 4096), 4096 * 3, 0), // 48 MiB RGB: over the frame limit before any copy
        ];
        for (field, size, step, len) in cases {
            let data = vec![0u8; len];
            let err = decode_ros_image(&image_bytes(false, "c", size, "rgb8", step, &data), Camera::Wrist).unwrap_err();
            assert!(err.to_string().contains(&format!("`{field}`")), "{field}: {err}");
        }
    }

    #[test]
    fn stamps_convert_and_bad_stamps_are_refused() {
        let mut b = Bytes::new(false);
        b.u32(-5i32 as u32).u32(0).string("c").u32(1).u32(1).string("mono8").u8(0).u32(1).u32(1).raw(&[9]);
        let err = decode_ros_image(&b.payload(), Camera::Wrist).unwrap_err();
        assert!(err.to_string().contains("header.stamp.sec"), "{err}");
        let mut b = Bytes::new(false);
        b.u32(1).u32(1_000_000_000).string("c").u32(1).u32(1).string("mono8").u8(0).u32(1).u32(1).raw(&[9]);
        let err = decode_ros_image(&b.payload(), Camera::Wrist).unwrap_err();
        assert!(err.to_string().contains("header.stamp.nanosec"), "{err}");
    }

    #[test]
    fn every_truncation_of_a_valid_payload_is_an_error() {
        let p = image_bytes(false, "wrist", (2, 2), "rgba8", 8, &[7; 16]);
        assert!(decode_ros_image(&p, Camera::Wrist).is_ok());
        // Any shorter prefix cuts a field or the pixel data short.
        for len in 0..p.len() {
            assert!(decode_ros_image(&p[..len], Camera::Wrist).is_err(), "prefix of {len} bytes accepted");
        }
    }

    #[test]
    fn malformed_framing_is_refused() {
        let good = image_bytes(false, "c", (1, 1), "mono8", 1, &[5]);
        let mut xcdr2 = good.clone();
        xcdr2[1] = 0x07;
        assert_eq!(parse_ros_image(&xcdr2).unwrap_err(), RosImageError::Encapsulation(0x0007));
        let mut trailing = good.clone();
        trailing.extend_from_slice(&[0; 3]);
        assert!(parse_ros_image(&trailing).is_ok(), "up to 3 bytes of end padding are allowed");
        trailing.push(0);
        assert_eq!(parse_ros_image(&trailing).unwrap_err(), RosImageError::TrailingBytes(4));
        // A string without its NUL, a huge string length, a huge data length: errors, no allocation.
        let mut b = Bytes::new(false);
        b.u32(0).u32(0).u32(2).raw(b"ab");
        assert!(parse_ros_image(&b.payload()).unwrap_err().to_string().contains("header.frame_id"));
        let mut b = Bytes::new(false);
        b.u32(0).u32(0).u32(u32::MAX);
        assert!(parse_ros_image(&b.payload()).unwrap_err().to_string().contains("header.frame_id"));
        let mut b = Bytes::new(false);
        b.u32(0).u32(0).string("c").u32(1).u32(1).string("mono8").u8(0).u32(1).u32(u32::MAX).raw(&[1]);
        assert!(matches!(parse_ros_image(&b.payload()), Err(RosImageError::Truncated { field: "data", .. })));
        let oversized = vec![0u8; MAX_ROS_IMAGE_BYTES + 1];
        assert!(matches!(parse_ros_image(&oversized), Err(RosImageError::Oversized { .. })));
    }

    #[test]
    fn bridge_keys_follow_each_bridge_convention() {
        assert_eq!(ros2dds_key("/robot1/wrist/image_raw"), "robot1/wrist/image_raw");
        assert_eq!(
            rmw_zenoh_image_key(0, "/robot1/wrist/image_raw"),
            "0/robot1/wrist/image_raw/sensor_msgs::msg::dds_::Image_/*"
        );
    }
}
