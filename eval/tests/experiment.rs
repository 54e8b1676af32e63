//! The experiment runner: the protocol's trials through the deployed runtime, stored as they finish, resumed
//! after an interruption, the same tables from the same seeds.

use std::sync::atomic::{AtomicUsize, Ordering};

use falcon_common::config::FalconConfig;
use falcon_eval::experiment::{
    self, Execution, Experiment, Method, MethodCheckpoints, Protocol, Provenance, TrialStore,
};
use falcon_sim::task::TaskDef;

fn experts(regions: &[&str], trials: u64) -> Experiment {
    let mut expert = MethodCheckpoints::resolve(Method::Expert, std::path::Path::new("models"), "t2").unwrap();
    expert.image_size = 32; // small frames: the experts do not look at them
    Experiment {
        task: TaskDef::load("t2").unwrap(),
        methods: vec![expert],
        protocol: Protocol { regions: regions.iter().map(|r| r.to_string()).collect(), trials, first_seed: 3000 },
        execution: Execution::InProcess,
        inference: falcon_common::config::SimInference::InTick,
    }
}

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-experiment-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    dir
}

#[test]
fn experts_run_the_protocol_resume_for_free_and_repeat_exactly() {
    let config = FalconConfig::default();
    let exp = experts(&["center", "left"], 1);
    let dir = scratch("experts");
    let (store, done) = TrialStore::open(&dir.join("trials.jsonl"), false).unwrap();
    assert!(done.is_empty());
    let first = experiment::run(&exp, &config, store, done, 2, |_| {}).unwrap();
    assert_eq!(first.ran, 2);
    assert_eq!(
        first.records.iter().map(|r| (r.region.as_str(), r.seed)).collect::<Vec<_>>(),
        [("center", 3000), ("left", 3000)]
    );
    assert!(first.records[0].success, "the experts complete Task 2 from the center: {:?}", first.records[0]);
    assert!(first.records.iter().all(|r| !r.path.is_empty()));

    // Everything is stored: a second invocation runs nothing and reads the same trials back.
    let (store, done) = TrialStore::open(&dir.join("trials.jsonl"), false).unwrap();
    let again = experiment::run(&exp, &config, store, done, 1, |_| {}).unwrap();
    assert_eq!(again.ran, 0);
    assert_eq!(again.records, first.records);

    // A fresh run from the same seeds gives the same trials.
    let (store, done) = TrialStore::open(&dir.join("trials.jsonl"), true).unwrap();
    let fresh = experiment::run(&exp, &config, store, done, 1, |_| {}).unwrap();
    assert_eq!(fresh.ran, 2);
    assert_eq!(fresh.records, first.records);

    let provenance = Provenance {
        command: "falcon eval --task t2 --method expert".into(),
        git_revision: experiment::git_revision(&dir),
        checkpoints: vec![("expert".into(), vec![("expert".into(), "scripted".into())])],
        wall_s: fresh.wall_s,
        trials_run: fresh.ran,
        machine: "test CPU, AVX2".into(),
        inference: "in-tick".into(),
        stale_checkpoints: vec!["models/act/t2 was trained with `falcon train-act --steps 2400`".into()],
    };
    let written = experiment::write_outputs(&dir, &exp, &fresh, &provenance).unwrap();
    let names: Vec<String> = written.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["results.md", "results.csv", "results.json", "success.png", "paths-expert.png"]);
    let md = std::fs::read_to_string(dir.join("results.md")).unwrap();
    assert!(md.contains("| center | Navigation | 100 (1/1) |"), "{md}");
    assert!(md.contains("falcon eval --task t2 --method expert"), "{md}");
    assert!(md.contains("Machine: test CPU, AVX2") && md.contains("Inference timing: in-tick"), "{md}");
    assert!(md.contains("Stale checkpoints") && md.contains("- models/act/t2 was trained with"), "{md}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["provenance"]["trials_run"], 2);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_interrupted_run_resumes_with_the_trials_it_had_not_finished() {
    let exp = experts(&["center", "left", "right"], 2);
    let dir = scratch("resume");
    let path = dir.join("trials.jsonl");
    let stand_in = |t: &experiment::Trial| experiment::TrialRecord {
        task: "t2".into(),
        method: t.method.name().into(),
        checkpoints: exp.methods[0].fingerprint(),
        region: t.region.clone(),
        trial: t.index,
        seed: t.seed,
        success: t.index == 0,
        reason: String::new(),
        stages: Vec::new(),
        duration_s: 1.0,
        path: Vec::new(),
        execution: "in-process".into(),
        inference: "in-tick".into(),
    };
    // The third trial fails (a crash, an interrupt): the two before it are stored.
    let calls = AtomicUsize::new(0);
    let (store, done) = TrialStore::open(&path, false).unwrap();
    let err = experiment::run_with(
        &exp,
        store,
        done,
        1,
        |t| {
            if calls.fetch_add(1, Ordering::Relaxed) == 2 {
                anyhow::bail!("interrupted")
            }
            Ok(stand_in(t))
        },
        |_| {},
    )
    .err()
    .unwrap();
    assert!(format!("{err:#}").contains("center") || format!("{err:#}").contains("left"), "{err:#}");
    // Resumed: how many trials run, and the outcome.
    let resume = |done_edit: &dyn Fn(&mut Vec<experiment::TrialRecord>)| {
        let (store, mut done) = TrialStore::open(&path, false).unwrap();
        done_edit(&mut done);
        let calls = AtomicUsize::new(0);
        let count = |t: &experiment::Trial| {
            calls.fetch_add(1, Ordering::Relaxed);
            Ok(stand_in(t))
        };
        let out = experiment::run_with(&exp, store, done, 2, count, |_| {}).unwrap();
        (calls.load(Ordering::Relaxed), out)
    };
    let (calls, out) = resume(&|done| assert_eq!(done.len(), 2));
    assert_eq!(calls, 4, "only the four unfinished trials run again");
    assert_eq!(out.ran, 4);
    assert_eq!(out.records.len(), 6);
    let results = exp.results(&out.records);
    let all = results.cell("expert", "all", experiment::report::TASK_SUCCESS).unwrap();
    assert_eq!((all.successes, all.trials), (3, 6));

    // A trial stored for other checkpoints does not count for these: it runs again.
    let (calls, _) = resume(&|done| done[0].checkpoints = "another".into());
    assert_eq!(calls, 1);
    // Nor one whose chunks landed at another time (`clock.sim_inference`).
    let (calls, _) = resume(&|done| done.iter_mut().for_each(|r| r.inference = "next-tick".into()));
    assert_eq!(calls, 6);
    std::fs::remove_dir_all(&dir).ok();
}
