//! `falcon eval --train-into DIR`: what the shipped models lack (the models budget keeps several methods out of
//! git), trained before the experiment runs, so the full tables come from one command on a clean clone.
//!
//! For each method with no checkpoint under `--models`, its training command ([`Method::train_command`]: the
//! shipped FALCON run's episodes, step budget and seed) runs into `DIR/<method>/<task>`, after the
//! demonstration sets it names are collected with the commands in [`RECIPES_FILE`]. Every step resumes: a set
//! is collected into `<set>.partial` and renamed when whole; an interrupted training run continues with
//! `--resume`; a finished one is marked by [`TRAINED_FILE`] (its command and training time) and skipped.
//! A method whose directory was trained (or started) with other commands than it needs now, e.g. after the
//! FALCON run it is compared with was retrained on other demonstrations, is set aside as
//! `<dir>.superseded[-N]` and trained again: it is never resumed or scored on the wrong episodes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use falcon_eval::experiment::method::{flag_values, same_training, with_out};
use falcon_eval::experiment::{Method, MethodCheckpoints};
use serde::{Deserialize, Serialize};

/// Where the demonstration sets' collect commands live, relative to the repository root.
pub const RECIPES_FILE: &str = "config/demos.json";
/// Written into a method's directory when its training command has finished.
pub const TRAINED_FILE: &str = "trained.json";
/// Written into a method's directory when its training starts: the commands it runs.
pub const STARTED_FILE: &str = "started.json";

/// The collect command of each demonstration set, by the directory it writes.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipes {
    #[serde(default)]
    pub about: String,
    pub collect: BTreeMap<String, String>,
}

impl Recipes {
    pub fn load(path: &Path) -> anyhow::Result<Recipes> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        Recipes::parse(&text).with_context(|| format!("{} refused", path.display()))
    }

    /// Every recipe must be a `falcon collect` command writing the directory it is filed under.
    pub fn parse(text: &str) -> anyhow::Result<Recipes> {
        let recipes: Recipes = serde_json::from_str(text)?;
        for (dir, command) in &recipes.collect {
            anyhow::ensure!(
                command.split_whitespace().take(2).eq(["falcon", "collect"]),
                "`collect.{dir}`: `{command}` is not a `falcon collect` command"
            );
            let out = flag_values(command, "--out");
            anyhow::ensure!(out == [dir.as_str()], "`collect.{dir}`: the command writes --out {}", out.join(" "));
            episodes_of(command).with_context(|| format!("`collect.{dir}`"))?;
        }
        Ok(recipes)
    }

    fn command(&self, dir: &str) -> anyhow::Result<&str> {
        self.collect.get(dir).map(String::as_str).with_context(|| {
            format!("no recipe collects the demonstrations `{dir}` (known: {})", self.known().join(", "))
        })
    }

    fn known(&self) -> Vec<&str> {
        self.collect.keys().map(String::as_str).collect()
    }
}

/// The episodes a collect command records (`--episodes`, 50 by default as `falcon collect`).
fn episodes_of(command: &str) -> anyhow::Result<usize> {
    match flag_values(command, "--episodes").first() {
        None => Ok(50),
        Some(n) => n.parse().with_context(|| format!("--episodes {n} is not a count")),
    }
}

/// One training command the experiment needs, and what it needs first.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainStep {
    pub method: Method,
    pub dir: PathBuf,
    /// One or more `falcon` command lines (the decoupled pair trains each side on its own).
    pub commands: Vec<String>,
    /// The demonstration sets the commands read, in order.
    pub data: Vec<String>,
    /// Why the method's directory must be set aside first (it was trained or started with other commands).
    pub stale: Option<String>,
    /// Why the method's checkpoints under the models directory do not answer the experiment (they record other
    /// training commands than it needs): the experiment then scores the ones trained into `dir` instead.
    pub replaces_shipped: Option<String>,
}

