//! Triangle meshes and primitive constructors.
//!
//! Winding: counter-clockwise seen from outside (right-hand rule gives the outward normal).
//! Normals are per vertex; flat faces duplicate their vertices so each face has its own normal.

use nalgebra::{Point3, Vector3};
use std::f32::consts::PI;

/// An indexed triangle mesh in object space.
#[derive(Debug, Clone)]
pub struct Mesh {
    pub positions: Vec<Point3<f32>>,
    /// One unit normal per position.
    pub normals: Vec<Vector3<f32>>,
    pub indices: Vec<[u32; 3]>,
    /// Closed meshes (cuboid, cylinder, sphere) get back-face culling; open ones (plane) are drawn
    /// from both sides.
    pub closed: bool,
    bound_center: Point3<f32>,
    bound_radius: f32,
    /// Corners of the axis-aligned bounding box (lowest, highest), object space.
    bound_box: (Vector3<f32>, Vector3<f32>),
}

impl Mesh {
    /// Builds a mesh and its bounding sphere. Panics if `normals` and `positions` differ in length
    /// or an index is out of range.
    pub fn new(positions: Vec<Point3<f32>>, normals: Vec<Vector3<f32>>, indices: Vec<[u32; 3]>, closed: bool) -> Mesh {
        assert_eq!(positions.len(), normals.len(), "one normal per vertex");
        assert!(indices.iter().flatten().all(|&i| (i as usize) < positions.len()), "index out of range");
        let mut mesh = Mesh {
            positions,
            normals,
            indices,
            closed,
            bound_center: Point3::origin(),
            bound_radius: 0.0,
            bound_box: (Vector3::zeros(), Vector3::zeros()),
        };
        mesh.recompute_bounds();
        mesh
    }

    /// Recomputes the bounding sphere and box; call after editing `positions` in place.
    pub fn recompute_bounds(&mut self) {
        if self.positions.is_empty() {
            self.bound_center = Point3::origin();
            self.bound_radius = 0.0;
            self.bound_box = (Vector3::zeros(), Vector3::zeros());
            return;
        }
        let mut lo = self.positions[0].coords;
        let mut hi = lo;
        for p in &self.positions {
            lo = lo.inf(&p.coords);
            hi = hi.sup(&p.coords);
        }
        let c = Point3::from((lo + hi) * 0.5);
        let r = self.positions.iter().map(|p| (p - c).norm()).fold(0.0f32, f32::max);
        self.bound_center = c;
        self.bound_radius = r;
        self.bound_box = (lo, hi);
    }

    /// Bounding sphere (centre, radius) in object space.
    pub fn bounds(&self) -> (Point3<f32>, f32) {
        (self.bound_center, self.bound_radius)
    }

    /// Axis-aligned bounding box (lowest corner, highest corner) in object space.
    pub fn bounding_box(&self) -> (Vector3<f32>, Vector3<f32>) {
        self.bound_box
    }

    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    /// The same surface seen from the other side: reversed winding and normals. An inverted closed
    /// cuboid is a room whose walls are visible from inside.
    pub fn inverted(&self) -> Mesh {
        let mut m = self.clone();
        for t in &mut m.indices {
            t.swap(1, 2);
        }
        for n in &mut m.normals {
            *n = -*n;
        }
        m
    }

    /// Axis-aligned box centred on the origin, flat-shaded (24 vertices, 12 triangles).
    pub fn cuboid(half_extents: Vector3<f32>) -> Mesh {
        let h = half_extents;
        let mut pos = Vec::with_capacity(24);
        let mut nrm = Vec::with_capacity(24);
        let mut idx = Vec::with_capacity(12);
        // For each face: normal axis, sign; the two in-plane axes (u, v) with u x v = normal.
        for axis in 0..3 {
            for sign in [1.0f32, -1.0] {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let mut n = Vector3::zeros();
                n[axis] = sign;
                let base = pos.len() as u32;
                for (su, sv) in [(-1.0f32, -1.0f32), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                    let mut p = Vector3::zeros();
                    p[axis] = sign * h[axis];
                    // Mirror u on the negative face to keep counter-clockwise winding.
                    p[u] = su * sign * h[u];
                    p[v] = sv * h[v];
                    pos.push(Point3::from(p));
                    nrm.push(n);
                }
                idx.push([base, base + 1, base + 2]);
                idx.push([base, base + 2, base + 3]);
            }
        }
        Mesh::new(pos, nrm, idx, true)
    }

