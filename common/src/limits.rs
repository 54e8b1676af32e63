//! Clamping to configured limits, applied before any driver sees a command.

use crate::config::{ArmLimits, BaseLimits};
use crate::msg::{ArmTarget, BaseCommand};

fn clamp_to(v: f32, [min, max]: [f32; 2], clamped: &mut bool) -> f32 {
    let c = v.clamp(min, max);
    *clamped |= c != v;
    c
}

/// Clamps `a_quad` into the limits; returns the clamped command and whether anything changed.
pub fn clamp_base(cmd: &BaseCommand, l: &BaseLimits) -> (BaseCommand, bool) {
    let mut clamped = false;
    let out = BaseCommand {
        vx: clamp_to(cmd.vx, l.vx, &mut clamped),
        vy: clamp_to(cmd.vy, l.vy, &mut clamped),
        wz: clamp_to(cmd.wz, l.wz, &mut clamped),
        pitch: clamp_to(cmd.pitch, l.pitch, &mut clamped),
        height: clamp_to(cmd.height, l.height, &mut clamped),
        ..*cmd
    };
    (out, clamped)
}

/// Clamps an end-effector target into the workspace box and the gripper range.
pub fn clamp_arm(target: &ArmTarget, l: &ArmLimits) -> (ArmTarget, bool) {
    let mut clamped = false;
    let mut out = *target;
    for i in 0..3 {
        out.pose.position[i] =
            clamp_to(target.pose.position[i], [l.workspace_min[i], l.workspace_max[i]], &mut clamped);
    }
    out.gripper = clamp_to(target.gripper, l.gripper, &mut clamped);
    (out, clamped)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{CommandSource, Pose};

    #[test]
    fn base_command_is_clamped_per_axis() {
        let l = BaseLimits::default();
        let cmd = BaseCommand {
            seq: 0,
            stamp_ns: 0,
            source: CommandSource::Policy,
            vx: 5.0,
            vy: -5.0,
            wz: 0.1,
            pitch: 0.0,
            height: 0.01,
        };
        let (c, clamped) = clamp_base(&cmd, &l);
        assert!(clamped);
        assert_eq!((c.vx, c.vy, c.wz, c.height), (l.vx[1], l.vy[0], 0.1, l.height[0]));
        let (_, clamped) = clamp_base(&c, &l);
        assert!(!clamped);
    }

    #[test]
    fn arm_target_is_kept_inside_the_workspace_box() {
        let l = ArmLimits::default();
        let t = ArmTarget {
            seq: 0,
            stamp_ns: 0,
            source: CommandSource::Policy,
            pose: Pose { position: [9.0, 0.0, -9.0], orientation: [0.0, 0.0, 0.0, 1.0] },
            gripper: 1.0,
        };
        let (c, clamped) = clamp_arm(&t, &l);
        assert!(clamped);
        assert_eq!(c.pose.position, [l.workspace_max[0], 0.0, l.workspace_min[2]]);
        assert_eq!(c.gripper, l.gripper[1]);
    }
}
