//! Image preprocessing: RGB8 HWC bytes -> f32 in [0, 1] CHW, with random-crop augmentation in training and the
//! centre crop at evaluation (Chi et al.: 96 -> 84). One crop per camera per sample, shared by the sample's
//! observation window, so the frames of a window stay registered.

use rand::Rng;

/// Top-left corner `(row, col)` of a `crop` x `crop` window in a `side` x `side` image: uniform in training,
/// centred otherwise.
pub fn crop_origin<R: Rng + ?Sized>(rng: &mut R, side: usize, crop: usize, train: bool) -> (usize, usize) {
    assert!(crop >= 1 && crop <= side, "crop {crop} does not fit a {side} px image");
    let slack = side - crop;
    if train && slack > 0 {
        (rng.random_range(0..=slack), rng.random_range(0..=slack))
    } else {
        (slack / 2, slack / 2)
    }
}

/// A `width x height` RGB8 image as a `side x side` square: a copy when it already is one, else centre-cropped
/// to a square and resized bilinearly (pixel centres aligned). Cameras configured at another resolution than
/// the recordings, and imported datasets, go through it.
pub fn to_square_rgb8(rgb8: &[u8], width: usize, height: usize, side: usize) -> Vec<u8> {
    let (w, h) = (width, height);
    assert_eq!(rgb8.len(), w * h * 3, "image is not {w}x{h} RGB8");
    if w == side && h == side {
        return rgb8.to_vec();
    }
    let s = w.min(h);
    let (x0, y0) = ((w - s) / 2, (h - s) / 2);
    let mut out = vec![0u8; side * side * 3];
    let scale = s as f32 / side as f32;
    for y in 0..side {
        let fy = ((y as f32 + 0.5) * scale - 0.5).clamp(0.0, (s - 1) as f32);
        let (y_lo, ty) = (fy.floor() as usize, fy.fract());
        let y_hi = (y_lo + 1).min(s - 1);
        for x in 0..side {
            let fx = ((x as f32 + 0.5) * scale - 0.5).clamp(0.0, (s - 1) as f32);
            let (x_lo, tx) = (fx.floor() as usize, fx.fract());
            let x_hi = (x_lo + 1).min(s - 1);
            for c in 0..3 {
                let at = |yy: usize, xx: usize| rgb8[((y0 + yy) * w + x0 + xx) * 3 + c] as f32;
                let top = at(y_lo, x_lo) * (1.0 - tx) + at(y_lo, x_hi) * tx;
                let bottom = at(y_hi, x_lo) * (1.0 - tx) + at(y_hi, x_hi) * tx;
                out[(y * side + x) * 3 + c] = (top * (1.0 - ty) + bottom * ty).round() as u8;
            }
        }
    }
    out
}

/// Appends the `crop` x `crop` window at `origin` of a square RGB8 image to `out` as CHW f32 in [0, 1].
pub fn crop_to_chw(rgb8: &[u8], side: usize, origin: (usize, usize), crop: usize, out: &mut Vec<f32>) {
    assert_eq!(rgb8.len(), side * side * 3, "image is not {side}x{side} RGB8");
    let (r0, c0) = origin;
    assert!(r0 + crop <= side && c0 + crop <= side, "crop window outside the image");
    out.reserve(3 * crop * crop);
    for ch in 0..3 {
        for r in r0..r0 + crop {
            let row = &rgb8[(r * side + c0) * 3..(r * side + c0 + crop) * 3];
            out.extend(row.iter().skip(ch).step_by(3).map(|&b| b as f32 / 255.0));
        }
    }
}

/// Preprocesses one live frame for inference (centre crop), CHW f32 in [0, 1].
pub fn preprocess_eval(rgb8: &[u8], side: usize, crop: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(3 * crop * crop);
    let origin = ((side - crop) / 2, (side - crop) / 2);
    crop_to_chw(rgb8, side, origin, crop, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn image(side: usize) -> Vec<u8> {
        (0..side * side * 3).map(|i| ((i / 3) % 251) as u8 + (i % 3) as u8).collect()
    }

    #[test]
    fn crops_are_chw_in_unit_range_and_deterministic_under_a_seed() {
        let side = 8;
        let img = image(side);
        let mut full = Vec::new();
        crop_to_chw(&img, side, (0, 0), side, &mut full);
        assert_eq!(full.len(), 3 * side * side);
        // Channel-major: element (c, r, col) is byte (r * side + col) * 3 + c.
        for c in 0..3 {
            for r in 0..side {
                for col in 0..side {
                    let v = full[c * side * side + r * side + col];
                    assert_eq!(v, img[(r * side + col) * 3 + c] as f32 / 255.0);
                }
            }
        }
        assert!(full.iter().all(|v| (0.0..=1.0).contains(v)));
        let mut a = rand::rngs::StdRng::seed_from_u64(9);
        let mut b = rand::rngs::StdRng::seed_from_u64(9);
        let origins: Vec<_> = (0..20).map(|_| crop_origin(&mut a, 96, 84, true)).collect();
        assert_eq!(origins, (0..20).map(|_| crop_origin(&mut b, 96, 84, true)).collect::<Vec<_>>());
        assert!(origins.iter().all(|&(r, c)| r <= 12 && c <= 12));
        assert!(origins.iter().any(|&o| o != origins[0]), "random crops vary");
        assert_eq!(crop_origin(&mut a, 96, 84, false), (6, 6));
        let mut cropped = Vec::new();
        crop_to_chw(&img, side, (1, 2), 5, &mut cropped);
        assert_eq!(cropped[0], img[(side + 2) * 3] as f32 / 255.0);
        assert_eq!(preprocess_eval(&img, side, 6).len(), 3 * 36);
    }
}
