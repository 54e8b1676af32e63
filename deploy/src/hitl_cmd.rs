//! `falcon eval-hitl`: the paper's human-in-the-loop experiment (Sec. V-E, Table III). One side is driven by a
//! simulated operator through that side's teleop interface (`--control teleop`), the other by its policy with
//! `z_t`, over every operator profile and a few starts each; base success (Navigation) and arm success (every
//! other stage of the task) are scored separately, as the paper does.

use std::path::PathBuf;

use clap::Args;
use falcon_common::config::FalconConfig;
use falcon_eval::StageTable;
use falcon_sim::episode::EpisodeReport;
use falcon_sim::experts::OperatorProfile;

use crate::policy_cmds::{evaluate, EvalPolicyArgs};

#[derive(Debug, Args)]
pub struct EvalHitlArgs {
    /// t1, t2 or a task file.
    #[arg(long, default_value = "t2")]
    pub task: String,
    /// Checkpoints: `<models>/<task>/arm` and `/base`, and `/coordinator` when there is one (what `falcon train`
    /// writes; `models/no-zt` runs the pair without z_t).
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Operator profiles, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "skilled,novice,distracted,shaky,hesitant")]
    pub profiles: Vec<String>,
    /// Trials per profile and mode, each from its own start.
    #[arg(long, default_value_t = 2)]
    pub trials: u64,
    /// First seed; profile j's trial k uses seed + j * trials + k, the same starts in both modes.
    #[arg(long, default_value_t = 2000)]
    pub seed: u64,
    #[arg(long, default_value = "center")]
    pub region: String,
    /// Episodes run in parallel (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
}

/// Which side the operator drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    TeleBase,
    TeleArm,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::TeleBase => "tele-base",
            Mode::TeleArm => "tele-arm",
        }
    }
}

/// Base and arm success over a set of episodes (the paper's two criteria).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SubsystemScore {
    pub trials: usize,
    pub base: usize,
    pub arm: usize,
}

impl SubsystemScore {
    /// Base success: Navigation succeeded; arm success: every other stage of the task succeeded.
    pub fn of(stages: &[String], reports: &[EpisodeReport]) -> Self {
        let arm_stages: Vec<&String> = stages.iter().filter(|s| s.as_str() != "Navigation").collect();
        Self {
            trials: reports.len(),
            base: reports.iter().filter(|r| r.succeeded("Navigation")).count(),
            arm: reports.iter().filter(|r| arm_stages.iter().all(|s| r.succeeded(s))).count(),
        }
    }

    fn add(&mut self, other: SubsystemScore) {
        self.trials += other.trials;
        self.base += other.base;
        self.arm += other.arm;
    }

    fn cell(k: usize, n: usize) -> String {
        if n == 0 {
            "-".into()
        } else {
            format!("{k}/{n} ({:.0}%)", 100.0 * k as f64 / n as f64)
        }
    }
}

pub fn run(args: &EvalHitlArgs, config: &FalconConfig) -> anyhow::Result<()> {
    for name in &args.profiles {
        OperatorProfile::parse(name)?;
    }
    let dir = args.models.join(&args.task);
    let side = |s: &str| dir.join(s).display().to_string();
    let coordinator = Some(dir.join("coordinator")).filter(|c| c.is_dir());
    println!(
        "{} human in the loop from {} ({}, {}; {} trials per profile and mode)",
        args.task,
        args.region,
        dir.display(),
        if coordinator.is_some() { "z_t" } else { "no z_t" },
        args.trials
    );
    println!("| mode | operator | trials | base success | arm success | failures |");
    println!("|---|---|---|---|---|---|");
    let mut totals = Vec::new();
    for mode in [Mode::TeleBase, Mode::TeleArm] {
        let mut total = SubsystemScore::default();
        for (j, name) in args.profiles.iter().enumerate() {
            let operator = format!("operator:{name}");
            let (base, arm) = match mode {
                Mode::TeleBase => (operator, side("arm")),
                Mode::TeleArm => (side("base"), operator),
            };
            let eval = EvalPolicyArgs {
                task: args.task.clone(),
                region: args.region.clone(),
                episodes: args.trials,
                seed: args.seed + j as u64 * args.trials,
                base,
                arm,
                take_over: Vec::new(),
                image_size: None,
                coordinator: coordinator.clone(),
                markdown: false,
                phase_plot: None,
                trace: None,
                jobs: args.jobs,
                sim_base: None,
                llc_policy: None,
            };
            let table: StageTable = evaluate(&eval, config)?;
            let score = SubsystemScore::of(&table.stages, &table.reports);
            total.add(score);
            let failures: Vec<String> = table.reports.iter().filter(|r| !r.success).map(|r| r.reason.clone()).collect();
            println!(
                "| {} | {name} | {} | {} | {} | {} |",
                mode.name(),
                score.trials,
                SubsystemScore::cell(score.base, score.trials),
                SubsystemScore::cell(score.arm, score.trials),
                if failures.is_empty() { "-".into() } else { failures.join("; ") }
            );
        }
        totals.push((mode, total));
    }
    println!();
    println!("| task | mode | base success | arm success |");
    println!("|---|---|---|---|");
    for (mode, t) in totals {
        println!(
            "| {} | {} | {} | {} |",
            args.task.to_uppercase(),
            mode.name(),
            SubsystemScore::cell(t.base, t.trials),
            SubsystemScore::cell(t.arm, t.trials)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use falcon_common::msg::StageResult;

    fn report(stages: &[(&str, bool)]) -> EpisodeReport {
        EpisodeReport {
            task: "t1".into(),
            region: "center".into(),
            seed: 0,
            success: stages.iter().all(|s| s.1),
            reason: String::new(),
            stages: stages
                .iter()
                .map(|(s, ok)| StageResult { stage: s.to_string(), success: *ok, at_s: 1.0 })
                .collect(),
            duration_s: 1.0,
            ik_failures: 0,
            tcp_at_end: [0.0; 3],
            toy_at_end: [0.0; 3],
        }
    }

    #[test]
    fn base_success_is_navigation_and_arm_success_is_every_other_stage() {
        let stages: Vec<String> = ["Navigation", "Open Drawer", "Pick up Toy"].iter().map(|s| s.to_string()).collect();
        let reports = [
            report(&[("Navigation", true), ("Open Drawer", true), ("Pick up Toy", true)]),
            report(&[("Navigation", false), ("Open Drawer", true), ("Pick up Toy", true)]),
            report(&[("Navigation", true), ("Open Drawer", true), ("Pick up Toy", false)]),
        ];
        assert_eq!(SubsystemScore::of(&stages, &reports), SubsystemScore { trials: 3, base: 2, arm: 2 });
        assert_eq!(SubsystemScore::cell(2, 3), "2/3 (67%)");
    }
}
