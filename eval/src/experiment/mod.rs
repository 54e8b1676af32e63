//! The paper's experiments on the simulator (Sec. V-C/D, Table II, Fig. 5): every method from the same fixed
//! starts in each region, through the deployed runtime ([`crate::run_episode`]), stage by stage. Trials are
//! stored as they finish ([`store`]), so an interrupted run resumes, and the same seeds give the same tables.

pub mod method;
pub mod plots;
pub mod report;
pub mod store;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use falcon_agent::diffusion::DiffusionPolicy;
use falcon_agent_arm::ArmSide;
use falcon_agent_base::BaseSide;
use falcon_common::config::{FalconConfig, SimInference};
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;

pub use method::{Method, MethodCheckpoints};
pub use report::{Provenance, Results};
pub use store::{TrialRecord, TrialStore};

use crate::episode::{run_episode, SideBy};
use falcon_sim::episode::EpisodeReport;

/// Trials per region and where their seeds start: trial k of every region and method uses seed `first_seed + k`,
/// so the methods meet the same starts.
#[derive(Debug, Clone, PartialEq)]
pub struct Protocol {
    pub regions: Vec<String>,
    pub trials: u64,
    pub first_seed: u64,
}

impl Protocol {
    /// The paper's: 5 trials from each of center (in distribution), left and right (out of distribution).
    pub fn paper() -> Self {
        Self { regions: vec!["center".into(), "left".into(), "right".into()], trials: 5, first_seed: 3000 }
    }
}

/// One planned episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub method: Method,
    pub region: String,
    pub index: u64,
    pub seed: u64,
}

/// How the trials run: in this process (the runtime's `SideControl` of each side on the simulator's clock) or
/// as the deployed programs, separate processes over Zenoh in lockstep. The same seeds command the robot
/// identically either way (tests/tests/eval_lockstep.rs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Execution {
    InProcess,
    Distributed,
}

impl Execution {
    pub fn name(self) -> &'static str {
        match self {
            Execution::InProcess => "in-process",
            Execution::Distributed => "distributed",
        }
    }
}

/// What to run: a task, its methods' checkpoints and the protocol.
pub struct Experiment {
    pub task: TaskDef,
    pub methods: Vec<MethodCheckpoints>,
    pub protocol: Protocol,
    pub execution: Execution,
    /// When a policy's chunk lands on the simulated clock (`clock.sim_inference`): in the tick that asked, or
    /// in the next one as on the deployed agents' wall clock. A stored trial counts only for its own.
    pub inference: SimInference,
}

impl Experiment {
    /// Every trial, method by method, region by region.
    pub fn trials(&self) -> Vec<Trial> {
        let mut out = Vec::new();
        for m in &self.methods {
            for region in &self.protocol.regions {
                for k in 0..self.protocol.trials {
                    out.push(Trial {
                        method: m.method,
                        region: region.clone(),
                        index: k,
                        seed: self.protocol.first_seed + k,
                    });
                }
            }
        }
        out
    }

    pub fn checkpoints(&self, method: Method) -> &MethodCheckpoints {
        self.methods.iter().find(|m| m.method == method).expect("every trial's method is in the experiment")
    }

    /// Whether `record` is this trial's outcome with the method's current checkpoints.
    fn is_outcome_of(&self, record: &TrialRecord, trial: &Trial) -> bool {
        record.task == self.task.id
            && record.method == trial.method.name()
            && record.region == trial.region
            && record.seed == trial.seed
            && record.checkpoints == self.checkpoints(trial.method).fingerprint()
            && record.execution == self.execution.name()
            && record.inference == self.inference.name()
    }

    /// How many of the plan's trials `done` already holds.
    pub fn stored(&self, done: &[TrialRecord]) -> usize {
        self.trials().iter().filter(|t| done.iter().any(|r| self.is_outcome_of(r, t))).count()
    }

