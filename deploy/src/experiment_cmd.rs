//! `falcon eval`: the paper's experiments from one command (Sec. V-C/D): every method from the same fixed starts
//! in each region through the deployed runtime; stage-wise tables (Table II), task success per region
//! (Fig. 5), markdown, CSV, JSON and PNGs, with the command, git revision and checkpoint hashes. Trials are
//! stored as they end, so an interrupted run picks up where it stopped.

use std::path::{Path, PathBuf};

use crate::train_missing::shipped_stale;
use anyhow::Context;
use clap::Args;
use falcon_common::config::{FalconConfig, SimInference};
use falcon_eval::experiment::{
    self, Execution, Experiment, Method, MethodCheckpoints, Protocol, Provenance, TrialStore,
};
use falcon_sim::task::TaskDef;

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// t1, t2 or a task file.
    #[arg(long)]
    pub task: String,
    /// Methods, comma-separated (columns in this order): cdp, act, latent-tom, no-zt, falcon-no-phase-cl,
    /// falcon-no-cl, falcon, expert. Default: every one with checkpoints under --models (the others are named,
    /// with the command that trains them).
    #[arg(long, value_delimiter = ',')]
    pub method: Vec<String>,
    /// Checkpoints: FALCON in `<models>/<task>`, the others in `<models>/<method>/<task>`.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Start regions, comma-separated (center is in distribution, left and right out of it).
    #[arg(long, value_delimiter = ',', default_value = "center,left,right")]
    pub regions: Vec<String>,
    /// Trials per region and method (the paper: 5).
    #[arg(long, default_value_t = Protocol::paper().trials)]
    pub trials: u64,
    /// Trial k of every region and method starts from seed + k (demonstrations use seeds from 0).
    #[arg(long, default_value_t = Protocol::paper().first_seed)]
    pub seed: u64,
    /// Output directory (default `results/<task>`); its `trials.jsonl` is resumed.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Start over instead of resuming the trials stored in the output directory.
    #[arg(long)]
    pub fresh: bool,
    /// Episodes run in parallel (default: one per core); the tables do not depend on it.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run each trial as the deployed programs: router, simulator, coordinator and both agents (a centralized
    /// method: `falcon agent-centralized`, both sides' roles in one program) as separate processes over Zenoh in
    /// lockstep (one trial at a time; stored apart from in-process trials; no trunk paths). The same seeds give
    /// the in-process results.
    #[arg(long)]
    pub distributed: bool,
    /// Router port on 127.0.0.1 for --distributed.
    #[arg(long, default_value_t = 7461)]
    pub port: u16,
    /// First train every method (of --method, default all) that has no checkpoint under --models, or one trained
    /// with other commands than the experiment derives now (a stale one: it is then scored from DIR), into
    /// `DIR/<method>/<task>` with its training command (the FALCON run's episodes, steps and seed), collecting
    /// the demonstrations it names (config/demos.json) into demos/; then evaluate with checkpoints from
    /// --models, else from DIR. Hours on a CPU; every step resumes where an interrupted run stopped.
    #[arg(long, value_name = "DIR")]
    pub train_into: Option<PathBuf>,
    /// When a policy's chunk lands on the simulated clock: `in-tick` (the tick that asked; no latency) or
    /// `next-tick` (the next policy tick, as on the deployed agents' wall clock). Default: `clock.sim_inference`.
    #[arg(long, value_name = "TIMING")]
    pub sim_inference: Option<String>,
}

