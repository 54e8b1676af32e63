//! The legged world: the quadruped as a rapier3d multibody (a free-floating trunk, 12 revolute leg joints in
//! reduced coordinates) on flat ground, its joints driven by PD position targets at the control rate. Each
//! joint's PD law is the joint motor's implicit spring-damper (`torque = kp (q* - q) - kd q_dot`, clamped at the
//! URDF effort), solved inside the physics step, which stays stable at 200 Hz where an explicit torque would not.

use ::nalgebra::{Isometry3, UnitQuaternion, Vector3};
use falcon_common::msg::{BaseState, LEG_JOINTS};
use rapier3d::prelude::*;

use crate::convert::{to_glam_iso, to_glam_vec, to_na_quat, to_na_vec};
use crate::model::{LeggedModel, Shape};
use crate::randomize::EpisodeParams;

/// Physics and control step, seconds (paper: 200 Hz joint commands).
pub const DT: f32 = 0.005;
const GROUND: Group = Group::GROUP_1;
const ROBOT: Group = Group::GROUP_2;

/// The simulated robot's own measurements, as its sensors would give them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegState {
    /// Trunk position in the world, metres.
    pub position: Vector3<f32>,
    pub orientation: UnitQuaternion<f32>,
    /// Trunk linear and angular velocity in the trunk frame.
    pub linear_velocity: Vector3<f32>,
    pub angular_velocity: Vector3<f32>,
    /// World gravity direction in the trunk frame (unit).
    pub projected_gravity: Vector3<f32>,
    pub q: [f32; LEG_JOINTS],
    pub qd: [f32; LEG_JOINTS],
    /// Which feet touch the ground (FL, FR, RL, RR).
    pub foot_contact: [bool; 4],
    /// Whether the trunk (or the arm on it) touches the ground: a fall.
    pub trunk_contact: bool,
    /// Leg colliders other than the feet (hips, thighs, shins) touching the ground.
    pub leg_contacts: u32,
}

impl LegState {
    /// Yaw of the trunk, radians.
    pub fn yaw(&self) -> f32 {
        self.orientation.euler_angles().2
    }

    /// As the base agent and the controller read it (`BaseState`; pitch positive nose down).
    pub fn to_base_state(&self, seq: u64, stamp_ns: u64) -> BaseState {
        let (_, pitch, _) = self.orientation.euler_angles();
        let v = self.linear_velocity;
        BaseState {
            seq,
            stamp_ns,
            velocity: [v.x, v.y, self.angular_velocity.z],
            pitch,
            height: self.position.z,
            projected_gravity: self.projected_gravity.into(),
            angular_velocity: self.angular_velocity.into(),
            joint_positions: self.q,
            joint_velocities: self.qd,
        }
    }
}

/// PD position targets for one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdTargets {
    pub q: [f32; LEG_JOINTS],
    pub kp: f32,
    pub kd: f32,
}

pub struct LeggedSim {
    world: PhysicsWorld,
    trunk: RigidBodyHandle,
    /// (multibody, link) of each leg joint's child, looked up once: the set only changes while joints are added.
    links: Vec<(MultibodyIndex, usize)>,
    feet: [ColliderHandle; 4],
    /// The trunk's colliders and the legs' non-foot ones (contacts a gait should not make).
    trunk_colliders: Vec<ColliderHandle>,
    leg_colliders: Vec<ColliderHandle>,
    ground: ColliderHandle,
    model: LeggedModel,
    params: EpisodeParams,
    /// Targets not yet reaching the motors (actuation latency), oldest first.
    pending: std::collections::VecDeque<PdTargets>,
    pub time_s: f32,
    pub steps: u64,
}

