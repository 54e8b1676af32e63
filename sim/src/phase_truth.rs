//! The ground-truth phase of a scene, for MEASURING the phase head (zero-shot CLIP accuracy, the coordinator's
//! phase estimate) only: it reads privileged simulator state, so nothing may train on it.
//!
//! Each phase name a task file may use has a *done* predicate on the scene ([`SceneState`]):
//!
//! | phase | done when |
//! |---|---|
//! | `move` | the trunk is within [`NEAR_PARK_M`] of the parking pose in front of the cabinet |
//! | `align` | the trunk is squarely in front of the drawer: within [`ALIGN_X_M`] / [`ALIGN_Y_M`] of the parking pose, heading within [`ALIGN_YAW_RAD`] |
//! | `open` | the top drawer is open by at least `stages::OPEN_ENOUGH` |
//! | `pick` | the toy is held and lifted `stages::LIFT` above its rest, or carried off the cabinet top |
//! | `place` | the toy rests inside the top drawer |
//! | `close` | the top drawer is closed (`stages::CLOSED_ENOUGH`) with the toy inside |
//!
//! The true phase is the one after the *latest* phase (in task order) whose predicate holds, capped at the last
//! phase; with none holding, the first. "Latest evidence" rather than "first phase not done" keeps the label
//! where the task is when an earlier fact stops holding (the base stepping in to reach the toy, the drawer
//! edging shut while the toy is carried).

use anyhow::{bail, Result};

use crate::caption::SceneState;
use crate::experts::base::PARK;
use crate::sim::SimWorld;
use crate::stages::{CLOSED_ENOUGH, LIFT, OPEN_ENOUGH};
use crate::world::{cabinet, toy, ToyState};

/// `move` is done within this planar distance of the parking pose (the base expert stops walking and squares
/// up within 0.35-0.5 m).
pub const NEAR_PARK_M: f32 = 0.5;
/// `align` is done within these bounds of the parking pose (the Navigation box of `stages.rs`, +-0.08 m in x,
/// widened by 2 cm: the base steps 7 cm in to pick).
pub const ALIGN_X_M: f32 = 0.10;
pub const ALIGN_Y_M: f32 = 0.12;
pub const ALIGN_YAW_RAD: f32 = 0.15;

/// The phase names [`phase_done`] knows.
pub const KNOWN_PHASES: [&str; 6] = ["move", "align", "open", "pick", "place", "close"];

/// Whether the named phase's done predicate holds (None: a name this module does not know).
pub fn phase_done(name: &str, s: &SceneState) -> Option<bool> {
    let (dx, dy) = (s.base_xy[0] - PARK[0], s.base_xy[1] - PARK[1]);
    let in_drawer = matches!(s.toy, ToyState::InDrawer { .. });
    Some(match name {
        "move" => (dx * dx + dy * dy).sqrt() <= NEAR_PARK_M,
        "align" => dx.abs() <= ALIGN_X_M && dy.abs() <= ALIGN_Y_M && s.base_yaw.abs() <= ALIGN_YAW_RAD,
        "open" => s.top_opening >= OPEN_ENOUGH,
        "pick" => {
            let lifted = s.toy_position.z >= cabinet::HEIGHT + toy::HALF_SIZE + LIFT;
            s.holding_toy() && (lifted || s.toy_position.x < cabinet::FRONT_X)
        }
        "place" => in_drawer,
        "close" => in_drawer && s.top_opening <= CLOSED_ENOUGH,
        _ => return None,
    })
}

/// Refuses phase names without a predicate, naming them.
pub fn check_phases<S: AsRef<str>>(names: &[S]) -> Result<()> {
    if names.is_empty() {
        bail!("true phase: the task has no phases");
    }
    for (i, name) in names.iter().enumerate() {
        if !KNOWN_PHASES.contains(&name.as_ref()) {
            bail!(
                "true phase: phases[{i}] `{}` has no ground-truth predicate (known: {})",
                name.as_ref(),
                KNOWN_PHASES.join(", ")
            );
        }
    }
    Ok(())
}

/// The true phase's index into `names` for scene `s` (see the module doc).
pub fn phase_of<S: AsRef<str>>(names: &[S], s: &SceneState) -> Result<usize> {
    check_phases(names)?;
    let latest_done = names.iter().rposition(|n| phase_done(n.as_ref(), s) == Some(true));
    Ok(latest_done.map_or(0, |k| (k + 1).min(names.len() - 1)))
}

