//! The arm expert: for the current stage it plans a short sequence of tool-centre-point waypoints in the
//! world frame (from privileged object poses) and follows it to the end before planning the next stage, so a
//! stage's predicate firing mid-motion never cuts a motion short. Targets go out in the arm base frame, as
//! an arm policy's would, so body motion (height, pitch) is compensated for.

use std::collections::VecDeque;

use nalgebra::{Translation3, UnitQuaternion, Vector3};

use falcon_common::msg::{ArmTarget, CommandSource};
use falcon_robot::iso_to_pose;

use crate::geom::Iso;
use crate::sim::SimWorld;
use crate::stages::Stage;
use crate::world::cabinet;

const OPEN: f32 = 0.08;
const CLOSED: f32 = 0.0;
/// Waypoint reached within this distance of the tool centre point.
const TOLERANCE: f32 = 0.012;
/// Give up waiting for a waypoint after this long and take the next one.
const WAYPOINT_TIMEOUT_S: f32 = 4.0;

#[derive(Debug, Clone, Copy)]
struct Waypoint {
    tcp: Iso,
    gripper: f32,
    /// Extra time to hold once reached (gripper closing/opening).
    dwell_s: f32,
    /// Cartesian speed limit of the approach, m/s (None: the arm driver's own limit). Slow final approaches
    /// keep the tool on a straight line near the edge of the workspace, where joint rates saturate.
    speed: Option<f32>,
}

/// Slow final approach to a grasp, m/s.
const APPROACH_SPEED: f32 = 0.06;
/// Cartesian speed of v4's move from the ready pose to the pre-grasp, m/s: about 25 ticks at 10 Hz, each
/// heading at the toy from where the tool is, where the fast move of v2 is one policy chunk decided from
/// the ready pose, whose wrist view shows the toy a few pixels wide on the horizon.
const SERVO_SPEED: f32 = 0.10;
/// Tool pitch of the pick approach, degrees down.
const PICK_PITCH_DEG: f32 = 20.0;
/// Tool pitch and dwell of the look at the cabinet top before the pick, degrees down and seconds.
const LOOK_PITCH_DEG: f32 = 30.0;
const LOOK_DWELL_S: f32 = 0.4;
/// Attempts per stage before the expert gives up (a missed grasp is retried from the start of the plan).
const MAX_ATTEMPTS: u32 = 3;

/// A revision of the expert's pick and place plans. The shipped checkpoints were trained on demonstrations
/// of different revisions (models/README.md), and `falcon eval --train-into` trains every other method on
/// the demonstrations of the checkpoint it is compared with, so a collection names the revision it needs
/// (`falcon collect --arm-plan`). Opening and closing the drawer are the same in all of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ArmPlan {
    /// 2026-12-19: a level pick approach from the front; the toy is carried down inside the drawer and let
    /// go there (`models/t2`, its ablations and the no-`z_t` Task 2 pair were trained on these).
    V1,
    /// 2026-12-22: the pick pitched 20 degrees down, the tool 2 cm above the toy's centre; the toy is let go
    /// 4.5 cm above the drawer over the middle of the gap between its front and the cabinet (`models/t1`).
    V2,
    /// The pick after a look at the cabinet top from above its front edge, down onto the pre-grasp from
    /// above; the toy let go at one spot 6 cm in front of the cabinet for every opening (the default).
    #[default]
    V3,
    /// v2 with the move from the ready pose to the pre-grasp slowed to [`SERVO_SPEED`]: the wrist camera
    /// sees the toy grow ahead of the tool tick by tick, so every tick of the approach shows where to go.
    V4,
}

impl ArmPlan {
    pub const ALL: [ArmPlan; 4] = [ArmPlan::V1, ArmPlan::V2, ArmPlan::V3, ArmPlan::V4];

    pub fn name(self) -> &'static str {
        match self {
            ArmPlan::V1 => "v1",
            ArmPlan::V2 => "v2",
            ArmPlan::V3 => "v3",
            ArmPlan::V4 => "v4",
        }
    }
}

impl std::str::FromStr for ArmPlan {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> anyhow::Result<ArmPlan> {
        ArmPlan::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| {
            anyhow::anyhow!(
                "unknown arm plan {s:?}: one of v1 (2026-12-19), v2 (2026-12-22), v3 (the default), v4 (2026-12-25)"
            )
        })
    }
}

