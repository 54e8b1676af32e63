//! `falcon-sim picture`: a top-down PNG of a task's room, like the paper's Fig. 4: floor and walls, the
//! cabinet footprint with the top drawer (drawn open), the task's start regions, the Navigation target box
//! and the base (trunk x, y) trajectories of expert episodes from each region, green for a success and red
//! for a failure. The picture has no text (no font backend); [`colour_key`] describes it.

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use plotters::prelude::*;

use falcon_common::config::FalconConfig;

use crate::episode::{run_experts_observed, EpisodeReport, Tick};
use crate::sim::EpisodeSpec;
use crate::stages::{NAV_X, NAV_Y, OPEN_ENOUGH};
use crate::task::TaskDef;
use crate::world::{cabinet, ROOM_HALF};

/// Default picture side, pixels.
pub const DEFAULT_SIZE: u32 = 800;
/// A trajectory point every this many world steps (20 Hz).
const SAMPLE_EVERY: u64 = 5;
/// World margin around the room, metres.
const MARGIN: f32 = 0.2;

const FLOOR: RGBColor = RGBColor(236, 232, 222);
const OUTSIDE: RGBColor = RGBColor(255, 255, 255);
const WALL: RGBColor = RGBColor(70, 70, 80);
const CARCASS: RGBColor = RGBColor(120, 80, 45);
const DRAWER: RGBColor = RGBColor(215, 180, 125);
const HANDLE: RGBColor = RGBColor(40, 40, 50);
const NAV_BOX: RGBColor = RGBColor(0, 160, 200);
const SUCCESS: RGBColor = RGBColor(20, 160, 40);
const FAILURE: RGBColor = RGBColor(210, 30, 30);
const START: RGBColor = RGBColor(0, 0, 0);

/// Colour of a start region: center blue, left orange, right purple, others from a small palette.
pub fn region_colour(name: &str) -> RGBColor {
    match name {
        "center" => RGBColor(50, 100, 230),
        "left" => RGBColor(245, 150, 20),
        "right" => RGBColor(160, 60, 200),
        other => {
            let palette = [RGBColor(0, 170, 170), RGBColor(190, 190, 0), RGBColor(230, 90, 160)];
            palette[other.bytes().map(|b| b as usize).sum::<usize>() % palette.len()]
        }
    }
}

/// One expert episode's trunk path.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub region: String,
    pub seed: u64,
    pub success: bool,
    pub points: Vec<[f32; 2]>,
}

#[derive(Debug, Clone)]
pub struct PictureSummary {
    pub path: PathBuf,
    pub size: u32,
    pub task: String,
    /// Per region (sorted by name): episodes run and how many succeeded.
    pub regions: Vec<(String, u64, u64)>,
    pub trajectories: Vec<Trajectory>,
    pub reports: Vec<EpisodeReport>,
}

/// What each colour of the picture means (the picture itself has no text).
pub fn colour_key(task: &TaskDef) -> String {
    let hex = |c: RGBColor| format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2);
    let mut lines = vec![
        format!(
            "  {}  floor ({:.0} x {:.0} m room), x to the right, y up",
            hex(FLOOR),
            2.0 * ROOM_HALF,
            2.0 * ROOM_HALF
        ),
        format!("  {}  walls", hex(WALL)),
        format!("  {}  cabinet carcass (front face x = {:.2} m)", hex(CARCASS), cabinet::FRONT_X),
        format!("  {}  top drawer, drawn open (handle {})", hex(DRAWER), hex(HANDLE)),
        format!(
            "  {}  Navigation target box: x {:.2}..{:.2} m, |y| <= {:.2} m (trunk centre)",
            hex(NAV_BOX),
            NAV_X[0],
            NAV_X[1],
            NAV_Y
        ),
    ];
    for (name, r) in &task.regions {
        lines.push(format!(
            "  {}  start region {name}: x {:.2}..{:.2}, y {:.2}..{:.2}, yaw {:.0}..{:.0} deg",
            hex(region_colour(name)),
            r.x[0],
            r.x[1],
            r.y[0],
            r.y[1],
            r.yaw_deg[0],
            r.yaw_deg[1]
        ));
    }
    lines.push(format!("  {}  trunk trajectory of a successful episode", hex(SUCCESS)));
    lines.push(format!("  {}  trunk trajectory of a failed episode (ring: where it ended)", hex(FAILURE)));
    lines.push(format!("  {}  start points", hex(START)));
    lines.join("\n")
}

/// Runs `episodes` expert episodes (seeds 0..) from every start region of `task`, keeping the trunk paths.
pub fn trajectories(
    task: &TaskDef,
    episodes: u64,
    config: &FalconConfig,
) -> anyhow::Result<(Vec<Trajectory>, Vec<EpisodeReport>)> {
    let mut paths = Vec::new();
    let mut reports = Vec::new();
    for region in task.regions.keys() {
        for seed in 0..episodes {
            let spec = EpisodeSpec { task: task.clone(), region: region.clone(), seed };
            let mut points = Vec::new();
            let mut observe = |tick: &Tick| {
                if tick.world.steps.is_multiple_of(SAMPLE_EVERY) {
                    let p = tick.world.base_pose();
                    points.push([p.x, p.y]);
                }
                Ok(())
            };
            let report = run_experts_observed(&spec, config, Some(&mut observe))?;
            paths.push(Trajectory { region: region.clone(), seed, success: report.success, points });
            reports.push(report);
        }
    }
    Ok((paths, reports))
}