/// Why the checkpoints of `method` under `models` do not answer the experiment on `task`: they record other
/// training commands than [`Method::train_command`] derives now, e.g. the FALCON run they are compared with was
/// retrained with another step budget. `None` when they match, or when the method has no checkpoints there.
pub fn shipped_stale(method: Method, models: &Path, task: &str) -> Option<String> {
    if method == Method::Expert || MethodCheckpoints::resolve(method, models, task).is_err() {
        return None;
    }
    let dir = method.dir(models, task);
    let needed = commands_of(&method.train_command(models, task, &dir));
    let recorded = match method.recorded_training(&dir) {
        Ok(recorded) => recorded,
        Err(e) => return Some(format!("{}: {e:#}", dir.display())),
    };
    let same = recorded.len() == needed.len() && recorded.iter().zip(&needed).all(|(r, n)| same_training(r, n));
    (!same).then(|| {
        format!(
            "{} was trained with `{}`, the experiment needs `{}`",
            dir.display(),
            recorded.join("; "),
            needed.join("; ")
        )
    })
}

/// A `;`-separated command list, each trimmed.
fn commands_of(line: &str) -> Vec<String> {
    line.split(';').map(|c| c.trim().to_string()).collect()
}

/// The commands a method's directory records it was trained (or started) with, if it records any.
fn recorded_commands(dir: &Path) -> Option<(&'static str, Vec<String>)> {
    #[derive(Deserialize)]
    struct Commands {
        commands: Vec<String>,
    }
    [TRAINED_FILE, STARTED_FILE].into_iter().find_map(|file| {
        let text = std::fs::read_to_string(dir.join(file)).ok()?;
        serde_json::from_str::<Commands>(&text).ok().map(|c| (file, c.commands))
    })
}

/// The training `methods` need for `task`: those without checkpoints under `models`, or whose checkpoints there
/// were trained with other commands than the experiment needs ([`shipped_stale`]), and not yet trained into
/// `into`, in the given order.
pub fn plan(methods: &[Method], models: &Path, into: &Path, task: &str) -> Vec<TrainStep> {
    let mut steps = Vec::new();
    for &method in methods {
        if method == Method::Expert {
            continue;
        }
        let replaces_shipped = shipped_stale(method, models, task);
        if replaces_shipped.is_none() && MethodCheckpoints::resolve(method, models, task).is_ok() {
            continue; // shipped and current
        }
        let dir = method.dir(into, task);
        let commands = commands_of(&method.train_command(models, task, &dir));
        let stale = match recorded_commands(&dir) {
            Some((file, recorded)) if recorded != commands => Some(format!(
                "{} records `{}`, the experiment needs `{}`",
                dir.join(file).display(),
                recorded.join("; "),
                commands.join("; ")
            )),
            Some((TRAINED_FILE, _)) => continue,
            // An unreadable mark of an older run: finished, with commands unknown.
            _ if dir.join(TRAINED_FILE).is_file() => continue,
            _ => None,
        };
        let mut data: Vec<String> = Vec::new();
        for command in &commands {
            for flag in ["--data", "--arm-only-data"] {
                for d in flag_values(command, flag) {
                    if !data.iter().any(|x| x == d) {
                        data.push(d.to_string());
                    }
                }
            }
        }
        steps.push(TrainStep { method, dir, commands, data, stale, replaces_shipped });
    }
    steps
}

/// Runs `falcon` subcommands with the binary at `falcon` (this program).
pub struct Runner {
    pub falcon: PathBuf,
    pub recipes: Recipes,
}

/// What `trained.json` records.
#[derive(Debug, Serialize, Deserialize)]
pub struct TrainedRecord {
    pub method: String,
    pub task: String,
    pub commands: Vec<String>,
    /// Wall time of this invocation's training (a resumed run counts only its own part).
    pub train_s: f64,
}

