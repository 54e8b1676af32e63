//! The methods an experiment compares and where each one's checkpoints live under a models directory.

use std::path::{Path, PathBuf};

use anyhow::Context;
use falcon_policy::checkpoint::CheckpointMeta;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// A way of driving both sides of the robot. Every method runs through the deployed agent runtime and the
/// side drivers ([`crate::run_episode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Method {
    /// CDP: one centralized diffusion policy over all three cameras and both sides' proprioception that
    /// predicts the joint arm + base action (`falcon train-cdp`); one program drives both sides, each side's
    /// runtime and driver executing its half of the joint plan ([`falcon_agent::centralized`]).
    Cdp,
    /// ACT (Zhao et al. 2023): action chunking with transformers, a CVAE over the joint arm + base chunk from one
    /// observation of all three cameras and both sides' proprioception, queried every tick with temporal
    /// ensembling (`falcon train-act`); one program drives both sides as for CDP.
    Act,
    /// LatentToM (He et al., CoRL 2025): two decentralized diffusion policies with ego and consensus embeddings
    /// from their own observations, trained centrally with the sheaf loss (`falcon train-latent-tom`); the sides
    /// run with no communication, each its own checkpoint as the decoupled pair does.
    LatentTom,
    /// FALCON: both decoupled policies conditioned on the coordinator's `z_t` (phase head and contrastive loss).
    Falcon,
    /// FALCON trained without the coordination-aware contrastive loss (`falcon train --no-contrastive`).
    FalconNoCl,
    /// FALCON without the phase-progress head and the contrastive loss (`--no-contrastive --no-phase`).
    FalconNoPhaseCl,
    /// The decoupled pair without `z_t`: each side's diffusion policy trained alone (`falcon train-policy`).
    NoZt,
    /// The scripted experts that recorded the demonstrations (privileged: they read the world), as the upper
    /// bound of the table.
    Expert,
}

