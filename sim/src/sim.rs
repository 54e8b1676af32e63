//! The simulated world: one episode of a task, stepped at a fixed `dt`. It consumes exactly what a real robot's
//! drivers consume (`a_quad` for the LLC, arm joint targets) and produces what real sensors produce (states,
//! camera poses for rendering), plus the privileged facts the experts and the stage predicates read.

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use falcon_common::config::{BaseLimits, FalconConfig, SimBase};
use falcon_common::msg::{ArmState, BaseState, StageResult, ARM_JOINTS};
use falcon_robot::{pose_to_iso, ArmKinematics};

use crate::base::{BaseDynamics, BasePose, TrackingBase};
use crate::geom::{Iso, Obb};
use crate::legged_base::LeggedBase;
use crate::stages::{self, Stage, StageFacts};
use crate::task::TaskDef;
use crate::world::{cabinet, toy, Cabinet, Toy, ToyState};
use falcon_robot::model::{Geometry, RobotModel};

/// Physics and arm-servo step (100 Hz, the arm driver's rate).
pub const DT: f32 = 0.01;
/// Arm joint servo speed limit, rad/s.
const JOINT_SPEED: f32 = 2.5;
/// Gripper finger speed, m/s (opening).
const GRIPPER_SPEED: f32 = 0.15;
/// A closing gripper attaches an object whose grasp point is this close to the tool centre point.
const GRASP_RADIUS: f32 = 0.035;
/// Opening below which the gripper counts as closed on an object, and above which it releases.
const CLOSED_BELOW: f32 = 0.045;
const OPEN_ABOVE: f32 = 0.06;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Grasp {
    Free,
    Toy,
    /// Holding the top drawer's handle; `offset_x` = ee.x - handle.x at the grasp.
    Handle {
        offset_x: f32,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub success: bool,
    pub reason: String,
}

/// Where and how an episode starts.
#[derive(Debug, Clone)]
pub struct EpisodeSpec {
    pub task: TaskDef,
    pub region: String,
    pub seed: u64,
}

pub struct SimWorld {
    pub task: TaskDef,
    pub spec_region: String,
    pub seed: u64,
    rng: StdRng,
    pub time_s: f32,
    pub steps: u64,
    base: Box<dyn BaseDynamics>,
    robot: RobotModel,
    kinematics: ArmKinematics,
    arm_q: [f32; ARM_JOINTS],
    arm_target: [f32; ARM_JOINTS],
    gripper: f32,
    gripper_target: f32,
    pub cabinet: Cabinet,
    pub toy: Toy,
    grasp: Grasp,
    stages: Vec<Stage>,
    /// When each stage's predicate first held (None: not yet), indexed like `stages`.
    stage_done_at: Vec<Option<f32>>,
    /// The stages scored so far, in task order: while the episode runs, those that have succeeded; once it
    /// has ended, every stage of the task (those that never succeeded as failed, at the end time).
    pub stage_results: Vec<StageResult>,
    pub outcome: Option<Outcome>,
    /// World poses of the robot's links after the last step, indexed like `robot.link_visuals()`.
    link_poses: Vec<Iso>,
    last_base_command: [f32; 5],
    /// When the toy was let go over the floor: (time, gripper target, base speed), for the failure message.
    toy_dropped: Option<(f32, f32, f32)>,
}

/// The arm's starting joint configuration: tucked above the trunk, tool forward.
pub const ARM_HOME: [f32; ARM_JOINTS] = [0.0, -0.35, 0.9, 0.0, -0.55, 0.0];

impl SimWorld {
    /// The world with the tracking base model (`sim.base = "tracking"`) under `limits`.
    pub fn new(spec: &EpisodeSpec, limits: BaseLimits) -> anyhow::Result<SimWorld> {
        let robot = RobotModel::embedded()?;
        let base = Box::new(TrackingBase::new(limits, robot.standing_legs()));
        Self::with_base(spec, robot, base)
    }

    /// The world with the base model `config.sim.base` chose: the tracking model, or the legged simulation
    /// driven by the learned controller `llc.policy`.
    pub fn from_config(spec: &EpisodeSpec, config: &FalconConfig) -> anyhow::Result<SimWorld> {
        match config.sim.base {
            SimBase::Tracking => Self::new(spec, config.limits.base.clone()),
            SimBase::Legged => {
                let robot = RobotModel::embedded()?;
                let base = Box::new(LeggedBase::from_config(config, &robot)?);
                Self::with_base(spec, robot, base)
            }
        }
    }

    fn with_base(spec: &EpisodeSpec, robot: RobotModel, base: Box<dyn BaseDynamics>) -> anyhow::Result<SimWorld> {
        let kinematics = ArmKinematics::embedded()?;
        let mut world = SimWorld {
            task: spec.task.clone(),
            spec_region: spec.region.clone(),
            seed: spec.seed,
            rng: StdRng::seed_from_u64(spec.seed),
            time_s: 0.0,
            steps: 0,
            base,
            robot,
            kinematics,
            arm_q: ARM_HOME,
            arm_target: ARM_HOME,
            gripper: 0.08,
            gripper_target: 0.08,
            cabinet: Cabinet::new(0.0),
            toy: Toy { position: Point3::origin(), yaw: 0.0, state: ToyState::OnCabinet },
            grasp: Grasp::Free,
            stages: spec.task.stages().to_vec(),
            stage_done_at: vec![None; spec.task.stages().len()],
            stage_results: Vec::new(),
            outcome: None,
            link_poses: Vec::new(),
            last_base_command: [0.0, 0.0, 0.0, 0.0, 0.30],
            toy_dropped: None,
        };
        world.reset()?;
        Ok(world)
    }

    /// Draws the episode's start from the seed: base pose in the region, drawer opening, toy placement.
    fn reset(&mut self) -> anyhow::Result<()> {
        let region = self.task.region(&self.spec_region)?.clone();
        let start = self.task.start.clone();
        let rng = &mut self.rng;
        let draw = |rng: &mut StdRng, r: [f32; 2]| if r[0] < r[1] { rng.random_range(r[0]..=r[1]) } else { r[0] };
        let pose = BasePose {
            x: draw(rng, region.x),
            y: draw(rng, region.y),
            yaw: draw(rng, region.yaw_deg).to_radians(),
            pitch: 0.0,
            height: 0.30,
        };
        self.cabinet = Cabinet::new(draw(rng, start.drawer_opening));
        let toy_xy = [draw(rng, start.toy_x), draw(rng, start.toy_y)];
        let toy_yaw = rng.random_range(-0.3..0.3);
        self.base.reset(pose, &mut self.rng);
        self.update_links();
        if start.holding_toy {
            // Held at the toy's width. (Starting shut, 0.0, was tried: the gripper then reads the same while
            // carrying as while closing the drawer, and arm policies trained on those demonstrations pushed at
            // the drawer with the toy still in hand, 0 of 50 against 20 of 50: models/README.md.)
            self.gripper = 0.04;
            self.gripper_target = 0.04;
            // The toy sits between the fingers, slightly ahead of the tool centre point.
            let in_ee = Iso::translation(0.005, 0.0, 0.0);
            self.toy = Toy { position: Point3::origin(), yaw: 0.0, state: ToyState::Held { in_ee } };
            self.grasp = Grasp::Toy;
            self.update_toy();
        } else {
            let z = self.cabinet.top_z() + toy::HALF_SIZE;
            self.toy = Toy { position: Point3::new(toy_xy[0], toy_xy[1], z), yaw: toy_yaw, state: ToyState::OnCabinet };
        }
        Ok(())
    }

    // ---- frames -------------------------------------------------------------------------------------------

    pub fn base_pose(&self) -> BasePose {
        self.base.pose()
    }

    pub fn trunk_to_world(&self) -> Iso {
        let p = self.base.pose();
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p.yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), p.pitch);
        Iso::from_parts(Translation3::new(p.x, p.y, p.height), rotation)
    }

    pub fn arm_base_to_world(&self) -> Iso {
        self.trunk_to_world() * self.robot.trunk_to_arm_base()
    }

    /// Tool centre point in the arm base frame.
    pub fn ee_in_arm_base(&self) -> Iso {
        pose_to_iso(&self.kinematics.fk(&self.arm_q))
    }

    pub fn ee_to_world(&self) -> Iso {
        self.arm_base_to_world() * self.ee_in_arm_base()
    }

    /// World pose of a named robot frame (cameras, `arm_base`, `ee`) after the last step.
    pub fn frame(&self, name: &str) -> Option<Iso> {
        self.robot.frame(name)
    }

    pub fn robot(&self) -> &RobotModel {
        &self.robot
    }

    pub fn link_poses(&self) -> &[Iso] {
        &self.link_poses
    }

    pub fn gripper_opening(&self) -> f32 {
        self.gripper
    }

    /// The stage the task is at: the first in task order that has not succeeded yet (None: all have). This is
    /// what the scripted experts work on; scoring does not depend on it (every stage is tested every step).
    pub fn stage(&self) -> Option<Stage> {
        self.stages.iter().zip(&self.stage_done_at).find(|(_, at)| at.is_none()).map(|(s, _)| *s)
    }

    /// Whether `stage` has succeeded so far in this episode (false for a stage the task does not score).
    pub fn stage_succeeded(&self, stage: Stage) -> bool {
        self.stages.iter().zip(&self.stage_done_at).any(|(s, at)| *s == stage && at.is_some())
    }

    pub fn stages(&self) -> &[Stage] {
        &self.stages
    }

    pub fn done(&self) -> bool {
        self.outcome.is_some()
    }

    pub fn kinematics(&self) -> &ArmKinematics {
        &self.kinematics
    }

    pub fn arm_joints(&self) -> [f32; ARM_JOINTS] {
        self.arm_q
    }

    fn update_links(&mut self) {
        let (legs, _) = self.base.legs();
        self.link_poses = self.robot.link_poses(&self.trunk_to_world(), &legs, &self.arm_q, self.gripper);
    }

    fn update_toy(&mut self) {
        match self.toy.state {
            ToyState::Held { in_ee } => {
                let pose = self.ee_to_world() * in_ee;
                self.toy.position = Point3::from(pose.translation.vector);
                self.toy.yaw = pose.rotation.euler_angles().2;
            }
            ToyState::InDrawer { offset_x, y } => {
                let d = self.cabinet.top();
                self.toy.position = Point3::new(d.front_x() + offset_x, y, d.floor_z() + toy::HALF_SIZE);
            }
            ToyState::OnCabinet | ToyState::OnFloor => {}
        }
    }

    // ---- observations -------------------------------------------------------------------------------------

    pub fn arm_state(&self, seq: u64, stamp_ns: u64) -> ArmState {
        ArmState {
            seq,
            stamp_ns,
            ee_pose: self.kinematics.fk(&self.arm_q),
            joint_positions: self.arm_q,
            gripper: self.gripper,
        }
    }

    pub fn base_state(&self, seq: u64, stamp_ns: u64) -> BaseState {
        let p = self.base.pose();
        let t = self.base.twist();
        let (legs, leg_v) = self.base.legs();
        let g_body = self.trunk_to_world().rotation.inverse() * Vector3::new(0.0, 0.0, -1.0);
        BaseState {
            seq,
            stamp_ns,
            velocity: [t.vx, t.vy, t.wz],
            pitch: p.pitch,
            height: p.height,
            projected_gravity: [g_body.x, g_body.y, g_body.z],
            angular_velocity: self.base.angular_velocity(),
            joint_positions: legs,
            joint_velocities: leg_v,
        }
    }

    pub fn facts(&self) -> StageFacts {
        let p = self.base.pose();
        let t = self.base.twist();
        StageFacts {
            base_xy: [p.x, p.y],
            base_yaw: p.yaw,
            base_speed: (t.vx * t.vx + t.vy * t.vy).sqrt(),
            top_opening: self.cabinet.top().opening,
            toy: self.toy.state,
            toy_z: self.toy.position.z,
            cabinet_top_z: self.cabinet.top_z(),
        }
    }

    /// The last `a_quad` the base was given.
    pub fn last_base_command(&self) -> [f32; 5] {
        self.last_base_command
    }

    // ---- stepping -----------------------------------------------------------------------------------------

    /// Sets the arm joint targets and gripper opening (what the arm driver's joint commands carry).
    pub fn command_arm(&mut self, joints: [f32; ARM_JOINTS], gripper: f32) {
        if joints.iter().all(|q| q.is_finite()) && gripper.is_finite() {
            self.arm_target = joints;
            self.gripper_target = gripper.clamp(0.0, 0.08);
        }
    }

    /// Advances the world by one [`DT`] under the base command `a_quad`.
    pub fn step(&mut self, a_quad: [f32; 5]) {
        if self.outcome.is_some() {
            return;
        }
        let a_quad = if a_quad.iter().all(|v| v.is_finite()) { a_quad } else { [0.0, 0.0, 0.0, 0.0, 0.30] };
        self.last_base_command = a_quad;
        self.base.step(a_quad, DT, &mut self.rng);
        if let Some(why) = self.base.fault() {
            self.time_s += DT;
            self.steps += 1;
            self.fail(why);
            return;
        }
        let max_dq = JOINT_SPEED * DT;
        for i in 0..ARM_JOINTS {
            self.arm_q[i] += (self.arm_target[i] - self.arm_q[i]).clamp(-max_dq, max_dq);
        }
        let max_dg = GRIPPER_SPEED * DT;
        self.gripper += (self.gripper_target - self.gripper).clamp(-max_dg, max_dg);
        self.update_links();
        self.update_grasp();
        self.update_toy();
        self.time_s += DT;
        self.steps += 1;
        self.check_collisions();
        self.evaluate_stages();
    }

    fn update_grasp(&mut self) {
        let ee = self.ee_to_world();
        let tcp = Point3::from(ee.translation.vector);
        let closing = self.gripper_target < CLOSED_BELOW;
        match self.grasp {
            Grasp::Free => {
                if closing && self.gripper <= CLOSED_BELOW {
                    if matches!(self.toy.state, ToyState::OnCabinet | ToyState::InDrawer { .. })
                        && (tcp - self.toy.position).norm() <= GRASP_RADIUS
                    {
                        let in_ee = ee.inverse()
                            * Iso::translation(self.toy.position.x, self.toy.position.y, self.toy.position.z);
                        self.toy.state = ToyState::Held { in_ee };
                        self.grasp = Grasp::Toy;
                    } else if (tcp - self.cabinet.top().handle_nearest(&tcp)).norm() <= GRASP_RADIUS {
                        self.grasp = Grasp::Handle { offset_x: tcp.x - self.cabinet.top().handle().x };
                    }
                }
                self.push_drawer(&tcp);
            }
            Grasp::Toy => {
                if self.gripper_target > OPEN_ABOVE {
                    self.release_toy();
                    self.grasp = Grasp::Free;
                }
            }
            Grasp::Handle { offset_x } => {
                let on_bar = self.cabinet.top().handle_nearest(&tcp);
                let off_axis = ((tcp.y - on_bar.y).powi(2) + (tcp.z - on_bar.z).powi(2)).sqrt();
                if self.gripper_target > OPEN_ABOVE || off_axis > 0.06 {
                    self.grasp = Grasp::Free;
                } else {
                    // The drawer slides on its rail with the hand: only x follows.
                    let handle_x = tcp.x - offset_x;
                    let front_x = handle_x + cabinet::HANDLE_OUT;
                    self.cabinet.top_mut().opening = (cabinet::FRONT_X - front_x).clamp(0.0, cabinet::MAX_OPENING);
                }
            }
        }
    }

    /// A gripper (open or closed) pressing on the top drawer's front face from outside pushes the drawer in.
    fn push_drawer(&mut self, tcp: &Point3<f32>) -> bool {
        let d = *self.cabinet.top();
        let on_face = tcp.y.abs() <= cabinet::HALF_WIDTH - 0.02 && tcp.z >= d.z_min && tcp.z <= d.z_max;
        let front = d.front_x();
        if on_face && d.opening > 0.0 && tcp.x > front - 0.012 && tcp.x < front + 0.05 {
            let new_front = (tcp.x + 0.012).min(cabinet::FRONT_X);
            self.cabinet.top_mut().opening = (cabinet::FRONT_X - new_front).clamp(0.0, cabinet::MAX_OPENING);
            return true;
        }
        false
    }

    /// Drops the toy onto whatever is below it.
    fn release_toy(&mut self) {
        let p = self.toy.position;
        let d = *self.cabinet.top();
        let interior = d.interior();
        let inside_xy = p.x >= interior.pose.translation.x - interior.half.x
            && p.x <= interior.pose.translation.x + interior.half.x
            && p.y.abs() <= interior.half.y;
        if inside_xy && p.z >= d.floor_z() && p.z <= d.z_max + 0.12 && p.x < cabinet::FRONT_X {
            self.toy.state = ToyState::InDrawer { offset_x: p.x - d.front_x(), y: p.y };
        } else if self.cabinet.over_top(&p) && p.z >= self.cabinet.top_z() {
            self.toy.state = ToyState::OnCabinet;
            self.toy.position.z = self.cabinet.top_z() + toy::HALF_SIZE;
        } else {
            self.toy.state = ToyState::OnFloor;
            self.toy.position.z = toy::HALF_SIZE;
            let t = self.base.twist();
            self.toy_dropped = Some((self.time_s, self.gripper_target, t.vx.hypot(t.vy)));
        }
    }

    fn check_collisions(&mut self) {
        let mut obstacles: Vec<(Obb, &'static str)> = Vec::with_capacity(24);
        for b in self.cabinet.carcass() {
            obstacles.push((b, "cabinet"));
        }
        for d in &self.cabinet.drawers {
            for p in d.panels() {
                obstacles.push((p, "drawer edge"));
            }
        }
        let pushing_front = self.cabinet.top().panels()[0];
        for (i, visual) in self.robot.link_visuals().iter().enumerate() {
            let Some(link_pose) = self.link_poses.get(i) else { continue };
            let half = match visual.geometry {
                Geometry::Box { size } => Vector3::new(size[0], size[1], size[2]) / 2.0,
                Geometry::Cylinder { radius, length } => Vector3::new(radius, radius, length / 2.0),
                Geometry::Sphere { radius } => Vector3::new(radius, radius, radius),
            };
            let obb = Obb::new(*link_pose * visual.origin, half);
            let part = body_part(&visual.link);
            for (obstacle, what) in &obstacles {
                let is_top_front = obstacle.pose == pushing_front.pose && obstacle.half == pushing_front.half;
                if part == BodyPart::Gripper && is_top_front {
                    // Pushing the drawer shut with the gripper is how Task 2 is solved, not a collision.
                    continue;
                }
                if part != BodyPart::Trunk
                    && *what == "drawer edge"
                    && self.grasp_is_handle()
                    && part == BodyPart::Gripper
                {
                    continue;
                }
                if obb.intersects(obstacle) {
                    let who = match part {
                        BodyPart::Trunk => "body",
                        BodyPart::Arm => "arm",
                        BodyPart::Gripper => "gripper",
                    };
                    self.fail(format!("collision: {who} ({}) hit the {what}", visual.link));
                    return;
                }
            }
        }
    }

    /// Whether the gripper holds the top drawer's handle.
    pub fn grasp_is_handle(&self) -> bool {
        matches!(self.grasp, Grasp::Handle { .. })
    }

    fn fail(&mut self, reason: String) {
        self.end(Outcome { success: false, reason });
    }

    /// Ends the episode: from now on every stage is reported, those that never succeeded as failed.
    fn end(&mut self, outcome: Outcome) {
        if self.outcome.is_none() {
            self.stage_results = self.scored_stages(true);
            self.outcome = Some(outcome);
        }
    }

    /// Stage results in task order: the succeeded stages, and with `all` the others as failed now.
    fn scored_stages(&self, all: bool) -> Vec<StageResult> {
        self.stages
            .iter()
            .zip(&self.stage_done_at)
            .filter(|(_, at)| all || at.is_some())
            .map(|(stage, at)| StageResult {
                stage: stage.name().into(),
                success: at.is_some(),
                at_s: at.unwrap_or(self.time_s),
            })
            .collect()
    }

    /// Scores every stage on its own (see `stages.rs`): a stage succeeds the first time its predicate holds,
    /// whatever the stages before it did. Task success once every success stage has succeeded.
    fn evaluate_stages(&mut self) {
        if self.outcome.is_some() {
            return;
        }
        if self.toy.state == ToyState::OnFloor {
            // When and how it was let go: a policy that opens early and a collision read differently.
            let when = self.toy_dropped.map_or(String::new(), |(t, g, v)| {
                format!(" (let go at {t:.1} s, gripper target {g:.3} m, base moving at {v:.2} m/s)")
            });
            self.fail(format!("the toy fell to the floor{when}"));
            return;
        }
        let facts = self.facts();
        let mut scored = false;
        for (stage, at) in self.stages.iter().zip(self.stage_done_at.iter_mut()) {
            if at.is_none() && stages::holds(*stage, &facts) {
                *at = Some(self.time_s);
                scored = true;
            }
        }
        if scored {
            self.stage_results = self.scored_stages(false);
        }
        let missing: Vec<&str> =
            self.task.success_stages().iter().filter(|s| !self.stage_succeeded(**s)).map(|s| s.name()).collect();
        if missing.is_empty() {
            let not_succeeded: Vec<&str> =
                self.stages.iter().filter(|s| !self.stage_succeeded(**s)).map(|s| s.name()).collect();
            let reason = if not_succeeded.is_empty() {
                "all stages done".to_string()
            } else {
                format!("task done; stages that did not succeed: {}", not_succeeded.join(", "))
            };
            self.end(Outcome { success: true, reason });
        } else if self.time_s >= self.task.time_limit_s {
            self.fail(format!("time limit ({} s): not done: {}", self.task.time_limit_s, missing.join(", ")));
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BodyPart {
    Trunk,
    Arm,
    Gripper,
}

fn body_part(link: &str) -> BodyPart {
    if link.starts_with("gripper") || link.contains("finger") || link == "ee" || link.contains("wrist_camera") {
        BodyPart::Gripper
    } else if link.starts_with("arm") || link.contains("link") {
        BodyPart::Arm
    } else {
        BodyPart::Trunk
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STAND: [f32; 5] = [0.0, 0.0, 0.0, 0.0, 0.30];

    fn world(task: TaskDef) -> SimWorld {
        let spec = EpisodeSpec { task, region: "center".into(), seed: 1 };
        SimWorld::new(&spec, BaseLimits::default()).unwrap()
    }

    /// Puts the held toy into the open top drawer, as if the arm had reached it from where the base stands.
    fn toy_into_drawer(world: &mut SimWorld) {
        world.toy.state = ToyState::InDrawer { offset_x: 0.12, y: 0.0 };
        world.grasp = Grasp::Free;
        world.update_toy();
    }

    fn result(world: &SimWorld, stage: Stage) -> &StageResult {
        world.stage_results.iter().find(|r| r.stage == stage.name()).unwrap_or_else(|| panic!("{stage:?} missing"))
    }

    #[test]
    fn task_two_starts_holding_the_toy_and_only_an_opening_command_past_the_threshold_releases_it() {
        let mut w = world(TaskDef::load("t2").unwrap());
        assert_eq!((w.gripper_opening(), w.gripper_target), (0.04, 0.04), "held at the toy's width");
        w.command_arm(w.arm_q, 0.0);
        w.step(STAND);
        assert!(matches!(w.toy.state, ToyState::Held { .. }), "closing on a held toy keeps it");
        let joints = w.arm_q;
        // Slack in a commanded opening up to the release threshold keeps the toy.
        w.command_arm(joints, OPEN_ABOVE - 0.005);
        for _ in 0..50 {
            w.step(STAND);
        }
        assert!(matches!(w.toy.state, ToyState::Held { .. }) && w.grasp == Grasp::Toy, "{:?}", w.toy.state);
        w.command_arm(joints, 0.08);
        w.step(STAND);
        assert!(!matches!(w.toy.state, ToyState::Held { .. }) && w.grasp == Grasp::Free, "{:?}", w.toy.state);
        // Let go over the floor: the failure says when and with which command, so a policy's early opening
        // reads differently from a collision.
        w.step(STAND);
        let outcome = w.outcome.clone().expect("a dropped toy ends the episode");
        assert!(!outcome.success, "{outcome:?}");
        let when = "let go at 0.5 s, gripper target 0.080 m, base moving at 0.00 m/s";
        assert!(outcome.reason.contains(when), "{}", outcome.reason);
    }

    #[test]
    fn later_stages_succeed_although_the_base_never_navigated() {
        let mut w = world(TaskDef::load("t2").unwrap());
        w.step(STAND);
        assert!(w.stage_results.is_empty() && !w.done(), "nothing scored at the start: {:?}", w.stage_results);
        // The base stays in the start region, far short of the Navigation box; the toy lands in the drawer.
        toy_into_drawer(&mut w);
        w.step(STAND);
        assert!(w.stage_succeeded(Stage::PlaceToy) && !w.stage_succeeded(Stage::Navigation), "{:?}", w.toy);
        assert_eq!(w.stage(), Some(Stage::Navigation), "the first stage not yet succeeded");
        assert!(!w.done(), "the drawer is still open");
        w.cabinet.top_mut().opening = 0.0;
        w.step(STAND);
        let outcome = w.outcome.clone().expect("Task 2 is done once the toy is in the closed drawer");
        assert!(outcome.success && outcome.reason.contains("Navigation"), "{outcome:?}");
        let names: Vec<&str> = w.stage_results.iter().map(|r| r.stage.as_str()).collect();
        assert_eq!(names, ["Navigation", "Place Toy", "Close Drawer"], "every stage reported, in task order");
        assert!(!result(&w, Stage::Navigation).success);
        assert!(result(&w, Stage::PlaceToy).success && result(&w, Stage::CloseDrawer).success);
        assert!(result(&w, Stage::PlaceToy).at_s < result(&w, Stage::CloseDrawer).at_s);
    }

    #[test]
    fn without_a_success_list_every_stage_is_needed() {
        let text = include_str!("../../tasks/t2.toml");
        let every_stage: String = text.lines().filter(|l| !l.starts_with("success =")).collect::<Vec<_>>().join("\n");
        let mut task = TaskDef::parse(&every_stage, "t2-every-stage.toml").unwrap();
        task.time_limit_s = 0.2;
        let mut w = world(task);
        toy_into_drawer(&mut w);
        w.cabinet.top_mut().opening = 0.0;
        while !w.done() {
            w.step(STAND);
        }
        let outcome = w.outcome.clone().unwrap();
        assert!(!outcome.success, "Navigation never succeeded: {outcome:?}");
        assert!(
            outcome.reason.contains("time limit") && outcome.reason.contains("not done: Navigation"),
            "{outcome:?}"
        );
        assert!(!result(&w, Stage::Navigation).success, "{:?}", w.stage_results);
        assert!(result(&w, Stage::PlaceToy).success && result(&w, Stage::CloseDrawer).success);
        assert_eq!(result(&w, Stage::Navigation).at_s, w.time_s, "a failed stage is reported at the end");
    }

    #[test]
    fn a_failed_trial_reports_every_stage() {
        let mut task = TaskDef::load("t1").unwrap();
        task.time_limit_s = 0.1;
        let mut w = world(task);
        while !w.done() {
            w.step(STAND);
        }
        assert_eq!(w.stage_results.len(), 4, "{:?}", w.stage_results);
        assert!(w.stage_results.iter().all(|r| !r.success));
        let reason = &w.outcome.as_ref().unwrap().reason;
        assert!(reason.contains("not done: Navigation, Open Drawer, Pick up Toy, Place Toy"), "{reason}");
    }
}
