//! Polygon clipping in camera space and z-buffered triangle rasterization.

/// Number of interpolated attributes: local position (3) and the light cosine n . l (1).
pub(crate) const N_ATTR: usize = 4;

/// A vertex in camera space with its attributes, as clipped.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct ClipVert {
    pub p: [f32; 3],
    pub a: [f32; N_ATTR],
}

impl ClipVert {
    #[inline]
    pub fn lerp(&self, o: &ClipVert, t: f32) -> ClipVert {
        let mut r = *self;
        for k in 0..3 {
            r.p[k] += (o.p[k] - self.p[k]) * t;
        }
        for k in 0..N_ATTR {
            r.a[k] += (o.a[k] - self.a[k]) * t;
        }
        r
    }

    /// Exact same result for (a, b) and (b, a), so edges shared by two triangles split identically.
    #[inline]
    pub fn midpoint(&self, o: &ClipVert) -> ClipVert {
        let (p, q) = (&self.p, &o.p);
        let (a, b) = (&self.a, &o.a);
        ClipVert {
            p: [(p[0] + q[0]) * 0.5, (p[1] + q[1]) * 0.5, (p[2] + q[2]) * 0.5],
            a: [(a[0] + b[0]) * 0.5, (a[1] + b[1]) * 0.5, (a[2] + b[2]) * 0.5, (a[3] + b[3]) * 0.5],
        }
    }
}

/// Half-space n . p + d >= 0 in camera space.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Plane {
    pub n: [f32; 3],
    pub d: f32,
}

impl Plane {
    #[inline]
    pub fn dist(&self, p: &[f32; 3]) -> f32 {
        self.n[0] * p[0] + self.n[1] * p[1] + self.n[2] * p[2] + self.d
    }
}

/// Largest polygon a triangle can become after clipping by the planes we use (3 + one per plane).
pub(crate) const MAX_POLY: usize = 12;

/// A convex polygon in a fixed-size buffer (no allocation).
#[derive(Clone, Copy)]
pub(crate) struct Poly {
    pub v: [ClipVert; MAX_POLY],
    pub n: usize,
}

impl Poly {
    pub fn triangle(a: ClipVert, b: ClipVert, c: ClipVert) -> Poly {
        let mut v = [ClipVert::default(); MAX_POLY];
        v[0] = a;
        v[1] = b;
        v[2] = c;
        Poly { v, n: 3 }
    }

    /// Sutherland-Hodgman against one half-space; returns the kept part (possibly empty).
    pub fn clip(&self, plane: &Plane) -> Poly {
        let mut out = Poly { v: [ClipVert::default(); MAX_POLY], n: 0 };
        if self.n == 0 {
            return out;
        }
        let mut prev = self.v[self.n - 1];
        let mut d_prev = plane.dist(&prev.p);
        for i in 0..self.n {
            let cur = self.v[i];
            let d_cur = plane.dist(&cur.p);
            if (d_prev >= 0.0) != (d_cur >= 0.0) && out.n < MAX_POLY {
                // Interpolate from the inside end, so both triangles sharing this edge agree.
                out.v[out.n] = if d_prev >= 0.0 {
                    prev.lerp(&cur, d_prev / (d_prev - d_cur))
                } else {
                    cur.lerp(&prev, d_cur / (d_cur - d_prev))
                };
                out.n += 1;
            }
            if d_cur >= 0.0 && out.n < MAX_POLY {
                out.v[out.n] = cur;
                out.n += 1;
            }
            prev = cur;
            d_prev = d_cur;
        }
        out
    }
}

/// A projected vertex: image position, 1/w, and attributes premultiplied by 1/w.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct ScreenVert {
    pub x: f32,
    pub y: f32,
    pub iw: f32,
    pub a: [f32; N_ATTR],
}

impl ScreenVert {
    #[inline]
    pub fn new(s: [f32; 3], attr: &[f32; N_ATTR]) -> ScreenVert {
        let iw = 1.0 / s[2];
        ScreenVert { x: s[0], y: s[1], iw, a: attr.map(|a| a * iw) }
    }
}