impl Method {
    /// Every method this build runs, in the table's column order.
    pub const ALL: [Method; 8] = [
        Method::Cdp,
        Method::Act,
        Method::LatentTom,
        Method::NoZt,
        Method::FalconNoPhaseCl,
        Method::FalconNoCl,
        Method::Falcon,
        Method::Expert,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::Cdp => "cdp",
            Method::Act => "act",
            Method::LatentTom => "latent-tom",
            Method::Falcon => "falcon",
            Method::FalconNoCl => "falcon-no-cl",
            Method::FalconNoPhaseCl => "falcon-no-phase-cl",
            Method::NoZt => "no-zt",
            Method::Expert => "expert",
        }
    }

    /// The column header, as the paper names the method.
    pub fn label(self) -> &'static str {
        match self {
            Method::Cdp => "CDP (centralized)",
            Method::Act => "ACT (centralized)",
            Method::LatentTom => "LatentToM",
            Method::Falcon => "FALCON",
            Method::FalconNoCl => "FALCON w/o CL",
            Method::FalconNoPhaseCl => "FALCON w/o Phase & CL",
            Method::NoZt => "Decoupled DP (no z_t)",
            Method::Expert => "Expert (privileged)",
        }
    }

    pub fn parse(name: &str) -> anyhow::Result<Method> {
        if let Some(m) = Method::ALL.into_iter().find(|m| m.name() == name) {
            return Ok(m);
        }
        let known: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
        anyhow::bail!("unknown method `{name}`; methods: {}", known.join(", "))
    }

    /// Whether the method's sides read `z_t` from a coordinator checkpoint.
    pub fn uses_coordinator(self) -> bool {
        matches!(self, Method::Falcon | Method::FalconNoCl | Method::FalconNoPhaseCl)
    }

    /// Whether one centralized checkpoint drives both sides, and the metadata file that names it.
    pub fn centralized_meta_file(self) -> Option<&'static str> {
        match self {
            Method::Cdp => Some(falcon_policy::centralized::CENTRALIZED_META_FILE),
            Method::Act => Some(falcon_policy::act::ACT_META_FILE),
            _ => None,
        }
    }

    /// Where the method's checkpoints for `task` live under `models`.
    pub fn dir(self, models: &Path, task: &str) -> PathBuf {
        match self {
            Method::Falcon => models.join(task),
            Method::Cdp
            | Method::Act
            | Method::LatentTom
            | Method::FalconNoCl
            | Method::FalconNoPhaseCl
            | Method::NoZt => models.join(self.name()).join(task),
            Method::Expert => PathBuf::new(),
        }
    }

    /// The command that writes the method's checkpoints for `task` into `dir`. The ablations repeat the shipped
    /// FALCON run's own command (its data, steps and seed, from `<models>/<task>/arm/policy.json`) with their
    /// switches, so they train on the same demonstrations with the same budget.
    pub fn train_command(self, models: &Path, task: &str, dir: &Path) -> String {
        let data = format!("--data demos/{task}-64 demos/{task}-64-dart");
        let default = format!("falcon train --task {task} {data} --out {} --clip models/clip --seed 0", dir.display());
        let falcon = recorded_command(&Method::Falcon.dir(models, task).join("arm"))
            .map(|c| with_out(&c, dir))
            .unwrap_or(default);
        match self {
            Method::Falcon => falcon,
            Method::FalconNoCl => format!("{falcon} --no-contrastive"),
            Method::FalconNoPhaseCl => format!("{falcon} --no-contrastive --no-phase"),
            Method::NoZt => {
                // Each side alone on the episodes FALCON trains it on (the arm also on FALCON's arm-only ones),
                // with FALCON's budget, seed and crops: the pair differs from FALCON only by the missing z_t.
                let values = |flag: &str| flag_values(&falcon, flag);
                let both = values("--data");
                let arm_data: Vec<&str> = both.iter().chain(&values("--arm-only-data")).copied().collect();
                let side = |side: &str, data: &[&str], crop_flag: &str| {
                    let mut command = format!(
                        "falcon train-policy --side {side} --data {} --out {}/{side}",
                        data.join(" "),
                        dir.display()
                    );
                    for flag in ["--steps", "--seed"] {
                        if let Some(v) = values(flag).first() {
                            command.push_str(&format!(" {flag} {v}"));
                        }
                    }
                    if let Some(v) = values(crop_flag).first() {
                        command.push_str(&format!(" --crop {v}"));
                    }
                    command
                };
                format!("{}; {}", side("arm", &arm_data, "--arm-crop"), side("base", &both, "--base-crop"))
            }
            Method::Cdp | Method::Act | Method::LatentTom => {
                let values = |flag: &str| flag_values(&falcon, flag);
                // The episodes FALCON trains both sides on, its budget and seed. Its arm-only episodes stay out:
                // they teach FALCON's arm alone, and a baseline would learn its base from them too.
                let episodes = values("--data");
                let mut command =
                    format!("falcon train-{} --data {} --out {}", self.name(), episodes.join(" "), dir.display());
                if self == Method::Cdp {
                    // The default CDP is the decoupled policies' width over three cameras and the joint action;
                    // the wide one (a U-Net of 64-128-256) is the one the tables compare.
                    command.push_str(&format!(" --model {CDP_MODEL}"));
                }
                for flag in ["--steps", "--seed"] {
                    if let Some(v) = values(flag).first() {
                        command.push_str(&format!(" {flag} {v}"));
                    }
                }
                let crop = |flag: &str| values(flag).first().and_then(|v| v.parse::<u32>().ok());
                let (mut arm_crop, mut base_crop) = (crop("--arm-crop"), crop("--base-crop"));
                if self == Method::Act {
                    // ACT lays every camera's feature map side by side, so all take one crop: FALCON's
                    // tightest.
                    let common = arm_crop.into_iter().chain(base_crop).min();
                    (arm_crop, base_crop) = (common, common);
                }
                for (flag, side) in [("--arm-crop", arm_crop), ("--base-crop", base_crop)] {
                    if let Some(v) = side {
                        command.push_str(&format!(" {flag} {v}"));
                    }
                }
                command
            }
            Method::Expert => String::new(),
        }
    }
}

