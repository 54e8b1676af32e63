//! `falcon bench llc`: the legged simulation's speed as a multiple of real time, the PPO environments' steps
//! per second on one and on all threads (alternating rounds), and the controller loop's jitter at 200 Hz and
//! at its 50 Hz policy steps with every core loaded.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseCommand, CommandSource, LEG_JOINTS};
use falcon_common::rate::{percentile, RateLoop};
use falcon_legged::{EpisodeParams, LeggedModel, LeggedSim, PdTargets};
use falcon_llc::{Actor, ActorSpec, LlcController};
use nalgebra::{Isometry3, Translation3};
use serde::Serialize;

use crate::env::EnvConfig;
use crate::vec_env::VecEnv;

#[derive(Debug, Clone, Serialize)]
pub struct LlcBench {
    pub machine: String,
    /// Physics steps of 5 ms per second on one thread, and that as a multiple of real time.
    pub sim_steps_per_s: f64,
    pub sim_real_time: f64,
    pub envs: usize,
    /// Environment (policy) steps per second on one thread and on `threads`, median over rounds.
    pub env_steps_per_s_1: f64,
    pub env_steps_per_s_n: f64,
    pub threads: usize,
    /// Lateness of the 200 Hz joint cycles and of the 50 Hz policy steps, microseconds.
    pub joint_late_us: [u32; 2],
    pub policy_period_err_us: [u32; 2],
    /// Time of a cycle with a policy step (the actor's forward pass included), microseconds.
    pub policy_cycle_us: [u32; 2],
    pub load_threads: usize,
}

impl std::fmt::Display for LlcBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "machine: {}", self.machine)?;
        writeln!(
            f,
            "legged simulation: {:.0} steps/s on one thread = {:.1}x real time",
            self.sim_steps_per_s, self.sim_real_time
        )?;
        writeln!(
            f,
            "PPO environments ({} envs, through the controller): {:.0} steps/s on 1 thread, {:.0} on {} ({:.2}x)",
            self.envs,
            self.env_steps_per_s_1,
            self.env_steps_per_s_n,
            self.threads,
            self.env_steps_per_s_n / self.env_steps_per_s_1.max(1e-9)
        )?;
        write!(
            f,
            "controller loop with {} busy threads: 200 Hz cycles late p50 {} us p99 {} us; 50 Hz policy period \
             error p50 {} us p99 {} us; a policy cycle takes p50 {} us p99 {} us",
            self.load_threads,
            self.joint_late_us[0],
            self.joint_late_us[1],
            self.policy_period_err_us[0],
            self.policy_period_err_us[1],
            self.policy_cycle_us[0],
            self.policy_cycle_us[1]
        )
    }
}

fn standing_sim(model: &LeggedModel, robot: &falcon_robot::RobotModel) -> LeggedSim {
    let trunk = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.30), Default::default());
    LeggedSim::new(model.clone(), trunk, robot.standing_legs(), EpisodeParams::nominal())
}

