//! The quadruped as rigid bodies, from the robot description: the trunk and the 12 leg links, each with the
//! mass, inertia and collision shapes of every link rigidly attached to it (the feet on the calves; the arm and
//! the gripper, held still, on the trunk as a payload). All poses in nalgebra here; `convert` takes them to
//! rapier's types.

use std::collections::HashMap;

use anyhow::{anyhow, bail, Context};
use falcon_common::msg::LEG_JOINTS;
use falcon_robot::LEG_JOINT_NAMES;
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

/// A collision shape in its body's frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Cuboid { half: Vector3<f32> },
    Ball { radius: f32 },
    Cylinder { radius: f32, half_length: f32 },
}

#[derive(Debug, Clone)]
pub struct Collision {
    pub shape: Shape,
    pub pose: Isometry3<f32>,
    /// Whether this is a foot (the contacts locomotion is about).
    pub foot: bool,
}

/// A body's mass properties in its own frame.
#[derive(Debug, Clone, Copy)]
pub struct Inertial {
    pub mass: f32,
    pub com: Vector3<f32>,
    /// Inertia tensor about the centre of mass, in the body frame.
    pub inertia: Matrix3<f32>,
}

impl Inertial {
    const ZERO: Inertial = Inertial {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// This inertial seen from a frame in which its own frame sits at `pose`.
    fn moved(&self, pose: &Isometry3<f32>) -> Inertial {
        let r = pose.rotation.to_rotation_matrix().into_inner();
        Inertial {
            mass: self.mass,
            com: pose * nalgebra::Point3::from(self.com).coords,
            inertia: r * self.inertia * r.transpose(),
        }
    }

    /// Two bodies rigidly joined (parallel-axis theorem).
    fn plus(&self, o: &Inertial) -> Inertial {
        let mass = self.mass + o.mass;
        if mass <= 0.0 {
            return Inertial::ZERO;
        }
        let com = (self.com * self.mass + o.com * o.mass) / mass;
        let shift = |i: &Inertial| {
            let d = i.com - com;
            i.inertia + (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * i.mass
        };
        Inertial { mass, com, inertia: shift(self) + shift(o) }
    }
}

/// A leg joint between two bodies.
#[derive(Debug, Clone)]
pub struct LegJoint {
    pub name: String,
    /// Index into [`LeggedModel::bodies`] of the parent (0: the trunk).
    pub parent: usize,
    /// The child body's frame in the parent's at zero angle.
    pub origin: Isometry3<f32>,
    /// Rotation axis in the child's frame (unit).
    pub axis: Vector3<f32>,
    pub limits: [f32; 2],
    /// Largest torque, N m, and speed, rad/s (URDF `effort`, `velocity`).
    pub effort: f32,
    pub velocity: f32,
}

#[derive(Debug, Clone)]
pub struct Body {
    pub name: String,
    pub inertial: Inertial,
    pub collisions: Vec<Collision>,
}

/// Body 0 is the trunk; body `i + 1` is the child of leg joint `i` (in `LEG_JOINT_NAMES` order).
#[derive(Debug, Clone)]
pub struct LeggedModel {
    pub bodies: Vec<Body>,
    pub joints: Vec<LegJoint>,
    /// Mass of the arm and gripper, part of the trunk's inertial (the payload domain randomisation varies).
    pub payload_mass: f32,
}

fn pose_of(origin: &urdf_rs::Pose) -> Isometry3<f32> {
    let [x, y, z] = origin.xyz.0;
    let [r, p, yaw] = origin.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x as f32, y as f32, z as f32),
        UnitQuaternion::from_euler_angles(r as f32, p as f32, yaw as f32),
    )
}

fn inertial_of(i: &urdf_rs::Inertial) -> Inertial {
    let t = &i.inertia;
    let m = Matrix3::new(
        t.ixx as f32,
        t.ixy as f32,
        t.ixz as f32, //
        t.ixy as f32,
        t.iyy as f32,
        t.iyz as f32, //
        t.ixz as f32,
        t.iyz as f32,
        t.izz as f32,
    );
    let local = Inertial { mass: i.mass.value as f32, com: Vector3::zeros(), inertia: m };
    local.moved(&pose_of(&i.origin))
}

fn collisions_of(link: &urdf_rs::Link) -> Vec<Collision> {
    let foot = link.name.ends_with("_foot");
    link.collision
        .iter()
        .filter_map(|c| {
            let shape = match &c.geometry {
                urdf_rs::Geometry::Box { size } => {
                    Shape::Cuboid { half: Vector3::new(size[0] as f32, size[1] as f32, size[2] as f32) / 2.0 }
                }
                urdf_rs::Geometry::Sphere { radius } => Shape::Ball { radius: *radius as f32 },
                urdf_rs::Geometry::Cylinder { radius, length } => {
                    Shape::Cylinder { radius: *radius as f32, half_length: *length as f32 / 2.0 }
                }
                urdf_rs::Geometry::Capsule { radius, length } => {
                    Shape::Cylinder { radius: *radius as f32, half_length: (*length / 2.0 + *radius) as f32 }
                }
                urdf_rs::Geometry::Mesh { .. } => return None,
            };
            Some(Collision { shape, pose: pose_of(&c.origin), foot })
        })
        .collect()
}

