//! What a set of camera-space points can cover under the equidistant fisheye, bounded before anything of
//! it is drawn: about two thirds of the items the body camera's view holds (the drawers inside the cabinet,
//! the toy behind them, links on the far side of the robot) are hidden behind nearer ones, and each of
//! their triangles would otherwise be refined into pieces only for every piece to be found hidden.
//!
//! Every point of the points' convex hull (an item's triangles, as clipped and refined) has its view
//! direction inside the cone around the mean point direction that holds the points, and its distance from
//! the camera at least the smallest point's along the cone's axis. The rasterizer caps a piece's
//! interpolated 1/w at its nearest corner's, so nothing drawn from the hull is nearer than that bound,
//! and its pixels lie in the image of the cone.

use super::atan::atan2;
use super::camera::CameraModel;

/// Point sets spanning a wider cone than this (half-angle cosine, 60 degrees) are not bounded: their
/// box would cover most of the image.
const MAX_HALF_ANGLE_COS: f32 = 0.5;
/// Relative slack on the nearest 1/w for the rounding of the refiner's midpoints and distances (each
/// well below 1e-6 relative).
const DEPTH_SLACK: f32 = 1e-4;
/// Slack on the cone's half-angle (radians) for the rounding of the unit vectors and of the arctangents.
const ANGLE_SLACK: f32 = 1e-4;
/// Pixels added on each side of the box for the rounding of the projection (far below 0.01 px).
const BOX_MARGIN_PX: f32 = 0.01;

/// A conservative bound of what the convex hull of a point set can draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Reach {
    /// Image-plane box (x from, x to, y from, y to) holding the hull's image.
    pub extent: [f32; 4],
    /// Pixel box (first and last column, first and last row), inside the image; `None` if the
    /// hull's image misses the image entirely.
    pub pixels: Option<[usize; 4]>,
    /// No point of the hull has a larger 1/w (1 / distance from the camera).
    pub nearest: f32,
}

impl Reach {
    /// The same reach with the nearest 1/w bounded also by `closest`, a lower bound of the distance
    /// from the camera known otherwise (such as to a box holding the points).
    pub fn within(self, closest: f32) -> Reach {
        if closest > 0.0 {
            Reach { nearest: self.nearest.min((1.0 + DEPTH_SLACK) / closest), ..self }
        } else {
            self
        }
    }
}

