//! Evaluation runs the deployed runtime: for the shipped Task 2 no-z_t pair and two seeds, for shipped FALCON
//! (its coordinator as a third process) and one seed, and for the shipped ACT baseline (one `falcon
//! agent-centralized` driving both sides) and one seed, the in-process evaluation (`falcon eval`'s loop) and the
//! same seeds over Zenoh in lockstep — one `falcon-sim run`, `falcon-agent-arm` and `falcon-agent-base` (and
//! `falcon-coordinator`), or the centralized program, as separate processes — give identical stage results and
//! identical command streams per episode (a SHA-256 over every command of each stream, its sender's `seq` left
//! out).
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
use falcon_common::msg::{
    ArmJointCommand, ArmTarget, BaseCommand, ClockTick, CommandSource, EpisodeControl, StageResult,
};
use falcon_common::Role;
use falcon_eval::{run_episode_from, CommandDigests, NumberedCommand, SideBy, StreamDigest};
use falcon_sim::bridge::{CLOCK_START_NS, DT_NS};
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;
use falcon_tests::harness::{wait_for, Cluster};

const IMAGE_SIZE: &str = "64";
const TIME_LIMIT_S: f32 = 4.0;

/// Which shipped system plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum System {
    /// The decoupled pair without z_t.
    NoZt,
    /// FALCON, with its coordinator.
    Falcon,
    /// The ACT baseline: one centralized checkpoint for both sides.
    Act,
}

impl System {
    fn models(self) -> PathBuf {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
        match self {
            System::NoZt => root.join("no-zt/t2"),
            System::Falcon => root.join("t2"),
            System::Act => root.join("act/t2"),
        }
    }

    fn label(self) -> &'static str {
        match self {
            System::NoZt => "",
            System::Falcon => "z",
            System::Act => "act",
        }
    }
}

fn task() -> TaskDef {
    let mut task = TaskDef::load("t2").unwrap();
    task.time_limit_s = TIME_LIMIT_S;
    task
}

fn in_process(seed: u64, first_step: u64, system: System) -> (Vec<StageResult>, CommandDigests) {
    let spec = EpisodeSpec { task: task(), region: "center".into(), seed };
    let models = system.models();
    let (base, arm): (SideBy<BaseSide>, SideBy<ArmSide>) = match system {
        System::Act => {
            let joint = falcon_agent::centralized_cli::load_joint(&models).unwrap();
            let (arm, base) = falcon_agent::centralized::split::<ArmSide, BaseSide>(joint).unwrap();
            (SideBy::Policy(Box::new(base)), SideBy::Policy(Box::new(arm)))
        }
        _ => (
            SideBy::Policy(Box::new(DiffusionPolicy::<BaseSide>::load(&models.join("base")).unwrap())),
            SideBy::Policy(Box::new(DiffusionPolicy::<ArmSide>::load(&models.join("arm")).unwrap())),
        ),
    };
    let coordinator = (system == System::Falcon)
        .then(|| falcon_coordinator::cli::load_encoder(Some(models.join("coordinator")), &spec.task).unwrap());
    let config = FalconConfig::default();
    let run =
        run_episode_from(&spec, &config, IMAGE_SIZE.parse().unwrap(), base, arm, coordinator, first_step).unwrap();
    (run.report.stages, run.commands)
}

/// One episode of the distributed run as the observer heard it.
struct HeardEpisode {
    /// Global simulator step of its first clock tick.
    first_step: u64,
    stages: Vec<StageResult>,
    commands: CommandDigests,
}

/// What the agents put on the command keys, in arrival order per key with their stamps, and the episodes'
/// boundaries and results.
#[derive(Default)]
struct Heard {
    base: Vec<BaseCommand>,
    arm_target: Vec<ArmTarget>,
    arm_joints: Vec<ArmJointCommand>,
    /// Base commands that came from the policy (not a safety hold): the policies really drove.
    policy_base_commands: u64,
    /// Set by a reset, taken by the next clock tick: the first step of the episode.
    reset_pending: bool,
    first_steps: Vec<u64>,
    results: Vec<Vec<StageResult>>,
}

