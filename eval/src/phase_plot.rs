//! A PNG of the coordinator's phase belief `rho_t` (one line per phase), its progress `p_t`, and the true
//! phase the simulator measures (as `(k + 0.5) / K`, a step line) over one episode.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

use crate::episode::PhaseSample;
use crate::plot_style::{err, PALETTE};

/// Draws `samples` (time in seconds from the episode start) with the task's phase names.
pub fn phase_png(path: &Path, title: &str, phases: &[String], samples: &[PhaseSample]) -> anyhow::Result<()> {
    anyhow::ensure!(!samples.is_empty(), "no z_t to plot");
    let k = phases.len().max(1) as f64;
    let t_max = samples.iter().map(|s| s.time_s as f64).fold(1.0, f64::max);
    let root = BitMapBackend::new(path, (1000, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let text = falcon_policy::plot::fonts();
    let mut builder = ChartBuilder::on(&root);
    builder.margin(12);
    if text {
        builder.caption(title, ("sans-serif", 20)).x_label_area_size(40).y_label_area_size(50);
    }
    let mut chart = builder.build_cartesian_2d(0.0..t_max, 0.0..1.05).map_err(err)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("simulated time (s)").y_desc("rho_t, p_t, true phase");
    } else {
        mesh.disable_x_axis().disable_y_axis();
    }
    mesh.draw().map_err(err)?;
    let mut draw = |points: Vec<(f64, f64)>, color: RGBColor, width: u32, label: String| -> anyhow::Result<()> {
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(width)))
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(width)));
        Ok(())
    };
    for (j, name) in phases.iter().enumerate() {
        let points = samples.iter().filter_map(|s| s.rho.get(j).map(|r| (s.time_s as f64, *r as f64))).collect();
        draw(points, PALETTE[j % PALETTE.len()], 1, format!("rho: {name}"))?;
    }
    draw(samples.iter().map(|s| (s.time_s as f64, s.progress as f64)).collect(), BLACK, 3, "p_t".into())?;
    let truth: Vec<(f64, f64)> =
        samples.iter().filter_map(|s| s.true_phase.map(|p| (s.time_s as f64, (p as f64 + 0.5) / k))).collect();
    if !truth.is_empty() {
        draw(truth, RGBColor(220, 30, 30), 2, "true phase (k + 0.5) / K".into())?;
    }
    if text {
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(err)?;
    }
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
