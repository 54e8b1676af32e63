//! Operator mapping for the base side.
//!
//! Keyboard (set-point style, like teleop_twist_keyboard): `w`/`s` vx +/-, `a`/`d` vy +/-, `q`/`e` wz +/-,
//! `r`/`f` pitch +/-, `t`/`g` height +/-, space zeroes the velocities. Gamepad: left stick vx/vy, right stick
//! wz, d-pad up/down height, left/right pitch. Script channels: `vx vy wz pitch height` (absolute).

use falcon_agent::teleop::{Axis, TeleopEvent};
use falcon_agent::TeleopMapping;
use falcon_common::config::BaseLimits;

use crate::side::BaseSide;
use crate::BaseAction;

pub const CHANNELS: [&str; 5] = ["vx", "vy", "wz", "pitch", "height"];
const VEL_STEP: f32 = 0.1;
const YAW_STEP: f32 = 0.2;
const PITCH_STEP: f32 = 0.05;
const HEIGHT_STEP: f32 = 0.02;

pub struct BaseTeleop {
    limits: BaseLimits,
    setpoint: BaseAction,
    /// Continuous d-pad rates from a gamepad, applied per second.
    pitch_rate: f32,
    height_rate: f32,
}

impl BaseTeleop {
    pub fn new(limits: BaseLimits) -> Self {
        let setpoint = [0.0, 0.0, 0.0, 0.0, limits.nominal_height];
        Self { limits, setpoint, pitch_rate: 0.0, height_rate: 0.0 }
    }

    /// Applies one event; returns false for a script channel this side does not have.
    pub fn apply(&mut self, event: &TeleopEvent) -> bool {
        let s = &mut self.setpoint;
        match event {
            TeleopEvent::Key(k) => match k {
                'w' => s[0] += VEL_STEP,
                's' => s[0] -= VEL_STEP,
                'a' => s[1] += VEL_STEP,
                'd' => s[1] -= VEL_STEP,
                'q' => s[2] += YAW_STEP,
                'e' => s[2] -= YAW_STEP,
                'r' => s[3] += PITCH_STEP,
                'f' => s[3] -= PITCH_STEP,
                't' => s[4] += HEIGHT_STEP,
                'g' => s[4] -= HEIGHT_STEP,
                ' ' => s[..3].fill(0.0),
                _ => {}
            },
            TeleopEvent::Axis(axis, v) => match axis {
                Axis::LeftY => s[0] = v * self.limits.vx[1],
                Axis::LeftX => s[1] = -v * self.limits.vy[1],
                Axis::RightX => s[2] = -v * self.limits.wz[1],
                Axis::DPadY => self.height_rate = v * 0.05,
                Axis::DPadX => self.pitch_rate = v * 0.2,
                Axis::RightY => {}
            },
            TeleopEvent::Set(name, v) => match CHANNELS.iter().position(|c| c == name) {
                Some(i) => s[i] = *v,
                None => return false,
            },
            TeleopEvent::EStop(_) | TeleopEvent::Engage(_) | TeleopEvent::ToggleEngage | TeleopEvent::Quit => {}
        }
        self.clamp();
        true
    }

    /// Integrates continuous rates over `dt` seconds and returns the current set-point.
    pub fn setpoint(&mut self, dt: f32) -> BaseAction {
        self.setpoint[3] += self.pitch_rate * dt;
        self.setpoint[4] += self.height_rate * dt;
        self.clamp();
        self.setpoint
    }

    fn clamp(&mut self) {
        let l = &self.limits;
        for (v, r) in self.setpoint.iter_mut().zip([l.vx, l.vy, l.wz, l.pitch, l.height]) {
            *v = v.clamp(r[0], r[1]);
        }
    }
}

impl TeleopMapping<BaseSide> for BaseTeleop {
    /// Set-points are absolute; nothing to seed.
    fn seed(&mut self, _current: BaseAction) {}

    fn apply(&mut self, event: &TeleopEvent) -> bool {
        BaseTeleop::apply(self, event)
    }

    fn goal(&mut self, dt: f32) -> Option<BaseAction> {
        Some(self.setpoint(dt))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_step_setpoints_and_space_stops() {
        let mut t = BaseTeleop::new(BaseLimits::default());
        for k in ['w', 'w', 'q', 't'] {
            t.apply(&TeleopEvent::Key(k));
        }
        let s = t.setpoint(0.02);
        assert!((s[0] - 0.2).abs() < 1e-6 && (s[2] - 0.2).abs() < 1e-6 && (s[4] - 0.32).abs() < 1e-6);
        t.apply(&TeleopEvent::Key(' '));
        assert_eq!(&t.setpoint(0.02)[..3], &[0.0, 0.0, 0.0]);
    }

    #[test]
    fn unknown_script_channel_is_reported() {
        let mut t = BaseTeleop::new(BaseLimits::default());
        assert!(t.apply(&TeleopEvent::Set("vx".into(), 0.3)));
        assert!(!t.apply(&TeleopEvent::Set("gripper".into(), 1.0)));
    }
}
