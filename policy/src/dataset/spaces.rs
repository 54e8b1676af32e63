//! Observation and action spaces of the two decoupled policies (paper Sec. IV), and the continuous 6-D
//! rotation representation used for end-effector orientations.
//!
//! Layouts (index: meaning), all `f32`:
//!
//! Arm proprio (10), from `arm/state`:
//! `0..3` end-effector position `[x, y, z]` in the arm base frame (m), `3..9` 6-D rotation of the end-effector
//! orientation (first two columns of its rotation matrix, column-major: `[r00, r10, r20, r01, r11, r21]`),
//! `9` gripper opening (m).
//!
//! Arm action (10), from `arm/target` (the driver's set-point at the tick): the same layout for the target pose
//! and gripper.
//!
//! Base proprio (8), from `base/state`: `0..3` measured body velocity `[vx, vy, wz]`, `3` pitch (rad),
//! `4` height (m), `5..8` projected gravity in the body frame.
//!
//! Base action (5), from `base/cmd`: `a_quad = [vx, vy, wz, pitch, height]`.
//!
//! Cameras: arm = `[wrist, body]`, base = `[head, body]` (this order in every batch).

use falcon_common::msg::{ArmState, ArmTarget, BaseCommand, BaseState, Camera, Pose};
use serde::{Deserialize, Serialize};

/// Which of the two decoupled policies a dataset or checkpoint is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Side {
    Arm,
    Base,
}

pub const ARM_PROPRIO_DIM: usize = 10;
pub const ARM_ACTION_DIM: usize = 10;
pub const BASE_PROPRIO_DIM: usize = 8;
pub const BASE_ACTION_DIM: usize = 5;

const ARM_NAMES: [&str; 10] = ["x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21", "gripper"];
const BASE_PROPRIO_NAMES: [&str; 8] = ["vx", "vy", "wz", "pitch", "height", "gx", "gy", "gz"];
const BASE_ACTION_NAMES: [&str; 5] = ["vx", "vy", "wz", "pitch", "height"];

impl Side {
    pub fn name(self) -> &'static str {
        match self {
            Side::Arm => "arm",
            Side::Base => "base",
        }
    }

    /// Cameras the side observes, in batch order.
    pub fn cameras(self) -> &'static [Camera] {
        match self {
            Side::Arm => &[Camera::Wrist, Camera::Body],
            Side::Base => &[Camera::Head, Camera::Body],
        }
    }

    pub fn proprio_dim(self) -> usize {
        match self {
            Side::Arm => ARM_PROPRIO_DIM,
            Side::Base => BASE_PROPRIO_DIM,
        }
    }

    pub fn action_dim(self) -> usize {
        match self {
            Side::Arm => ARM_ACTION_DIM,
            Side::Base => BASE_ACTION_DIM,
        }
    }

    /// Name of each proprio dimension (see the module docs).
    pub fn proprio_names(self) -> &'static [&'static str] {
        match self {
            Side::Arm => &ARM_NAMES,
            Side::Base => &BASE_PROPRIO_NAMES,
        }
    }

    /// Name of each action dimension (see the module docs).
    pub fn action_names(self) -> &'static [&'static str] {
        match self {
            Side::Arm => &ARM_NAMES,
            Side::Base => &BASE_ACTION_NAMES,
        }
    }

    /// Topic (key below `falcon/{robot}/`) of the proprio stream.
    pub fn proprio_topic(self) -> &'static str {
        match self {
            Side::Arm => "arm/state",
            Side::Base => "base/state",
        }
    }

    /// Topic (key below `falcon/{robot}/`) of the action stream.
    pub fn action_topic(self) -> &'static str {
        match self {
            Side::Arm => "arm/target",
            Side::Base => "base/cmd",
        }
    }
}

/// Pose + gripper as `[position (3), 6-D rotation (6), gripper]`.
pub fn pose_vector(pose: &Pose, gripper: f32) -> [f32; 10] {
    let r = quat_to_rot6d(pose.orientation);
    let p = pose.position;
    [p[0], p[1], p[2], r[0], r[1], r[2], r[3], r[4], r[5], gripper]
}

/// Inverse of [`pose_vector`]: the pose (rotation re-orthonormalised) and the gripper opening.
pub fn pose_from_vector(v: &[f32]) -> (Pose, f32) {
    assert!(v.len() >= 10, "a pose vector has 10 values, got {}", v.len());
    let r6 = [v[3], v[4], v[5], v[6], v[7], v[8]];
    (Pose { position: [v[0], v[1], v[2]], orientation: rot6d_to_quat(r6) }, v[9])
}

pub fn arm_proprio(state: &ArmState) -> [f32; ARM_PROPRIO_DIM] {
    pose_vector(&state.ee_pose, state.gripper)
}

pub fn arm_action(target: &ArmTarget) -> [f32; ARM_ACTION_DIM] {
    pose_vector(&target.pose, target.gripper)
}

pub fn base_proprio(state: &BaseState) -> [f32; BASE_PROPRIO_DIM] {
    let [vx, vy, wz] = state.velocity;
    let [gx, gy, gz] = state.projected_gravity;
    [vx, vy, wz, state.pitch, state.height, gx, gy, gz]
}

pub fn base_action(cmd: &BaseCommand) -> [f32; BASE_ACTION_DIM] {
    cmd.as_array()
}