/// `x.floor()` without a call into libm (x86-64 before SSE4.1 has no rounding instruction, and the
/// rasterizer rounds several times per triangle row): the same value for every f32, NaN and infinities
/// included (every float of magnitude 2^23 or more is already an integer). Float operations only:
/// adding and subtracting 2^23 rounds to the nearest integer, which is then lowered if above `x`.
/// No branch (whether it lowers is a coin toss per call) and no float-to-int conversion (Rust's
/// saturating casts cost several instructions each).
#[inline(always)]
pub(crate) fn floor(x: f32) -> f32 {
    const TWO_23: f32 = 8_388_608.0;
    let magic = if x < 0.0 { -TWO_23 } else { TWO_23 };
    let nearest = (x + magic) - magic;
    let f = nearest - (nearest > x) as u32 as f32;
    if x.abs() < TWO_23 {
        f
    } else {
        x
    }
}

/// A non-negative integral float below 2^23 (a pixel index) as usize: adding 2^23 puts the
/// integer in the low mantissa bits, which is cheaper than Rust's saturating float-to-int cast.
#[inline(always)]
fn index(x: f32) -> usize {
    debug_assert!(x == floor(x) && (0.0..8_388_608.0).contains(&x), "{x}");
    ((x + 8_388_608.0).to_bits() & 0x7f_ffff) as usize
}

/// `x.ceil()`, as [`floor`].
#[inline(always)]
pub(crate) fn ceil(x: f32) -> f32 {
    -floor(-x)
}

/// Per-pixel surface record of one frame (a g-buffer): rasterization keeps the nearest surface
/// per pixel and shading runs once per pixel afterwards, so overdraw costs no texture lookups.
/// Each buffer holds `width * height + PAD` elements.
pub(crate) struct Target<'a> {
    /// 1/w of the nearest surface, 0 where nothing was drawn (larger is nearer).
    pub depth: &'a mut [f32],
    /// Interpolated attributes of the nearest surface.
    pub attr: &'a mut [[f32; N_ATTR]],
    /// Which item (index into the scene) the nearest surface belongs to.
    pub item: &'a mut [u32],
    pub width: usize,
    pub height: usize,
}