impl Method {
    /// The training commands the method's checkpoints in `dir` record, one per command of
    /// [`Method::train_command`] (the decoupled pair trains its sides one after the other).
    pub fn recorded_training(self, dir: &Path) -> anyhow::Result<Vec<String>> {
        let files: Vec<PathBuf> = match self {
            Method::Cdp | Method::Act => vec![dir.join(self.centralized_meta_file().expect("centralized"))],
            Method::NoZt => {
                ["arm", "base"].iter().map(|s| dir.join(s).join(falcon_policy::checkpoint::META_FILE)).collect()
            }
            // One joint run writes both sides (and the coordinator); the arm's record names it.
            Method::Falcon | Method::FalconNoCl | Method::FalconNoPhaseCl | Method::LatentTom => {
                vec![dir.join("arm").join(falcon_policy::checkpoint::META_FILE)]
            }
            Method::Expert => Vec::new(),
        };
        files.iter().map(|f| recorded_training_command(f)).collect()
    }
}

/// `training.command` of a checkpoint's metadata file (every checkpoint format records it there).
fn recorded_training_command(file: &Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(file).with_context(|| format!("cannot read {}", file.display()))?;
    let meta: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", file.display()))?;
    meta["training"]["command"]
        .as_str()
        .map(str::to_string)
        .with_context(|| format!("{} records no `training.command`", file.display()))
}

/// Whether two training command lines train the same thing: the same subcommand with the same flags and values,
/// whatever the program's path, the flags' order, `--out` and `--resume`.
pub fn same_training(a: &str, b: &str) -> bool {
    fn normalized(command: &str) -> Vec<Vec<&str>> {
        // Split at the flags: the first group is the program and its subcommand, each other a flag and its values.
        let mut groups: Vec<Vec<&str>> = vec![Vec::new()];
        for word in command.split_whitespace() {
            if word.starts_with("--") {
                groups.push(Vec::new());
            }
            groups.last_mut().expect("one group").push(word);
        }
        if let Some(program) = groups[0].first_mut() {
            *program = "falcon";
        }
        groups.retain(|g| g[0] != "--out" && g[0] != "--resume");
        groups[1..].sort();
        groups
    }
    normalized(a) == normalized(b)
}

/// The CDP configuration the experiments train (6.85 M parameters), relative to the repository root.
pub const CDP_MODEL: &str = "config/cdp-wide.json";

/// The values following `flag` in a command line (up to the next flag), e.g. every episode directory of
/// `--data`; empty when the flag is absent.
pub fn flag_values<'a>(command: &'a str, flag: &str) -> Vec<&'a str> {
    let words: Vec<&str> = command.split_whitespace().collect();
    let Some(i) = words.iter().position(|w| *w == flag) else { return Vec::new() };
    words[i + 1..].iter().take_while(|w| !w.starts_with("--")).copied().collect()
}

/// The command line a policy checkpoint records it was trained with.
fn recorded_command(checkpoint: &Path) -> Option<String> {
    CheckpointMeta::read(checkpoint).ok().map(|m| m.training.command)
}

/// `command` with its `--out` value replaced by `dir` (appended when it has none).
pub fn with_out(command: &str, dir: &Path) -> String {
    let mut words: Vec<String> = command.split_whitespace().map(str::to_string).collect();
    match words.iter().position(|w| w == "--out") {
        Some(i) if i + 1 < words.len() => words[i + 1] = dir.display().to_string(),
        _ => words.extend(["--out".to_string(), dir.display().to_string()]),
    }
    words.join(" ")
}

/// One method's checkpoints for one task, checked to exist, with their content hashes.
#[derive(Debug, Clone)]
pub struct MethodCheckpoints {
    pub method: Method,
    /// The method's directory for the task (empty for the experts).
    pub dir: PathBuf,
    pub arm: Option<PathBuf>,
    pub base: Option<PathBuf>,
    pub coordinator: Option<PathBuf>,
    /// The centralized checkpoint driving both sides (CDP).
    pub centralized: Option<PathBuf>,
    /// Camera side the policies were trained on (96 for the experts, as `falcon collect` renders by default).
    pub image_size: u32,
    /// (checkpoint, first 16 hex digits of its content hash: the SHA-256 of its `policy.json` or
    /// `coordinator.json`, which carries its weights' digest and every setting, as the agents report it).
    pub hashes: Vec<(String, String)>,
}

