//! The experiment's tables: stage-wise success per region and method (the paper's Table II layout), overall
//! task success per region (Fig. 5), as markdown, CSV and JSON.

use serde::Serialize;

use super::store::TrialRecord;

/// The row name of task success beside the stages.
pub const TASK_SUCCESS: &str = "Task success";

/// What the run was: enough to reproduce it.
#[derive(Debug, Clone, Serialize)]
pub struct Provenance {
    pub command: String,
    pub git_revision: String,
    /// Per method: (checkpoint, hash) pairs.
    pub checkpoints: Vec<(String, Vec<(String, String)>)>,
    pub wall_s: f64,
    /// Trials run by this invocation (the rest were resumed from the store).
    pub trials_run: usize,
    /// The CPU the trials ran on: the policies' floating-point results follow its vector instructions (the
    /// matrix kernels pick AVX-512 or AVX2 at run time), so the same seeds give the same table on the same CPU.
    pub machine: String,
    /// Checkpoints scored although they record other training commands than the experiment derives (see
    /// `falcon eval --train-into`): why each one is stale. The tables say so under them.
    pub stale_checkpoints: Vec<String>,
    /// When the policies' chunks landed on the simulated clock (`clock.sim_inference`).
    pub inference: String,
}

/// One (method, region, stage) count.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    pub method: String,
    pub region: String,
    pub stage: String,
    pub successes: usize,
    pub trials: usize,
}

impl Cell {
    pub fn rate(&self) -> f64 {
        if self.trials == 0 {
            0.0
        } else {
            self.successes as f64 / self.trials as f64
        }
    }

    fn markdown(&self) -> String {
        if self.trials == 0 {
            "-".into()
        } else {
            format!("{:.0} ({}/{})", 100.0 * self.rate(), self.successes, self.trials)
        }
    }
}

/// The counts of one task's experiment. Region `all` sums the regions.
#[derive(Debug, Clone, Serialize)]
pub struct Results {
    pub task: String,
    /// (name, label) in column order.
    pub methods: Vec<(String, String)>,
    pub regions: Vec<String>,
    pub stages: Vec<String>,
    pub cells: Vec<Cell>,
}

impl Results {
    pub fn new(
        task: &str,
        methods: Vec<(String, String)>,
        regions: Vec<String>,
        stages: Vec<String>,
        records: &[TrialRecord],
    ) -> Self {
        let mut cells = Vec::new();
        let mut rows: Vec<String> = stages.clone();
        rows.push(TASK_SUCCESS.into());
        for (method, _) in &methods {
            for region in regions.iter().map(String::as_str).chain(["all"]) {
                let trials: Vec<&TrialRecord> = records
                    .iter()
                    .filter(|r| &r.method == method && r.task == task && (region == "all" || r.region == region))
                    .collect();
                for stage in &rows {
                    let successes = trials
                        .iter()
                        .filter(|r| if stage == TASK_SUCCESS { r.success } else { r.succeeded(stage) })
                        .count();
                    cells.push(Cell {
                        method: method.clone(),
                        region: region.into(),
                        stage: stage.clone(),
                        successes,
                        trials: trials.len(),
                    });
                }
            }
        }
        Self { task: task.into(), methods, regions, stages, cells }
    }

    pub fn cell(&self, method: &str, region: &str, stage: &str) -> Option<&Cell> {
        self.cells.iter().find(|c| c.method == method && c.region == region && c.stage == stage)
    }

    fn header(&self, first: &str) -> String {
        let labels: String = self.methods.iter().map(|(_, l)| format!(" {l} |")).collect();
        let rule: String = self.methods.iter().map(|_| "---|").collect();
        format!("| {first} |{labels}\n|---|---|{rule}\n")
    }

    /// Stage-wise success (%) per region and method, the paper's Table II layout.
    pub fn stage_table(&self) -> String {
        let mut out = self.header("region | stage");
        for region in &self.regions {
            for stage in &self.stages {
                let cells: String = self
                    .methods
                    .iter()
                    .map(|(m, _)| format!(" {} |", self.cell(m, region, stage).map_or("-".into(), Cell::markdown)))
                    .collect();
                out.push_str(&format!("| {region} | {stage} |{cells}\n"));
            }
        }
        out
    }

    /// Overall task success (%) per region and in all, the paper's Fig. 5 as a table.
    pub fn success_table(&self) -> String {
        let mut out = self.header("task | region");
        for region in self.regions.iter().map(String::as_str).chain(["all"]) {
            let cells: String = self
                .methods
                .iter()
                .map(|(m, _)| format!(" {} |", self.cell(m, region, TASK_SUCCESS).map_or("-".into(), Cell::markdown)))
                .collect();
            out.push_str(&format!("| {} | {region} |{cells}\n", self.task.to_uppercase()));
        }
        out
    }