#[derive(Debug, Clone)]
pub struct ArmExpert {
    plan: VecDeque<Waypoint>,
    planned_for: Option<Stage>,
    current: Option<Waypoint>,
    since_s: f32,
    reached_at: Option<f32>,
    home: Option<Iso>,
    /// The target sent last (moves towards slow waypoints at their speed).
    commanded: Option<Iso>,
    attempts: u32,
    seq: u64,
    hesitation: Option<Hesitation>,
    /// The stage being waited for and until when (sim seconds).
    waiting: Option<(Stage, f32)>,
    revision: ArmPlan,
}

/// A pause before each manipulation stage, drawn per episode and stage in `[0, max_s)`. For collection:
/// demonstrations in which the arm starts each stage late teach a base policy to wait for what it sees (the
/// drawer open, the toy lifted) rather than for a time, and the arm policy to start from a still base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hesitation {
    pub max_s: f32,
    pub seed: u64,
}

impl Hesitation {
    /// This episode's pause before `stage`, seconds.
    pub fn delay_s(&self, stage: Stage) -> f32 {
        // splitmix64 of the seed and the stage: independent draws per stage, the same on every run.
        let mut z = self.seed ^ (stage as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        self.max_s * ((z >> 40) as f32 / (1u64 << 24) as f32)
    }
}

impl Default for ArmExpert {
    fn default() -> Self {
        Self::new()
    }
}

/// Tool axis forward and pitched `deg` down, fingers closing across a horizontal handle bar. The grasp is
/// nearly level (the handle is far), the pull ends pitched 45 degrees so the wrist rides above the handle and
/// the arm can fold far enough to open the drawer.
fn handle_grip(deg: f32) -> UnitQuaternion<f32> {
    pitched(deg) * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::FRAC_PI_2)
}

/// Tool axis forward, pitched down by `deg`.
fn pitched(deg: f32) -> UnitQuaternion<f32> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), deg.to_radians())
}

fn at(x: f32, y: f32, z: f32, r: UnitQuaternion<f32>) -> Iso {
    Iso::from_parts(Translation3::new(x, y, z), r)
}

impl ArmExpert {
    pub fn new() -> Self {
        Self {
            plan: VecDeque::new(),
            planned_for: None,
            current: None,
            since_s: 0.0,
            reached_at: None,
            home: None,
            commanded: None,
            attempts: 0,
            seq: 0,
            hesitation: None,
            waiting: None,
            revision: ArmPlan::default(),
        }
    }

    /// An expert that pauses before each manipulation stage ([`Hesitation`]).
    pub fn hesitating(hesitation: Hesitation) -> Self {
        Self { hesitation: Some(hesitation), ..Self::new() }
    }

    /// The same expert planning its picks and places by `revision`.
    pub fn with_plan(self, revision: ArmPlan) -> Self {
        Self { revision, ..self }
    }

    /// Whether the pause before `stage` is still running at `now`.
    fn hesitate(&mut self, stage: Stage, now: f32) -> bool {
        let Some(h) = self.hesitation else { return false };
        if stage == Stage::Navigation {
            return false;
        }
        let until = match self.waiting {
            Some((s, t)) if s == stage => t,
            _ => {
                let t = now + h.delay_s(stage);
                self.waiting = Some((stage, t));
                t
            }
        };
        now < until
    }

    fn wp(tcp: Iso, gripper: f32, dwell_s: f32) -> Waypoint {
        Waypoint { tcp, gripper, dwell_s, speed: None }
    }

    fn slow(tcp: Iso, gripper: f32, dwell_s: f32) -> Waypoint {
        Waypoint { tcp, gripper, dwell_s, speed: Some(APPROACH_SPEED) }
    }