    /// Runs one trial through the deployed runtime.
    pub fn run_trial(&self, trial: &Trial, config: &FalconConfig) -> anyhow::Result<TrialRecord> {
        anyhow::ensure!(self.execution == Execution::InProcess, "run_trial runs trials in this process");
        let ck = self.checkpoints(trial.method);
        let mut config = config.clone();
        config.clock.sim_inference = self.inference;
        let config = &config;
        let spec = EpisodeSpec { task: self.task.clone(), region: trial.region.clone(), seed: trial.seed };
        let run = match trial.method {
            Method::Expert => run_episode(&spec, config, ck.image_size, SideBy::Expert, SideBy::Expert, None)?,
            Method::Cdp | Method::Act => {
                let dir = ck.centralized.as_ref().expect("a centralized method has its checkpoint");
                let joint = falcon_agent::centralized_cli::load_joint(dir)?;
                let (arm, base) = falcon_agent::centralized::split::<ArmSide, BaseSide>(joint)?;
                run_episode(
                    &spec,
                    config,
                    ck.image_size,
                    SideBy::Policy(Box::new(base)),
                    SideBy::Policy(Box::new(arm)),
                    None,
                )?
            }
            _ => {
                let path = |p: &Option<PathBuf>| p.clone().expect("a policy method has both sides' checkpoints");
                let base = SideBy::Policy(Box::new(DiffusionPolicy::<BaseSide>::load(&path(&ck.base))?));
                let arm = SideBy::Policy(Box::new(DiffusionPolicy::<ArmSide>::load(&path(&ck.arm))?));
                let coordinator = ck
                    .coordinator
                    .as_ref()
                    .map(|dir| falcon_coordinator::cli::load_encoder(Some(dir.clone()), &self.task))
                    .transpose()?;
                run_episode(&spec, config, ck.image_size, base, arm, coordinator)?
            }
        };
        // The trajectory is sampled on the policy ticks.
        let every = (config.rates.policy_hz / store::PATH_HZ as f64).round().max(1.0) as usize;
        let path = run.trajectory.iter().step_by(every).map(|s| [s.base[0], s.base[1]]).collect();
        Ok(self.record(trial, &run.report, path))
    }

    /// The record of `trial` from its episode's report and the trunk path seen (at [`store::PATH_HZ`]).
    pub fn record(&self, trial: &Trial, report: &EpisodeReport, path: Vec<[f32; 2]>) -> TrialRecord {
        let ck = self.checkpoints(trial.method);
        TrialRecord {
            task: self.task.id.clone(),
            method: trial.method.name().into(),
            checkpoints: ck.fingerprint(),
            region: trial.region.clone(),
            trial: trial.index,
            seed: trial.seed,
            success: report.success,
            reason: report.reason.clone(),
            stages: report.stages.clone(),
            duration_s: report.duration_s,
            path,
            execution: self.execution.name().into(),
            inference: self.inference.name().into(),
        }
    }

    /// The stage names, in task order.
    pub fn stages(&self) -> Vec<String> {
        self.task.stages().iter().map(|s| s.name().to_string()).collect()
    }

    /// The tables of `records` (the stored trials of this experiment's plan).
    pub fn results(&self, records: &[TrialRecord]) -> Results {
        let methods =
            self.methods.iter().map(|m| (m.method.name().to_string(), m.method.label().to_string())).collect();
        Results::new(&self.task.id, methods, self.protocol.regions.clone(), self.stages(), records)
    }
}

/// What a run of the experiment did.
pub struct Outcome {
    /// This plan's trials, in plan order (resumed and new).
    pub records: Vec<TrialRecord>,
    /// Trials this invocation ran.
    pub ran: usize,
    pub wall_s: f64,
}

/// Runs every trial of `experiment` not yet in `store` (`done`: its stored trials), `jobs` at a time, storing
/// each as it finishes; `progress` sees each new record.
pub fn run(
    experiment: &Experiment,
    config: &FalconConfig,
    store: TrialStore,
    done: Vec<TrialRecord>,
    jobs: usize,
    progress: impl Fn(&TrialRecord) + Sync,
) -> anyhow::Result<Outcome> {
    run_with(experiment, store, done, jobs, |t| experiment.run_trial(t, config), progress)
}

/// [`run`] with the trial runner given (tests drive the bookkeeping with their own).
pub fn run_with(
    experiment: &Experiment,
    store: TrialStore,
    done: Vec<TrialRecord>,
    jobs: usize,
    run_trial: impl Fn(&Trial) -> anyhow::Result<TrialRecord> + Sync,
    progress: impl Fn(&TrialRecord) + Sync,
) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let plan = experiment.trials();
    let stored = |t: &Trial| done.iter().find(|r| experiment.is_outcome_of(r, t)).cloned();
    let todo: Vec<&Trial> = plan.iter().filter(|t| stored(t).is_none()).collect();
    let store = std::sync::Mutex::new(store);
    let new = crate::parallel::run_indexed(
        todo.len(),
        jobs,
        |i| {
            let t = todo[i];
            let record = run_trial(t)
                .with_context(|| format!("{} {} trial {} (seed {})", t.method.name(), t.region, t.index, t.seed))?;
            store.lock().expect("store lock").append(&record)?;
            Ok(record)
        },
        progress,
    )?;
    let records = plan
        .iter()
        .map(|t| stored(t).or_else(|| new.iter().find(|r| experiment.is_outcome_of(r, t)).cloned()))
        .collect::<Option<Vec<_>>>()
        .context("a planned trial has no record")?;
    Ok(Outcome { records, ran: new.len(), wall_s: started.elapsed().as_secs_f64() })
}