impl Target<'_> {
    /// Records the pixels whose centres lie inside the triangle (edges inclusive) and pass the
    /// depth test, with perspective-correct attributes, as belonging to `item`.
    pub fn triangle(&mut self, v: [ScreenVert; 3], item: u32) {
        let [v0, mut v1, mut v2] = v;
        let mut area = (v1.x - v0.x) * (v2.y - v0.y) - (v1.y - v0.y) * (v2.x - v0.x);
        if area.is_nan() || area.abs() <= 1e-9 {
            return; // degenerate or NaN
        }
        if area < 0.0 {
            std::mem::swap(&mut v1, &mut v2);
            area = -area;
        }
        let min_x = v0.x.min(v1.x).min(v2.x);
        let max_x = v0.x.max(v1.x).max(v2.x);
        let min_y = v0.y.min(v1.y).min(v2.y);
        let max_y = v0.y.max(v1.y).max(v2.y);
        // Pixel i covers centre i + 0.5.
        let x_lo = ceil(min_x - 0.5).max(0.0);
        let x_hi = floor(max_x - 0.5).min(self.width as f32 - 1.0);
        let y_lo = ceil(min_y - 0.5).max(0.0);
        let y_hi = floor(max_y - 0.5).min(self.height as f32 - 1.0);
        if x_lo.is_nan() || y_lo.is_nan() || x_lo > x_hi || y_lo > y_hi {
            return;
        }
        // Integral floats from here on are kept as floats too (+ 0.0 turns -0 into 0, as the
        // round trip through an integer did): float-to-int-to-float conversions are not free.
        let (x_lo_f, x_hi_f, y_lo_f) = (x_lo + 0.0, x_hi + 0.0, y_lo + 0.0);
        let (x_lo, x_hi, y_lo, y_hi) = (index(x_lo), index(x_hi), index(y_lo), index(y_hi));
        // Interpolated 1/w is capped at the nearest corner's (rounding could otherwise carry a sliver's
        // past it), so a box already at least that near hides the triangle exactly.
        let nearest = v0.iw.max(v1.iw).max(v2.iw);
        if self.hidden([x_lo, x_hi, y_lo, y_hi], nearest, HIDDEN_TEST_MAX_PIXELS) {
            return;
        }

        // Edge functions: e_i is the (scaled) barycentric weight of vertex i, positive inside.
        let edge = |a: &ScreenVert, b: &ScreenVert| {
            // value at (px, py): (b.x - a.x) * (py - a.y) - (b.y - a.y) * (px - a.x)
            let dx = -(b.y - a.y);
            let dy = b.x - a.x;
            let c = -(a.x * dx + a.y * dy);
            (dx, dy, c)
        };
        let e = [edge(&v1, &v2), edge(&v2, &v0), edge(&v0, &v1)];
        let inv_area = 1.0 / area;
        let vs = [v0, v1, v2];
        // Attribute planes in terms of edge weights: q = sum_i e_i * q_i / area.
        let iw_k = vs.map(|v| v.iw * inv_area);
        let a_k: [[f32; N_ATTR]; 3] = vs.map(|v| v.a.map(|a| a * inv_area));

        let px0 = x_lo_f + 0.5;
        let step = e.map(|(dx, _, _)| dx);
        // How each edge bounds a row's span (see `RowBound`); the same for every row.
        let bound = step.map(RowBound::new);
        let last = x_hi_f - x_lo_f;
        let planes = Planes { step, iw: iw_k, a: a_k, nearest, item };
        // Rows in batches of ROWS: each row's span bounds are independent of the others', so a batch's
        // divisions and roundings run side by side (lane r is row y + r) instead of one row's chain of
        // them after another's. Row y's pixel centres are at y + 0.5, exactly.
        let mut y = y_lo;
        while y <= y_hi {
            let py: [f32; ROWS] = std::array::from_fn(|r| (y_lo_f + (y - y_lo + r) as f32) + 0.5);
            let rows = RowSpans::new(&e, &step, &bound, px0, last, py);
            for r in 0..ROWS.min(y_hi - y + 1) {
                let (k0, k1) = (rows.k0[r], rows.k1[r]);
                if rows.empty[r] || k0 > k1 {
                    continue;
                }
                let w = [0, 1, 2].map(|i| rows.w_lo[i][r] + step[i] * (k0 + 0.0));
                let (k0, k1) = (index(k0), index(k1));
                self.span((y + r) * self.width + x_lo + k0, k1 - k0 + 1, w, &planes);
            }
            y += ROWS;
        }
    }

    /// Whether every pixel of the box [x_lo, x_hi] x [y_lo, y_hi] (inside the image) already holds a
    /// surface at 1/w `bound` or nearer (boxes of more than `max_pixels` are reported visible).
    #[inline]
    pub fn hidden(&self, [x_lo, x_hi, y_lo, y_hi]: [usize; 4], bound: f32, max_pixels: usize) -> bool {
        if (x_hi - x_lo + 1) * (y_hi - y_lo + 1) > max_pixels || !bound.is_finite() {
            return false;
        }
        (y_lo..=y_hi).all(|y| self.depth[y * self.width + x_lo..=y * self.width + x_hi].iter().all(|&d| d >= bound))
    }

    /// Depth-tests and records `n` pixels from buffer index `first` on, the first with edge weights
    /// `w`, in blocks of [`LANES`] without branching per pixel (the buffers have `LANES - 1`
    /// elements of padding; lanes past the span keep their old values).
    #[inline(always)]
    fn span(&mut self, first: usize, n: usize, mut w: [f32; 3], planes: &Planes) {
        let Planes { step, iw: iw_k, a: a_k, nearest, item } = *planes;
        let mut done = 0;
        while done < n {
            // Edge weights of the next pixels (one array per edge), summed one step at a time as
            // the pixel loop always has.
            let mut ws = [[0.0f32; LANES]; 3];
            for (e, lanes) in ws.iter_mut().enumerate() {
                for v in lanes {
                    *v = w[e];
                    w[e] += step[e];
                }
            }
            let at = first + done;
            let depth: &mut [f32; LANES] = (&mut self.depth[at..at + LANES]).try_into().unwrap();
            let iw: [f32; LANES] =
                std::array::from_fn(|j| ws[0][j] * iw_k[0] + ws[1][j] * iw_k[1] + ws[2][j] * iw_k[2]);
            let near: [f32; LANES] = iw.map(|iw| iw.min(nearest));
            // Lane masks as all-ones words, which the compiler keeps in vector registers.
            let rest = n - done;
            let mut keep = [0u32; LANES];
            for j in 0..LANES {
                keep[j] = mask(j < rest)
                    & mask(ws[0][j] >= 0.0)
                    & mask(ws[1][j] >= 0.0)
                    & mask(ws[2][j] >= 0.0)
                    & mask(near[j] > depth[j]);
            }
            done += LANES;
            if keep == [0; LANES] {
                continue;
            }
            let attr: &mut [[f32; N_ATTR]; LANES] = (&mut self.attr[at..at + LANES]).try_into().unwrap();
            let ids: &mut [u32; LANES] = (&mut self.item[at..at + LANES]).try_into().unwrap();
            // Lane by lane without a branch: most triangles here are a few pixels across, so whether a
            // block is whole is a coin toss per block.
            for j in 0..LANES {
                let k = keep[j] != 0;
                let inv = 1.0 / iw[j];
                let a = |q: usize| (ws[0][j] * a_k[0][q] + ws[1][j] * a_k[1][q] + ws[2][j] * a_k[2][q]) * inv;
                let new = [a(0), a(1), a(2), a(3)];
                depth[j] = pick(k, near[j], depth[j]);
                attr[j] = std::array::from_fn(|q| pick(k, new[q], attr[j][q]));
                ids[j] = pick_u32(k, item, ids[j]);
            }
        }
    }
}