/// Runs the episodes and draws the picture to `out` (`size` x `size` pixels).
pub fn picture(
    task: &TaskDef,
    episodes: u64,
    out: &Path,
    size: u32,
    config: &FalconConfig,
) -> anyhow::Result<PictureSummary> {
    anyhow::ensure!((64..=8192).contains(&size), "picture size {size} outside 64..=8192");
    let (trajectories, reports) = trajectories(task, episodes, config)?;
    draw(task, &trajectories, out, size)?;
    let regions = task
        .regions
        .keys()
        .map(|name| {
            let of: Vec<_> = trajectories.iter().filter(|t| &t.region == name).collect();
            (name.clone(), of.len() as u64, of.iter().filter(|t| t.success).count() as u64)
        })
        .collect();
    Ok(PictureSummary { path: out.to_path_buf(), size, task: task.id.clone(), regions, trajectories, reports })
}

/// Draws the room, regions, target box and `trajectories` to a PNG.
pub fn draw(task: &TaskDef, trajectories: &[Trajectory], out: &Path, size: u32) -> anyhow::Result<()> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let err = |e: DrawingAreaErrorKind<_>| anyhow!("drawing {}: {e}", out.display());
    let root = BitMapBackend::new(out, (size, size)).into_drawing_area();
    let half = ROOM_HALF + MARGIN;
    let scale = size as f32 / (2.0 * half);
    // World (x, y) -> pixel: x to the right, y up.
    let px = |x: f32, y: f32| (((x + half) * scale).round() as i32, ((half - y) * scale).round() as i32);
    let rect = |x0: f32, y0: f32, x1: f32, y1: f32| [px(x0.min(x1), y0.max(y1)), px(x0.max(x1), y0.min(y1))];
    let filled = |c: RGBColor| ShapeStyle { color: c.to_rgba(), filled: true, stroke_width: 1 };
    let faint = |c: RGBColor, a: f64| ShapeStyle { color: c.mix(a), filled: true, stroke_width: 1 };
    let line = |c: RGBColor, w: u32| ShapeStyle { color: c.to_rgba(), filled: false, stroke_width: w };

    root.fill(&OUTSIDE).map_err(err)?;
    root.draw(&Rectangle::new(rect(-ROOM_HALF, -ROOM_HALF, ROOM_HALF, ROOM_HALF), filled(FLOOR))).map_err(err)?;
    // Walls: 5 cm thick (at least 3 px).
    let t = (0.05f32).max(3.0 / scale);
    let (a, b) = (ROOM_HALF, ROOM_HALF + t);
    for [x0, y0, x1, y1] in [[-b, -b, b, -a], [-b, a, b, b], [-b, -b, -a, b], [a, -b, b, b]] {
        root.draw(&Rectangle::new(rect(x0, y0, x1, y1), filled(WALL))).map_err(err)?;
    }
    // Start regions: translucent fill, solid outline.
    for (name, r) in &task.regions {
        let c = region_colour(name);
        root.draw(&Rectangle::new(rect(r.x[0], r.y[0], r.x[1], r.y[1]), faint(c, 0.3))).map_err(err)?;
        root.draw(&Rectangle::new(rect(r.x[0], r.y[0], r.x[1], r.y[1]), line(c, 2))).map_err(err)?;
    }
    // Cabinet carcass and the top drawer, open.
    let (fx, hw) = (cabinet::FRONT_X, cabinet::HALF_WIDTH);
    root.draw(&Rectangle::new(rect(fx, -hw, fx + cabinet::DEPTH, hw), filled(CARCASS))).map_err(err)?;
    let opening = task.start.drawer_opening[1].clamp(OPEN_ENOUGH, cabinet::MAX_OPENING);
    let front = fx - opening;
    let dw = hw - cabinet::PANEL;
    root.draw(&Rectangle::new(rect(front, -dw, front + cabinet::DRAWER_DEPTH, dw), filled(DRAWER))).map_err(err)?;
    root.draw(&Rectangle::new(rect(front, -dw, front + cabinet::DRAWER_DEPTH, dw), line(CARCASS, 1))).map_err(err)?;
    let hh = cabinet::HANDLE_HALF_WIDTH;
    root.draw(&Rectangle::new(rect(front - cabinet::HANDLE_OUT, -hh, front, hh), filled(HANDLE))).map_err(err)?;
    // Navigation target box.
    root.draw(&Rectangle::new(rect(NAV_X[0], -NAV_Y, NAV_X[1], NAV_Y), faint(NAV_BOX, 0.25))).map_err(err)?;
    root.draw(&Rectangle::new(rect(NAV_X[0], -NAV_Y, NAV_X[1], NAV_Y), line(NAV_BOX, 2))).map_err(err)?;
    // Trajectories: failures first, so successes stay visible where they overlap.
    let dot = ((size as f32 / 250.0).round() as i32).max(2);
    for success in [false, true] {
        for tr in trajectories.iter().filter(|t| t.success == success) {
            let c = if success { SUCCESS } else { FAILURE };
            let points: Vec<(i32, i32)> = tr.points.iter().map(|p| px(p[0], p[1])).collect();
            root.draw(&PathElement::new(points.clone(), line(c, 2))).map_err(err)?;
            if let (Some(&first), Some(&last)) = (points.first(), points.last()) {
                root.draw(&Circle::new(first, dot, filled(START))).map_err(err)?;
                if !success {
                    root.draw(&Circle::new(last, dot + 2, line(c, 2))).map_err(err)?;
                }
            }
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

impl std::fmt::Display for PictureSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "wrote {} ({s}x{s} px), task {}", self.path.display(), self.task, s = self.size)?;
        for (region, n, ok) in &self.regions {
            writeln!(f, "  {region:<8} {ok}/{n} expert episodes succeeded")?;
        }
        Ok(())
    }
}
