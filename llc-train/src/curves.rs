//! The training record: one CSV row per iteration (flushed as it goes, so a crash keeps it) and PNG curves of
//! the return, the tracking errors and the fall rate.

use std::io::Write;
use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;
use serde::Serialize;

/// One iteration's figures.
#[derive(Debug, Clone, Default, Serialize)]
pub struct IterationLog {
    pub iteration: usize,
    pub env_steps: u64,
    /// Mean reward per policy step.
    pub mean_reward: f32,
    /// Mean return and length (seconds) of the episodes that ended this iteration.
    pub episode_return: f32,
    pub episode_s: f32,
    /// Falls per ended episode.
    pub fall_rate: f32,
    /// RMS velocity tracking errors over the rollout, m/s and rad/s.
    pub lin_vel_err: f32,
    pub yaw_rate_err: f32,
    pub surrogate: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub kl: f32,
    pub learning_rate: f64,
    pub action_std: f32,
    pub rollout_s: f32,
    pub update_s: f32,
    pub elapsed_s: f32,
}

const HEADER: &str = "iteration,env_steps,mean_reward,episode_return,episode_s,fall_rate,lin_vel_err,yaw_rate_err,surrogate,value_loss,entropy,kl,learning_rate,action_std,rollout_s,update_s,elapsed_s";

impl IterationLog {
    fn csv(&self) -> String {
        format!(
            "{},{},{:.5},{:.4},{:.2},{:.4},{:.4},{:.4},{:.5},{:.5},{:.4},{:.5},{:.3e},{:.4},{:.2},{:.2},{:.1}",
            self.iteration,
            self.env_steps,
            self.mean_reward,
            self.episode_return,
            self.episode_s,
            self.fall_rate,
            self.lin_vel_err,
            self.yaw_rate_err,
            self.surrogate,
            self.value_loss,
            self.entropy,
            self.kl,
            self.learning_rate,
            self.action_std,
            self.rollout_s,
            self.update_s,
            self.elapsed_s
        )
    }
}

/// Appends rows to `reward.csv` (a resumed run keeps the rows before its iteration).
pub struct CurveLog {
    file: std::fs::File,
    pub rows: Vec<IterationLog>,
}

impl CurveLog {
    pub fn open(path: &Path, resume_from: usize) -> anyhow::Result<Self> {
        let mut rows = Vec::new();
        if resume_from > 0 {
            if let Ok(text) = std::fs::read_to_string(path) {
                rows = parse(&text).into_iter().filter(|r| r.iteration < resume_from).collect();
            }
        }
        let mut file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        writeln!(file, "{HEADER}")?;
        for r in &rows {
            writeln!(file, "{}", r.csv())?;
        }
        Ok(Self { file, rows })
    }

    pub fn push(&mut self, row: IterationLog) -> anyhow::Result<()> {
        writeln!(self.file, "{}", row.csv())?;
        self.file.flush()?;
        self.rows.push(row);
        Ok(())
    }

    /// `reward.png` (return and mean reward) and `tracking.png` (errors and fall rate) in `dir`.
    pub fn plot(&self, dir: &Path) -> anyhow::Result<()> {
        let it = |f: fn(&IterationLog) -> f32| -> Vec<(f64, f64)> {
            self.rows.iter().map(|r| (r.iteration as f64, f(r) as f64)).collect()
        };
        line_png(
            &dir.join("reward.png"),
            "leg controller PPO: return per episode",
            "episode return",
            &[("episode return", it(|r| r.episode_return), BLUE)],
        )?;
        line_png(
            &dir.join("tracking.png"),
            "leg controller PPO: tracking and falls",
            "error / rate",
            &[
                ("lin vel RMS error (m/s)", it(|r| r.lin_vel_err), RGBColor(30, 90, 200)),
                ("yaw rate RMS error (rad/s)", it(|r| r.yaw_rate_err), RGBColor(200, 120, 0)),
                ("falls per episode", it(|r| r.fall_rate), RGBColor(200, 30, 30)),
            ],
        )
    }
}

fn parse(text: &str) -> Vec<IterationLog> {
    text.lines()
        .skip(1)
        .filter_map(|line| {
            let v: Vec<&str> = line.split(',').collect();
            let f = |i: usize| v.get(i).and_then(|s| s.parse::<f32>().ok());
            Some(IterationLog {
                iteration: v.first()?.parse().ok()?,
                env_steps: v.get(1)?.parse().ok()?,
                mean_reward: f(2)?,
                episode_return: f(3)?,
                episode_s: f(4)?,
                fall_rate: f(5)?,
                lin_vel_err: f(6)?,
                yaw_rate_err: f(7)?,
                surrogate: f(8)?,
                value_loss: f(9)?,
                entropy: f(10)?,
                kl: f(11)?,
                learning_rate: v.get(12)?.parse().ok()?,
                action_std: f(13)?,
                rollout_s: f(14)?,
                update_s: f(15)?,
                elapsed_s: f(16)?,
            })
        })
        .collect()
}

/// A labelled line: its name, `(x, y)` points and colour.
type Line<'a> = (&'a str, Vec<(f64, f64)>, RGBColor);

fn line_png(path: &Path, title: &str, y_desc: &str, series: &[Line]) -> anyhow::Result<()> {
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{e}");
    let all: Vec<(f64, f64)> = series.iter().flat_map(|s| s.1.iter().copied()).filter(|p| p.1.is_finite()).collect();
    anyhow::ensure!(!all.is_empty(), "nothing to plot");
    let x_max = all.iter().map(|p| p.0).fold(1.0, f64::max);
    let y_min = all.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let y_max = all.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let pad = ((y_max - y_min) * 0.1).max(1e-3);
    let root = BitMapBackend::new(path, (900, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let text = falcon_policy::plot::fonts();
    let mut builder = ChartBuilder::on(&root);
    builder.margin(12);
    if text {
        builder.caption(title, ("sans-serif", 22)).x_label_area_size(40).y_label_area_size(60);
    }
    let mut chart = builder.build_cartesian_2d(0.0..x_max, (y_min - pad)..(y_max + pad)).map_err(|e| err(&e))?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("iteration").y_desc(y_desc);
    } else {
        mesh.disable_x_axis().disable_y_axis();
    }
    mesh.draw().map_err(|e| err(&e))?;
    for (label, points, color) in series {
        let color = *color;
        chart
            .draw_series(LineSeries::new(points.iter().copied(), color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