pub fn run(args: &EvalArgs, config: &FalconConfig) -> anyhow::Result<()> {
    let task = TaskDef::load(&args.task)?;
    for region in &args.regions {
        task.region(region)?;
    }
    let asked = args.method.iter().map(|m| Method::parse(m)).collect::<anyhow::Result<Vec<_>>>()?;
    let mut roots = vec![args.models.clone()];
    // Methods whose checkpoints under --models record other training commands than the experiment derives.
    let stale: Vec<(Method, String)> =
        Method::ALL.into_iter().filter_map(|m| shipped_stale(m, &args.models, &task.id).map(|why| (m, why))).collect();
    if let Some(into) = &args.train_into {
        let wanted = if asked.is_empty() { Method::ALL.to_vec() } else { asked.clone() };
        train_missing(&wanted, &args.models, into, &task.id)?;
        roots.push(into.clone());
    }
    // With --train-into a stale method is scored from there (just trained with the commands it needs), never from
    // --models; without it, it is scored as it is and the tables name it stale.
    let roots_of = |m: Method| -> &[PathBuf] {
        if args.train_into.is_some() && stale.iter().any(|(s, _)| *s == m) {
            &roots[1..]
        } else {
            &roots[..]
        }
    };
    // Every checkpoint is found and hashed before the first trial, so a missing one stops the run at once; by
    // default every method with checkpoints runs, and the others are named with the command that trains them.
    let methods = if asked.is_empty() {
        let mut found = Vec::new();
        for m in Method::ALL {
            match MethodCheckpoints::resolve_in(m, roots_of(m), &task.id) {
                Ok(ck) => found.push(ck),
                Err(e) => eprintln!("skipping `{}`: {e:#}", m.name()),
            }
        }
        found
    } else {
        asked
            .iter()
            .map(|&m| MethodCheckpoints::resolve_in(m, roots_of(m), &task.id))
            .collect::<anyhow::Result<Vec<_>>>()?
    };
    let stale_checkpoints: Vec<String> = stale
        .iter()
        .filter(|(m, _)| args.train_into.is_none() && methods.iter().any(|ck| ck.method == *m))
        .map(|(_, why)| why.clone())
        .collect();
    for why in &stale_checkpoints {
        eprintln!("warning: {why}; `--train-into DIR` trains it with the commands the experiment needs");
    }
    let protocol = Protocol { regions: args.regions.clone(), trials: args.trials, first_seed: args.seed };
    let execution = if args.distributed { Execution::Distributed } else { Execution::InProcess };
    anyhow::ensure!(
        !(args.distributed && methods.iter().any(|m| m.method == Method::Expert)),
        "--distributed runs the agent programs; the `expert` method has none (run it in-process)"
    );
    let inference = match &args.sim_inference {
        Some(name) => SimInference::parse(name).context("--sim-inference")?,
        None => config.clock.sim_inference,
    };
    // The distributed programs read the timing from the configuration they are given.
    let mut config = config.clone();
    config.clock.sim_inference = inference;
    let config = &config;
    let experiment = Experiment { task, methods, protocol, execution, inference };
    let default_out = match execution {
        Execution::InProcess => experiment.task.id.clone(),
        Execution::Distributed => format!("{}-distributed", experiment.task.id),
    };
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from("results").join(default_out));
    let (store, done) = TrialStore::open(&out.join("trials.jsonl"), args.fresh)?;
    let plan = experiment.trials().len();
    // Distributed trials share one router port and the cores: one at a time.
    let jobs = if args.distributed { 1 } else { falcon_eval::parallel::workers(args.jobs, plan) };
    let bar = falcon_sim::collect::progress_bar(plan as u64, &format!("eval {}", experiment.task.id));
    let resumed = experiment.stored(&done);
    bar.inc(resumed as u64);
    let succeeded = std::sync::atomic::AtomicUsize::new(0);
    let progress = |r: &experiment::TrialRecord| {
        let ok =
            succeeded.fetch_add(usize::from(r.success), std::sync::atomic::Ordering::Relaxed) + usize::from(r.success);
        bar.set_message(format!("{ok} succeeded (new)"));
        bar.inc(1);
    };
    let outcome = match execution {
        Execution::InProcess => experiment::run(&experiment, config, store, done, jobs, progress)?,
        Execution::Distributed => {
            let lockstep = |t: &experiment::Trial| -> anyhow::Result<experiment::TrialRecord> {
                let ck = experiment.checkpoints(t.method);
                let run = crate::demo::LockstepRun {
                    region: t.region.clone(),
                    seed: t.seed,
                    episodes: 1,
                    image_size: ck.image_size,
                    port: args.port,
                };
                let reports = crate::demo::run_lockstep(&ck.dir, &experiment.task, &run, config)?;
                let report = reports.first().context("the simulator reported no episode")?;
                Ok(experiment.record(t, report, Vec::new()))
            };
            experiment::run_with(&experiment, store, done, jobs, lockstep, progress)?
        }
    };
    bar.finish_and_clear();
    let provenance = Provenance {
        command: crate::cli::recorded_command(std::env::args()),
        git_revision: experiment::git_revision(&out),
        checkpoints: experiment.methods.iter().map(|m| (m.method.name().to_string(), m.hashes.clone())).collect(),
        wall_s: outcome.wall_s,
        trials_run: outcome.ran,
        machine: crate::machine::describe(),
        stale_checkpoints,
        inference: inference.name().to_string(),
    };
    let results = experiment.results(&outcome.records);
    println!("{} stage-wise success (%), {} trials per region:", experiment.task.id.to_uppercase(), args.trials);
    print!("{}", results.stage_table());
    println!();
    print!("{}", results.success_table());
    let written = experiment::write_outputs(&out, &experiment, &outcome, &provenance)?;
    println!();
    println!(
        "{} trials run in {:.0} s ({} resumed from {}), {jobs} at a time",
        outcome.ran,
        outcome.wall_s,
        plan - outcome.ran,
        out.join("trials.jsonl").display()
    );
    for path in written {
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Trains what `methods` lack under `models` into `into` (see [`crate::train_missing`]), saying first what
/// that is.
fn train_missing(methods: &[Method], models: &Path, into: &Path, task: &str) -> anyhow::Result<()> {
    use crate::train_missing::{plan, Recipes, Runner, RECIPES_FILE};
    let steps = plan(methods, models, into, task);
    if steps.is_empty() {
        return Ok(());
    }
    let names: Vec<&str> = steps.iter().map(|s| s.method.name()).collect();
    eprintln!("{task}: training {} into {} before the experiment", names.join(", "), into.display());
    let runner = Runner {
        falcon: std::env::current_exe().context("cannot find this program's path")?,
        recipes: Recipes::load(Path::new(RECIPES_FILE))?,
    };
    for step in &steps {
        // DIR must not reach the --models checkpoints (e.g. through a link): training there would overwrite them.
        let shipped = step.method.dir(models, task);
        let same = |a: &Path, b: &Path| matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b);
        anyhow::ensure!(
            !same(&step.dir, &shipped),
            "{} is {} of --models: --train-into would train over the checkpoints it replaces",
            step.dir.display(),
            shipped.display()
        );
        runner.train(step, task)?;
    }
    Ok(())
}
