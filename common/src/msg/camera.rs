use serde::{Deserialize, Serialize};

use crate::codec::ValidationError;

/// Largest accepted image side in pixels (a 4K frame fits; anything larger is hostile or corrupt).
pub const MAX_IMAGE_SIDE: u32 = 4096;
/// Largest accepted RGB buffer: 1920 x 1080 x 3, rounded up.
pub const MAX_IMAGE_BYTES: usize = 8 << 20;

/// The three cameras of the rig (paper Sec. IV-B).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Camera {
    /// On the gripper: close range, end effector and object (15 Hz).
    Wrist,
    /// Wide-angle on the body: arm configuration and what is ahead (60 Hz).
    Body,
    /// Low at the front of the base: guides navigation (15 Hz).
    Head,
}

impl Camera {
    pub const ALL: [Camera; 3] = [Camera::Wrist, Camera::Body, Camera::Head];

    pub fn name(self) -> &'static str {
        match self {
            Camera::Wrist => "wrist",
            Camera::Body => "body",
            Camera::Head => "head",
        }
    }

    pub fn parse(name: &str) -> Option<Camera> {
        Camera::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// One RGB8 image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraFrame {
    pub camera: Camera,
    pub seq: u64,
    pub stamp_ns: u64,
    pub width: u32,
    pub height: u32,
    #[serde(with = "serde_bytes")]
    pub rgb8: Vec<u8>,
}

impl CameraFrame {
    pub fn validate(&self) -> Result<(), ValidationError> {
        if self.width == 0 || self.width > MAX_IMAGE_SIDE {
            return Err(ValidationError::new("width", format!("{} outside 1..={MAX_IMAGE_SIDE}", self.width)));
        }
        if self.height == 0 || self.height > MAX_IMAGE_SIDE {
            return Err(ValidationError::new("height", format!("{} outside 1..={MAX_IMAGE_SIDE}", self.height)));
        }
        let expected = self.width as usize * self.height as usize * 3;
        if expected > MAX_IMAGE_BYTES {
            return Err(ValidationError::new("rgb8", format!("{expected} bytes exceeds {MAX_IMAGE_BYTES}")));
        }
        if self.rgb8.len() != expected {
            return Err(ValidationError::new(
                "rgb8",
                format!("has {} bytes, expected {}x{}x3 = {expected}", self.rgb8.len(), self.width, self.height),
            ));
        }
        Ok(())
    }
}
