//! Robot model from URDF: the whole robot (trunk, 12 leg joints, 6-DoF arm, gripper, camera mounts) as a
//! `k::Chain<f32>`, with the visual geometry the renderer draws and the collision checks use.
//!
//! Frames follow the URDF (x forward, y left, z up; cameras look along their link's +x). The root link is the
//! trunk; `link_poses` takes the trunk's world pose.

use std::collections::HashMap;
use std::path::Path;

use crate::{ARM_JOINT_NAMES, EMBEDDED_URDF, FINGER_JOINTS, FRAMES, LEGS, LEG_JOINT_NAMES, STANDING_HEIGHT};
use anyhow::{anyhow, bail, Context};
use falcon_common::msg::{ARM_JOINTS, LEG_JOINTS};
use nalgebra::Isometry3;

/// Primitive shapes; cylinders have their axis along the visual frame's z (URDF convention), all centred on
/// the visual origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Geometry {
    Box { size: [f32; 3] },
    Cylinder { radius: f32, length: f32 },
    Sphere { radius: f32 },
}

/// One visual shape of one link.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkVisual {
    pub link: String,
    pub geometry: Geometry,
    /// Pose of the shape in the link frame.
    pub origin: Isometry3<f32>,
    pub rgba: [f32; 4],
}

/// The robot's kinematic tree and visuals.
pub struct RobotModel {
    chain: k::Chain<f32>,
    visuals: Vec<LinkVisual>,
    /// Index into `links` for each visual.
    visual_link: Vec<usize>,
    links: Vec<String>,
    link_nodes: Vec<k::Node<f32>>,
    link_index: HashMap<String, usize>,
    /// World pose of each link (indexed like `links`) after the last `link_poses`.
    link_world: Vec<Isometry3<f32>>,
    leg_nodes: Vec<k::Node<f32>>,
    arm_nodes: Vec<k::Node<f32>>,
    finger_nodes: Vec<k::Node<f32>>,
    finger_limit: f32,
    trunk_to_arm_base: Isometry3<f32>,
    standing: [f32; LEG_JOINTS],
}

impl std::fmt::Debug for RobotModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RobotModel").field("links", &self.links).field("visuals", &self.visuals.len()).finish()
    }
}

impl RobotModel {
    /// The embedded simulator robot (`robot/urdf/falcon_go2_arm.urdf`), the same description the arm's
    /// kinematics use by default.
    pub fn embedded() -> anyhow::Result<Self> {
        Self::from_urdf_str(EMBEDDED_URDF).context("embedded robot description")
    }

    pub fn from_urdf_path(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading URDF {}", path.display()))?;
        Self::from_urdf_str(&text).with_context(|| format!("URDF {}", path.display()))
    }