impl MethodCheckpoints {
    pub fn resolve(method: Method, models: &Path, task: &str) -> anyhow::Result<Self> {
        if method == Method::Expert {
            return Ok(Self {
                method,
                dir: PathBuf::new(),
                arm: None,
                base: None,
                coordinator: None,
                centralized: None,
                image_size: 96,
                hashes: vec![("expert".into(), "scripted".into())],
            });
        }
        let dir = method.dir(models, task);
        if let Some(meta_file) = method.centralized_meta_file() {
            return Self::centralized(method, models, task, &dir, meta_file);
        }
        let mut parts = vec!["arm", "base"];
        if method.uses_coordinator() {
            parts.push("coordinator");
        }
        let missing: Vec<&str> = parts.iter().copied().filter(|p| !dir.join(p).is_dir()).collect();
        anyhow::ensure!(
            missing.is_empty(),
            "method `{}` has no {} checkpoint in {}; train it with: {}",
            method.name(),
            missing.join(", "),
            dir.display(),
            method.train_command(models, task, &dir)
        );
        let mut hashes = Vec::new();
        for part in &parts {
            let meta = match *part {
                "coordinator" => falcon_coordinator::model::checkpoint::META_FILE,
                _ => falcon_policy::checkpoint::META_FILE,
            };
            hashes.push((part.to_string(), content_hash(&dir.join(part).join(meta))?));
        }
        let side = |s: &str| image_side(&dir.join(s));
        let (arm_side, base_side) = (side("arm")?, side("base")?);
        anyhow::ensure!(
            arm_side == base_side,
            "method `{}`: the arm was trained on {arm_side} px images and the base on {base_side} px ({})",
            method.name(),
            dir.display()
        );
        Ok(Self {
            method,
            dir: dir.clone(),
            arm: Some(dir.join("arm")),
            base: Some(dir.join("base")),
            coordinator: method.uses_coordinator().then(|| dir.join("coordinator")),
            centralized: None,
            image_size: arm_side,
            hashes,
        })
    }

    /// The method's checkpoints from the first of `roots` (models directories, searched in order) that holds
    /// them; the error names the first root's missing checkpoint and the command that trains it.
    pub fn resolve_in(method: Method, roots: &[PathBuf], task: &str) -> anyhow::Result<Self> {
        let (first, rest) = roots.split_first().context("no models directory given")?;
        let err = match Self::resolve(method, first, task) {
            Ok(found) => return Ok(found),
            Err(e) => e,
        };
        rest.iter().find_map(|root| Self::resolve(method, root, task).ok()).ok_or(err)
    }

    /// A centralized method: one checkpoint in `dir` (its metadata `meta_file`) for both sides.
    fn centralized(method: Method, models: &Path, task: &str, dir: &Path, meta_file: &str) -> anyhow::Result<Self> {
        let meta_file = dir.join(meta_file);
        anyhow::ensure!(
            meta_file.is_file(),
            "method `{}` has no checkpoint in {}; train it with: {}",
            method.name(),
            dir.display(),
            method.train_command(models, task, dir)
        );
        let image_size = falcon_agent::centralized_cli::image_side(dir)
            .with_context(|| format!("{} is not a {} checkpoint", meta_file.display(), method.label()))?;
        Ok(Self {
            method,
            dir: dir.to_path_buf(),
            arm: None,
            base: None,
            coordinator: None,
            centralized: Some(dir.to_path_buf()),
            image_size,
            hashes: vec![("centralized".into(), content_hash(&meta_file)?)],
        })
    }

    /// One digest of every checkpoint of the method: a stored trial counts only for the checkpoints it ran.
    pub fn fingerprint(&self) -> String {
        let mut h = Sha256::new();
        for (part, hash) in &self.hashes {
            h.update(part.as_bytes());
            h.update(hash.as_bytes());
        }
        hex::encode(h.finalize())[..16].to_string()
    }
}

/// The first 16 hex digits of a checkpoint's content hash (the SHA-256 of its metadata file).
fn content_hash(file: &Path) -> anyhow::Result<String> {
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    Ok(hex::encode(Sha256::digest(&bytes))[..16].to_string())
}

