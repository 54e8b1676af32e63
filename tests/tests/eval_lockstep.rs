//! Evaluation runs the deployed runtime: for the shipped Task 2 checkpoint pair and two seeds, the in-process
//! evaluation (`falcon eval-policy`'s loop) and the same seeds over Zenoh in lockstep — `falcon-sim run`,
//! `falcon-agent-arm` and `falcon-agent-base` as separate processes — give identical stage results and
//! identical command streams (a SHA-256 over every command of each stream).
//!
//! The task's time limit is cut to a few seconds so the test stays short in a debug build: every step of both
//! paths is compared, and nothing in either path depends on how long the episode runs.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use falcon_agent::diffusion::DiffusionPolicy;
use falcon_agent_arm::ArmSide;
use falcon_agent_base::BaseSide;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{ArmJointCommand, ArmTarget, BaseCommand, CommandSource, EpisodeControl, StageResult};
use falcon_common::Role;
use falcon_eval::{run_episode, CommandDigests, SideBy};
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;
use falcon_tests::harness::{wait_for, Cluster};

const IMAGE_SIZE: &str = "64";
const TIME_LIMIT_S: f32 = 4.0;

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/no-zt/t2")
}

fn task() -> TaskDef {
    let mut task = TaskDef::load("t2").unwrap();
    task.time_limit_s = TIME_LIMIT_S;
    task
}

fn in_process(seed: u64) -> (Vec<StageResult>, CommandDigests) {
    let spec = EpisodeSpec { task: task(), region: "center".into(), seed };
    let base = DiffusionPolicy::<BaseSide>::load(&models().join("base")).unwrap();
    let arm = DiffusionPolicy::<ArmSide>::load(&models().join("arm")).unwrap();
    let config = FalconConfig::default();
    let run = run_episode(
        &spec,
        &config,
        IMAGE_SIZE.parse().unwrap(),
        SideBy::Policy(Box::new(base)),
        SideBy::Policy(Box::new(arm)),
        None,
    )
    .unwrap();
    (run.report.stages, run.commands)
}

/// Digests of what the agents put on the command keys, in arrival order per key, and the episode's result.
#[derive(Default)]
struct Heard {
    commands: CommandDigests,
    /// Base commands that came from the policy (not a safety hold): the policies really drove.
    policy_base_commands: u64,
    result: Option<Vec<StageResult>>,
}

fn distributed(seed: u64) -> (Vec<StageResult>, CommandDigests) {
    let mut c = Cluster::new(&format!("evalls{seed}"));
    let heard = Arc::new(Mutex::new(Heard::default()));
    let keys = c.observer.node.keys().clone();
    let node = &c.observer.node;
    let h = heard.clone();
    let s1 = node.subscribe(keys.base_cmd(), move |m: BaseCommand| {
        let mut heard = h.lock().unwrap();
        heard.policy_base_commands += u64::from(m.source == CommandSource::Policy);
        heard.commands.base.add(&m).unwrap();
    });
    let h = heard.clone();
    let s2 =
        node.subscribe(keys.arm_target(), move |m: ArmTarget| h.lock().unwrap().commands.arm_target.add(&m).unwrap());
    let h = heard.clone();
    let s3 = node.subscribe(keys.arm_joint_cmd(), move |m: ArmJointCommand| {
        h.lock().unwrap().commands.arm_joints.add(&m).unwrap()
    });
    let h = heard.clone();
    let s4 = node.subscribe(keys.episode(), move |m: EpisodeControl| {
        if let EpisodeControl::Result { stages, .. } = m {
            h.lock().unwrap().result = Some(stages);
        }
    });
    let _subs = [s1.unwrap(), s2.unwrap(), s3.unwrap(), s4.unwrap()];

    // Simulated time, and no z_t required: no coordinator runs here, as in the in-process loop.
    let sim_clock = c.write_file("sim-clock.toml", "[clock]\nsource = \"sim\"\n[safety]\nrequire_latent = false\n");
    let sim_clock = sim_clock.to_str().unwrap();
    let (arm_policy, base_policy) = (models().join("arm"), models().join("base"));
    let _arm = c.spawn("falcon-agent-arm", &["--config", sim_clock, "--policy", arm_policy.to_str().unwrap()]);
    let _base = c.spawn("falcon-agent-base", &["--config", sim_clock, "--policy", base_policy.to_str().unwrap()]);
    // The agents must be listening before the first tick: the simulator's first streams go out only once.
    let up = wait_for(Duration::from_secs(60), || {
        (c.observer.report(Role::AgentArm).is_some() && c.observer.report(Role::AgentBase).is_some()).then_some(())
    });
    assert!(up.is_some(), "the agents did not come up");
    std::thread::sleep(Duration::from_millis(500));

    let task_file = c.write_file("t2-short.toml", &toml::to_string(&*task()).unwrap());
    let seed_arg = seed.to_string();
    let mut sim = c.spawn(
        "falcon-sim",
        &[
            "run",
            "--mode",
            "lockstep",
            "--task",
            task_file.to_str().unwrap(),
            "--seed",
            &seed_arg,
            "--image-size",
            IMAGE_SIZE,
            // Never step without an agent: a missed answer would make the runs differ.
            "--answer-timeout-ms",
            "600000",
        ],
    );
    let result = wait_for(Duration::from_secs(600), || heard.lock().unwrap().result.clone());
    let stages = result.unwrap_or_else(|| panic!("no episode result; sim log:\n{}", sim.log_tail()));
    // Commands for the last tick may still be on their way to the observer: wait until the counts settle.
    let mut last = 0;
    for _ in 0..50 {
        std::thread::sleep(Duration::from_millis(100));
        let n = heard.lock().unwrap().commands.count();
        if n == last {
            break;
        }
        last = n;
    }
    sim.terminate(Duration::from_secs(10));
    let heard = heard.lock().unwrap();
    assert!(
        heard.policy_base_commands > 50,
        "the base policy hardly drove: {} policy commands",
        heard.policy_base_commands
    );
    (stages, heard.commands.clone())
}

fn outcome(stages: &[StageResult]) -> Vec<(String, bool)> {
    stages.iter().map(|s| (s.stage.clone(), s.success)).collect()
}

#[test]
fn in_process_evaluation_commands_the_robot_exactly_as_the_agent_programs_do_in_lockstep() {
    for seed in [1000, 1001] {
        let (local_stages, local) = in_process(seed);
        let (remote_stages, remote) = distributed(seed);
        eprintln!("seed {seed}: in-process {local}\nseed {seed}: lockstep   {remote}");
        assert!(local.base.count > 0 && local.arm_joints.count > 0, "nothing commanded: {local}");
        assert_eq!(outcome(&local_stages), outcome(&remote_stages), "seed {seed}: stage results differ");
        assert_eq!(local.base, remote.base, "seed {seed}: base/cmd streams differ");
        assert_eq!(local.arm_target, remote.arm_target, "seed {seed}: arm/target streams differ");
        assert_eq!(local.arm_joints, remote.arm_joints, "seed {seed}: arm/joint_cmd streams differ");
    }
}
