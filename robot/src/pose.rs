//! Conversions between the wire type `Pose` and nalgebra isometries (the one place both meet).

use falcon_common::msg::Pose;
use nalgebra as na;

/// `Pose` (position, quaternion `[x, y, z, w]`) to an isometry; the quaternion is normalised.
pub fn pose_to_iso(pose: &Pose) -> na::Isometry3<f32> {
    let [x, y, z, w] = pose.orientation;
    let q = na::UnitQuaternion::from_quaternion(na::Quaternion::new(w, x, y, z));
    na::Isometry3::from_parts(na::Translation3::new(pose.position[0], pose.position[1], pose.position[2]), q)
}

/// Isometry to `Pose`, with the quaternion's `w >= 0`.
pub fn iso_to_pose(iso: &na::Isometry3<f32>) -> Pose {
    let q = iso.rotation.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    let t = iso.translation.vector;
    Pose { position: [t.x, t.y, t.z], orientation: [s * q.i, s * q.j, s * q.k, s * q.w] }
}