impl Runner {
    /// Collects what `step` reads, trains it and marks it trained.
    pub fn train(&self, step: &TrainStep, task: &str) -> anyhow::Result<()> {
        for set in &step.data {
            self.collect(set)?;
        }
        if let Some(why) = &step.replaces_shipped {
            eprintln!("{why}: training it into {}", step.dir.display());
        }
        if let Some(why) = &step.stale {
            let aside = set_aside(&step.dir)?;
            eprintln!("{why}: moved it to {} and training again", aside.display());
        }
        std::fs::create_dir_all(&step.dir).with_context(|| format!("cannot create {}", step.dir.display()))?;
        let started_file = step.dir.join(STARTED_FILE);
        std::fs::write(&started_file, serde_json::json!({ "commands": step.commands }).to_string() + "\n")
            .with_context(|| format!("cannot write {}", started_file.display()))?;
        let started = Instant::now();
        for command in &step.commands {
            // A run interrupted earlier left its directory: continue it instead of starting over.
            let out = flag_values(command, "--out");
            let resume = out.first().is_some_and(|o| Path::new(o).exists());
            let mut line = command.clone();
            if resume {
                line.push_str(" --resume");
            }
            eprintln!("training `{}` for {task}: {line}", step.method.name());
            self.run(&line)?;
        }
        let record = TrainedRecord {
            method: step.method.name().to_string(),
            task: task.to_string(),
            commands: step.commands.clone(),
            train_s: started.elapsed().as_secs_f64(),
        };
        let path = step.dir.join(TRAINED_FILE);
        std::fs::write(&path, serde_json::to_string_pretty(&record)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    }

    /// Collects the demonstration set `dir` unless it is there whole; an interrupted collection (its
    /// `.partial` directory) starts over.
    pub fn collect(&self, dir: &str) -> anyhow::Result<()> {
        let command = self.recipes.command(dir)?;
        let expected = episodes_of(command)?;
        let path = Path::new(dir);
        if path.exists() {
            let found = episode_files(path)?;
            anyhow::ensure!(
                found == expected,
                "{dir} holds {found} episodes where its recipe records {expected}: remove it to collect it again \
                 with `{command}`"
            );
            return Ok(());
        }
        let partial = PathBuf::from(format!("{dir}.partial"));
        if partial.exists() {
            std::fs::remove_dir_all(&partial).with_context(|| format!("cannot remove {}", partial.display()))?;
        }
        let line = with_out(command, &partial);
        eprintln!("collecting {dir}: {command}");
        self.run(&line)?;
        let found = episode_files(&partial)?;
        anyhow::ensure!(found == expected, "`{command}` recorded {found} of {expected} episodes");
        std::fs::rename(&partial, path).with_context(|| format!("cannot rename {} to {dir}", partial.display()))
    }

    fn run(&self, line: &str) -> anyhow::Result<()> {
        let mut words = line.split_whitespace();
        anyhow::ensure!(words.next() == Some("falcon"), "`{line}` is not a falcon command");
        let status = std::process::Command::new(&self.falcon)
            .args(words)
            .status()
            .with_context(|| format!("cannot start {}", self.falcon.display()))?;
        anyhow::ensure!(status.success(), "`{line}` failed ({status})");
        Ok(())
    }
}

/// Renames `dir` to the first free `<dir>.superseded`, `<dir>.superseded-2`, ...; returns the new name.
fn set_aside(dir: &Path) -> anyhow::Result<PathBuf> {
    let name = |n: usize| {
        let suffix = if n == 1 { ".superseded".to_string() } else { format!(".superseded-{n}") };
        PathBuf::from(format!("{}{suffix}", dir.display()))
    };
    let aside = (1..).map(name).find(|p| !p.exists()).expect("a free name");
    std::fs::rename(dir, &aside).with_context(|| format!("cannot move {} to {}", dir.display(), aside.display()))?;
    Ok(aside)
}

/// How many episode files (`*.mcap`) a demonstration directory holds.
fn episode_files(dir: &Path) -> anyhow::Result<usize> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    let mut n = 0;
    for entry in entries {
        let path = entry?.path();
        n += usize::from(path.extension().is_some_and(|e| e == "mcap"));
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../models");

    /// A models directory holding the shipped FALCON run of `task` (its metadata: planning reads no weights) and,
    /// for each `(method, commands)`, that method's checkpoints recording `commands` (`;` between the sides).
    fn models_with(task: &str, shipped: &[(Method, &str)]) -> tempfile::TempDir {
        use falcon_policy::checkpoint::{CheckpointMeta, META_FILE};
        let root = tempfile::tempdir().unwrap();
        let falcon = Path::new(SHIPPED).join(task);
        let copy_meta = |to: &Path, side: &str, command: Option<&str>| {
            std::fs::create_dir_all(to.join(side)).unwrap();
            let mut meta = CheckpointMeta::read(&falcon.join(side)).unwrap();
            if let Some(c) = command {
                meta.training.command = c.to_string();
            }
            std::fs::write(to.join(side).join(META_FILE), serde_json::to_string(&meta).unwrap()).unwrap();
        };
        let copy_coordinator = |to: &Path| {
            let file = falcon_coordinator::model::checkpoint::META_FILE;
            std::fs::create_dir_all(to.join("coordinator")).unwrap();
            std::fs::copy(falcon.join("coordinator").join(file), to.join("coordinator").join(file)).unwrap();
        };
        let into = Method::Falcon.dir(root.path(), task);
        copy_meta(&into, "arm", None);
        copy_meta(&into, "base", None);
        copy_coordinator(&into);
        for (method, commands) in shipped {
            let dir = method.dir(root.path(), task);
            let commands = commands_of(commands);
            match method {
                Method::NoZt => {
                    copy_meta(&dir, "arm", Some(&commands[0]));
                    copy_meta(&dir, "base", Some(&commands[1]));
                }
                _ => {
                    copy_meta(&dir, "arm", Some(&commands[0]));
                    copy_meta(&dir, "base", Some(&commands[0]));
                    copy_coordinator(&dir);
                }
            }
        }
        root
    }

    /// The shipped FALCON run's training command for `task`.
    fn falcon_command(task: &str) -> String {
        Method::Falcon.recorded_training(&Path::new(SHIPPED).join(task)).unwrap().remove(0)
    }

    #[test]
    fn the_committed_recipes_collect_every_set_a_missing_method_trains_on() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let recipes = Recipes::load(&root.join(RECIPES_FILE)).unwrap();
        let into = Path::new("runs/models");
        for task in ["t1", "t2"] {
            // Beside the shipped FALCON run alone, every other method is to train.
            let models = models_with(task, &[]);
            let steps = plan(&Method::ALL, models.path(), into, task);
            let methods: Vec<Method> = steps.iter().map(|s| s.method).collect();
            let expected: Vec<Method> =
                Method::ALL.into_iter().filter(|m| !matches!(m, Method::Falcon | Method::Expert)).collect();
            assert_eq!(methods, expected, "{task}");
            for step in steps {
                for set in &step.data {
                    recipes.command(set).unwrap();
                }
            }
        }
    }

