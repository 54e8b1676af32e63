//! Scores a controller checkpoint the way it is deployed: loaded by [`falcon_llc::load_controller`] (settings
//! checked), the controller's own 200 Hz ticks driving the legged simulation, through a fixed schedule of
//! commands (stand, walk, back up, side-step, turn, lean, crouch, stand tall). Reports the tracking error of
//! each commanded quantity and the falls.

use std::path::Path;

use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseCommand, CommandSource};
use falcon_legged::{LeggedModel, LeggedSim, PdTargets, Randomization};
use falcon_llc::Mode;
use nalgebra::{Isometry3, Translation3};
use serde::Serialize;

/// The schedule: `(name, [vx, vy, wz, pitch, height])`, each held for the segment's length.
pub const SCHEDULE: [(&str, [f32; 5]); 8] = [
    ("stand", [0.0, 0.0, 0.0, 0.0, 0.28]),
    ("walk 0.3", [0.3, 0.0, 0.0, 0.0, 0.28]),
    ("walk 0.6", [0.6, 0.0, 0.0, 0.0, 0.28]),
    ("back 0.2", [-0.2, 0.0, 0.0, 0.0, 0.28]),
    ("side 0.2", [0.0, 0.2, 0.0, 0.0, 0.28]),
    ("turn 0.6", [0.0, 0.0, 0.6, 0.0, 0.28]),
    ("lean 0.08", [0.0, 0.0, 0.0, 0.08, 0.28]),
    ("crouch 0.25", [0.0, 0.0, 0.0, 0.0, 0.25]),
];

#[derive(Debug, Clone, Serialize)]
pub struct SegmentResult {
    pub name: String,
    pub command: [f32; 5],
    /// RMS errors over the segment after its first second: vx, vy (m/s), wz (rad/s), pitch (rad), height (m).
    pub rms: [f32; 5],
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub policy: String,
    pub episodes: usize,
    pub falls: usize,
    /// Mean over episodes of each segment's errors.
    pub segments: Vec<SegmentResult>,
    pub sim_s: f64,
    pub wall_s: f64,
}

impl std::fmt::Display for EvalReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} over {} episodes: {} fell ({:.0}%)",
            self.policy,
            self.episodes,
            self.falls,
            100.0 * self.falls as f32 / self.episodes.max(1) as f32
        )?;
        writeln!(f, "| command | vx err m/s | vy err m/s | wz err rad/s | pitch err rad | height err m |")?;
        writeln!(f, "|---|---|---|---|---|---|")?;
        for s in &self.segments {
            let r = s.rms;
            writeln!(f, "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |", s.name, r[0], r[1], r[2], r[3], r[4])?;
        }
        write!(f, "simulated {:.0} s in {:.1} s wall", self.sim_s, self.wall_s)
    }
}

/// `episodes` runs of the schedule (`segment_s` per command) with randomised robots from `seed`.
pub fn evaluate(
    config: &FalconConfig,
    checkpoint: &Path,
    episodes: usize,
    segment_s: f32,
    randomization: &Randomization,
    seed: u64,
) -> anyhow::Result<EvalReport> {
    let robot = falcon_robot::RobotModel::embedded()?;
    let model = LeggedModel::embedded()?;
    let mut controller = falcon_llc::load_controller(config, &robot, checkpoint)?;
    let policy = controller.policy_name();
    let dt = falcon_legged::DT;
    let cycles = (segment_s / dt).round() as usize;
    let settle = (1.0 / dt).round() as usize;
    let mut sums = vec![[0.0f64; 5]; SCHEDULE.len()];
    let mut counts = vec![0usize; SCHEDULE.len()];
    let (mut falls, mut sim_s) = (0usize, 0.0f64);
    let t0 = std::time::Instant::now();
    for episode in 0..episodes {
        let params = randomization.sample(seed.wrapping_add(episode as u64));
        let trunk = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.30), Default::default());
        let mut sim = LeggedSim::new(model.clone(), trunk, robot.standing_legs(), params);
        controller.reset();
        let mut fell = false;
        'schedule: for (k, (_, command)) in SCHEDULE.iter().enumerate() {
            let [vx, vy, wz, pitch, height] = *command;
            for c in 0..cycles {
                let now_ns = (sim.time_s as f64 * 1e9) as u64;
                if c % 10 == 0 {
                    let cmd = BaseCommand::from_array(c as u64, now_ns, CommandSource::Policy, *command);
                    controller.set_command(cmd, now_ns);
                }
                let state = sim.state();
                let out = controller.tick(&state.to_base_state(0, now_ns), now_ns);
                sim.step(PdTargets { q: out.positions, kp: out.kp, kd: out.kd });
                let s = sim.state();
                if matches!(controller.mode(), Mode::Damping { .. }) || s.trunk_contact {
                    fell = true;
                    break 'schedule;
                }
                if c >= settle {
                    let (_, p, _) = s.orientation.euler_angles();
                    let e = [
                        s.linear_velocity.x - vx,
                        s.linear_velocity.y - vy,
                        s.angular_velocity.z - wz,
                        p - pitch,
                        s.position.z - height,
                    ];
                    for (acc, v) in sums[k].iter_mut().zip(e) {
                        *acc += (v as f64).powi(2);
                    }
                    counts[k] += 1;
                }
            }
        }
        falls += fell as usize;
        sim_s += sim.time_s as f64;
    }
    let segments = SCHEDULE
        .iter()
        .zip(sums.iter().zip(&counts))
        .map(|((name, command), (sum, &count))| SegmentResult {
            name: name.to_string(),
            command: *command,
            rms: sum.map(|v| if count > 0 { (v / count as f64).sqrt() as f32 } else { f32::NAN }),
        })
        .collect();
    Ok(EvalReport { policy, episodes, falls, segments, sim_s, wall_s: t0.elapsed().as_secs_f64() })
}
