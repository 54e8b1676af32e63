//! PNGs of an experiment: overall success per region and method (bars, the paper's Fig. 5), and per method the
//! trunk's paths seen from above with the cabinet (green: the trial succeeded, red: it failed).

use std::path::Path;

use anyhow::Context;
use falcon_sim::world::cabinet;
use plotters::prelude::*;

use super::report::{Results, TASK_SUCCESS};
use super::store::TrialRecord;
use crate::plot_style::{err, PALETTE};

/// Grouped bars: one group per region (and `all`), one bar per method, height = task success (%).
pub fn success_bars(path: &Path, results: &Results) -> anyhow::Result<()> {
    let groups: Vec<String> = results.regions.iter().cloned().chain(["all".to_string()]).collect();
    let m = results.methods.len().max(1);
    let width = (groups.len() * (m + 1)) as f64;
    let root = BitMapBackend::new(path, (1000, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let text = falcon_policy::plot::fonts();
    let mut builder = ChartBuilder::on(&root);
    builder.margin(12);
    if text {
        builder
            .caption(format!("{}: task success per start region", results.task.to_uppercase()), ("sans-serif", 20))
            .x_label_area_size(40)
            .y_label_area_size(50);
    }
    let mut chart = builder.build_cartesian_2d(0.0..width, 0.0..105.0).map_err(err)?;
    let mut mesh = chart.configure_mesh();
    mesh.disable_x_mesh();
    if text {
        let stride = (m + 1) as f64;
        let label = move |x: &f64| {
            let g = (x / stride).floor() as usize;
            let centre = g as f64 * stride + m as f64 / 2.0;
            if (x - centre).abs() < 0.5 {
                groups.get(g).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        };
        mesh.x_labels(4 * (m + 1) * 4).x_label_formatter(&label).y_desc("task success (%)").draw().map_err(err)?;
    } else {
        mesh.disable_x_axis().disable_y_axis().draw().map_err(err)?;
    }
    let regions: Vec<String> = results.regions.iter().cloned().chain(["all".to_string()]).collect();
    for (j, (method, label)) in results.methods.iter().enumerate() {
        let color = PALETTE[j % PALETTE.len()];
        let bars: Vec<Rectangle<(f64, f64)>> = regions
            .iter()
            .enumerate()
            .filter_map(|(g, region)| {
                let cell = results.cell(method, region, TASK_SUCCESS)?;
                let x0 = (g * (m + 1) + j) as f64 + 0.5;
                Some(Rectangle::new([(x0, 0.0), (x0 + 0.9, 100.0 * cell.rate())], color.filled()))
            })
            .collect();
        chart
            .draw_series(bars)
            .map_err(err)?
            .label(label.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], color.filled()));
    }
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Every trial's trunk path of one method from above, with the cabinet's footprint; each path starts at a
/// circle.
pub fn trajectories(path: &Path, title: &str, trials: &[&TrialRecord]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (800, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let text = falcon_policy::plot::fonts();
    let mut builder = ChartBuilder::on(&root);
    builder.margin(12);
    if text {
        builder.caption(title, ("sans-serif", 20)).x_label_area_size(40).y_label_area_size(50);
    }
    let (x_range, y_range) = (-1.0f64..2.8, -1.9f64..1.9);
    let mut chart = builder.build_cartesian_2d(x_range, y_range).map_err(err)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("world x (m)").y_desc("world y (m)").draw().map_err(err)?;
    } else {
        mesh.disable_x_axis().disable_y_axis().draw().map_err(err)?;
    }
    let front = cabinet::FRONT_X as f64;
    let (depth, half) = (cabinet::DEPTH as f64, cabinet::HALF_WIDTH as f64);
    chart
        .draw_series([Rectangle::new([(front, -half), (front + depth, half)], RGBColor(150, 110, 70).filled())])
        .map_err(err)?;
    for trial in trials {
        let color = if trial.success { RGBColor(30, 160, 60) } else { RGBColor(210, 40, 40) };
        let points: Vec<(f64, f64)> = trial.path.iter().map(|p| (p[0] as f64, p[1] as f64)).collect();
        if let Some(start) = points.first() {
            chart.draw_series([Circle::new(*start, 4, color.filled())]).map_err(err)?;
        }
        chart.draw_series(LineSeries::new(points, color.stroke_width(2))).map_err(err)?;
    }
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::store::record;
    use super::*;

    #[test]
    fn both_plots_are_written_as_png() {
        let dir = std::env::temp_dir().join(format!("falcon-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let records = vec![
            record("falcon", "center", 0, &[("Navigation", true)]),
            record("falcon", "left", 0, &[("Navigation", false)]),
        ];
        let results = Results::new(
            "t1",
            vec![("falcon".into(), "FALCON".into())],
            vec!["center".into(), "left".into()],
            vec!["Navigation".into()],
            &records,
        );
        let bars = dir.join("success.png");
        success_bars(&bars, &results).unwrap();
        let paths = dir.join("paths.png");
        trajectories(&paths, "t1 falcon", &records.iter().collect::<Vec<_>>()).unwrap();
        for file in [bars, paths] {
            let bytes = std::fs::read(&file).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{}", file.display());
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