impl LeggedModel {
    /// The embedded robot description.
    pub fn embedded() -> anyhow::Result<Self> {
        Self::from_urdf_str(falcon_robot::EMBEDDED_URDF).context("embedded robot description")
    }

    pub fn from_urdf_str(text: &str) -> anyhow::Result<Self> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| anyhow!("cannot parse URDF: {e}"))?;
        let links: HashMap<&str, &urdf_rs::Link> = robot.links.iter().map(|l| (l.name.as_str(), l)).collect();
        let children: HashMap<&str, Vec<&urdf_rs::Joint>> = robot.joints.iter().fold(HashMap::new(), |mut m, j| {
            m.entry(j.parent.link.as_str()).or_default().push(j);
            m
        });
        let is_leg = |name: &str| LEG_JOINT_NAMES.contains(&name);
        let root = "trunk";
        if !links.contains_key(root) {
            bail!("robot description has no `trunk` link");
        }
        // Every link goes to the body of its nearest ancestor reached through a leg joint (or the trunk).
        let mut bodies = vec![Body { name: root.into(), inertial: Inertial::ZERO, collisions: vec![] }];
        let mut joints: Vec<Option<LegJoint>> = vec![None; LEG_JOINTS];
        let mut child_body = [0usize; LEG_JOINTS];
        let mut payload_mass = 0.0;
        let mut stack = vec![(root.to_string(), 0usize, Isometry3::identity(), false)];
        while let Some((name, body, pose, payload)) = stack.pop() {
            let link = links.get(name.as_str()).ok_or_else(|| anyhow!("joint names a missing link `{name}`"))?;
            let inertial = inertial_of(&link.inertial).moved(&pose);
            bodies[body].inertial = bodies[body].inertial.plus(&inertial);
            if payload {
                payload_mass += inertial.mass;
            }
            for c in collisions_of(link) {
                bodies[body].collisions.push(Collision { pose: pose * c.pose, ..c });
            }
            for j in children.get(name.as_str()).into_iter().flatten() {
                let origin = pose_of(&j.origin);
                if is_leg(&j.name) {
                    let index = LEG_JOINT_NAMES.iter().position(|n| *n == j.name).unwrap_or(0);
                    let child = bodies.len();
                    child_body[index] = child;
                    bodies.push(Body { name: j.child.link.clone(), inertial: Inertial::ZERO, collisions: vec![] });
                    let axis = Vector3::new(j.axis.xyz[0] as f32, j.axis.xyz[1] as f32, j.axis.xyz[2] as f32);
                    let axis = axis.try_normalize(1e-9).ok_or_else(|| anyhow!("joint `{}` has a zero axis", j.name))?;
                    joints[index] = Some(LegJoint {
                        name: j.name.clone(),
                        parent: body,
                        origin: pose * origin,
                        axis,
                        limits: [j.limit.lower as f32, j.limit.upper as f32],
                        effort: j.limit.effort as f32,
                        velocity: j.limit.velocity as f32,
                    });
                    stack.push((j.child.link.clone(), child, Isometry3::identity(), false));
                } else {
                    // Fixed, and the arm's and gripper's joints held at zero: part of the same body.
                    let arm = !matches!(j.joint_type, urdf_rs::JointType::Fixed) || payload;
                    stack.push((j.child.link.clone(), body, pose * origin, arm || j.child.link.starts_with("arm")));
                }
            }
        }
        let joints = joints
            .into_iter()
            .enumerate()
            .map(|(i, j)| j.ok_or_else(|| anyhow!("robot description has no leg joint `{}`", LEG_JOINT_NAMES[i])))
            .collect::<anyhow::Result<Vec<_>>>()?;
        // Bodies in joint order: body i + 1 is joint i's child.
        let mut ordered = vec![bodies[0].clone()];
        let mut remap = vec![0usize; bodies.len()];
        for (i, &b) in child_body.iter().enumerate() {
            remap[b] = i + 1;
            ordered.push(bodies[b].clone());
        }
        let joints = joints.into_iter().map(|j| LegJoint { parent: remap[j.parent], ..j }).collect();
        for b in &ordered {
            if b.inertial.mass <= 0.0 {
                bail!("link `{}` (with what is fixed to it) has no mass", b.name);
            }
        }
        Ok(Self { bodies: ordered, joints, payload_mass })
    }

    pub fn total_mass(&self) -> f32 {
        self.bodies.iter().map(|b| b.inertial.mass).sum()
    }
}
