//! The base expert: drives to the manipulation-capable pose in front of the cabinet, then stands still with
//! the body height and pitch each manipulation phase wants.

use crate::base::wrap_angle;
use crate::sim::SimWorld;
use crate::stages::Stage;

/// Where the expert parks the trunk centre (inside the Navigation box of `stages.rs`).
pub const PARK: [f32; 3] = [1.44, 0.0, 0.0];

#[derive(Debug, Clone, Default)]
pub struct BaseExpert {
    arrived: bool,
}

impl BaseExpert {
    pub fn new() -> Self {
        Self::default()
    }

    /// `a_quad = [vx, vy, wz, pitch, height]` for this tick.
    pub fn act(&mut self, world: &SimWorld) -> [f32; 5] {
        let stage = world.stage();
        let p = world.base_pose();
        let (height, pitch) = match stage {
            Some(Stage::PickToy) => (0.32, 0.0),
            Some(Stage::CloseDrawer) => (0.30, 0.06),
            _ => (0.30, 0.0),
        };
        if stage != Some(Stage::Navigation) {
            // Pose-assisted manipulation: step in to reach the toy on the cabinet top (the open drawer is
            // above the trunk, so the body fits under it).
            let target_x = match stage {
                Some(Stage::PickToy) => PARK[0] + 0.07,
                _ => PARK[0],
            };
            return station_keep(p, [target_x, PARK[1], PARK[2]], pitch, height, 0.15);
        }
        let (dx, dy) = (PARK[0] - p.x, PARK[1] - p.y);
        let dist = (dx * dx + dy * dy).sqrt();
        let (s, c) = p.yaw.sin_cos();
        let (bx, by) = (c * dx + s * dy, -s * dx + c * dy);
        if dist > 0.35 && !self.arrived {
            // Far: face the goal and walk; slow down while the heading error is large.
            let heading_error = wrap_angle(dy.atan2(dx) - p.yaw);
            let wz = (2.0 * heading_error).clamp(-0.9, 0.9);
            let vx = (0.9 * dist).min(0.6) * heading_error.cos().max(0.0).powi(4);
            [vx, 0.0, wz, pitch, height]
        } else {
            // Near: square up to the cabinet and null the residual offset.
            self.arrived = dist < 0.5;
            let _ = (bx, by);
            station_keep(p, PARK, pitch, height, 0.3)
        }
    }
}

/// Holds (or reaches) a nearby planar pose with small body-frame velocities.
fn station_keep(p: crate::base::BasePose, target: [f32; 3], pitch: f32, height: f32, max_v: f32) -> [f32; 5] {
    let (dx, dy) = (target[0] - p.x, target[1] - p.y);
    let (s, c) = p.yaw.sin_cos();
    let (bx, by) = (c * dx + s * dy, -s * dx + c * dy);
    let deadband = |v: f32, band: f32| if v.abs() < band { 0.0 } else { v };
    let wz = (2.0 * wrap_angle(target[2] - p.yaw)).clamp(-0.6, 0.6);
    let vx = (1.5 * bx).clamp(-max_v, max_v);
    let vy = (1.5 * by).clamp(-max_v.min(0.25), max_v.min(0.25));
    [deadband(vx, 0.015), deadband(vy, 0.015), deadband(wz, 0.02), pitch, height]
}