    fn plan_stage(&mut self, stage: Stage, world: &SimWorld) {
        let d = *world.cabinet.top();
        let toy = world.toy.position;
        let home_rel = self.home.unwrap_or_else(|| world.ee_in_arm_base());
        let home = world.arm_base_to_world() * home_rel;
        let mut plan = Vec::new();
        match stage {
            Stage::Navigation => {}
            Stage::OpenDrawer => {
                let h = d.handle();
                let g = handle_grip(10.0);
                plan.push(Self::wp(at(h.x - 0.10, h.y, h.z, g), OPEN, 0.0));
                plan.push(Self::slow(at(h.x + 0.005, h.y, h.z, g), OPEN, 0.0));
                plan.push(Self::wp(at(h.x + 0.005, h.y, h.z, g), CLOSED, 0.6));
                let g = handle_grip(45.0);
                let pulled = h.x + 0.005 - (0.21 - d.opening).max(0.0);
                plan.push(Self::wp(at(pulled, h.y, h.z, g), CLOSED, 0.2));
                plan.push(Self::wp(at(pulled, h.y, h.z, g), OPEN, 0.6));
            }
            Stage::PickToy => match self.revision {
                ArmPlan::V1 => {
                    // A horizontal approach from the front: the toy sits at the edge of the arm's reach.
                    let r = pitched(0.0);
                    plan.push(Self::wp(at(toy.x - 0.09, toy.y, toy.z + 0.02, r), OPEN, 0.0));
                    plan.push(Self::slow(at(toy.x, toy.y, toy.z + 0.01, r), OPEN, 0.0));
                    plan.push(Self::wp(at(toy.x, toy.y, toy.z + 0.01, r), CLOSED, 0.6));
                    plan.push(Self::wp(at(toy.x - 0.03, toy.y, toy.z + 0.09, r), CLOSED, 0.0));
                }
                ArmPlan::V2 | ArmPlan::V3 | ArmPlan::V4 => {
                    // From the front, pitched down: the toy sits at the edge of the arm's reach, just behind the
                    // cabinet's front edge. Pitching the tool raises the gripper body above that edge (2.5-3 cm
                    // clearance against 1.2 cm level), so a policy a centimetre low still clears it.
                    // v3 first looks from above the cabinet's front edge, the same pose wherever the toy is: from
                    // the ready pose the wrist camera sees the cabinet top edge-on (the toy a few pixels on the
                    // horizon), from there the whole area the toy may sit in.
                    let r = pitched(PICK_PITCH_DEG);
                    let axis = r * Vector3::x();
                    let grasp = Vector3::new(toy.x, toy.y, toy.z + 0.02);
                    let pre = grasp - 0.08 * axis;
                    if self.revision == ArmPlan::V3 {
                        plan.push(Self::wp(
                            at(cabinet::FRONT_X - 0.12, 0.0, world.cabinet.top_z() + 0.16, pitched(LOOK_PITCH_DEG)),
                            OPEN,
                            LOOK_DWELL_S,
                        ));
                        // Down onto the pre-grasp from above: a joint-space move straight from the look dips the
                        // fingers towards the cabinet's front edge.
                        plan.push(Self::wp(at(pre.x, pre.y, pre.z + 0.04, r), OPEN, 0.0));
                        plan.push(Self::slow(at(pre.x, pre.y, pre.z, r), OPEN, 0.0));
                    } else if self.revision == ArmPlan::V4 {
                        plan.push(Waypoint {
                            speed: Some(SERVO_SPEED),
                            ..Self::wp(at(pre.x, pre.y, pre.z, r), OPEN, 0.0)
                        });
                    } else {
                        plan.push(Self::wp(at(pre.x, pre.y, pre.z, r), OPEN, 0.0));
                    }
                    plan.push(Self::slow(at(grasp.x, grasp.y, grasp.z, r), OPEN, 0.0));
                    plan.push(Self::wp(at(grasp.x, grasp.y, grasp.z, r), CLOSED, 0.6));
                    plan.push(Self::wp(at(toy.x - 0.03, toy.y, toy.z + 0.09, r), CLOSED, 0.0));
                }
            },
            Stage::PlaceToy => {
                let r = pitched(45.0);
                let (x, above, release) = match self.revision {
                    // Down inside the drawer, 11 cm behind its front.
                    ArmPlan::V1 => ((d.front_x() + 0.11).min(cabinet::FRONT_X - 0.04), 0.10, -0.02),
                    // Above the drawer, over the middle of the gap between its front and the cabinet: the wrist
                    // never goes down past the drawer's edges (a partly opened drawer leaves a narrow gap).
                    ArmPlan::V2 | ArmPlan::V4 => {
                        let x =
                            (0.5 * (d.front_x() + cabinet::FRONT_X)).clamp(d.front_x() + 0.05, cabinet::FRONT_X - 0.04);
                        (x, 0.12, 0.045)
                    }
                    // Above the drawer, 6 cm in front of the cabinet: one spot for every opening from 8 cm up,
                    // so a policy whose pull fell short still hits the gap it left.
                    ArmPlan::V3 => {
                        ((cabinet::FRONT_X - 0.06).clamp(d.front_x() + 0.03, cabinet::FRONT_X - 0.04), 0.12, 0.045)
                    }
                };
                plan.push(Self::wp(at(x - 0.02, 0.0, d.z_max + above, r), CLOSED, 0.0));
                plan.push(Self::wp(at(x, 0.0, d.z_max + release, r), CLOSED, 0.0));
                plan.push(Self::wp(at(x, 0.0, d.z_max + release, r), OPEN, 0.5));
                plan.push(Self::wp(at(x - 0.04, 0.0, d.z_max + 0.12, r), OPEN, 0.0));
            }
            Stage::CloseDrawer => {
                // Pitched down so the wrist passes above the drawer front while the fingers push its face.
                let r = pitched(30.0);
                let z = d.z_max - 0.015;
                plan.push(Self::wp(at(d.front_x() - 0.07, 0.0, z, r), CLOSED, 0.0));
                plan.push(Self::wp(at(d.front_x() - 0.02, 0.0, z, r), CLOSED, 0.0));
                plan.push(Self::wp(at(cabinet::FRONT_X - 0.012, 0.0, z, r), CLOSED, 0.3));
                plan.push(Self::wp(at(cabinet::FRONT_X - 0.10, 0.0, z + 0.04, r), CLOSED, 0.0));
            }
        }
        // Every plan ends back at the ready pose the arm started in.
        if stage != Stage::Navigation {
            let last_gripper = plan.last().map(|w| w.gripper).unwrap_or(OPEN);
            plan.push(Self::wp(home, last_gripper, 0.0));
        }
        self.plan = plan.into();
        self.planned_for = Some(stage);
    }