/// Triangles whose bounding box covers at most this many pixels are first checked for being hidden.
const HIDDEN_TEST_MAX_PIXELS: usize = 256;

/// Pixels a row span is processed in at once.
pub(crate) const LANES: usize = 4;
/// Elements the [`Target`] buffers need past the last pixel, for the last block of a span.
pub(crate) const PAD: usize = LANES - 1;

/// A triangle's per-pixel constants: edge weight steps along x, and the planes of 1/w and of the
/// attributes in terms of edge weights.
#[derive(Clone, Copy)]
struct Planes {
    step: [f32; 3],
    iw: [f32; 3],
    a: [[f32; N_ATTR]; 3],
    /// The nearest corner's 1/w: the cap of the interpolated one.
    nearest: f32,
    item: u32,
}

/// Rows whose span bounds [`RowSpans`] computes together.
const ROWS: usize = 4;

/// For each of [`ROWS`] rows, the span inside all three edges: w_i(k) = w_lo_i + step_i * k >= 0, with one pixel
/// of slack each side (the per-pixel test in `span` is exact), or `empty` when a horizontal edge excludes the row.
struct RowSpans {
    /// Edge weights at the first pixel of the bounding box, per edge and row.
    w_lo: [[f32; ROWS]; 3],
    k0: [f32; ROWS],
    k1: [f32; ROWS],
    empty: [bool; ROWS],
}

impl RowSpans {
    /// `e`: the edge functions (dx, dy, c); `px0`: the first pixel centre's x; `last`: the box's last pixel
    /// (from its first); `py`: each row's pixel-centre y.
    #[inline(always)]
    fn new(
        e: &[(f32, f32, f32); 3],
        step: &[f32; 3],
        bound: &[RowBound; 3],
        px0: f32,
        last: f32,
        py: [f32; ROWS],
    ) -> RowSpans {
        let w_lo: [[f32; ROWS]; 3] = std::array::from_fn(|i| {
            let (dx, dy, c) = e[i];
            py.map(|py| dx * px0 + dy * py + c)
        });
        let (mut k0, mut k1, mut empty) = ([0.0f32; ROWS], [last; ROWS], [false; ROWS]);
        for i in 0..3 {
            let b = &bound[i];
            for r in 0..ROWS {
                // floor(-w / step) for a left bound, ceil(w / -step) = -floor(w / step) for a right one.
                let k = floor(b.sign * (-w_lo[i][r] / step[i])) * b.sign;
                k0[r] = k0[r].max(if b.left { k } else { f32::NEG_INFINITY });
                k1[r] = k1[r].min(if b.right { k } else { f32::INFINITY });
                empty[r] |= b.flat & (w_lo[i][r] < 0.0);
            }
        }
        RowSpans { w_lo, k0, k1, empty }
    }
}