/// The true phase of the world's scene: an index into its task's `phases`.
pub fn true_phase(world: &SimWorld) -> Result<usize> {
    let names: Vec<&str> = world.task.phases.iter().map(|p| p.name.as_str()).collect();
    phase_of(&names, &SceneState::of(world))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Iso;
    use nalgebra::Point3;

    const T1: [&str; 4] = ["move", "open", "pick", "place"];
    const T2: [&str; 4] = ["move", "align", "place", "close"];

    fn start_t1() -> SceneState {
        SceneState {
            base_xy: [-0.4, 0.1],
            base_yaw: 0.1,
            top_opening: 0.0,
            toy: ToyState::OnCabinet,
            toy_position: Point3::new(2.05, 0.0, 0.525),
            tcp: Point3::new(-0.1, 0.1, 0.75),
        }
    }

    fn held() -> ToyState {
        ToyState::Held { in_ee: Iso::translation(0.005, 0.0, 0.0) }
    }

    #[test]
    fn task_one_walks_through_its_phases() {
        let mut s = start_t1();
        assert_eq!(phase_of(&T1, &s).unwrap(), 0, "move");
        s.base_xy = [1.2, 0.05];
        assert_eq!(phase_of(&T1, &s).unwrap(), 1, "open: near the cabinet");
        s.top_opening = 0.10;
        assert_eq!(phase_of(&T1, &s).unwrap(), 1, "still opening");
        s.top_opening = 0.21;
        assert_eq!(phase_of(&T1, &s).unwrap(), 2, "pick: the drawer is open");
        s.toy = held();
        assert_eq!(phase_of(&T1, &s).unwrap(), 2, "grasped but not lifted yet");
        s.toy_position.z = 0.58;
        assert_eq!(phase_of(&T1, &s).unwrap(), 3, "place: lifted");
        s.toy_position = Point3::new(1.88, 0.0, 0.46);
        assert_eq!(phase_of(&T1, &s).unwrap(), 3, "place: lowered over the drawer");
        s.toy = ToyState::InDrawer { offset_x: 0.1, y: 0.0 };
        assert_eq!(phase_of(&T1, &s).unwrap(), 3, "placed: the last phase");
        // The base stepping back does not send a half-done task back to `move`.
        s = start_t1();
        s.top_opening = 0.25;
        assert_eq!(phase_of(&T1, &s).unwrap(), 2);
    }

    #[test]
    fn task_two_walks_through_its_phases() {
        let mut s = start_t1();
        s.toy = held();
        s.top_opening = 0.2;
        assert_eq!(phase_of(&T2, &s).unwrap(), 0, "move");
        s.base_xy = [1.1, 0.2];
        s.base_yaw = 0.4;
        assert_eq!(phase_of(&T2, &s).unwrap(), 1, "align: near but not square");
        s.base_xy = [1.45, 0.02];
        s.base_yaw = 0.05;
        assert_eq!(phase_of(&T2, &s).unwrap(), 2, "place: squarely in front");
        s.toy = ToyState::InDrawer { offset_x: 0.1, y: 0.0 };
        assert_eq!(phase_of(&T2, &s).unwrap(), 3, "close: the toy is in");
        s.top_opening = 0.0;
        assert_eq!(phase_of(&T2, &s).unwrap(), 3, "closed: the last phase");
    }

    #[test]
    fn unknown_phase_names_are_refused_by_index() {
        let e = phase_of(&["move", "dance"], &start_t1()).unwrap_err().to_string();
        assert!(e.contains("phases[1]") && e.contains("dance"), "{e}");
        assert!(phase_of::<&str>(&[], &start_t1()).is_err());
        assert_eq!(phase_done("dance", &start_t1()), None);
    }

    #[test]
    fn shipped_tasks_have_known_phases_and_start_in_the_first() {
        for (task, region) in [("t1", "center"), ("t2", "right")] {
            let spec = crate::sim::EpisodeSpec {
                task: crate::task::TaskDef::load(task).unwrap(),
                region: region.into(),
                seed: 4,
            };
            let world = SimWorld::new(&spec, falcon_common::config::BaseLimits::default()).unwrap();
            assert_eq!(true_phase(&world).unwrap(), 0, "{task}");
        }
    }
}