    /// This tick's end-effector target in the arm base frame (None: hold the current pose).
    pub fn act(&mut self, world: &SimWorld) -> Option<ArmTarget> {
        let now = world.time_s;
        if self.home.is_none() {
            self.home = Some(world.ee_in_arm_base());
        }
        if self.current.is_none() && self.plan.is_empty() {
            if let Some(stage) = world.stage() {
                if self.planned_for != Some(stage) {
                    if self.hesitate(stage, now) {
                        return None;
                    }
                    self.attempts = 1;
                    self.plan_stage(stage, world);
                } else if self.attempts < MAX_ATTEMPTS && stage != Stage::Navigation {
                    // The plan ran out but the stage is not done (a missed grasp): try again.
                    self.attempts += 1;
                    self.plan_stage(stage, world);
                }
            }
        }
        if self.current.is_none() {
            self.current = self.plan.pop_front();
            self.since_s = now;
            self.reached_at = None;
        }
        let wp = self.current?;
        let tcp = world.ee_to_world();
        let close = (tcp.translation.vector - wp.tcp.translation.vector).norm() <= TOLERANCE
            && (world.gripper_opening() - wp.gripper).abs() < 0.004;
        if close && self.reached_at.is_none() {
            self.reached_at = Some(now);
        }
        let dwell_done = self.reached_at.is_some_and(|t| now - t >= wp.dwell_s);
        if dwell_done || now - self.since_s > WAYPOINT_TIMEOUT_S {
            self.current = None;
        }
        self.seq += 1;
        let goal = match (wp.speed, self.commanded) {
            (Some(v), Some(last)) => step_towards(&last, &wp.tcp, v * 0.1),
            _ => wp.tcp,
        };
        self.commanded = Some(goal);
        let in_arm = world.arm_base_to_world().inverse() * goal;
        Some(ArmTarget {
            seq: self.seq,
            stamp_ns: 0,
            source: CommandSource::Policy,
            pose: iso_to_pose(&in_arm),
            gripper: wp.gripper,
        })
    }
}

/// Moves `from` towards `to` by at most `max_step` metres (rotation interpolated by the same fraction).
fn step_towards(from: &Iso, to: &Iso, max_step: f32) -> Iso {
    let d = (to.translation.vector - from.translation.vector).norm();
    if d <= max_step || d < 1e-6 {
        return *to;
    }
    from.lerp_slerp(to, max_step / d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hesitation_draws_differ_by_stage_and_seed_and_stay_in_range() {
        let h = |seed| Hesitation { max_s: 2.0, seed };
        let stages = [Stage::OpenDrawer, Stage::PickToy, Stage::PlaceToy, Stage::CloseDrawer];
        let mut all = Vec::new();
        for seed in 0..50 {
            for s in stages {
                let d = h(seed).delay_s(s);
                assert!((0.0..2.0).contains(&d), "{d}");
                assert_eq!(d, h(seed).delay_s(s), "the same on every call");
                all.push(d);
            }
        }
        // 200 draws spread over the range (a uniform draw puts ~50 in each quarter).
        for q in 0..4 {
            let n = all.iter().filter(|&&d| (d / 0.5) as usize == q).count();
            assert!((25..=75).contains(&n), "quarter {q}: {n} of 200");
        }
        assert_ne!(h(1).delay_s(Stage::OpenDrawer), h(1).delay_s(Stage::PickToy));
    }
}