    #[test]
    fn the_baselines_get_the_falcon_run_budget_and_the_pair_its_episodes() {
        let into = Path::new("runs/models");
        let models = models_with("t2", &[]);
        let steps = plan(&[Method::Cdp, Method::NoZt], models.path(), into, "t2");
        let cdp = &steps[0];
        assert_eq!(cdp.dir, into.join("cdp/t2"));
        let falcon = falcon_command("t2");
        let budget = |flag: &str| flag_values(&falcon, flag).first().map(|v| format!("{flag} {v}")).unwrap();
        let (steps_flag, seed_flag) = (budget("--steps"), budget("--seed"));
        assert_eq!(
            cdp.commands,
            [format!(
                "falcon train-cdp --data demos/t2-64 demos/t2-64-dart --out runs/models/cdp/t2 --model {} \
                 {steps_flag} {seed_flag}",
                falcon_eval::experiment::method::CDP_MODEL
            )]
        );
        assert_eq!(cdp.data, ["demos/t2-64", "demos/t2-64-dart"]);
        assert_eq!(cdp.replaces_shipped, None);
        // The decoupled pair without z_t: each side alone, on FALCON's episodes with its budget.
        assert_eq!(
            steps[1].commands,
            [
                format!("falcon train-policy --side arm --data demos/t2-64 demos/t2-64-dart --out runs/models/no-zt/t2/arm {steps_flag} {seed_flag}"),
                format!("falcon train-policy --side base --data demos/t2-64 demos/t2-64-dart --out runs/models/no-zt/t2/base {steps_flag} {seed_flag}"),
            ]
        );
        // Task 1's ablations add FALCON's arm-only set; so does the pair's arm, with FALCON's arm crop.
        let models = models_with("t1", &[]);
        let t1 = plan(&[Method::FalconNoCl, Method::NoZt], models.path(), into, "t1");
        assert!(t1[0].commands[0].ends_with("--no-contrastive"), "{:?}", t1[0].commands);
        assert_eq!(t1[0].data.last().map(String::as_str), Some("demos/t1-64-p0-armdart"));
        let (arm, base) = (&t1[1].commands[0], &t1[1].commands[1]);
        assert!(arm.contains("demos/t1-64-p0-armdart") && arm.ends_with("--crop 56"), "{arm}");
        assert!(!base.contains("demos/t1-64-p0-armdart") && !base.contains("--crop"), "{base}");
    }