    pub fn from_urdf_str(text: &str) -> anyhow::Result<Self> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| anyhow!("cannot parse URDF: {e}"))?;
        let chain: k::Chain<f32> = k::Chain::from(&robot);

        let mut links = Vec::new();
        let mut link_nodes = Vec::new();
        for node in chain.iter() {
            if let Some(name) = node.link().as_ref().map(|l| l.name.clone()) {
                links.push(name);
                link_nodes.push(node.clone());
            }
        }
        let link_index: HashMap<String, usize> = links.iter().enumerate().map(|(i, n)| (n.clone(), i)).collect();
        for frame in FRAMES {
            if !link_index.contains_key(frame) {
                bail!("robot description has no link `{frame}`");
            }
        }
        let joint =
            |name: &str| chain.find(name).cloned().ok_or_else(|| anyhow!("robot description has no joint `{name}`"));
        let leg_nodes = LEG_JOINT_NAMES.iter().map(|n| joint(n)).collect::<anyhow::Result<Vec<_>>>()?;
        let arm_nodes = ARM_JOINT_NAMES.iter().map(|n| joint(n)).collect::<anyhow::Result<Vec<_>>>()?;
        let finger_nodes = FINGER_JOINTS.iter().map(|n| joint(n)).collect::<anyhow::Result<Vec<_>>>()?;
        let finger_limit =
            finger_nodes.iter().filter_map(|n| n.joint().limits.as_ref().map(|l| l.max)).fold(f32::INFINITY, f32::min);
        let finger_limit = if finger_limit.is_finite() { finger_limit } else { 0.04 };

        // Visuals, with colours from the visual's material or the robot-level material of that name.
        let materials: HashMap<&str, [f32; 4]> =
            robot.materials.iter().filter_map(|m| m.color.as_ref().map(|c| (m.name.as_str(), rgba(&c.rgba)))).collect();
        let mut visuals = Vec::new();
        let mut visual_link = Vec::new();
        for link in &robot.links {
            let Some(&index) = link_index.get(&link.name) else { continue };
            for v in &link.visual {
                let geometry = match &v.geometry {
                    urdf_rs::Geometry::Box { size } => {
                        Geometry::Box { size: [size[0] as f32, size[1] as f32, size[2] as f32] }
                    }
                    urdf_rs::Geometry::Cylinder { radius, length } => {
                        Geometry::Cylinder { radius: *radius as f32, length: *length as f32 }
                    }
                    urdf_rs::Geometry::Capsule { radius, length } => {
                        Geometry::Cylinder { radius: *radius as f32, length: (*length + 2.0 * *radius) as f32 }
                    }
                    urdf_rs::Geometry::Sphere { radius } => Geometry::Sphere { radius: *radius as f32 },
                    urdf_rs::Geometry::Mesh { filename, .. } => {
                        tracing::warn!(link = %link.name, %filename, "mesh visuals are not drawn");
                        continue;
                    }
                };
                let colour = v.material.as_ref().and_then(|m| {
                    m.color.as_ref().map(|c| rgba(&c.rgba)).or_else(|| materials.get(m.name.as_str()).copied())
                });
                visuals.push(LinkVisual {
                    link: link.name.clone(),
                    geometry,
                    origin: k::urdf::isometry_from(&v.origin),
                    rgba: colour.unwrap_or([0.6, 0.6, 0.6, 1.0]),
                });
                visual_link.push(index);
            }
        }

        let standing = standing_from_geometry(&robot)?;
        let mut model = RobotModel {
            chain,
            visuals,
            visual_link,
            link_world: vec![Isometry3::identity(); links.len()],
            links,
            link_nodes,
            link_index,
            leg_nodes,
            arm_nodes,
            finger_nodes,
            finger_limit,
            trunk_to_arm_base: Isometry3::identity(),
            standing,
        };
        model.link_poses(&Isometry3::identity(), &standing, &[0.0; ARM_JOINTS], 0.0);
        model.trunk_to_arm_base = model.frame("arm_base").expect("checked above");
        Ok(model)
    }

    /// Every visual shape of the robot; `link_poses` returns one pose per entry, in this order.
    pub fn link_visuals(&self) -> &[LinkVisual] {
        &self.visuals
    }

    /// Names of all links (the kinematic tree's order).
    pub fn link_names(&self) -> &[String] {
        &self.links
    }

    /// Poses every joint and returns, for each entry of `link_visuals()` (same index), the world pose of that
    /// visual's link frame; the shape's world pose is `poses[i] * link_visuals()[i].origin`. Named frames
    /// (`frame`) follow this call. `legs` are FL, FR, RL, RR x (hip, thigh, calf); `gripper_opening` is the
    /// distance between the fingers (each finger moves half of it). Joint values are clamped to their limits.
    pub fn link_poses(
        &mut self,
        trunk_to_world: &Isometry3<f32>,
        legs: &[f32; LEG_JOINTS],
        arm: &[f32; ARM_JOINTS],
        gripper_opening: f32,
    ) -> Vec<Isometry3<f32>> {
        for (node, q) in self.leg_nodes.iter().zip(legs.iter()) {
            node.set_joint_position_clamped(finite_or_zero(*q));
        }
        for (node, q) in self.arm_nodes.iter().zip(arm.iter()) {
            node.set_joint_position_clamped(finite_or_zero(*q));
        }
        let finger = (finite_or_zero(gripper_opening) / 2.0).clamp(0.0, self.finger_limit);
        for node in &self.finger_nodes {
            node.set_joint_position_clamped(finger);
        }
        self.chain.set_origin(*trunk_to_world);
        self.chain.update_transforms();
        for (pose, node) in self.link_world.iter_mut().zip(self.link_nodes.iter()) {
            *pose = node.world_transform().unwrap_or_else(Isometry3::identity);
        }
        self.visual_link.iter().map(|&i| self.link_world[i]).collect()
    }

    /// World pose of a link frame (e.g. `arm_base`, `ee`, `wrist_camera`, `head_camera`, `body_camera`) as of
    /// the last `link_poses` call (before any: trunk at the origin, standing, arm at zero).
    pub fn frame(&self, name: &str) -> Option<Isometry3<f32>> {
        self.link_index.get(name).map(|&i| self.link_world[i])
    }

    /// The fixed mount of the arm base on the trunk.
    pub fn trunk_to_arm_base(&self) -> Isometry3<f32> {
        self.trunk_to_arm_base
    }

    /// `[lower, upper]` of each leg joint from the description, in `LEG_JOINT_NAMES` order (unbounded where
    /// the description gives no limit).
    pub fn leg_joint_limits(&self) -> [[f32; 2]; LEG_JOINTS] {
        std::array::from_fn(|i| match self.leg_nodes[i].joint().limits.as_ref() {
            Some(l) => [l.min, l.max],
            None => [f32::NEG_INFINITY, f32::INFINITY],
        })
    }

    /// Leg joints (FL, FR, RL, RR x hip, thigh, calf) standing with the trunk centre `STANDING_HEIGHT` above
    /// the floor, feet under the hips.
    pub fn standing_legs(&self) -> [f32; LEG_JOINTS] {
        self.standing
    }
}

