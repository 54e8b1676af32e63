//! The pretraining loss curve as a PNG.

use std::path::Path;

use anyhow::{anyhow, ensure, Context, Result};
use plotters::prelude::*;

/// System fonts tried for labels (none is bundled; without one the plot keeps its lines and drops the text).
const FONTS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

fn have_font() -> bool {
    static READY: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *READY.get_or_init(|| {
        FONTS.iter().filter_map(|p| std::fs::read(p).ok()).any(|bytes| {
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
        })
    })
}

/// Per-step loss (thin) and its running mean over `window` steps (thick) against the step.
pub fn loss_curve_png(path: &Path, title: &str, losses: &[f32], window: usize) -> Result<()> {
    ensure!(!losses.is_empty(), "loss_curve_png: no losses");
    let window = window.max(1);
    let smooth: Vec<(f64, f64)> = (0..losses.len())
        .map(|i| {
            let lo = (i + 1).saturating_sub(window);
            let part = &losses[lo..=i];
            (i as f64, part.iter().map(|&v| v as f64).sum::<f64>() / part.len() as f64)
        })
        .collect();
    let y_max = losses.iter().copied().fold(0f32, f32::max) as f64 * 1.05;
    let root = BitMapBackend::new(path, (900, 540)).into_drawing_area();
    let e = |e: DrawingAreaErrorKind<_>| anyhow!("loss plot: {e}");
    root.fill(&WHITE).map_err(e)?;
    let text = have_font();
    let mut builder = ChartBuilder::on(&root);
    builder.margin(12);
    if text {
        builder.caption(title, ("sans-serif", 22)).x_label_area_size(40).y_label_area_size(60);
    }
    let mut chart = builder.build_cartesian_2d(0.0..losses.len().max(2) as f64, 0.0..y_max.max(1e-3)).map_err(e)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("step").y_desc("symmetric InfoNCE loss");
    } else {
        mesh.disable_x_axis().disable_y_axis();
    }
    mesh.draw().map_err(e)?;
    let raw = losses.iter().enumerate().map(|(i, &v)| (i as f64, v as f64));
    chart.draw_series(LineSeries::new(raw, RGBColor(150, 170, 220).stroke_width(1))).map_err(e)?;
    chart.draw_series(LineSeries::new(smooth, RGBColor(20, 60, 160).stroke_width(3))).map_err(e)?;
    root.present().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