    #[test]
    fn a_shipped_method_is_retrained_only_when_it_records_other_commands_than_needed() {
        let into = Path::new("runs/models");
        let falcon = falcon_command("t2");
        // The same training written another way (flags reordered, another --out and program path): current.
        let same = format!("./falcon-bin {} --no-contrastive", with_out(&falcon, Path::new("elsewhere"))).replacen(
            "./falcon-bin falcon",
            "./falcon-bin",
            1,
        );
        let reordered = {
            let (head, tail) = same.split_at(same.find(" --seed").unwrap());
            format!("{head} --no-contrastive {}", tail.replace(" --no-contrastive", ""))
        };
        let models = models_with("t2", &[(Method::FalconNoCl, &reordered)]);
        assert_eq!(shipped_stale(Method::FalconNoCl, models.path(), "t2"), None, "{reordered}");
        assert!(plan(&[Method::FalconNoCl], models.path(), into, "t2").is_empty());
        // Trained with another budget: trained again into `into`, saying why.
        let steps = flag_values(&falcon, "--steps")[0];
        let other = format!("{falcon} --no-contrastive").replace(&format!("--steps {steps}"), "--steps 17");
        let models = models_with("t2", &[(Method::FalconNoCl, &other)]);
        let plan = plan(&[Method::FalconNoCl], models.path(), into, "t2");
        assert_eq!(plan.len(), 1);
        assert_eq!(plan[0].dir, into.join("falcon-no-cl/t2"));
        assert!(plan[0].commands[0].contains(&format!("--steps {steps}")), "{:?}", plan[0].commands);
        let why = plan[0].replaces_shipped.clone().expect("stale");
        assert!(why.contains("--steps 17") && why.contains("falcon-no-cl/t2 was trained with"), "{why}");
        // A pair whose base side was trained on other episodes is stale too.
        let pair = plan_commands(Method::NoZt, "t2");
        let models = models_with("t2", &[(Method::NoZt, &pair.join("; "))]);
        assert_eq!(shipped_stale(Method::NoZt, models.path(), "t2"), None);
        let models = models_with("t2", &[(Method::NoZt, &format!("{}; {} demos/extra", pair[0], pair[1]))]);
        assert!(shipped_stale(Method::NoZt, models.path(), "t2").unwrap().contains("demos/extra"));
    }

    /// The shipped checkpoints trained with other commands than the experiment derives from the shipped FALCON
    /// runs, as models/README.md lists them: retraining one (or FALCON) changes this list and the README.
    const KNOWN_STALE: [(&str, Method); 3] = [("t1", Method::NoZt), ("t2", Method::Act), ("t2", Method::NoZt)];

    #[test]
    fn the_shipped_checkpoints_stale_against_the_shipped_falcon_runs_are_the_known_ones() {
        let models = Path::new(SHIPPED);
        let mut stale = Vec::new();
        for task in ["t1", "t2"] {
            for method in Method::ALL {
                if let Some(why) = shipped_stale(method, models, task) {
                    stale.push(((task, method), why));
                }
            }
        }
        let found: Vec<(&str, Method)> = stale.iter().map(|(k, _)| *k).collect();
        assert_eq!(found, KNOWN_STALE, "{stale:#?}");
    }

