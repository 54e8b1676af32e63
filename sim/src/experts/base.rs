//! The base expert: drives to the manipulation-capable pose in front of the cabinet, then stands still with
//! the body height and pitch each manipulation phase wants.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::base::wrap_angle;
use crate::sim::SimWorld;
use crate::stages::Stage;

/// Where the expert parks the trunk centre (inside the Navigation box of `stages.rs`).
pub const PARK: [f32; 3] = [1.44, 0.0, 0.0];

/// The largest parking spread [`park_for`] accepts: every pose it draws stays inside the Navigation box.
pub const MAX_PARK_SPREAD: f32 = 0.1;

/// Where the expert parks in the episode of `seed`: [`PARK`], or with `spread > 0` a pose drawn uniformly
/// around it (lateral offset within +-spread m, forward within +-spread/2 m, yaw within +-spread rad). A base
/// policy stops anywhere in the Navigation box, not on one point; demonstrations parked on one point never
/// show the arm reaching from anywhere else, so its policy cannot compensate.
pub fn park_for(seed: u64, spread: f32) -> anyhow::Result<[f32; 3]> {
    if !(0.0..=MAX_PARK_SPREAD).contains(&spread) {
        anyhow::bail!("park spread {spread} m is outside [0, {MAX_PARK_SPREAD}] (the Navigation box bounds it)");
    }
    if spread == 0.0 {
        return Ok(PARK);
    }
    let mut rng = StdRng::seed_from_u64(seed ^ 0x9A2C);
    let mut within = |half: f32| rng.random_range(-half..=half);
    let (dy, dx, yaw) = (within(spread), within(spread / 2.0), within(spread));
    Ok([PARK[0] + dx, PARK[1] + dy, PARK[2] + yaw])
}

#[derive(Debug, Clone)]
pub struct BaseExpert {
    arrived: bool,
    park: [f32; 3],
}

impl Default for BaseExpert {
    fn default() -> Self {
        Self::new()
    }
}

impl BaseExpert {
    pub fn new() -> Self {
        Self::parking_at(PARK)
    }

    /// An expert that parks the trunk centre at `park` (x, y, yaw) instead of [`PARK`].
    pub fn parking_at(park: [f32; 3]) -> Self {
        Self { arrived: false, park }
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
            // above the trunk, so the body fits under it), but only once the hand has let go of the handle:
            // the drawer counts as open before the pull ends, and a body walking in would push the held
            // drawer back shut.
            let park = self.park;
            let target_x = match stage {
                Some(Stage::PickToy) if !world.grasp_is_handle() => park[0] + 0.07,
                _ => park[0],
            };
            return station_keep(p, [target_x, park[1], park[2]], pitch, height, 0.15);
        }
        let (dx, dy) = (self.park[0] - p.x, self.park[1] - p.y);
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
            station_keep(p, self.park, pitch, height, 0.3)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::NAV_X;

    #[test]
    fn parking_spread_stays_inside_the_navigation_box_and_is_seeded() {
        assert_eq!(park_for(7, 0.0).unwrap(), PARK);
        let spread = MAX_PARK_SPREAD;
        let parks: Vec<_> = (0..200).map(|seed| park_for(seed, spread).unwrap()).collect();
        for [x, y, yaw] in &parks {
            assert!((NAV_X[0]..=NAV_X[1]).contains(x), "x {x}");
            assert!(y.abs() <= 0.12 && yaw.abs() <= 0.15, "y {y} yaw {yaw}");
        }
        assert_eq!(park_for(3, spread).unwrap(), parks[3]);
        // The draws spread out: not all on one side of the centre line.
        assert!(parks.iter().any(|p| p[1] > 0.05) && parks.iter().any(|p| p[1] < -0.05));
        let err = park_for(0, 0.2).unwrap_err().to_string();
        assert!(err.contains("park spread"), "{err}");
    }
}
