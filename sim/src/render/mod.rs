//! Software rasterizer for the simulated cameras.
//!
//! A [`Scene`] of posed, scaled, procedurally textured [`Mesh`]es is drawn by a [`Renderer`] into an
//! RGB8 image with a z-buffer, near-plane clipping, Lambert + ambient lighting from one directional
//! light, and a pinhole or equidistant-fisheye [`Projection`].
//!
//! Conventions: the camera pose is camera-to-world with the camera looking along its +x axis, +y
//! left and +z up. Images are row-major, top row first, image x to the right.
//!
//! Trained policies consume these images, so speed-ups must leave them bit for bit as they are: a
//! unit test pins a few images by hash, and `golden` (a test harness) compares thousands of frames
//! of the rig along expert episodes between two builds.
//!
//! ```no_run
//! use falcon_sim::render::*;
//! use nalgebra::{Isometry3, Vector3};
//! use std::sync::Arc;
//!
//! let mut scene = Scene::new();
//! let cube = Arc::new(Mesh::cuboid(Vector3::repeat(0.1)));
//! scene.add(cube, Isometry3::translation(1.0, 0.0, 0.0), Material::solid([200, 30, 30]));
//! let mut renderer = Renderer::new();
//! let rgb = renderer.render(&scene, &Isometry3::identity(), &CameraIntrinsics::pinhole(96, 96, 90.0));
//! write_png(std::path::Path::new("frame.png"), 96, 96, rgb).unwrap();
//! ```

mod atan;
mod camera;
mod cone;
mod fisheye;
mod mesh;
mod raster;
mod renderer;
mod scene;
mod texture;

#[cfg(test)]
mod golden;
#[cfg(test)]
mod tests;

pub use camera::{CameraIntrinsics, Projection};
pub use mesh::Mesh;
pub use renderer::Renderer;
pub use scene::{Scene, SceneItem};
pub use texture::{Material, Texture};

use anyhow::Context;
use std::path::Path;

/// Writes an RGB8 image (row-major, top row first) as a PNG file.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> anyhow::Result<()> {
    let expected = width as usize * height as usize * 3;
    anyhow::ensure!(
        rgb.len() == expected,
        "image buffer has {} bytes, {width}x{height} RGB needs {expected}",
        rgb.len()
    );
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().with_context(|| format!("writing {}", path.display()))?;
    writer.write_image_data(rgb).with_context(|| format!("writing {}", path.display()))?;
    writer.finish().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
