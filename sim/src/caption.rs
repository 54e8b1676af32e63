//! Captions of the scene for pretraining the embedded CLIP, written from the simulator's state (where the
//! robot stands, the drawer, the toy, the gripper), never from a task file's phase prompts: the phase head's
//! zero-shot use of the prompts is then a test of what CLIP learned, not of copied text.
//!
//! A caption is a few short clauses, one per fact, each binned into a few words (so identical scenes share a
//! caption and the text tower sees a small, regular language):
//! `cabinet far away, to the left; top drawer closed; toy on the cabinet top; gripper empty, near nothing`.
//! The longest caption is under 30 CLIP tokens (the embedded CLIP's context is 32).

use nalgebra::Point3;

use crate::base::wrap_angle;
use crate::sim::SimWorld;
use crate::world::{cabinet, Cabinet, ToyState};

/// The scene facts captions and the ground-truth phase are decided from (a copy of the simulator's state).
#[derive(Debug, Clone, Copy)]
pub struct SceneState {
    /// Trunk centre on the floor plane and heading (world frame, rad).
    pub base_xy: [f32; 2],
    pub base_yaw: f32,
    /// How far the top drawer is open, m (0 ..= `cabinet::MAX_OPENING`).
    pub top_opening: f32,
    pub toy: ToyState,
    pub toy_position: Point3<f32>,
    /// Tool centre point (between the fingers), world frame.
    pub tcp: Point3<f32>,
}

impl SceneState {
    pub fn of(world: &SimWorld) -> Self {
        let p = world.base_pose();
        Self {
            base_xy: [p.x, p.y],
            base_yaw: p.yaw,
            top_opening: world.cabinet.top().opening,
            toy: world.toy.state,
            toy_position: world.toy.position,
            tcp: Point3::from(world.ee_to_world().translation.vector),
        }
    }

    pub fn holding_toy(&self) -> bool {
        matches!(self.toy, ToyState::Held { .. })
    }

    /// Planar distance from the trunk centre to the middle of the cabinet's front face, m.
    pub fn distance_to_cabinet(&self) -> f32 {
        let (dx, dy) = (cabinet::FRONT_X - self.base_xy[0], -self.base_xy[1]);
        (dx * dx + dy * dy).sqrt()
    }