/// Runs the three measurements; `seconds` bounds each timed part.
pub fn run(
    config: &FalconConfig,
    envs: usize,
    threads: usize,
    seconds: f64,
    machine: String,
) -> anyhow::Result<LlcBench> {
    let robot = falcon_robot::RobotModel::embedded()?;
    let model = LeggedModel::embedded()?;
    let standing = robot.standing_legs();

    // 1. Raw physics on one thread.
    let mut sim = standing_sim(&model, &robot);
    let t0 = Instant::now();
    let mut steps = 0u64;
    while t0.elapsed().as_secs_f64() < seconds {
        for _ in 0..200 {
            sim.step(PdTargets { q: standing, kp: config.llc.kp, kd: config.llc.kd });
        }
        steps += 200;
    }
    let sim_steps_per_s = steps as f64 / t0.elapsed().as_secs_f64();

    // 2. Environments through the controller, 1 thread and `threads` in alternating rounds.
    let env_cfg = EnvConfig::default();
    let mut one = VecEnv::new(envs, 1, &env_cfg, &config.llc, &robot, 1)?;
    let mut many = VecEnv::new(envs, threads, &env_cfg, &config.llc, &robot, 1)?;
    let actions = vec![0.0f32; envs * LEG_JOINTS];
    let (mut rates_1, mut rates_n) = (Vec::new(), Vec::new());
    for _ in 0..3 {
        for (venv, rates) in [(&mut one, &mut rates_1), (&mut many, &mut rates_n)] {
            let t = Instant::now();
            let mut n = 0u64;
            while t.elapsed().as_secs_f64() < seconds / 3.0 {
                venv.step(&actions)?;
                n += envs as u64;
            }
            rates.push((n as f64 / t.elapsed().as_secs_f64()) as u64);
        }
    }

    // 3. The controller loop at joint_hz with every core busy stepping physics.
    let stop = Arc::new(AtomicBool::new(false));
    let load_threads = threads;
    let loaders: Vec<_> = (0..load_threads)
        .map(|_| {
            let (stop, model, robot_legs, kp, kd) =
                (stop.clone(), model.clone(), standing, config.llc.kp, config.llc.kd);
            std::thread::spawn(move || {
                let trunk = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.30), Default::default());
                let mut sim = LeggedSim::new(model, trunk, robot_legs, EpisodeParams::nominal());
                while !stop.load(Ordering::Relaxed) {
                    sim.step(PdTargets { q: robot_legs, kp, kd });
                }
            })
        })
        .collect();
    let spec = ActorSpec { last_action: true, hidden: vec![128, 128, 128] };
    let varmap = candle_nn::VarMap::new();
    let actor = Actor::new(
        candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &candle_core::Device::Cpu),
        &spec,
    )?;
    let mut llc = LlcController::new(config.llc.clone(), standing, robot.leg_joint_limits(), 0.28, Box::new(actor));
    let mut sim = standing_sim(&model, &robot);
    let mut rate = RateLoop::new(config.llc.joint_hz);
    let substeps = config.llc.substeps().max(1);
    let (mut policy_starts, mut policy_cycle_us) = (Vec::new(), Vec::new());
    let t0 = Instant::now();
    let mut cycle = 0u64;
    while t0.elapsed().as_secs_f64() < seconds {
        rate.wait();
        let start = Instant::now();
        let now_ns = t0.elapsed().as_nanos() as u64;
        let command = BaseCommand::from_array(cycle, now_ns, CommandSource::Policy, [0.0, 0.0, 0.0, 0.0, 0.28]);
        llc.set_command(command, now_ns);
        let out = llc.tick(&sim.state().to_base_state(cycle, now_ns), now_ns);
        sim.step(PdTargets { q: out.positions, kp: out.kp, kd: out.kd });
        if cycle.is_multiple_of(substeps as u64) {
            policy_starts.push(start);
            policy_cycle_us.push(start.elapsed().as_micros() as u32);
        }
        cycle += 1;
    }
    stop.store(true, Ordering::Relaxed);
    for l in loaders {
        let _ = l.join();
    }
    let nominal = Duration::from_secs_f64(substeps as f64 / config.llc.joint_hz);
    let period_err: Vec<u32> = policy_starts
        .windows(2)
        .map(|w| {
            let d = w[1] - w[0];
            d.abs_diff(nominal).as_micros() as u32
        })
        .collect();
    let median = |v: &mut Vec<u64>| {
        v.sort_unstable();
        v[v.len() / 2] as f64
    };
    Ok(LlcBench {
        machine,
        sim_steps_per_s,
        sim_real_time: sim_steps_per_s * falcon_legged::DT as f64,
        envs,
        env_steps_per_s_1: median(&mut rates_1),
        env_steps_per_s_n: median(&mut rates_n),
        threads,
        joint_late_us: [rate.stats.percentile_us(0.5), rate.stats.percentile_us(0.99)],
        policy_period_err_us: [percentile(&period_err, 0.5), percentile(&period_err, 0.99)],
        policy_cycle_us: [percentile(&policy_cycle_us, 0.5), percentile(&policy_cycle_us, 0.99)],
        load_threads,
    })
}
