//! How much execution noise the scripted experts tolerate: each task's experts from the center region with
//! the arm's end-effector targets executed under OU noise of 0, 1, 2 and 3 times the DART level (6/6/4 mm),
//! and `--arm-hesitation 2.5`'s pauses. A policy executes its plan less exactly than the expert: a plan that
//! fails under 2x noise leaves the policy no room.
//!
//! `cargo run --release -p falcon-sim --example expert_robustness -- [EPISODES] [TASK]`
use std::collections::BTreeMap;

use falcon_common::config::FalconConfig;
use falcon_sim::episode::{run_with_operators, Operators};
use falcon_sim::experts::perturbation::ArmPerturbation;
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;

fn main() -> anyhow::Result<()> {
    let config = FalconConfig::default();
    let episodes: u64 = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(30);
    let task = TaskDef::load(&std::env::args().nth(2).unwrap_or_else(|| "t1".into()))?;
    let dart = ArmPerturbation::default();
    for k in [0.0f32, 1.0, 2.0, 3.0] {
        let mut failures: BTreeMap<String, usize> = BTreeMap::new();
        let mut ok = 0;
        for seed in 0..episodes {
            let spec = EpisodeSpec { task: task.clone(), region: "center".into(), seed };
            let noise = ArmPerturbation { sigma: dart.sigma.map(|s| s * k), tau_s: dart.tau_s };
            let ops =
                Operators { arm_perturbation: (k > 0.0).then_some(noise), arm_hesitation_s: 2.5, ..Default::default() };
            let r = run_with_operators(&spec, &config, ops, None)?;
            if r.success {
                ok += 1;
            } else {
                *failures.entry(r.reason).or_default() += 1;
            }
        }
        println!("{} with {k}x DART arm noise: {ok}/{episodes} succeed", task.id);
        for (reason, n) in failures {
            println!("  {n}x {reason}");
        }
    }
    Ok(())
}