/// Splits a stream by episode: a command belongs to the episode whose first step's stamp it reached.
fn split<M: NumberedCommand>(messages: &[M], stamp: impl Fn(&M) -> u64, starts_ns: &[u64]) -> Vec<StreamDigest> {
    let mut digests = vec![StreamDigest::default(); starts_ns.len()];
    for m in messages {
        let episode = starts_ns.iter().rposition(|&start| stamp(m) >= start).expect("a command before the first tick");
        digests[episode].add(m).unwrap();
    }
    digests
}

/// `episodes` episodes from `seed` in one `falcon-sim run` in lockstep, the agents (and for FALCON the
/// coordinator) running all of them.
fn distributed(seed: u64, episodes: usize, system: System) -> Vec<HeardEpisode> {
    let falcon = system == System::Falcon;
    let mut c = Cluster::new(&format!("evalls{seed}{}", system.label()));
    let heard = Arc::new(Mutex::new(Heard::default()));
    let keys = c.observer.node.keys().clone();
    let node = &c.observer.node;
    let h = heard.clone();
    let s1 = node.subscribe(keys.base_cmd(), move |m: BaseCommand| {
        let mut heard = h.lock().unwrap();
        heard.policy_base_commands += u64::from(m.source == CommandSource::Policy);
        heard.base.push(m);
    });
    let h = heard.clone();
    let s2 = node.subscribe(keys.arm_target(), move |m: ArmTarget| h.lock().unwrap().arm_target.push(m));
    let h = heard.clone();
    let s3 = node.subscribe(keys.arm_joint_cmd(), move |m: ArmJointCommand| h.lock().unwrap().arm_joints.push(m));
    // Episode control and the clock both come from the simulator, in the order it sent them.
    let h = heard.clone();
    let s4 = node.subscribe(keys.episode(), move |m: EpisodeControl| {
        let mut heard = h.lock().unwrap();
        match m {
            EpisodeControl::Reset { .. } => heard.reset_pending = true,
            EpisodeControl::Result { stages, .. } => heard.results.push(stages),
            _ => {}
        }
    });
    let h = heard.clone();
    let s5 = node.subscribe(keys.clock(), move |t: ClockTick| {
        let mut heard = h.lock().unwrap();
        if std::mem::take(&mut heard.reset_pending) {
            heard.first_steps.push(t.step);
        }
    });
    let _subs = [s1.unwrap(), s2.unwrap(), s3.unwrap(), s4.unwrap(), s5.unwrap()];

    // Simulated time; z_t required only with a coordinator, as in the in-process loop.
    let config = format!("[clock]\nsource = \"sim\"\n[safety]\nrequire_latent = {falcon}\n");
    let sim_clock = c.write_file("sim-clock.toml", &config);
    let sim_clock = sim_clock.to_str().unwrap();
    let models = system.models();
    let (arm_policy, base_policy) = (models.join("arm"), models.join("base"));
    let _agents = match system {
        // One program, both sides' agent roles.
        System::Act => vec![c.spawn_program(
            "falcon",
            Some("agent-centralized"),
            &["--config", sim_clock, "--policy", models.to_str().unwrap()],
        )],
        _ => vec![
            c.spawn("falcon-agent-arm", &["--config", sim_clock, "--policy", arm_policy.to_str().unwrap()]),
            c.spawn("falcon-agent-base", &["--config", sim_clock, "--policy", base_policy.to_str().unwrap()]),
        ],
    };
    let coordinator = models.join("coordinator");
    let _coordinator = falcon.then(|| {
        c.spawn(
            "falcon-coordinator",
            &["--config", sim_clock, "--model", coordinator.to_str().unwrap(), "--task", "t2"],
        )
    });
    // The programs must be listening before the first tick: the simulator's first streams go out only once.
    let up = wait_for(Duration::from_secs(60), || {
        let agents = c.observer.report(Role::AgentArm).is_some() && c.observer.report(Role::AgentBase).is_some();
        (agents && (!falcon || c.observer.report(Role::Coordinator).is_some())).then_some(())
    });
    assert!(up.is_some(), "the programs did not come up");
    std::thread::sleep(Duration::from_millis(500));

    let task_file = c.write_file("t2-short.toml", &toml::to_string(&*task()).unwrap());
    let (seed_arg, episodes_arg) = (seed.to_string(), episodes.to_string());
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
            "--episodes",
            &episodes_arg,
            "--image-size",
            IMAGE_SIZE,
            // Never step without an agent: a missed answer would make the runs differ.
            "--answer-timeout-ms",
            "600000",
        ],
    );
    let done = wait_for(Duration::from_secs(900), || (heard.lock().unwrap().results.len() >= episodes).then_some(()));
    assert!(done.is_some(), "not every episode reported; sim log:\n{}", sim.log_tail());
    // Commands for the last tick may still be on their way to the observer: wait until the counts settle.
    let mut last = 0;
    for _ in 0..50 {
        std::thread::sleep(Duration::from_millis(100));
        let heard = heard.lock().unwrap();
        let n = heard.base.len() + heard.arm_target.len() + heard.arm_joints.len();
        if n == last {
            break;
        }
        last = n;
    }
    sim.terminate(Duration::from_secs(10));
    let heard = heard.lock().unwrap();
    assert!(
        heard.policy_base_commands > 50 * episodes as u64,
        "the base policy hardly drove: {} policy commands",
        heard.policy_base_commands
    );
    assert_eq!(heard.first_steps.len(), episodes, "episode starts heard: {:?}", heard.first_steps);
    let starts_ns: Vec<u64> = heard.first_steps.iter().map(|g| CLOCK_START_NS + g * DT_NS).collect();
    let base = split(&heard.base, |m| m.stamp_ns, &starts_ns);
    let arm_target = split(&heard.arm_target, |m| m.stamp_ns, &starts_ns);
    let arm_joints = split(&heard.arm_joints, |m| m.stamp_ns, &starts_ns);
    (0..episodes)
        .map(|i| HeardEpisode {
            first_step: heard.first_steps[i],
            stages: heard.results[i].clone(),
            commands: CommandDigests {
                base: base[i].clone(),
                arm_target: arm_target[i].clone(),
                arm_joints: arm_joints[i].clone(),
            },
        })
        .collect()
}