fn finite_or_zero(v: f32) -> f32 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

fn rgba(v: &urdf_rs::Vec4) -> [f32; 4] {
    [v[0] as f32, v[1] as f32, v[2] as f32, v[3] as f32]
}

/// Thigh and calf angles that put the foot sole `STANDING_HEIGHT` below the hip, straight under it.
fn standing_from_geometry(robot: &urdf_rs::Robot) -> anyhow::Result<[f32; LEG_JOINTS]> {
    let origin_z = |name: &str| -> anyhow::Result<f64> {
        robot
            .joints
            .iter()
            .find(|j| j.name == name)
            .map(|j| -j.origin.xyz[2])
            .ok_or_else(|| anyhow!("robot description has no joint `{name}`"))
    };
    let mut q = [0.0f32; LEG_JOINTS];
    for (leg_i, leg) in LEGS.iter().enumerate() {
        let hip_z = robot.joints.iter().find(|j| j.name == format!("{leg}_hip_joint")).map(|j| j.origin.xyz[2]);
        let thigh = origin_z(&format!("{leg}_calf_joint"))?;
        let calf = origin_z(&format!("{leg}_foot_joint"))?;
        let foot_radius = robot
            .links
            .iter()
            .find(|l| l.name == format!("{leg}_foot"))
            .and_then(|l| {
                l.collision.iter().map(|c| &c.geometry).chain(l.visual.iter().map(|v| &v.geometry)).find_map(
                    |g| match g {
                        urdf_rs::Geometry::Sphere { radius } => Some(*radius),
                        _ => None,
                    },
                )
            })
            .unwrap_or(0.0);
        let d = STANDING_HEIGHT as f64 + hip_z.unwrap_or(0.0) - foot_radius;
        let cos_knee = (d * d - thigh * thigh - calf * calf) / (2.0 * thigh * calf);
        if !(-1.0..=1.0).contains(&cos_knee) {
            bail!("leg {leg} cannot stand at {STANDING_HEIGHT} m");
        }
        let knee = -cos_knee.acos();
        let hip_pitch = (calf * (-knee).sin()).atan2(thigh + calf * knee.cos());
        q[leg_i * 3] = 0.0;
        q[leg_i * 3 + 1] = hip_pitch as f32;
        q[leg_i * 3 + 2] = knee as f32;
    }
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::ArmKinematics;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn robot_has_visuals_for_every_link_and_the_named_frames() {
        let robot = RobotModel::embedded().unwrap();
        for link in robot.link_names() {
            assert!(robot.link_visuals().iter().any(|v| &v.link == link), "{link} has no visual");
        }
        for name in FRAMES {
            assert!(robot.frame(name).is_some(), "{name}");
        }
        assert!(robot.frame("no_such_frame").is_none());
        let mount = robot.trunk_to_arm_base();
        assert!(mount.translation.vector.x > 0.0 && (mount.translation.vector.z - 0.055).abs() < 1e-4);
    }

    #[test]
    fn standing_feet_are_under_the_hips_at_standing_height() {
        let mut robot = RobotModel::embedded().unwrap();
        let legs = robot.standing_legs();
        let trunk = Isometry3::translation(0.0, 0.0, STANDING_HEIGHT);
        robot.link_poses(&trunk, &legs, &[0.0; 6], 0.04);
        for leg in LEGS {
            let foot = robot.frame(&format!("{leg}_foot")).unwrap().translation.vector;
            let hip = robot.frame(&format!("{leg}_hip")).unwrap().translation.vector;
            // Foot sphere radius 0.022: the sole touches the floor.
            assert!((foot.z - 0.022).abs() < 0.003, "{leg} foot at {foot}");
            assert!((foot.x - hip.x).abs() < 0.01, "{leg}");
            assert!((STANDING_HEIGHT - foot.z) > 0.27, "foot centre about 0.30 m below the trunk centre");
        }
        let knee = robot.frame("FL_calf").unwrap().translation.vector;
        assert!(knee.x < robot.frame("FL_hip").unwrap().translation.vector.x, "knees point backwards");
    }

    #[test]
    fn ee_frame_matches_the_arm_kinematics() {
        let mut robot = RobotModel::embedded().unwrap();
        let kin = ArmKinematics::embedded().unwrap();
        let trunk = Isometry3::from_parts(
            Translation3::new(1.0, -0.5, 0.31),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.1),
        );
        let limits = kin.joint_limits();
        let mut s = 12345u32;
        for _ in 0..50 {
            let q: [f32; 6] = std::array::from_fn(|i| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                let u = (s >> 8) as f32 / (1u32 << 24) as f32;
                limits[i][0] + (limits[i][1] - limits[i][0]) * u
            });
            robot.link_poses(&trunk, &robot.standing_legs(), &q, 0.05);
            let from_model = robot.frame("ee").unwrap();
            let from_kin = trunk * robot.trunk_to_arm_base() * kin.fk_isometry(&q);
            assert!((from_model.translation.vector - from_kin.translation.vector).norm() < 1e-4);
            assert!(from_model.rotation.angle_to(&from_kin.rotation) < 1e-3);
            let arm_base = robot.frame("arm_base").unwrap();
            assert!(
                (arm_base.translation.vector - (trunk * robot.trunk_to_arm_base()).translation.vector).norm() < 1e-5
            );
        }
    }

    #[test]
    fn cameras_look_the_documented_way() {
        let mut robot = RobotModel::embedded().unwrap();
        let poses = robot.link_poses(&Isometry3::identity(), &robot.standing_legs(), &[0.0; 6], 0.08);
        assert_eq!(poses.len(), robot.link_visuals().len());
        let look = |name: &str| robot.frame(name).unwrap().rotation * Vector3::x();
        for name in ["head_camera", "body_camera"] {
            let d = look(name);
            assert!(d.x > 0.8 && d.z < -0.1, "{name} looks forward and down: {d}");
        }
        // The wrist camera looks along the tool axis (forward at zero arm joints).
        let tool = robot.frame("ee").unwrap().rotation * Vector3::x();
        assert!(look("wrist_camera").dot(&tool) > 0.9);
        let body = robot.frame("body_camera").unwrap().translation.vector;
        let arm_base = robot.frame("arm_base").unwrap().translation.vector;
        assert!(body.x < arm_base.x && body.z > arm_base.z);
        // Fingers: each half the opening.
        let l = robot.frame("gripper_left_finger").unwrap().translation.vector;
        let r = robot.frame("gripper_right_finger").unwrap().translation.vector;
        assert!(((l - r).norm() - 0.08).abs() < 1e-4);
    }
}
