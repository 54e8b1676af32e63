//! Stage success predicates, on the simulator's privileged state. Which stages a task scores, in which order,
//! and which of them make task success are data (the task file's `stages` and `success`).
//!
//! Scoring, as the paper's Table I: every stage of the task is scored on its own, whether or not the stage
//! before it succeeded. Each step, every stage not yet scored is tested; a stage succeeds the first time its
//! predicate holds during the episode and stays succeeded (latched), at that time. So Navigation counts when the
//! base settled inside the manipulation-capable box at any time, even if it steps in later to reach; Pick up Toy
//! counts although the toy leaves the hand again to be placed. A base that stopped short fails Navigation while
//! Place Toy and Close Drawer can still succeed (the arm compensates, paper Sec. V-E). When the episode ends,
//! every stage that has not succeeded is reported failed, at the end time.
//!
//! The episode ends with task success as soon as every success stage has succeeded (without a `success` list:
//! every stage); stages that have not succeeded by then are reported failed.
//!
//! - **Navigation**: the trunk centre is inside the manipulation-capable box in front of the cabinet,
//!   x in [1.36, 1.52] m, |y| <= 0.12 m, |yaw| <= 0.15 rad, and the base has settled (planar speed <= 0.08 m/s).
//! - **Open Drawer**: the top drawer is open by at least 0.18 m (room for the toy in front of the carcass).
//! - **Pick up Toy**: the toy is held by the gripper and lifted at least 0.03 m above its resting height on the
//!   cabinet top.
//! - **Place Toy**: the toy has been released and rests inside the top drawer.
//! - **Close Drawer**: the top drawer is open by at most 0.01 m with the toy inside it.
//!
//! Trials fail on a collision (arm or gripper with the cabinet or drawer edges, body with the cabinet), on the toy
//! falling to the floor, or at the task's time limit.

use serde::{Deserialize, Serialize};

use crate::world::{toy, ToyState};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Stage {
    Navigation,
    OpenDrawer,
    PickToy,
    PlaceToy,
    CloseDrawer,
}

/// The manipulation-capable box of the Navigation predicate: x range, |y| and |yaw| bounds, settle speed.
pub const NAV_X: [f32; 2] = [1.36, 1.52];
pub const NAV_Y: f32 = 0.12;
pub const NAV_YAW: f32 = 0.15;
pub const NAV_SPEED: f32 = 0.08;
pub const OPEN_ENOUGH: f32 = 0.18;
pub const CLOSED_ENOUGH: f32 = 0.01;
pub const LIFT: f32 = 0.03;

impl Stage {
    pub const ALL: [Stage; 5] =
        [Stage::Navigation, Stage::OpenDrawer, Stage::PickToy, Stage::PlaceToy, Stage::CloseDrawer];

    /// The stage names a task file may use, for messages.
    pub fn known_names() -> String {
        Stage::ALL.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
    }

    pub fn parse(name: &str) -> Option<Stage> {
        Some(match name {
            "Navigation" => Stage::Navigation,
            "Open Drawer" => Stage::OpenDrawer,
            "Pick up Toy" => Stage::PickToy,
            "Place Toy" => Stage::PlaceToy,
            "Close Drawer" => Stage::CloseDrawer,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Stage::Navigation => "Navigation",
            Stage::OpenDrawer => "Open Drawer",
            Stage::PickToy => "Pick up Toy",
            Stage::PlaceToy => "Place Toy",
            Stage::CloseDrawer => "Close Drawer",
        }
    }
}

/// The privileged facts the predicates read.
#[derive(Debug, Clone, Copy)]
pub struct StageFacts {
    pub base_xy: [f32; 2],
    pub base_yaw: f32,
    pub base_speed: f32,
    pub top_opening: f32,
    pub toy: ToyState,
    pub toy_z: f32,
    pub cabinet_top_z: f32,
}

pub fn holds(stage: Stage, f: &StageFacts) -> bool {
    match stage {
        Stage::Navigation => {
            (NAV_X[0]..=NAV_X[1]).contains(&f.base_xy[0])
                && f.base_xy[1].abs() <= NAV_Y
                && f.base_yaw.abs() <= NAV_YAW
                && f.base_speed <= NAV_SPEED
        }
        Stage::OpenDrawer => f.top_opening >= OPEN_ENOUGH,
        Stage::PickToy => matches!(f.toy, ToyState::Held { .. }) && f.toy_z >= f.cabinet_top_z + toy::HALF_SIZE + LIFT,
        Stage::PlaceToy => matches!(f.toy, ToyState::InDrawer { .. }),
        Stage::CloseDrawer => f.top_opening <= CLOSED_ENOUGH && matches!(f.toy, ToyState::InDrawer { .. }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Iso;

    fn facts() -> StageFacts {
        StageFacts {
            base_xy: [1.45, 0.0],
            base_yaw: 0.0,
            base_speed: 0.0,
            top_opening: 0.0,
            toy: ToyState::OnCabinet,
            toy_z: 0.525,
            cabinet_top_z: 0.5,
        }
    }

    #[test]
    fn navigation_needs_pose_heading_and_rest() {
        assert!(holds(Stage::Navigation, &facts()));
        assert!(!holds(Stage::Navigation, &StageFacts { base_xy: [1.0, 0.0], ..facts() }));
        assert!(!holds(Stage::Navigation, &StageFacts { base_yaw: 0.3, ..facts() }));
        assert!(!holds(Stage::Navigation, &StageFacts { base_speed: 0.3, ..facts() }));
    }

    #[test]
    fn manipulation_stages() {
        assert!(!holds(Stage::OpenDrawer, &StageFacts { top_opening: 0.17, ..facts() }));
        assert!(holds(Stage::OpenDrawer, &StageFacts { top_opening: 0.2, ..facts() }));
        let held = ToyState::Held { in_ee: Iso::identity() };
        assert!(!holds(Stage::PickToy, &StageFacts { toy: held, ..facts() }), "not lifted yet");
        assert!(holds(Stage::PickToy, &StageFacts { toy: held, toy_z: 0.56, ..facts() }));
        let inside = ToyState::InDrawer { offset_x: 0.1, y: 0.0 };
        assert!(holds(Stage::PlaceToy, &StageFacts { toy: inside, ..facts() }));
        assert!(!holds(Stage::CloseDrawer, &StageFacts { toy: inside, top_opening: 0.05, ..facts() }));
        assert!(holds(Stage::CloseDrawer, &StageFacts { toy: inside, top_opening: 0.0, ..facts() }));
    }
}