/// Rotation matrix (row-major `m[row][col]`) of a quaternion `[x, y, z, w]` (normalised first).
pub fn quat_to_matrix(q: [f32; 4]) -> [[f32; 3]; 3] {
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    let [x, y, z, w] = if n > 1e-12 { q.map(|v| v / n) } else { [0.0, 0.0, 0.0, 1.0] };
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Quaternion `[x, y, z, w]` with `w >= 0` of a rotation matrix (Shepperd's method).
pub fn matrix_to_quat(m: [[f32; 3]; 3]) -> [f32; 4] {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s, (m[2][1] - m[1][2]) / s]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [(m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s, (m[0][2] - m[2][0]) / s]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [(m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s, (m[1][0] - m[0][1]) / s]
    };
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
    q.map(|v| sign * v / n)
}

/// 6-D rotation (Zhou et al. 2019): the first two columns of the rotation matrix, `[r00, r10, r20, r01, r11, r21]`.
/// Continuous in the rotation, unlike quaternions (`q` and `-q` give the same 6-D vector).
pub fn quat_to_rot6d(q: [f32; 4]) -> [f32; 6] {
    let m = quat_to_matrix(q);
    [m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1]]
}

/// Rotation matrix of a (possibly noisy) 6-D vector by Gram-Schmidt: `b1 = a1/|a1|`, `b2` = the part of `a2`
/// orthogonal to `b1`, normalised, `b3 = b1 x b2`. Degenerate inputs fall back to the nearest valid frame.
pub fn rot6d_to_matrix(r: [f32; 6]) -> [[f32; 3]; 3] {
    let norm = |v: [f32; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let cross =
        |a: [f32; 3], b: [f32; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let a1 = [r[0], r[1], r[2]];
    let a2 = [r[3], r[4], r[5]];
    let n1 = norm(a1);
    let b1 = if n1 > 1e-8 { a1.map(|v| v / n1) } else { [1.0, 0.0, 0.0] };
    let d = dot(b1, a2);
    let mut u2 = [a2[0] - d * b1[0], a2[1] - d * b1[1], a2[2] - d * b1[2]];
    if norm(u2) < 1e-8 {
        // a2 parallel to b1 (or zero): any axis orthogonal to b1.
        let axis = if b1[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let d = dot(b1, axis);
        u2 = [axis[0] - d * b1[0], axis[1] - d * b1[1], axis[2] - d * b1[2]];
    }
    let n2 = norm(u2);
    let b2 = u2.map(|v| v / n2);
    let b3 = cross(b1, b2);
    [[b1[0], b2[0], b3[0]], [b1[1], b2[1], b3[1]], [b1[2], b2[2], b3[2]]]
}

/// Unit quaternion `[x, y, z, w]`, `w >= 0`, of a 6-D rotation (Gram-Schmidt first).
pub fn rot6d_to_quat(r: [f32; 6]) -> [f32; 4] {
    matrix_to_quat(rot6d_to_matrix(r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_quat(rng: &mut impl Rng) -> [f32; 4] {
        loop {
            let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
            let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            if n > 0.1 && n <= 1.0 {
                return q.map(|v| v / n);
            }
        }
    }

    fn angle(a: [f32; 4], b: [f32; 4]) -> f32 {
        let pa = Pose { position: [0.0; 3], orientation: a };
        pa.angle_to(&Pose { position: [0.0; 3], orientation: b })
    }

    #[test]
    fn quaternion_rot6d_round_trip_with_sign_handling() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        for _ in 0..2000 {
            let q = random_quat(&mut rng);
            let r = quat_to_rot6d(q);
            // q and -q are one rotation and one 6-D vector.
            let r_neg = quat_to_rot6d(q.map(|v| -v));
            assert!(r.iter().zip(&r_neg).all(|(a, b)| (a - b).abs() < 1e-6));
            let back = rot6d_to_quat(r);
            assert!(back[3] >= 0.0);
            assert!((back.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
            assert!(angle(q, back) < 5e-3, "{q:?} -> {back:?}");
        }
        // The identity and half-turns (trace <= 0 branches).
        for q in [[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]] {
            assert!(angle(q, rot6d_to_quat(quat_to_rot6d(q))) < 5e-3);
        }
    }

    #[test]
    fn gram_schmidt_projects_noisy_and_degenerate_vectors_onto_rotations() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        for _ in 0..500 {
            let q = random_quat(&mut rng);
            let mut r = quat_to_rot6d(q);
            for v in &mut r {
                *v = *v * 1.7 + rng.random_range(-0.01f32..0.01);
            }
            let m = rot6d_to_matrix(r);
            // Orthonormal with determinant +1.
            for i in 0..3 {
                for j in 0..3 {
                    let d: f32 = (0..3).map(|k| m[k][i] * m[k][j]).sum();
                    assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-5);
                }
            }
            assert!(angle(q, matrix_to_quat(m)) < 0.05);
        }
        for r in [[0.0; 6], [1.0, 0.0, 0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0, 0.0]] {
            let q = rot6d_to_quat(r);
            assert!(q.iter().all(|v| v.is_finite()));
            assert!((q.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn pose_vectors_round_trip_and_sides_have_their_dims() {
        let pose = Pose { position: [0.3, -0.1, 0.5], orientation: [0.0, 0.0, 0.0, 1.0] }.rotated_about_z(0.7);
        let v = pose_vector(&pose, 0.04);
        let (back, g) = pose_from_vector(&v);
        assert!(back.distance(&pose) < 1e-6 && pose.angle_to(&back) < 5e-3 && g == 0.04);
        for side in [Side::Arm, Side::Base] {
            assert_eq!(side.proprio_names().len(), side.proprio_dim());
            assert_eq!(side.action_names().len(), side.action_dim());
            assert_eq!(side.cameras().len(), 2);
        }
        assert_eq!(Side::Arm.cameras(), &[Camera::Wrist, Camera::Body]);
        assert_eq!(Side::Base.cameras(), &[Camera::Head, Camera::Body]);
    }
}
