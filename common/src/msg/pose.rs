use serde::{Deserialize, Serialize};

use crate::codec::{check_finite, ValidationError};

/// A rigid pose: position in metres and a unit quaternion `[x, y, z, w]`.
///
/// Quaternions are the wire form because they are compact and unambiguous once normalised; policies that need
/// a continuous representation convert to 6-D rotations themselves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: [f32; 3],
    pub orientation: [f32; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose { position: [0.0; 3], orientation: [0.0, 0.0, 0.0, 1.0] };

    pub fn validate(&self, field: &'static str) -> Result<(), ValidationError> {
        check_finite(field, &self.position)?;
        check_finite(field, &self.orientation)?;
        let norm: f32 = self.orientation.iter().map(|q| q * q).sum::<f32>().sqrt();
        if (norm - 1.0).abs() > 1e-2 {
            return Err(ValidationError::new(field, format!("orientation quaternion has norm {norm}, expected 1")));
        }
        Ok(())
    }

    /// Interpolates towards `other` by `t` in [0, 1]: linear in position, shortest-arc slerp in rotation.
    pub fn interpolate(&self, other: &Pose, t: f32) -> Pose {
        let t = t.clamp(0.0, 1.0);
        let mut position = [0.0; 3];
        for (i, p) in position.iter_mut().enumerate() {
            *p = self.position[i] + (other.position[i] - self.position[i]) * t;
        }
        Pose { position, orientation: slerp(self.orientation, other.orientation, t) }
    }

    /// The same pose with its orientation turned by `angle` radians about the frame's z axis.
    pub fn rotated_about_z(&self, angle: f32) -> Pose {
        let (s, c) = (angle / 2.0).sin_cos();
        Pose { position: self.position, orientation: quat_mul([0.0, 0.0, s, c], self.orientation) }
    }

    /// Rotation angle in radians between the two orientations (0..=pi).
    pub fn angle_to(&self, other: &Pose) -> f32 {
        let dot: f32 = (0..4).map(|i| self.orientation[i] * other.orientation[i]).sum();
        2.0 * dot.abs().clamp(0.0, 1.0).acos()
    }

    /// Euclidean distance between positions in metres.
    pub fn distance(&self, other: &Pose) -> f32 {
        (0..3).map(|i| (self.position[i] - other.position[i]).powi(2)).sum::<f32>().sqrt()
    }
}

/// Hamilton product of `[x, y, z, w]` quaternions.
pub fn quat_mul(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn slerp(a: [f32; 4], mut b: [f32; 4], t: f32) -> [f32; 4] {
    let mut dot: f32 = (0..4).map(|i| a[i] * b[i]).sum();
    // q and -q are the same rotation: take the short way round.
    if dot < 0.0 {
        b = b.map(|v| -v);
        dot = -dot;
    }
    let (wa, wb) = if dot > 0.9995 {
        (1.0 - t, t)
    } else {
        let theta = dot.clamp(-1.0, 1.0).acos();
        let s = theta.sin();
        (((1.0 - t) * theta).sin() / s, (t * theta).sin() / s)
    };
    let mut q = [0.0; 4];
    for i in 0..4 {
        q[i] = wa * a[i] + wb * b[i];
    }
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    q.map(|v| v / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_ends_at_both_poses_and_stays_normalised() {
        let a = Pose::IDENTITY;
        let half = std::f32::consts::FRAC_1_SQRT_2;
        let b = Pose { position: [1.0, 2.0, 3.0], orientation: [0.0, 0.0, half, half] };
        assert_eq!(a.interpolate(&b, 0.0).position, a.position);
        let end = a.interpolate(&b, 1.0);
        assert!(end.distance(&b) < 1e-6);
        let mid = a.interpolate(&b, 0.5);
        assert!(mid.validate("mid").is_ok());
        assert!((mid.orientation[2] - (std::f32::consts::PI / 8.0).sin()).abs() < 1e-4);
    }

    #[test]
    fn rotation_about_z_composes_and_measures() {
        let p = Pose::IDENTITY.rotated_about_z(0.3).rotated_about_z(0.2);
        assert!((Pose::IDENTITY.angle_to(&p) - 0.5).abs() < 1e-5);
    }

    #[test]
    fn non_unit_quaternion_is_rejected() {
        let p = Pose { position: [0.0; 3], orientation: [0.0, 0.0, 0.0, 2.0] };
        assert!(p.validate("pose").unwrap_err().to_string().contains("pose"));
    }
}
