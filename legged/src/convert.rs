//! The one boundary between nalgebra (the robot description, kinematics, the rest of FALCON) and the glam
//! types rapier3d uses.

use nalgebra::{Isometry3, Matrix3, Quaternion, UnitQuaternion, Vector3};
use rapier3d::math::{Matrix, Pose, Rotation, Vector};

pub fn to_glam_vec(v: &Vector3<f32>) -> Vector {
    Vector::new(v.x, v.y, v.z)
}

pub fn to_na_vec(v: &Vector) -> Vector3<f32> {
    Vector3::new(v.x, v.y, v.z)
}

pub fn to_glam_quat(q: &UnitQuaternion<f32>) -> Rotation {
    Rotation::from_xyzw(q.i, q.j, q.k, q.w)
}

pub fn to_na_quat(q: &Rotation) -> UnitQuaternion<f32> {
    UnitQuaternion::new_normalize(Quaternion::new(q.w, q.x, q.y, q.z))
}

pub fn to_glam_iso(p: &Isometry3<f32>) -> Pose {
    Pose::from_parts(to_glam_vec(&p.translation.vector), to_glam_quat(&p.rotation))
}

#[cfg(test)]
pub fn to_na_iso(p: &Pose) -> Isometry3<f32> {
    Isometry3::from_parts(nalgebra::Translation3::from(to_na_vec(&p.translation)), to_na_quat(&p.rotation))
}

/// Row-major nalgebra to column-major glam, the same matrix.
pub fn to_glam_mat(m: &Matrix3<f32>) -> Matrix {
    Matrix::from_cols(
        Vector::new(m[(0, 0)], m[(1, 0)], m[(2, 0)]),
        Vector::new(m[(0, 1)], m[(1, 1)], m[(2, 1)]),
        Vector::new(m[(0, 2)], m[(1, 2)], m[(2, 2)]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    #[test]
    fn conversions_round_trip() {
        let p =
            Isometry3::from_parts(Translation3::new(0.1, -0.2, 0.3), UnitQuaternion::from_euler_angles(0.3, -0.5, 1.2));
        let back = to_na_iso(&to_glam_iso(&p));
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-5);
        // The same rotation acting on the same vector.
        let v = Vector3::new(0.3, 0.7, -0.2);
        let a = p.rotation * v;
        let b = to_na_vec(&(to_glam_quat(&p.rotation) * to_glam_vec(&v)));
        assert!((a - b).norm() < 1e-6);
        let m = Matrix3::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0);
        let g = to_glam_mat(&m);
        assert!((to_na_vec(&(g * to_glam_vec(&v))) - m * v).norm() < 1e-5);
    }
}