/// The reach of the camera-space points `p` in a `width` x `height` fisheye image; `None` if they span
/// too wide a cone to be worth bounding, or reach behind the camera.
pub(crate) fn fisheye_reach<P>(cam: &CameraModel, p: P, width: usize, height: usize) -> Option<Reach>
where
    P: Iterator<Item = [f32; 3]> + Clone,
{
    let norm = |q: &[f32; 3]| (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    let mut sum = [0.0f32; 3];
    for q in p.clone() {
        let n = norm(&q);
        (0..3).for_each(|k| sum[k] += q[k] / n);
    }
    let length = norm(&sum);
    if length.is_nan() || length <= 0.0 {
        return None;
    }
    let axis = sum.map(|v| v / length);
    // Each point's distance along the axis, and its angle from it (as a cosine).
    let (mut closest, mut cos_half) = (f32::INFINITY, f32::INFINITY);
    for q in p.clone() {
        let along = q[0] * axis[0] + q[1] * axis[1] + q[2] * axis[2];
        closest = closest.min(along);
        cos_half = cos_half.min(along / norm(&q));
    }
    if cos_half.is_nan() || cos_half < MAX_HALF_ANGLE_COS {
        return None;
    }
    // |q| >= q . axis, which is linear over the hull: smallest at one of the points.
    if closest.is_nan() || closest <= 0.0 {
        return None;
    }
    let nearest = (1.0 + DEPTH_SLACK) / closest;

    let sin_half = (1.0 - cos_half * cos_half).max(0.0).sqrt();
    let half = atan2_any(sin_half, cos_half) * (1.0 + ANGLE_SLACK) + ANGLE_SLACK;
    let off_axis = (axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let theta = atan2_any(off_axis, axis[0]);
    let r_hi = cam.f * (theta + half);
    let (cx, cy) = (cam.cx, cam.cy);
    // Image x = cx - r y / rho, image y = cy - r z / rho (see `CameraModel::project`).
    let (mut x0, mut x1, mut y0, mut y1);
    if theta <= half {
        // The cone holds the optical axis: every azimuth.
        (x0, x1, y0, y1) = (cx - r_hi, cx + r_hi, cy - r_hi, cy + r_hi);
    } else {
        let r_lo = cam.f * (theta - half);
        let e = [-axis[1] / off_axis, -axis[2] / off_axis]; // the axis's direction in the image
        let (wedge, r_hi) = match tight_wedge(p, e) {
            Some((wedge, theta_max)) => (wedge, r_hi.min(cam.f * theta_max)),
            None => {
                // Directions within `half` of the axis differ from its azimuth by at most beta.
                let tan_beta = (half.sin() / off_axis).min(1.0);
                let tan_beta = tan_beta / (1.0 - tan_beta * tan_beta).max(1e-12).sqrt();
                ([-tan_beta, tan_beta], r_hi)
            }
        };
        (x0, x1, y0, y1) = (f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY);
        let mut include = |x: f32, y: f32| {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        };
        for t in wedge {
            // e turned by atan(t).
            let (c, s) = (1.0 / (1.0 + t * t).sqrt(), t / (1.0 + t * t).sqrt());
            let d = [e[0] * c - e[1] * s, e[0] * s + e[1] * c];
            for r in [r_lo, r_hi] {
                include(cx + r * d[0], cy + r * d[1]);
            }
        }
        // The outer arc's extremes along the image axes it crosses.
        for d in [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]] {
            let (c, s) = (e[0] * d[0] + e[1] * d[1], e[0] * d[1] - e[1] * d[0]);
            if c > 0.0 && (wedge[0] * c..=wedge[1] * c).contains(&s) {
                include(cx + r_hi * d[0], cy + r_hi * d[1]);
            }
        }
    }
    let (x0, x1) = (x0 - BOX_MARGIN_PX, x1 + BOX_MARGIN_PX);
    let (y0, y1) = (y0 - BOX_MARGIN_PX, y1 + BOX_MARGIN_PX);
    // Pixel i has its centre at i + 0.5.
    let col = |x: f32| (x - 0.5).clamp(-1.0, width as f32);
    let row = |y: f32| (y - 0.5).clamp(-1.0, height as f32);
    let (c0, c1, r0, r1) = (col(x0).ceil().max(0.0), col(x1).floor(), row(y0).ceil().max(0.0), row(y1).floor());
    let (c1, r1) = (c1.min(width as f32 - 1.0), r1.min(height as f32 - 1.0));
    let pixels = (c0 <= c1 && r0 <= r1).then_some([c0 as usize, c1 as usize, r0 as usize, r1 as usize]);
    Some(Reach { extent: [x0, x1, y0, y1], pixels, nearest })
}

/// The wedge of image azimuths holding the points, as the tangents of its edges' angles from the image
/// direction `e` (within 90 degrees of it on both sides), and the largest off-axis angle of any
/// point of their hull (radians); `None` if a point lies 90 degrees or more from `e` or on or behind the
/// camera plane. Both are convex conditions: a wedge narrower than a half-plane is the meet of two
/// half-spaces through the optical axis, and the directions within an angle of at most 90 degrees of
/// the axis form a convex cone.
fn tight_wedge(p: impl Iterator<Item = [f32; 3]>, e: [f32; 2]) -> Option<([f32; 2], f32)> {
    let (mut t_min, mut t_max, mut cos_max) = (f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY);
    for q in p {
        let g = [-q[1], -q[2]]; // the point's direction in the image, unnormalized
        let (c, s) = (e[0] * g[0] + e[1] * g[1], e[0] * g[1] - e[1] * g[0]);
        if !(c > 0.0 && q[0] > 0.0) {
            return None;
        }
        t_min = t_min.min(s / c);
        t_max = t_max.max(s / c);
        cos_max = cos_max.min(q[0] / (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt());
    }
    let widen = |t: f32| ANGLE_SLACK * (1.0 + t.abs());
    let theta_max = cos_max.clamp(-1.0, 1.0).acos() * (1.0 + ANGLE_SLACK) + ANGLE_SLACK;
    Some(([t_min - widen(t_min), t_max + widen(t_max)], theta_max))
}

/// `y.atan2(x)` for `y >= 0` (the fast path takes `y > 0` only).
fn atan2_any(y: f32, x: f32) -> f32 {
    if y > 0.0 {
        atan2(y, x)
    } else {
        y.atan2(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::CameraIntrinsics;

    /// Points spread over the triangle, corners and edges included.
    fn samples(p: [[f32; 3]; 3]) -> Vec<[f32; 3]> {
        let n = 24;
        let mut out = Vec::new();
        for i in 0..=n {
            for j in 0..=n - i {
                let (a, b) = (i as f32 / n as f32, j as f32 / n as f32);
                let c = 1.0 - a - b;
                out.push(std::array::from_fn(|k| a * p[0][k] + b * p[1][k] + c * p[2][k]));
            }
        }
        out
    }

    #[test]
    fn every_point_of_the_triangle_projects_inside_the_box_and_no_nearer_than_the_bound() {
        let intr = CameraIntrinsics::fisheye(96, 96, 180.0);
        let cam = CameraModel::new(&intr);
        let mut bounded = 0;
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 40) as f32 / (1u64 << 24) as f32
        };
        for _ in 0..3000 {
            // Corners around a random direction in front of the camera, at random distances and spreads.
            let centre = [0.05 + uniform(), uniform() * 2.0 - 1.0, uniform() * 2.0 - 1.0];
            let spread = 0.02 + uniform() * 0.6;
            let p: [[f32; 3]; 3] =
                std::array::from_fn(|_| std::array::from_fn(|k| centre[k] + (uniform() - 0.5) * spread));
            if p.iter().any(|q| q[0] <= 0.01) {
                continue;
            }
            let Some(reach) = fisheye_reach(&cam, p.iter().copied(), 96, 96) else { continue };
            bounded += 1;
            let [x0, x1, y0, y1] = reach.extent;
            for q in samples(p) {
                let s = cam.project(q);
                assert!(1.0 / s[2] <= reach.nearest, "{q:?} nearer than the bound of {p:?}");
                assert!(
                    (x0..=x1).contains(&s[0]) && (y0..=y1).contains(&s[1]),
                    "{q:?} at ({}, {}) outside the extent {:?} of {p:?}",
                    s[0],
                    s[1],
                    reach.extent
                );
            }
            // The pixel box holds exactly the pixel centres inside the extent.
            let centres = |lo: f32, hi: f32, n: usize| (0..n).filter(move |&i| (lo..=hi).contains(&(i as f32 + 0.5)));
            let (cols, rows): (Vec<usize>, Vec<usize>) = (centres(x0, x1, 96).collect(), centres(y0, y1, 96).collect());
            match reach.pixels {
                None => assert!(cols.is_empty() || rows.is_empty(), "{p:?}: pixels {cols:?} x {rows:?} left out"),
                Some([c0, c1, r0, r1]) => {
                    assert_eq!((cols.first(), cols.last()), (Some(&c0), Some(&c1)), "{p:?}");
                    assert_eq!((rows.first(), rows.last()), (Some(&r0), Some(&r1)), "{p:?}");
                }
            }
        }
        assert!(bounded > 1500, "only {bounded} triangles bounded");
    }

    #[test]
    fn wide_triangles_are_not_bounded() {
        let cam = CameraModel::new(&CameraIntrinsics::fisheye(96, 96, 180.0));
        let p = [[1.0, 2.0, 0.0], [1.0, -2.0, 0.0], [1.0, 0.0, 2.0]];
        assert_eq!(fisheye_reach(&cam, p.iter().copied(), 96, 96), None);
    }
}
