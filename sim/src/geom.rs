//! The one boundary between nalgebra (kinematics, world) and parry3d's glam types (collision queries).

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d::math::{Pose, Rot3, Vector};
use parry3d::shape::Cuboid;

pub type Iso = Isometry3<f32>;

pub fn to_parry(iso: &Iso) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(Vector::new(t.x, t.y, t.z), Rot3::from_xyzw(q.i, q.j, q.k, q.w))
}

/// An oriented box: centre pose and half extents, the collision proxy of every body in the world.
#[derive(Debug, Clone, Copy)]
pub struct Obb {
    pub pose: Iso,
    pub half: Vector3<f32>,
}

impl Obb {
    pub fn new(pose: Iso, half: Vector3<f32>) -> Self {
        Self { pose, half }
    }

    /// An axis-aligned box from its min and max corners.
    pub fn aabb(min: [f32; 3], max: [f32; 3]) -> Self {
        let c = Vector3::new((min[0] + max[0]) / 2.0, (min[1] + max[1]) / 2.0, (min[2] + max[2]) / 2.0);
        let h = Vector3::new((max[0] - min[0]) / 2.0, (max[1] - min[1]) / 2.0, (max[2] - min[2]) / 2.0);
        Self { pose: Iso::translation(c.x, c.y, c.z), half: h }
    }

    pub fn intersects(&self, other: &Obb) -> bool {
        let a = Cuboid::new(Vector::new(self.half.x, self.half.y, self.half.z));
        let b = Cuboid::new(Vector::new(other.half.x, other.half.y, other.half.z));
        let pos12 = to_parry(&(self.pose.inverse() * other.pose));
        parry3d::query::details::intersection_test_cuboid_cuboid(&pos12, &a, &b)
    }

    /// Whether a point lies inside the box.
    pub fn contains(&self, p: &Point3<f32>) -> bool {
        let local = self.pose.inverse_transform_point(p);
        (0..3).all(|i| local[i].abs() <= self.half[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlapping_and_separate_boxes() {
        let a = Obb::aabb([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]);
        let b = Obb::aabb([0.9, 0.9, 0.9], [2.0, 2.0, 2.0]);
        let c = Obb::aabb([1.1, 0.0, 0.0], [2.0, 1.0, 1.0]);
        assert!(a.intersects(&b));
        assert!(!a.intersects(&c));
        // A box rotated 45 degrees about z reaches further along x.
        let r = Obb::new(
            Iso::new(Vector3::new(1.75, 0.5, 0.5), Vector3::z() * std::f32::consts::FRAC_PI_4),
            Vector3::new(0.5, 0.5, 0.5),
        );
        assert!(c.intersects(&r) && !a.intersects(&r));
        assert!(a.contains(&Point3::new(0.5, 0.5, 0.5)) && !a.contains(&Point3::new(1.5, 0.5, 0.5)));
    }
}
