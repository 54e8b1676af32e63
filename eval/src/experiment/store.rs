//! `trials.jsonl`: one JSON line per finished trial, appended and synced as each trial ends, so an interrupted
//! experiment resumes where it stopped. A line cut short by a crash is dropped on open (its trial runs again).

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use falcon_common::msg::StageResult;
use serde::{Deserialize, Serialize};

/// One trial's outcome, and enough of its path for the trajectory plots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub task: String,
    pub method: String,
    /// The method's checkpoint fingerprint ([`super::MethodCheckpoints::fingerprint`]).
    pub checkpoints: String,
    pub region: String,
    pub trial: u64,
    pub seed: u64,
    pub success: bool,
    pub reason: String,
    pub stages: Vec<StageResult>,
    pub duration_s: f32,
    /// Trunk x, y in the world frame (m) at [`PATH_HZ`] (empty for a distributed trial).
    pub path: Vec<[f32; 2]>,
    /// How the trial ran: `in-process` or `distributed` (separate processes over Zenoh in lockstep).
    #[serde(default = "in_process")]
    pub execution: String,
    /// When the policies' chunks landed on the simulated clock: `in-tick` or `next-tick`.
    #[serde(default = "in_tick")]
    pub inference: String,
}

fn in_process() -> String {
    super::Execution::InProcess.name().to_string()
}

fn in_tick() -> String {
    falcon_common::config::SimInference::InTick.name().to_string()
}

/// Rate of the stored trunk path.
pub const PATH_HZ: f32 = 5.0;

impl TrialRecord {
    pub fn succeeded(&self, stage: &str) -> bool {
        self.stages.iter().any(|s| s.stage == stage && s.success)
    }
}

pub struct TrialStore {
    path: PathBuf,
    file: File,
}

impl TrialStore {
    /// Opens (or creates) the store and returns the trials already in it; `fresh` starts it over.
    pub fn open(path: &Path, fresh: bool) -> anyhow::Result<(TrialStore, Vec<TrialRecord>)> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let text = if fresh || !path.exists() {
            String::new()
        } else {
            std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?
        };
        // Everything after the last newline is a line a crash cut short; the rest is whole lines.
        let whole = text.rfind('\n').map_or(0, |i| i + 1);
        if whole < text.len() {
            tracing::warn!(path = %path.display(), bytes = text.len() - whole, "dropping a trial line cut short");
        }
        let mut records = Vec::new();
        for (n, line) in text[..whole].lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let record: TrialRecord = serde_json::from_str(line)
                .with_context(|| format!("{} line {}: not a trial record", path.display(), n + 1))?;
            records.push(record);
        }
        let file = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(false)
            .open(path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        file.set_len(whole as u64)?;
        let mut store = TrialStore { path: path.to_path_buf(), file };
        store.seek_end()?;
        Ok((store, records))
    }

    fn seek_end(&mut self) -> anyhow::Result<()> {
        use std::io::Seek;
        self.file.seek(std::io::SeekFrom::End(0))?;
        Ok(())
    }

    /// Appends one trial and syncs it to disk before returning.
    pub fn append(&mut self, record: &TrialRecord) -> anyhow::Result<()> {
        let mut line = serde_json::to_string(record)?;
        line.push('\n');
        self.file.write_all(line.as_bytes()).with_context(|| format!("cannot write {}", self.path.display()))?;
        self.file.sync_data()?;
        Ok(())
    }
}

#[cfg(test)]
pub(crate) fn record(method: &str, region: &str, trial: u64, stages: &[(&str, bool)]) -> TrialRecord {
    TrialRecord {
        task: "t1".into(),
        method: method.into(),
        checkpoints: "c0".into(),
        region: region.into(),
        trial,
        seed: 3000 + trial,
        success: stages.iter().all(|s| s.1),
        reason: String::new(),
        stages: stages.iter().map(|(s, ok)| StageResult { stage: s.to_string(), success: *ok, at_s: 1.0 }).collect(),
        duration_s: 10.0,
        path: vec![[-0.4, 0.1], [1.5, 0.0]],
        execution: "in-process".into(),
        inference: "in-tick".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trials_survive_a_reopen_and_a_line_cut_short_is_dropped() {
        let dir = std::env::temp_dir().join(format!("falcon-store-{}", std::process::id()));
        let path = dir.join("trials.jsonl");
        let (mut store, old) = TrialStore::open(&path, true).unwrap();
        assert!(old.is_empty());
        let a = record("falcon", "center", 0, &[("Navigation", true)]);
        let b = record("falcon", "left", 1, &[("Navigation", false)]);
        store.append(&a).unwrap();
        store.append(&b).unwrap();
        drop(store);
        // A crash in the middle of the third line.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"task\":\"t1\",\"meth").unwrap();
        drop(f);
        let (mut store, old) = TrialStore::open(&path, false).unwrap();
        assert_eq!(old, vec![a.clone(), b.clone()]);
        let c = record("no-zt", "right", 2, &[("Navigation", true)]);
        store.append(&c).unwrap();
        drop(store);
        let (_, old) = TrialStore::open(&path, false).unwrap();
        assert_eq!(old, vec![a, b, c]);
        let (_, old) = TrialStore::open(&path, true).unwrap();
        assert!(old.is_empty(), "fresh starts over");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_corrupt_whole_line_is_refused_with_its_number() {
        let dir = std::env::temp_dir().join(format!("falcon-store-bad-{}", std::process::id()));
        let path = dir.join("trials.jsonl");
        std::fs::create_dir_all(&dir).unwrap();
        let good = serde_json::to_string(&record("falcon", "center", 0, &[])).unwrap();
        std::fs::write(&path, format!("{good}\nnot json\n")).unwrap();
        let err = format!("{:#}", TrialStore::open(&path, false).err().unwrap());
        assert!(err.contains("line 2: not a trial record"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