impl LeggedSim {
    /// The robot standing at `q` with its trunk at `trunk` (world), under the episode's randomised parameters.
    pub fn new(model: LeggedModel, trunk: Isometry3<f32>, q: [f32; LEG_JOINTS], params: EpisodeParams) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = DT;
        let ground_body = world.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -0.5)));
        let ground = world.insert_collider(
            ColliderBuilder::cuboid(100.0, 100.0, 0.5)
                .friction(params.friction)
                .collision_groups(InteractionGroups::new(GROUND, ROBOT, InteractionTestMode::And)),
            Some(ground_body),
        );

        // World pose of every body at `q` (forward kinematics down the tree).
        let mut poses = vec![trunk; model.bodies.len()];
        for (i, j) in model.joints.iter().enumerate() {
            let turn = UnitQuaternion::from_axis_angle(&::nalgebra::Unit::new_normalize(j.axis), q[i]);
            poses[i + 1] = poses[j.parent] * j.origin * Isometry3::from_parts(Default::default(), turn);
        }
        let mut handles = Vec::new();
        let mut feet = Vec::new();
        let (mut trunk_colliders, mut leg_colliders) = (Vec::new(), Vec::new());
        for (b, body) in model.bodies.iter().enumerate() {
            let mut inertial = body.inertial;
            if b == 0 {
                // Payload randomisation: the arm's mass scaled and its centre shifted.
                inertial.mass += model.payload_mass * (params.payload_scale - 1.0);
                inertial.com += params.payload_com_shift * (model.payload_mass / inertial.mass.max(1e-3));
            }
            let mprops = MassProperties::with_inertia_matrix(
                to_glam_vec(&inertial.com),
                inertial.mass,
                crate::convert::to_glam_mat(&inertial.inertia),
            );
            // Never asleep: a sleeping robot would ignore new joint targets (and a benchmark would time nothing).
            let rb = RigidBodyBuilder::dynamic()
                .pose(to_glam_iso(&poses[b]))
                .additional_mass_properties(mprops)
                .can_sleep(false);
            let handle = world.insert_body(rb);
            for c in &body.collisions {
                let builder = match c.shape {
                    Shape::Cuboid { half } => ColliderBuilder::cuboid(half.x, half.y, half.z),
                    Shape::Ball { radius } => ColliderBuilder::ball(radius),
                    // Cylinders along z in URDF, along y in rapier.
                    Shape::Cylinder { radius, half_length } => ColliderBuilder::cylinder(half_length, radius),
                };
                let pose = match c.shape {
                    Shape::Cylinder { .. } => c.pose * Isometry3::rotation(Vector3::x() * std::f32::consts::FRAC_PI_2),
                    _ => c.pose,
                };
                let collider = builder
                    .position(to_glam_iso(&pose))
                    .density(0.0)
                    .friction(params.friction)
                    .collision_groups(InteractionGroups::new(ROBOT, GROUND, InteractionTestMode::And));
                let ch = world.insert_collider(collider, Some(handle));
                if c.foot {
                    feet.push(ch);
                } else if b == 0 {
                    trunk_colliders.push(ch);
                } else {
                    leg_colliders.push(ch);
                }
            }
            handles.push(handle);
        }
        let feet: [ColliderHandle; 4] =
            feet.try_into().unwrap_or_else(|f: Vec<_>| panic!("the robot has {} feet, not 4", f.len()));

        for (i, j) in model.joints.iter().enumerate() {
            let axis = to_glam_vec(&j.axis);
            let mut joint = RevoluteJointBuilder::new(axis)
                .local_anchor1(to_glam_vec(&j.origin.translation.vector))
                .local_anchor2(Vector::ZERO)
                .limits(j.limits)
                .motor_model(MotorModel::ForceBased)
                .motor_max_force(j.effort * params.motor_strength)
                .motor_position(q[i], 0.0, 0.0)
                .build();
            joint.data.set_local_axis1(to_glam_vec(&(j.origin.rotation * j.axis)));
            world.insert_multibody_joint(handles[j.parent], handles[i + 1], joint);
        }
        let links = handles[1..]
            .iter()
            .map(|&h| {
                let link = world.multibody_joints.rigid_body_link(h).expect("leg links are multibody links");
                (link.multibody, link.id)
            })
            .collect();
        let mut sim = Self {
            world,
            trunk: handles[0],
            links,
            feet,
            trunk_colliders,
            leg_colliders,
            ground,
            model,
            params,
            pending: Default::default(),
            time_s: 0.0,
            steps: 0,
        };
        sim.set_joint_positions(&q);
        sim
    }

    pub fn params(&self) -> &EpisodeParams {
        &self.params
    }

    pub fn model(&self) -> &LeggedModel {
        &self.model
    }

    fn link_id(&self, joint: usize) -> (MultibodyIndex, usize) {
        self.links[joint]
    }

    /// Puts the joints at `q` (zero velocity) and the bodies where that puts them.
    fn set_joint_positions(&mut self, q: &[f32; LEG_JOINTS]) {
        for (i, &qi) in q.iter().enumerate() {
            let (mb, id) = self.link_id(i);
            let m = self.world.multibody_joints.get_multibody_mut(mb).expect("multibody");
            let link = m.link_mut(id).expect("link");
            let now = link.joint.coords()[3];
            link.joint.apply_displacement(&[qi - now]);
        }
        let (mb, _) = self.link_id(0);
        let bodies = &mut self.world.bodies;
        let m = self.world.multibody_joints.get_multibody_mut(mb).expect("multibody");
        m.forward_kinematics(bodies, true);
        m.update_rigid_bodies(bodies, false);
    }

    /// One control step: the targets go to the motors (after the episode's latency) and physics advances `DT`.
    pub fn step(&mut self, targets: PdTargets) {
        self.pending.push_back(targets);
        let applied = if self.pending.len() > self.params.latency_steps as usize {
            self.pending.pop_front().unwrap_or(targets)
        } else {
            *self.pending.front().unwrap_or(&targets)
        };
        let strength = self.params.motor_strength;
        for i in 0..LEG_JOINTS {
            let (mb, id) = self.link_id(i);
            let m = self.world.multibody_joints.get_multibody_mut(mb).expect("multibody");
            let joint = &mut m.link_mut(id).expect("link").joint.data;
            joint.set_motor_position(JointAxis::AngX, applied.q[i], applied.kp * strength, applied.kd * strength);
        }
        self.world.step();
        self.time_s += DT;
        self.steps += 1;
    }

    /// World positions of the foot centres (FL, FR, RL, RR).
    pub fn foot_positions(&self) -> [Vector3<f32>; 4] {
        self.feet.map(|f| to_na_vec(&self.world.colliders[f].translation()))
    }

    pub fn state(&self) -> LegState {
        let rb = &self.world.bodies[self.trunk];
        let pose = rb.position();
        let rot = to_na_quat(&pose.rotation);
        let inv = rot.inverse();
        let (mb, _) = self.link_id(0);
        let m = self.world.multibody_joints.get_multibody(mb).expect("multibody");
        let velocities = m.generalized_velocity();
        let mut q = [0.0; LEG_JOINTS];
        let mut qd = [0.0; LEG_JOINTS];
        for i in 0..LEG_JOINTS {
            let (_, id) = self.link_id(i);
            let link = m.link(id).expect("link");
            q[i] = link.joint.coords()[3];
            qd[i] = velocities[link.assembly_id()];
        }
        let np = &self.world.narrow_phase;
        let touches = |c: &ColliderHandle| np.contact_pair(*c, self.ground).is_some_and(|p| p.has_any_active_contact());
        let foot_contact = self.feet.map(|f| touches(&f));
        LegState {
            position: to_na_vec(&pose.translation),
            orientation: rot,
            linear_velocity: inv * to_na_vec(&rb.linvel()),
            angular_velocity: inv * to_na_vec(&rb.angvel()),
            projected_gravity: inv * Vector3::new(0.0, 0.0, -1.0),
            q,
            qd,
            foot_contact,
            trunk_contact: self.trunk_colliders.iter().any(touches),
            leg_contacts: self.leg_colliders.iter().filter(|c| touches(c)).count() as u32,
        }
    }
}