    /// Closed cylinder along z, centred on the origin: smooth sides, flat caps.
    pub fn cylinder(radius: f32, half_height: f32, segments: u32) -> Mesh {
        let n = segments.max(3);
        let mut pos = Vec::new();
        let mut nrm = Vec::new();
        let mut idx = Vec::new();
        // Sides: n + 1 columns (seam duplicated), bottom and top ring.
        for i in 0..=n {
            let a = 2.0 * PI * i as f32 / n as f32;
            let (s, c) = a.sin_cos();
            for z in [-half_height, half_height] {
                pos.push(Point3::new(radius * c, radius * s, z));
                nrm.push(Vector3::new(c, s, 0.0));
            }
        }
        for i in 0..n {
            let b0 = 2 * i;
            let (t0, b1, t1) = (b0 + 1, b0 + 2, b0 + 3);
            idx.push([b0, b1, t1]);
            idx.push([b0, t1, t0]);
        }
        // Caps: centre + ring each.
        for (z, nz) in [(half_height, 1.0f32), (-half_height, -1.0)] {
            let centre = pos.len() as u32;
            pos.push(Point3::new(0.0, 0.0, z));
            nrm.push(Vector3::new(0.0, 0.0, nz));
            for i in 0..n {
                let a = 2.0 * PI * i as f32 / n as f32;
                let (s, c) = a.sin_cos();
                pos.push(Point3::new(radius * c, radius * s, z));
                nrm.push(Vector3::new(0.0, 0.0, nz));
            }
            for i in 0..n {
                let a = centre + 1 + i;
                let b = centre + 1 + (i + 1) % n;
                idx.push(if nz > 0.0 { [centre, a, b] } else { [centre, b, a] });
            }
        }
        Mesh::new(pos, nrm, idx, true)
    }

    /// UV sphere centred on the origin with `segments` longitudes and `segments / 2` latitudes.
    pub fn sphere(radius: f32, segments: u32) -> Mesh {
        let n_lon = segments.max(4);
        let n_lat = (segments / 2).max(2);
        let mut pos = Vec::new();
        let mut nrm = Vec::new();
        let mut idx = Vec::new();
        for j in 0..=n_lat {
            let theta = PI * j as f32 / n_lat as f32; // 0 at +z pole
            let (st, ct) = theta.sin_cos();
            for i in 0..=n_lon {
                let phi = 2.0 * PI * i as f32 / n_lon as f32;
                let (sp, cp) = phi.sin_cos();
                let n = Vector3::new(st * cp, st * sp, ct);
                pos.push(Point3::from(n * radius));
                nrm.push(n);
            }
        }
        let row = n_lon + 1;
        for j in 0..n_lat {
            for i in 0..n_lon {
                let a = j * row + i;
                let (b, c, d) = (a + 1, a + row, a + row + 1);
                if j != 0 {
                    idx.push([a, c, b]);
                }
                if j != n_lat - 1 {
                    idx.push([b, c, d]);
                }
            }
        }
        Mesh::new(pos, nrm, idx, true)
    }

    /// Rectangle in the z = 0 plane, normal +z, drawn from both sides.
    pub fn plane(half_x: f32, half_y: f32) -> Mesh {
        let pos = vec![
            Point3::new(-half_x, -half_y, 0.0),
            Point3::new(half_x, -half_y, 0.0),
            Point3::new(half_x, half_y, 0.0),
            Point3::new(-half_x, half_y, 0.0),
        ];
        let nrm = vec![Vector3::z(); 4];
        Mesh::new(pos, nrm, vec![[0, 1, 2], [0, 2, 3]], false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every triangle's geometric normal agrees with its vertex normals (outward winding).
    fn check_winding(m: &Mesh) {
        for t in &m.indices {
            let [a, b, c] = t.map(|i| m.positions[i as usize]);
            let g = (b - a).cross(&(c - a));
            if g.norm() < 1e-9 {
                continue;
            }
            let n: Vector3<f32> = t.iter().map(|&i| m.normals[i as usize]).sum();
            assert!(g.dot(&n) > 0.0, "triangle {t:?} winds inward");
        }
    }

    #[test]
    fn primitives_wind_outward() {
        check_winding(&Mesh::cuboid(Vector3::new(1.0, 2.0, 3.0)));
        check_winding(&Mesh::cylinder(0.5, 1.0, 16));
        check_winding(&Mesh::sphere(1.0, 16));
        check_winding(&Mesh::plane(1.0, 1.0));
        check_winding(&Mesh::sphere(1.0, 12).inverted());
        assert_eq!(Mesh::cuboid(Vector3::repeat(1.0)).triangle_count(), 12);
        let (c, r) = Mesh::cuboid(Vector3::new(1.0, 2.0, 2.0)).bounds();
        assert!(c.coords.norm() < 1e-6 && (r - 3.0).abs() < 1e-5);
    }
}