/// Writes `results.md`, `results.csv`, `results.json`, `success.png` and one `paths-<method>.png` per method into
/// `out`, and returns the paths written.
pub fn write_outputs(
    out: &Path,
    experiment: &Experiment,
    outcome: &Outcome,
    provenance: &Provenance,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let results = experiment.results(&outcome.records);
    let mut written = Vec::new();
    let mut write = |name: &str, text: String| -> anyhow::Result<()> {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
        Ok(())
    };
    write("results.md", results.markdown(provenance))?;
    write("results.csv", results.csv())?;
    write("results.json", results.json(provenance)?)?;
    let bars = out.join("success.png");
    plots::success_bars(&bars, &results)?;
    written.push(bars);
    for m in &experiment.methods {
        let trials: Vec<&TrialRecord> = outcome.records.iter().filter(|r| r.method == m.method.name()).collect();
        let path = out.join(format!("paths-{}.png", m.method.name()));
        let title = format!("{} {}: trunk paths (green: success)", experiment.task.id.to_uppercase(), m.method.label());
        plots::trajectories(&path, &title, &trials)?;
        written.push(path);
    }
    Ok(written)
}

/// `git rev-parse HEAD` of the working directory, `+dirty` when it has uncommitted changes outside `outputs`
/// (the run's own output directory: committed results rewritten by a rerun do not make the code dirty);
/// `unknown` outside a git checkout.
pub fn git_revision(outputs: &Path) -> String {
    revision_of(Path::new("."), outputs)
}

fn revision_of(checkout: &Path, outputs: &Path) -> String {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .current_dir(checkout)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match git(&["rev-parse", "HEAD"]) {
        Some(rev) => {
            let outputs = std::path::absolute(checkout.join(outputs)).unwrap_or_else(|_| outputs.to_path_buf());
            let exclude = format!(":(exclude){}", outputs.display());
            let status = git(&["status", "--porcelain", "--untracked-files=no", "--", ":/", &exclude])
                // git refuses an exclude outside the work tree: then nothing is to be left out.
                .or_else(|| git(&["status", "--porcelain", "--untracked-files=no"]));
            let dirty = status.is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{rev}+dirty")
            } else {
                rev
            }
        }
        None => "unknown".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_revision_is_dirty_for_changed_code_not_for_rewritten_results() {
        let repo = std::env::temp_dir().join(format!("falcon-revision-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&repo);
        std::fs::create_dir_all(repo.join("results/t2")).unwrap();
        std::fs::write(repo.join("code.rs"), "fn main() {}\n").unwrap();
        std::fs::write(repo.join("results/t2/results.md"), "old\n").unwrap();
        let git = |args: &[&str]| {
            let out = std::process::Command::new("git").current_dir(&repo).args(args).output();
            out.is_ok_and(|o| o.status.success())
        };
        let committed = git(&["init", "-q"])
            && git(&["add", "."])
            && git(&["-c", "user.name=t", "-c", "user.email=t@example.invalid", "commit", "-q", "-m", "init"]);
        if !committed {
            assert!(std::env::var("CI").is_err(), "git is needed for this test and did not run");
            eprintln!("SKIPPED: git did not run here");
            return;
        }
        let outputs = Path::new("results/t2");
        let clean = revision_of(&repo, outputs);
        assert_eq!(clean.len(), 40, "{clean}");
        std::fs::write(repo.join("results/t2/results.md"), "new\n").unwrap();
        assert_eq!(revision_of(&repo, outputs), clean, "rewritten outputs are not dirty code");
        assert_eq!(revision_of(&repo, Path::new("elsewhere")), format!("{clean}+dirty"));
        std::fs::write(repo.join("code.rs"), "fn main() { changed() }\n").unwrap();
        assert_eq!(revision_of(&repo, outputs), format!("{clean}+dirty"));
        std::fs::remove_dir_all(&repo).unwrap();
    }
}
