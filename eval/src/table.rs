//! Stage-wise success over a set of episodes (the paper's tables).

use std::fmt;

use falcon_sim::episode::EpisodeReport;

/// How many episodes reached each stage, and the task success.
#[derive(Debug, Clone)]
pub struct StageTable {
    pub title: String,
    pub stages: Vec<String>,
    pub reports: Vec<EpisodeReport>,
}

impl StageTable {
    pub fn new(title: impl Into<String>, stages: Vec<String>) -> Self {
        Self { title: title.into(), stages, reports: Vec::new() }
    }

    pub fn push(&mut self, report: EpisodeReport) {
        self.reports.push(report);
    }

    pub fn episodes(&self) -> usize {
        self.reports.len()
    }

    /// Episodes whose stage `stage` succeeded.
    pub fn reached(&self, stage: &str) -> usize {
        self.reports.iter().filter(|r| r.reached(stage)).count()
    }

    pub fn successes(&self) -> usize {
        self.reports.iter().filter(|r| r.success).count()
    }

    /// Fraction in [0, 1] of episodes that reached `stage`.
    pub fn rate(&self, stage: &str) -> f64 {
        if self.reports.is_empty() {
            0.0
        } else {
            self.reached(stage) as f64 / self.reports.len() as f64
        }
    }
}

impl fmt::Display for StageTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.reports.len();
        let pct = |k: usize| if n == 0 { 0.0 } else { 100.0 * k as f64 / n as f64 };
        writeln!(f, "{}: {n} episodes", self.title)?;
        writeln!(f, "  {:<14} {:>9} {:>7}", "stage", "reached", "rate")?;
        for stage in &self.stages {
            let k = self.reached(stage);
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
        Ok(())
    }
}
