//! Stage-wise success over a set of episodes (the paper's Table I): each stage is scored on its own (a later
//! stage can succeed after an earlier one failed), so the rows need not decrease; task success is its own row.

use std::fmt;

use falcon_sim::episode::EpisodeReport;

/// How many episodes succeeded at each stage, and the task success.
#[derive(Debug, Clone)]
pub struct StageTable {
    pub title: String,
    pub stages: Vec<String>,
    pub reports: Vec<EpisodeReport>,
    /// Lines printed below the table (what else the run measured, e.g. operators' handovers).
    pub notes: Vec<String>,
}

impl StageTable {
    pub fn new(title: impl Into<String>, stages: Vec<String>) -> Self {
        Self { title: title.into(), stages, reports: Vec::new(), notes: Vec::new() }
    }

    pub fn note(&mut self, line: String) {
        self.notes.push(line);
    }

    pub fn push(&mut self, report: EpisodeReport) {
        self.reports.push(report);
    }

    pub fn episodes(&self) -> usize {
        self.reports.len()
    }

    /// Episodes whose stage `stage` succeeded (whatever the other stages did).
    pub fn succeeded(&self, stage: &str) -> usize {
        self.reports.iter().filter(|r| r.succeeded(stage)).count()
    }

    pub fn successes(&self) -> usize {
        self.reports.iter().filter(|r| r.success).count()
    }

    /// Fraction in [0, 1] of episodes whose stage `stage` succeeded.
    pub fn rate(&self, stage: &str) -> f64 {
        if self.reports.is_empty() {
            0.0
        } else {
            self.succeeded(stage) as f64 / self.reports.len() as f64
        }
    }
}

impl StageTable {
    /// The README's table header for this task's stages: `| task | base | arm | z_t | episodes | <stages> | task success |`.
    pub fn markdown_header(&self) -> String {
        let stages: String = self.stages.iter().map(|s| format!(" {s} |")).collect();
        let rule: String = self.stages.iter().map(|_| "---|").collect();
        format!("| task | base | arm | z_t | episodes |{stages} task success |\n|---|---|---|---|---|{rule}---|")
    }

    /// One README row: each stage's successes and rate, then the task success.
    pub fn markdown_row(&self, task: &str, base: &str, arm: &str, latent: &str) -> String {
        let n = self.episodes();
        let cell =
            |k: usize| if n == 0 { "0".to_string() } else { format!("{k} ({:.0}%)", 100.0 * k as f64 / n as f64) };
        let stages: String = self.stages.iter().map(|s| format!(" {} |", cell(self.succeeded(s)))).collect();
        format!("| {task} | {base} | {arm} | {latent} | {n} |{stages} {} |", cell(self.successes()))
    }
}

impl fmt::Display for StageTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.reports.len();
        let pct = |k: usize| if n == 0 { 0.0 } else { 100.0 * k as f64 / n as f64 };
        writeln!(f, "{}: {n} episodes", self.title)?;
        writeln!(f, "  {:<14} {:>9} {:>7}", "stage", "succeeded", "rate")?;
        for stage in &self.stages {
            let k = self.succeeded(stage);
            writeln!(f, "  {:<14} {:>9} {:>6.0}%", stage, format!("{k}/{n}"), pct(k))?;
        }
        let ok = self.successes();
        writeln!(f, "  {:<14} {:>9} {:>6.0}%", "task success", format!("{ok}/{n}"), pct(ok))?;
        let mut reasons: Vec<(String, usize)> = Vec::new();
        for r in self.reports.iter().filter(|r| !r.success) {
            match reasons.iter_mut().find(|(s, _)| *s == r.reason) {
                Some((_, c)) => *c += 1,
                None => reasons.push((r.reason.clone(), 1)),
            }
        }
        for (reason, count) in reasons {
            writeln!(f, "  failed {count}x: {reason}")?;
        }
        for line in &self.notes {
            writeln!(f, "  {line}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use falcon_common::msg::StageResult;

    use super::*;

    fn report(seed: u64, success: bool, stages: &[(&str, bool)]) -> EpisodeReport {
        EpisodeReport {
            task: "t2".into(),
            region: "center".into(),
            seed,
            success,
            reason: if success { "task done".into() } else { "time limit (60 s)".into() },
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
    fn markdown_rows_show_every_stage_and_the_task_success() {
        let mut t = StageTable::new("t", vec!["Navigation".into(), "Place Toy".into()]);
        t.push(report(1, true, &[("Navigation", true), ("Place Toy", true)]));
        t.push(report(2, false, &[("Navigation", false), ("Place Toy", true)]));
        assert_eq!(
            t.markdown_header(),
            "| task | base | arm | z_t | episodes | Navigation | Place Toy | task success |\n|---|---|---|---|---|---|---|---|"
        );
        assert_eq!(
            t.markdown_row("T2", "policy", "policy", "z_t"),
            "| T2 | policy | policy | z_t | 2 | 1 (50%) | 2 (100%) | 1 (50%) |"
        );
    }

    #[test]
    fn later_stages_count_although_an_earlier_one_failed() {
        let stages = ["Navigation", "Place Toy", "Close Drawer"];
        let mut table = StageTable::new("t2 center", stages.iter().map(|s| s.to_string()).collect());
        // The base stopped short, the arm still placed the toy and closed the drawer.
        table.push(report(0, true, &[("Navigation", false), ("Place Toy", true), ("Close Drawer", true)]));
        table.push(report(1, false, &[("Navigation", true), ("Place Toy", true), ("Close Drawer", false)]));
        assert_eq!([table.succeeded(stages[0]), table.succeeded(stages[1]), table.succeeded(stages[2])], [1, 2, 1]);
        assert_eq!(table.successes(), 1);
        let text = table.to_string();
        assert!(text.contains("Place Toy") && text.contains("2/2") && text.contains("100%"), "{text}");
        assert!(text.contains("task success") && text.contains("failed 1x: time limit"), "{text}");
    }
}