/// How an edge limits a row's span: from the left (its weight grows with x), from the right, or,
/// if horizontal, not at all (the whole row is inside or outside it).
struct RowBound {
    left: bool,
    right: bool,
    flat: bool,
    /// +1 for a left bound (the span starts at a floor), -1 otherwise (it ends at a ceiling).
    sign: f32,
}

impl RowBound {
    fn new(step: f32) -> RowBound {
        let (left, right) = (step > 0.0, step < 0.0);
        RowBound { left, right, flat: !left && !right, sign: if left { 1.0 } else { -1.0 } }
    }
}

/// `if keep { new } else { old }`, without a branch.
#[inline(always)]
fn pick(keep: bool, new: f32, old: f32) -> f32 {
    f32::from_bits(pick_u32(keep, new.to_bits(), old.to_bits()))
}

#[inline(always)]
fn pick_u32(keep: bool, new: u32, old: u32) -> u32 {
    let m = mask(keep);
    (new & m) | (old & !m)
}

/// All ones if `b`, else zero.
#[inline(always)]
fn mask(b: bool) -> u32 {
    (b as u32).wrapping_neg()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cv(x: f32, y: f32, z: f32) -> ClipVert {
        ClipVert { p: [x, y, z], a: [x, y, z, 1.0] }
    }

    #[test]
    fn the_rounding_matches_the_standard_library_for_every_kind_of_float() {
        let mut x = 0x1234_5678u32;
        let mut values = vec![0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 8_388_607.5, -8_388_607.5, 8_388_608.0, 1e30, -1e30];
        values.extend([f32::INFINITY, f32::NEG_INFINITY, f32::MIN_POSITIVE, -f32::MIN_POSITIVE, f32::MAX, f32::MIN]);
        for _ in 0..200_000 {
            // xorshift over every bit pattern: all exponents and signs.
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            values.push(f32::from_bits(x));
            values.push((x % 20_000) as f32 / 64.0 - 150.0);
        }
        for v in values.into_iter().filter(|v| !v.is_nan()) {
            assert_eq!(floor(v), v.floor(), "floor({v:e})");
            assert_eq!(ceil(v), v.ceil(), "ceil({v:e})");
        }
        assert!(floor(f32::NAN).is_nan() && ceil(f32::NAN).is_nan());
    }

    #[test]
    fn clip_keeps_inside_part() {
        let tri = Poly::triangle(cv(-1.0, 0.0, 0.0), cv(1.0, 1.0, 0.0), cv(1.0, -1.0, 0.0));
        let near = Plane { n: [1.0, 0.0, 0.0], d: 0.0 }; // keep x >= 0
        let out = tri.clip(&near);
        assert_eq!(out.n, 4);
        assert!(out.v[..out.n].iter().all(|v| v.p[0] >= -1e-6));
        assert!(out.v[..out.n].iter().all(|v| (v.a[0] - v.p[0]).abs() < 1e-6));
        let all_out = Plane { n: [1.0, 0.0, 0.0], d: -5.0 };
        assert_eq!(tri.clip(&all_out).n, 0);
    }

    #[test]
    fn shared_edge_leaves_no_gaps() {
        let (w, h) = (32usize, 32usize);
        let mut depth = vec![0.0f32; w * h + PAD];
        let mut attr = vec![[0.0f32; N_ATTR]; w * h + PAD];
        let mut item = vec![u32::MAX; w * h + PAD];
        let mut t = Target { depth: &mut depth, attr: &mut attr, item: &mut item, width: w, height: h };
        let sv = |x: f32, y: f32| ScreenVert::new([x, y, 1.0], &[0.0, 0.0, 0.0, 1.0]);
        // A quad as two triangles with opposite windings, covering the whole image.
        t.triangle([sv(0.0, 0.0), sv(32.0, 0.0), sv(32.0, 32.0)], 0);
        t.triangle([sv(0.0, 0.0), sv(0.0, 32.0), sv(32.0, 32.0)], 1);
        assert!(depth[..w * h].iter().all(|&d| d > 0.0), "every pixel covered");
        assert!(item[..w * h].iter().all(|&i| i < 2));
        assert!(attr[..w * h].iter().all(|a| (a[3] - 1.0).abs() < 1e-5));
    }
}