    /// One row per (method, region, stage): `task,method,region,stage,successes,trials,rate`.
    pub fn csv(&self) -> String {
        let mut out = String::from("task,method,region,stage,successes,trials,rate\n");
        for c in &self.cells {
            out.push_str(&format!(
                "{},{},{},{},{},{},{:.4}\n",
                self.task,
                c.method,
                c.region,
                c.stage,
                c.successes,
                c.trials,
                c.rate()
            ));
        }
        out
    }

    /// The whole result with what produced it.
    pub fn json(&self, provenance: &Provenance) -> anyhow::Result<String> {
        #[derive(Serialize)]
        struct Document<'a> {
            results: &'a Results,
            provenance: &'a Provenance,
        }
        Ok(serde_json::to_string_pretty(&Document { results: self, provenance })?)
    }

    /// The markdown document: both tables and the provenance.
    pub fn markdown(&self, provenance: &Provenance) -> String {
        let mut out = format!("# {} experiment\n\nStage-wise success (%), per region:\n\n", self.task.to_uppercase());
        out.push_str(&self.stage_table());
        out.push_str("\nTask success (%), per region:\n\n");
        out.push_str(&self.success_table());
        out.push_str(&format!(
            "\nCommand: `{}`\n\nGit revision: {}\n\nMachine: {}\n\nInference timing: {}\n\nWall time: {:.0} s ({} trials run by \
             this invocation)\n\nCheckpoints:\n",
            provenance.command,
            provenance.git_revision,
            provenance.machine,
            provenance.inference,
            provenance.wall_s,
            provenance.trials_run
        ));
        for (method, hashes) in &provenance.checkpoints {
            let list: Vec<String> = hashes.iter().map(|(p, h)| format!("{p} {h}")).collect();
            out.push_str(&format!("- {method}: {}\n", list.join(", ")));
        }
        if !provenance.stale_checkpoints.is_empty() {
            out.push_str("\nStale checkpoints (trained with other commands than the experiment needs):\n");
            for why in &provenance.stale_checkpoints {
                out.push_str(&format!("- {why}\n"));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::store::record;
    use super::*;

    fn results() -> Results {
        let records = vec![
            record("falcon", "center", 0, &[("Navigation", true), ("Place Toy", true)]),
            record("falcon", "center", 1, &[("Navigation", true), ("Place Toy", false)]),
            record("falcon", "left", 0, &[("Navigation", false), ("Place Toy", true)]),
            record("no-zt", "center", 0, &[("Navigation", false), ("Place Toy", false)]),
            // Another task's trial never counts.
            TrialRecord { task: "t2".into(), ..record("falcon", "center", 2, &[("Navigation", true)]) },
        ];
        Results::new(
            "t1",
            vec![("no-zt".into(), "No z_t".into()), ("falcon".into(), "FALCON".into())],
            vec!["center".into(), "left".into()],
            vec!["Navigation".into(), "Place Toy".into()],
            &records,
        )
    }

    #[test]
    fn stages_are_counted_on_their_own_and_all_sums_the_regions() {
        let r = results();
        let c = r.cell("falcon", "center", "Navigation").unwrap();
        assert_eq!((c.successes, c.trials), (2, 2));
        let c = r.cell("falcon", "left", "Place Toy").unwrap();
        assert_eq!((c.successes, c.trials), (1, 1), "a later stage counts after an earlier one failed");
        let c = r.cell("falcon", "all", TASK_SUCCESS).unwrap();
        assert_eq!((c.successes, c.trials), (1, 3));
        let c = r.cell("no-zt", "left", "Navigation").unwrap();
        assert_eq!(c.trials, 0);
    }

    #[test]
    fn the_tables_read_as_the_paper_lays_them_out() {
        let r = results();
        let stage = r.stage_table();
        assert!(stage.starts_with("| region | stage | No z_t | FALCON |\n|---|---|---|---|\n"), "{stage}");
        assert!(stage.contains("| center | Place Toy | 0 (0/1) | 50 (1/2) |"), "{stage}");
        assert!(stage.contains("| left | Navigation | - | 0 (0/1) |"), "{stage}");
        let overall = r.success_table();
        assert!(overall.contains("| T1 | all | 0 (0/1) | 33 (1/3) |"), "{overall}");
        let csv = r.csv();
        assert!(csv.contains("t1,falcon,all,Task success,1,3,0.3333\n"), "{csv}");
        assert_eq!(csv.lines().count(), 1 + 2 * 3 * 3);
    }
}