    /// The commands `method` trains with beside the shipped FALCON run of `task`.
    fn plan_commands(method: Method, task: &str) -> Vec<String> {
        let models = models_with(task, &[]);
        plan(&[method], models.path(), Path::new("x"), task).remove(0).commands
    }

    #[test]
    fn a_finished_method_is_skipped_by_its_mark() {
        let into = tempfile::tempdir().unwrap();
        let models = models_with("t2", &[]);
        let dir = Method::Cdp.dir(into.path(), "t2");
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(plan(&[Method::Cdp], models.path(), into.path(), "t2").len(), 1, "no mark: still to train");
        std::fs::write(dir.join(TRAINED_FILE), "{}").unwrap();
        assert!(plan(&[Method::Cdp], models.path(), into.path(), "t2").is_empty(), "a mark of an older run");
    }

    #[test]
    fn a_method_trained_or_started_with_other_commands_is_set_aside_and_trained_again() {
        let into = tempfile::tempdir().unwrap();
        let models = models_with("t2", &[]);
        let dir = Method::Cdp.dir(into.path(), "t2");
        std::fs::create_dir_all(&dir).unwrap();
        let needed = plan(&[Method::Cdp], models.path(), into.path(), "t2").remove(0).commands;
        let record = |file: &str, commands: &[String]| {
            std::fs::write(dir.join(file), serde_json::json!({ "commands": commands, "train_s": 1.0 }).to_string())
                .unwrap()
        };
        // Trained with the commands needed: skipped.
        record(TRAINED_FILE, &needed);
        assert!(plan(&[Method::Cdp], models.path(), into.path(), "t2").is_empty());
        // Trained on other demonstrations: trained again, after the old run is set aside.
        let other = vec![needed[0].replace("demos/t2-64-dart", "demos/t2-old-dart")];
        record(TRAINED_FILE, &other);
        let step = plan(&[Method::Cdp], models.path(), into.path(), "t2").remove(0);
        let why = step.stale.clone().expect("stale");
        assert!(why.contains("demos/t2-old-dart") && why.contains(TRAINED_FILE), "{why}");
        // Started with other commands and interrupted: not resumed either.
        std::fs::remove_file(dir.join(TRAINED_FILE)).unwrap();
        record(STARTED_FILE, &other);
        assert!(plan(&[Method::Cdp], models.path(), into.path(), "t2").remove(0).stale.is_some());
        // Started with the commands needed: resumed.
        record(STARTED_FILE, &needed);
        assert_eq!(plan(&[Method::Cdp], models.path(), into.path(), "t2").remove(0).stale, None);
        // Setting aside never overwrites an earlier one.
        assert_eq!(set_aside(&dir).unwrap(), PathBuf::from(format!("{}.superseded", dir.display())));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(set_aside(&dir).unwrap(), PathBuf::from(format!("{}.superseded-2", dir.display())));
        assert!(!dir.exists());
    }

    #[test]
    fn a_bad_recipe_is_refused_naming_its_set() {
        let bad = |collect: &str| Recipes::parse(&format!(r#"{{"collect": {{"demos/a": "{collect}"}}}}"#));
        let err = bad("falcon train --out demos/a").unwrap_err().to_string();
        assert!(err.contains("`collect.demos/a`") && err.contains("not a `falcon collect`"), "{err}");
        let err = bad("falcon collect --task t2 --out demos/b").unwrap_err().to_string();
        assert!(err.contains("writes --out demos/b"), "{err}");
        let err = format!("{:#}", bad("falcon collect --task t2 --episodes many --out demos/a").unwrap_err());
        assert!(err.contains("--episodes many"), "{err}");
        assert!(bad("falcon collect --task t2 --out demos/a").is_ok());
        let recipes = bad("falcon collect --task t2 --out demos/a").unwrap();
        let err = recipes.command("demos/c").unwrap_err().to_string();
        assert!(err.contains("`demos/c`") && err.contains("demos/a"), "{err}");
    }
}
