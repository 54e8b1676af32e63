//! CLIP image preprocessing, as HF `CLIPImageProcessor`: resize the shortest side to the model's image size
//! (bicubic, antialiased when shrinking, like PIL), centre crop to a square, scale to [0, 1], normalise with
//! CLIP's mean / std. Differences to PIL: we keep f32 between the two resize passes instead of rounding to u8.

use anyhow::{bail, Result};
use candle_core::{Device, Tensor};

pub const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
pub const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_6, 0.275_777_1];

/// Keys' cubic convolution kernel with a = -0.5 (PIL's `BICUBIC`).
fn bicubic(x: f32) -> f32 {
    const A: f32 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// For output pixels `first..first + n` of an `in_len -> out_len` resize: the first input index each reads and
/// its normalised weights. When shrinking, the kernel is stretched by the scale (PIL's antialiasing).
fn resample_taps(in_len: usize, out_len: usize, first: usize, n: usize) -> Vec<(usize, Vec<f32>)> {
    let scale = in_len as f32 / out_len as f32;
    let stretch = scale.max(1.0);
    let support = 2.0 * stretch;
    (first..first + n)
        .map(|i| {
            let center = (i as f32 + 0.5) * scale;
            let lo = ((center - support + 0.5).max(0.0) as usize).min(in_len - 1);
            let hi = ((center + support + 0.5) as usize).clamp(lo + 1, in_len);
            let mut w: Vec<f32> = (lo..hi).map(|j| bicubic((j as f32 + 0.5 - center) / stretch)).collect();
            let sum: f32 = w.iter().sum();
            w.iter_mut().for_each(|v| *v /= sum);
            (lo, w)
        })
        .collect()
}

/// Interleaved RGB8 `[height, width, 3]` -> normalised `[3, size, size]` f32 on the CPU.
pub fn preprocess(rgb8: &[u8], width: usize, height: usize, size: usize) -> Result<Tensor> {
    if width == 0 || height == 0 || size == 0 {
        bail!("preprocess: empty image {width}x{height} or size {size}");
    }
    if rgb8.len() != width * height * 3 {
        bail!("preprocess: {} bytes for a {width}x{height} RGB8 image (expected {})", rgb8.len(), width * height * 3);
    }
    // Shortest side to `size`, the other truncated like HF (`int(size * long / short)`), then centre crop.
    let short = width.min(height) as f64;
    let (new_w, new_h) = if width <= height {
        (size, (size as f64 * height as f64 / short) as usize)
    } else {
        ((size as f64 * width as f64 / short) as usize, size)
    };
    let (left, top) = ((new_w - size) / 2, (new_h - size) / 2);
    // Only the cropped window is resampled: columns first (every input row), then rows.
    let cols = resample_taps(width, new_w, left, size);
    let rows = resample_taps(height, new_h, top, size);
    let mut tmp = vec![0f32; height * size * 3];
    for y in 0..height {
        let src = &rgb8[y * width * 3..(y + 1) * width * 3];
        for (x, (lo, w)) in cols.iter().enumerate() {
            let mut acc = [0f32; 3];
            for (k, &wk) in w.iter().enumerate() {
                let p = &src[(lo + k) * 3..(lo + k) * 3 + 3];
                for c in 0..3 {
                    acc[c] += wk * p[c] as f32;
                }
            }
            tmp[(y * size + x) * 3..(y * size + x) * 3 + 3].copy_from_slice(&acc);
        }
    }
    let mut out = vec![0f32; 3 * size * size];
    for (y, (lo, w)) in rows.iter().enumerate() {
        for x in 0..size {
            let mut acc = [0f32; 3];
            for (k, &wk) in w.iter().enumerate() {
                let p = &tmp[((lo + k) * size + x) * 3..((lo + k) * size + x) * 3 + 3];
                for c in 0..3 {
                    acc[c] += wk * p[c];
                }
            }
            for c in 0..3 {
                let v = acc[c].clamp(0.0, 255.0) / 255.0;
                out[(c * size + y) * size + x] = (v - CLIP_MEAN[c]) / CLIP_STD[c];
            }
        }
    }
    Ok(Tensor::from_vec(out, (3, size, size), &Device::Cpu)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_colour_maps_to_normalised_value_and_shape() {
        let (w, h) = (640, 480);
        let rgb: Vec<u8> = (0..w * h).flat_map(|_| [200u8, 100, 0]).collect();
        let t = preprocess(&rgb, w, h, 224).unwrap();
        assert_eq!(t.dims(), &[3, 224, 224]);
        let v = t.to_vec3::<f32>().unwrap();
        for (c, px) in [200f32, 100.0, 0.0].into_iter().enumerate() {
            let want = (px / 255.0 - CLIP_MEAN[c]) / CLIP_STD[c];
            for row in &v[c] {
                for &x in row {
                    assert!((x - want).abs() < 1e-4, "channel {c}: {x} vs {want}");
                }
            }
        }
    }

    #[test]
    fn crop_keeps_the_centre_and_upscales_small_images() {
        // Tall 4x12 image: left half black, right half white; the crop is the middle 4 rows of 224-scaled.
        let (w, h) = (4, 12);
        let rgb: Vec<u8> = (0..w * h).flat_map(|i| if i % w >= 2 { [255u8; 3] } else { [0u8; 3] }).collect();
        let t = preprocess(&rgb, w, h, 8).unwrap().to_vec3::<f32>().unwrap();
        let black = (0.0 - CLIP_MEAN[0]) / CLIP_STD[0];
        let white = (1.0 - CLIP_MEAN[0]) / CLIP_STD[0];
        assert!((t[0][4][0] - black).abs() < 1e-4 && (t[0][4][7] - white).abs() < 1e-4);
        assert!(preprocess(&rgb[1..], w, h, 8).is_err());
    }
}