    /// Bearing of the cabinet's centre from the robot's heading, rad (positive: to the left).
    pub fn cabinet_bearing(&self) -> f32 {
        let centre_x = cabinet::FRONT_X + cabinet::DEPTH / 2.0;
        wrap_angle((-self.base_xy[1]).atan2(centre_x - self.base_xy[0]) - self.base_yaw)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Distance {
    Far,
    FewSteps,
    InFront,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Heading {
    Ahead,
    Left,
    Right,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DrawerOpening {
    Closed,
    Slightly,
    Half,
    Fully,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ToyPlace {
    CabinetTop,
    Gripper,
    Drawer,
    Floor,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Near {
    Handle,
    Toy,
    DrawerOpening,
    Nothing,
}

/// A caption's facts, binned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CaptionFacts {
    pub distance: Distance,
    pub heading: Heading,
    pub drawer: DrawerOpening,
    pub toy: ToyPlace,
    pub holding: bool,
    pub near: Near,
}

/// Bins (m, rad): beyond `FAR_M` from the cabinet front is far, within `IN_FRONT_M` right in front (the
/// parked trunk is 0.56 m from it); a bearing within `AHEAD_RAD` is ahead.
pub const FAR_M: f32 = 1.4;
pub const IN_FRONT_M: f32 = 0.8;
pub const AHEAD_RAD: f32 = 0.35;
/// Top drawer opening bins, m: closed below 1 cm, slightly below 10 cm, half below 22 cm, else fully open.
pub const OPENING_BINS: [f32; 3] = [0.01, 0.10, 0.22];
/// The gripper is near a thing within this distance of its tool centre point, m.
pub const NEAR_M: f32 = 0.07;

impl CaptionFacts {
    pub fn of(s: &SceneState) -> Self {
        let d = s.distance_to_cabinet();
        let distance = if d > FAR_M {
            Distance::Far
        } else if d > IN_FRONT_M {
            Distance::FewSteps
        } else {
            Distance::InFront
        };
        let b = s.cabinet_bearing();
        let heading = if b.abs() <= AHEAD_RAD {
            Heading::Ahead
        } else if b > 0.0 {
            Heading::Left
        } else {
            Heading::Right
        };
        let o = s.top_opening;
        let drawer = if o < OPENING_BINS[0] {
            DrawerOpening::Closed
        } else if o < OPENING_BINS[1] {
            DrawerOpening::Slightly
        } else if o < OPENING_BINS[2] {
            DrawerOpening::Half
        } else {
            DrawerOpening::Fully
        };
        let toy = match s.toy {
            ToyState::OnCabinet => ToyPlace::CabinetTop,
            ToyState::Held { .. } => ToyPlace::Gripper,
            ToyState::InDrawer { .. } => ToyPlace::Drawer,
            ToyState::OnFloor => ToyPlace::Floor,
        };
        Self { distance, heading, drawer, toy, holding: s.holding_toy(), near: near(s) }
    }

    /// The caption text.
    pub fn text(&self) -> String {
        let distance = match self.distance {
            Distance::Far => "cabinet far away",
            Distance::FewSteps => "cabinet a few steps away",
            Distance::InFront => "cabinet right in front",
        };
        let heading = match self.heading {
            Heading::Ahead => "ahead",
            Heading::Left => "to the left",
            Heading::Right => "to the right",
        };
        let drawer = match self.drawer {
            DrawerOpening::Closed => "top drawer closed",
            DrawerOpening::Slightly => "top drawer slightly open",
            DrawerOpening::Half => "top drawer half open",
            DrawerOpening::Fully => "top drawer fully open",
        };
        let toy = match self.toy {
            ToyPlace::CabinetTop => "toy on the cabinet top",
            ToyPlace::Gripper => "toy in the gripper",
            ToyPlace::Drawer => "toy inside the drawer",
            ToyPlace::Floor => "toy on the floor",
        };
        let holding = if self.holding { "gripper holding it" } else { "gripper empty" };
        let near = match self.near {
            Near::Handle => "near the drawer handle",
            Near::Toy => "near the toy",
            Near::DrawerOpening => "near the drawer opening",
            Near::Nothing => "near nothing",
        };
        format!("{distance}, {heading}; {drawer}; {toy}; {holding}, {near}")
    }

    /// Every combination of facts (for checking every caption fits the text tower's context).
    pub fn all() -> Vec<CaptionFacts> {
        let mut out = Vec::new();
        for distance in [Distance::Far, Distance::FewSteps, Distance::InFront] {
            for heading in [Heading::Ahead, Heading::Left, Heading::Right] {
                for drawer in
                    [DrawerOpening::Closed, DrawerOpening::Slightly, DrawerOpening::Half, DrawerOpening::Fully]
                {
                    for toy in [ToyPlace::CabinetTop, ToyPlace::Gripper, ToyPlace::Drawer, ToyPlace::Floor] {
                        for near in [Near::Handle, Near::Toy, Near::DrawerOpening, Near::Nothing] {
                            for holding in [false, true] {
                                out.push(CaptionFacts { distance, heading, drawer, toy, holding, near });
                            }
                        }
                    }
                }
            }
        }
        out
    }
}

/// What the gripper is near, in this order of precedence: the top drawer's handle, the toy (when not held),
/// the opening of the pulled-out drawer (above the part outside the carcass), or nothing.
fn near(s: &SceneState) -> Near {
    let top = *Cabinet::new(s.top_opening).top();
    if (s.tcp - top.handle()).norm() <= NEAR_M {
        return Near::Handle;
    }
    if !s.holding_toy() && (s.tcp - s.toy_position).norm() <= NEAR_M {
        return Near::Toy;
    }
    let over_opening = s.top_opening >= OPENING_BINS[0]
        && (top.front_x()..=cabinet::FRONT_X + 0.03).contains(&s.tcp.x)
        && s.tcp.y.abs() <= cabinet::HALF_WIDTH
        && (top.z_min..=top.z_max + 0.15).contains(&s.tcp.z);
    if over_opening {
        Near::DrawerOpening
    } else {
        Near::Nothing
    }
}

/// The caption of the world's current scene.
pub fn caption(world: &SimWorld) -> String {
    CaptionFacts::of(&SceneState::of(world)).text()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Iso;
    use crate::sim::EpisodeSpec;
    use crate::task::TaskDef;
    use falcon_common::config::BaseLimits;

    /// Parked in front of the cabinet, drawer closed, toy on the top, gripper at its ready pose.
    pub(crate) fn parked() -> SceneState {
        SceneState {
            base_xy: [1.44, 0.0],
            base_yaw: 0.0,
            top_opening: 0.0,
            toy: ToyState::OnCabinet,
            toy_position: Point3::new(2.05, 0.0, 0.525),
            tcp: Point3::new(1.75, 0.0, 0.75),
        }
    }

    #[test]
    fn start_of_each_task() {
        let world = |task: &str, region: &str| {
            let spec = EpisodeSpec { task: TaskDef::load(task).unwrap(), region: region.into(), seed: 3 };
            SimWorld::new(&spec, BaseLimits::default()).unwrap()
        };
        assert_eq!(
            caption(&world("t1", "center")),
            "cabinet far away, ahead; top drawer closed; toy on the cabinet top; gripper empty, near nothing"
        );
        let t2 = caption(&world("t2", "left"));
        // Task 2 starts holding the toy with the drawer 15-30 cm open.
        assert!(t2.starts_with("cabinet far away, "), "{t2}");
        assert!(t2.contains("toy in the gripper; gripper holding it"), "{t2}");
        assert!(t2.contains("top drawer half open") || t2.contains("top drawer fully open"), "{t2}");
    }

    #[test]
    fn distance_and_heading_bins() {
        let mut s = parked();
        assert_eq!(CaptionFacts::of(&s).distance, Distance::InFront);
        assert_eq!(CaptionFacts::of(&s).heading, Heading::Ahead);
        s.base_xy = [1.0, 0.0];
        assert_eq!(CaptionFacts::of(&s).distance, Distance::FewSteps);
        s.base_xy = [-0.4, 0.0];
        assert_eq!(CaptionFacts::of(&s).distance, Distance::Far);
        // Facing +y (turned left): the cabinet (at +x) is to the right, and the other way round.
        s.base_yaw = std::f32::consts::FRAC_PI_2;
        assert_eq!(CaptionFacts::of(&s).heading, Heading::Right);
        s.base_yaw = -1.0;
        assert_eq!(CaptionFacts::of(&s).heading, Heading::Left);
        // Standing off to the left (+y) facing +x: the cabinet is to the right.
        s.base_yaw = 0.0;
        s.base_xy = [0.5, 1.5];
        assert_eq!(CaptionFacts::of(&s).heading, Heading::Right);
    }

    #[test]
    fn drawer_toy_and_gripper() {
        let mut s = parked();
        for (opening, want) in [
            (0.0, DrawerOpening::Closed),
            (0.05, DrawerOpening::Slightly),
            (0.15, DrawerOpening::Half),
            (0.28, DrawerOpening::Fully),
        ] {
            s.top_opening = opening;
            assert_eq!(CaptionFacts::of(&s).drawer, want, "{opening}");
        }
        // At the handle of the closed drawer.
        s.top_opening = 0.0;
        s.tcp = Cabinet::new(0.0).top().handle();
        let f = CaptionFacts::of(&s);
        assert_eq!((f.near, f.holding, f.toy), (Near::Handle, false, ToyPlace::CabinetTop));
        // At the toy.
        s.tcp = s.toy_position + nalgebra::Vector3::new(-0.01, 0.0, 0.01);
        assert_eq!(CaptionFacts::of(&s).near, Near::Toy);
        // Holding it over the pulled-out drawer.
        s.top_opening = 0.25;
        s.toy = ToyState::Held { in_ee: Iso::translation(0.005, 0.0, 0.0) };
        s.tcp = Point3::new(1.88, 0.0, 0.46);
        s.toy_position = s.tcp;
        let f = CaptionFacts::of(&s);
        assert_eq!((f.near, f.holding, f.toy), (Near::DrawerOpening, true, ToyPlace::Gripper));
        assert_eq!(
            f.text(),
            "cabinet right in front, ahead; top drawer fully open; toy in the gripper; gripper holding it, near the \
             drawer opening"
        );
        // Placed: in the drawer, gripper empty; the toy on the floor.
        s.toy = ToyState::InDrawer { offset_x: 0.1, y: 0.0 };
        s.tcp = Point3::new(1.6, 0.0, 0.8);
        let f = CaptionFacts::of(&s);
        assert_eq!((f.toy, f.holding, f.near), (ToyPlace::Drawer, false, Near::Nothing));
        s.toy = ToyState::OnFloor;
        assert_eq!(CaptionFacts::of(&s).toy, ToyPlace::Floor);
    }

    #[test]
    fn every_caption_is_distinct_and_short() {
        let all = CaptionFacts::all();
        let texts: std::collections::HashSet<String> = all.iter().map(|f| f.text()).collect();
        assert_eq!(texts.len(), all.len());
        // Words and punctuation marks: each is at least one CLIP token, and these plain words are one each. The
        // shipped CLIP's context is 32 tokens, two of them the start and end markers.
        let longest = texts.iter().map(|t| t.split_whitespace().count() + t.matches([',', ';']).count()).max();
        assert!(longest.unwrap() <= 30, "{longest:?}");
    }
}