/// The image side a policy checkpoint was trained on.
fn image_side(dir: &Path) -> anyhow::Result<u32> {
    let meta = CheckpointMeta::read(dir)?;
    let camera = meta.policy.cameras.first().with_context(|| format!("{}: the policy has no camera", dir.display()))?;
    Ok(camera.image_side as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_a_typo_lists_the_methods() {
        for m in Method::ALL {
            assert_eq!(Method::parse(m.name()).unwrap(), m);
        }
        let err = Method::parse("falcom").unwrap_err().to_string();
        assert!(err.starts_with("unknown method `falcom`"), "{err}");
    }

    #[test]
    fn training_commands_compare_by_subcommand_flags_and_values() {
        let a = "falcon train --task t2 --data d1 d2 --out models/t2 --steps 6000 --seed 0";
        assert!(same_training(a, "./bin/falcon train --seed 0 --task t2 --data d1 d2 --steps 6000 --out x --resume"));
        assert!(!same_training(a, "falcon train --task t2 --data d1 d2 --out models/t2 --steps 2400 --seed 0"));
        assert!(!same_training(a, "falcon train --task t2 --data d2 d1 --out models/t2 --steps 6000 --seed 0"));
        assert!(!same_training(a, "falcon train --task t2 --data d1 d2 --out models/t2 --steps 6000"));
        assert!(!same_training(a, "falcon train-cdp --task t2 --data d1 d2 --steps 6000 --seed 0"));
        assert!(!same_training(a, &format!("{a} --no-contrastive")));
    }

    #[test]
    fn a_missing_checkpoint_is_refused_with_the_command_that_trains_it() {
        let dir = std::env::temp_dir().join(format!("falcon-method-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("falcon-no-cl/t2/arm")).unwrap();
        let err = MethodCheckpoints::resolve(Method::FalconNoCl, &dir, "t2").unwrap_err().to_string();
        assert!(err.contains("no base, coordinator checkpoint"), "{err}");
        assert!(err.contains("--no-contrastive"), "{err}");
        // With a FALCON checkpoint beside it, the ablation repeats that run's command with its switch.
        std::fs::create_dir_all(dir.join("t2/arm")).unwrap();
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/t2/arm");
        let mut meta = CheckpointMeta::read(&shipped).unwrap();
        meta.training.command =
            "falcon train --task t2 --data d1 d2 --arm-only-data d3 --out models/t2 --steps 2400".into();
        let json = serde_json::to_string(&meta).unwrap();
        std::fs::write(dir.join("t2/arm").join(falcon_policy::checkpoint::META_FILE), json).unwrap();
        assert_eq!(
            Method::FalconNoPhaseCl.train_command(&dir, "t2", Path::new("models/falcon-no-phase-cl/t2")),
            "falcon train --task t2 --data d1 d2 --arm-only-data d3 --out models/falcon-no-phase-cl/t2 --steps 2400 \
             --no-contrastive --no-phase"
        );
        // The baselines train on the episodes FALCON trains both sides on (not its arm-only ones), with its budget
        // and seed, each with its own command.
        for (m, command) in [(Method::Act, "train-act"), (Method::LatentTom, "train-latent-tom")] {
            let out = format!("models/{}/t2", m.name());
            assert_eq!(
                m.train_command(&dir, "t2", Path::new(&out)),
                format!("falcon {command} --data d1 d2 --out {out} --steps 2400")
            );
        }
        let err = MethodCheckpoints::resolve(Method::Act, &dir, "t2").unwrap_err().to_string();
        assert!(err.contains("falcon train-act --data d1 d2"), "{err}");
        // FALCON's arm crop reaches every baseline; ACT crops all its cameras alike.
        meta.training.command = "falcon train --task t2 --data d1 --out models/t2 --arm-crop 56 --steps 6000".into();
        let json = serde_json::to_string(&meta).unwrap();
        std::fs::write(dir.join("t2/arm").join(falcon_policy::checkpoint::META_FILE), json).unwrap();
        for (m, crops) in [
            (Method::Act, "--arm-crop 56 --base-crop 56"),
            (Method::LatentTom, "--arm-crop 56"),
            (Method::Cdp, "--arm-crop 56"),
        ] {
            let command = m.train_command(&dir, "t2", Path::new("out"));
            assert!(command.ends_with(&format!("--steps 6000 {crops}")), "{command}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