fn outcome(stages: &[StageResult]) -> Vec<(String, bool)> {
    stages.iter().map(|s| (s.stage.clone(), s.success)).collect()
}

/// Two episodes in one simulator run: the second checks that the agents follow the episode reset (their
/// plans, histories, set-points and the policies' noise start over), as a fresh in-process episode does.
#[test]
fn in_process_evaluation_commands_the_robot_exactly_as_the_agent_programs_do_in_lockstep() {
    same_commands(1000, 2, System::NoZt);
}

/// FALCON in lockstep: the coordinator paces itself on the simulator's clock and the agents wait for each
/// step's z_t, so z_t lands on the same steps as in-process and the runs command the robot identically.
#[test]
fn with_its_coordinator_falcon_commands_the_robot_exactly_as_in_process() {
    same_commands(1000, 1, System::Falcon);
}

/// A centralized baseline in lockstep: its two sides tick on two threads in either order, and the joint plan
/// (made from the tick before the asking side's) is the one the in-process loop makes.
#[test]
fn a_centralized_baseline_commands_the_robot_exactly_as_in_process() {
    same_commands(1000, 1, System::Act);
}

fn same_commands(seed: u64, episodes: usize, system: System) {
    let remote = distributed(seed, episodes, system);
    assert_eq!(remote[0].first_step, 0);
    for (i, episode) in remote.iter().enumerate() {
        let seed = seed + i as u64;
        let (local_stages, local) = in_process(seed, episode.first_step, system);
        eprintln!(
            "seed {seed} from step {}: in-process {local}\nseed {seed}: lockstep   {}",
            episode.first_step, episode.commands
        );
        assert!(local.base.count > 0 && local.arm_joints.count > 0, "nothing commanded: {local}");
        assert_eq!(outcome(&local_stages), outcome(&episode.stages), "seed {seed}: stage results differ");
        assert_eq!(local.base, episode.commands.base, "seed {seed}: base/cmd streams differ");
        assert_eq!(local.arm_target, episode.commands.arm_target, "seed {seed}: arm/target streams differ");
        assert_eq!(local.arm_joints, episode.commands.arm_joints, "seed {seed}: arm/joint_cmd streams differ");
    }
}
