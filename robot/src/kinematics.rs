//! Arm kinematics from the robot description: forward kinematics and Jacobian IK of the 6-DoF serial chain from
//! `arm_base` to the tool centre point `ee`, in the arm base frame (x forward, y left, z up).
//!
//! The chain is built with the `k` crate from the arm sub-tree of the URDF (only the joints on the path from
//! `arm_base` to `ee`), so its root frame is the arm base frame. Boxes of the link that carries `arm_base` (the
//! trunk) become keep-out volumes: targets inside them and solutions that put the elbow, wrist or tool inside them
//! are refused.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use falcon_common::msg::{Pose, ARM_JOINTS};

use crate::pose::{iso_to_pose, pose_to_iso};
use crate::{ARM_BASE_LINK, ARM_JOINT_NAMES, EE_LINK, EMBEDDED_URDF};
use k::prelude::*;
use nalgebra as na;

/// Why a robot description cannot serve as the arm's kinematics.
#[derive(Debug)]
pub enum KinematicsError {
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    Parse(String),
    /// A link or joint the arm chain needs is not in the URDF.
    Missing {
        kind: &'static str,
        name: String,
    },
    /// The chain exists but is not the expected 6-DoF revolute serial chain.
    Invalid(String),
}

impl fmt::Display for KinematicsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Read { path, source } => write!(f, "cannot read URDF {}: {source}", path.display()),
            Self::Parse(m) => write!(f, "cannot parse URDF: {m}"),
            Self::Missing { kind, name } => write!(f, "URDF lacks the arm chain: no {kind} `{name}`"),
            Self::Invalid(m) => write!(f, "URDF arm chain is invalid: {m}"),
        }
    }
}

impl std::error::Error for KinematicsError {}

/// Why IK found no joint configuration for a target.
#[derive(Debug, Clone, PartialEq)]
pub enum IkError {
    /// Non-finite position or a zero quaternion.
    InvalidTarget(String),
    /// Farther from the first joint than the stretched arm reaches.
    OutOfReach { distance: f32, reach: f32 },
    /// The target lies inside the robot's body.
    InsideBody { volume: String },
    /// No attempt converged within tolerance (best errors over all attempts).
    NotConverged { attempts: usize, position_error: f32, angle_error: f32 },
}

impl fmt::Display for IkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidTarget(m) => write!(f, "invalid IK target: {m}"),
            Self::OutOfReach { distance, reach } => {
                write!(f, "target {distance:.3} m from the shoulder, beyond the arm's reach of {reach:.3} m")
            }
            Self::InsideBody { volume } => write!(f, "target inside the robot body ({volume})"),
            Self::NotConverged { attempts, position_error, angle_error } => write!(
                f,
                "IK did not converge in {attempts} attempts (best: {:.1} mm, {angle_error:.3} rad)",
                position_error * 1000.0
            ),
        }
    }
}

impl std::error::Error for IkError {}

/// A box the arm must stay out of, in the arm base frame.
#[derive(Debug, Clone)]
struct KeepOut {
    name: String,
    pose_inv: na::Isometry3<f32>,
    half: na::Vector3<f32>,
}

impl KeepOut {
    fn contains(&self, p: &na::Point3<f32>, margin: f32) -> bool {
        let local = self.pose_inv * p;
        (0..3).all(|i| local[i].abs() < self.half[i] + margin)
    }
}

/// Forward and inverse kinematics of the arm, in the arm base frame.
pub struct ArmKinematics {
    arm: k::SerialChain<f32>,
    solver: k::JacobianIkSolver<f32>,
    limits: [[f32; 2]; ARM_JOINTS],
    /// Origin of `arm_joint1` in the arm base frame and the stretched reach beyond it.
    first_joint: na::Point3<f32>,
    reach: f32,
    keep_out: Vec<KeepOut>,
    /// Attempts per IK call: the seed, two perturbations of it, then random configurations.
    pub attempts: usize,
    /// Pose tolerance of an accepted IK solution.
    pub position_tolerance: f32,
    pub angle_tolerance: f32,
}

impl fmt::Debug for ArmKinematics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ArmKinematics")
            .field("limits", &self.limits)
            .field("reach", &self.reach)
            .field("keep_out", &self.keep_out.iter().map(|k| &k.name).collect::<Vec<_>>())
            .finish()
    }
}

impl Clone for ArmKinematics {
    fn clone(&self) -> Self {
        // The chain and solver hold no state worth sharing; rebuild from the same pieces.
        let solver = k::JacobianIkSolver::new(
            self.solver.allowable_target_distance,
            self.solver.allowable_target_angle,
            self.solver.jacobian_multiplier,
            self.solver.num_max_try,
        );
        Self {
            arm: self.arm.clone(),
            solver,
            limits: self.limits,
            first_joint: self.first_joint,
            reach: self.reach,
            keep_out: self.keep_out.clone(),
            attempts: self.attempts,
            position_tolerance: self.position_tolerance,
            angle_tolerance: self.angle_tolerance,
        }
    }
}

impl ArmKinematics {
    /// The embedded simulator robot (`robot/urdf/falcon_go2_arm.urdf`, compiled in).
    pub fn embedded() -> Result<Self, KinematicsError> {
        Self::from_urdf_str(EMBEDDED_URDF)
    }

    pub fn from_urdf_path(path: &Path) -> Result<Self, KinematicsError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| KinematicsError::Read { path: path.into(), source })?;
        Self::from_urdf_str(&text)
    }

    pub fn from_urdf_str(text: &str) -> Result<Self, KinematicsError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| KinematicsError::Parse(e.to_string()))?;
        Self::from_robot(&robot)
    }

    pub fn from_robot(robot: &urdf_rs::Robot) -> Result<Self, KinematicsError> {
        for link in [ARM_BASE_LINK, EE_LINK] {
            if !robot.links.iter().any(|l| l.name == link) {
                return Err(KinematicsError::Missing { kind: "link", name: link.into() });
            }
        }
        for joint in ARM_JOINT_NAMES {
            if !robot.joints.iter().any(|j| j.name == joint) {
                return Err(KinematicsError::Missing { kind: "joint", name: joint.into() });
            }
        }
        // Walk up from the tool point to the arm base.
        let by_child: HashMap<&str, &urdf_rs::Joint> =
            robot.joints.iter().map(|j| (j.child.link.as_str(), j)).collect();
        let mut path = Vec::new();
        let mut link = EE_LINK;
        while link != ARM_BASE_LINK {
            let joint = by_child.get(link).ok_or_else(|| {
                KinematicsError::Invalid(format!(
                    "no joint chain from `{ARM_BASE_LINK}` to `{EE_LINK}` (stops at `{link}`)"
                ))
            })?;
            path.push((*joint).clone());
            link = joint.parent.link.as_str();
            if path.len() > robot.joints.len() {
                return Err(KinematicsError::Invalid("joint loop".into()));
            }
        }
        path.reverse();
        let movable: Vec<&urdf_rs::Joint> =
            path.iter().filter(|j| !matches!(j.joint_type, urdf_rs::JointType::Fixed)).collect();
        let names: Vec<&str> = movable.iter().map(|j| j.name.as_str()).collect();
        if names != ARM_JOINT_NAMES {
            let missing = ARM_JOINT_NAMES.iter().find(|n| !names.contains(n));
            return Err(match missing {
                Some(name) => {
                    KinematicsError::Missing { kind: "joint on the arm_base -> ee chain", name: (*name).into() }
                }
                None => KinematicsError::Invalid(format!("movable joints from arm_base to ee are {names:?}")),
            });
        }
        let mut limits = [[0.0f32; 2]; ARM_JOINTS];
        for (i, j) in movable.iter().enumerate() {
            if !matches!(j.joint_type, urdf_rs::JointType::Revolute) {
                return Err(KinematicsError::Invalid(format!("`{}` must be revolute", j.name)));
            }
            if j.limit.upper <= j.limit.lower {
                return Err(KinematicsError::Invalid(format!("`{}` has no joint limits", j.name)));
            }
            limits[i] = [j.limit.lower as f32, j.limit.upper as f32];
        }

        // The arm-only robot: arm_base as root, just the path joints, so the chain is serial.
        let path_links: Vec<&str> =
            std::iter::once(ARM_BASE_LINK).chain(path.iter().map(|j| j.child.link.as_str())).collect();
        let sub = urdf_rs::Robot {
            name: format!("{}_arm", robot.name),
            links: robot.links.iter().filter(|l| path_links.contains(&l.name.as_str())).cloned().collect(),
            joints: path.clone(),
            materials: vec![],
        };
        let chain: k::Chain<f32> = k::Chain::from(&sub);
        let arm = k::SerialChain::try_new(chain)
            .ok_or_else(|| KinematicsError::Invalid("arm sub-tree is not a serial chain".into()))?;

        let xyz =
            |j: &urdf_rs::Joint| na::Vector3::new(j.origin.xyz[0], j.origin.xyz[1], j.origin.xyz[2]).cast::<f32>();
        let first_joint = na::Point3::from(xyz(&path[0]));
        let reach = path.iter().skip(1).map(|j| xyz(j).norm()).sum::<f32>();

        // Keep-out boxes: the geometry of the link the arm base is mounted on.
        let mut keep_out = Vec::new();
        if let Some(mount) = by_child.get(ARM_BASE_LINK) {
            let base_in_mount: na::Isometry3<f32> = k::urdf::isometry_from(&mount.origin);
            if let Some(parent) = robot.links.iter().find(|l| l.name == mount.parent.link) {
                let boxes: Vec<(&urdf_rs::Pose, &urdf_rs::Geometry)> = if parent.collision.is_empty() {
                    parent.visual.iter().map(|v| (&v.origin, &v.geometry)).collect()
                } else {
                    parent.collision.iter().map(|c| (&c.origin, &c.geometry)).collect()
                };
                for (i, (origin, geometry)) in boxes.into_iter().enumerate() {
                    if let urdf_rs::Geometry::Box { size } = geometry {
                        let pose = base_in_mount.inverse() * k::urdf::isometry_from::<f32>(origin);
                        keep_out.push(KeepOut {
                            name: format!("{} box {i}", parent.name),
                            pose_inv: pose.inverse(),
                            half: na::Vector3::new(size[0], size[1], size[2]).cast::<f32>() / 2.0,
                        });
                    }
                }
            }
        }

        Ok(Self {
            arm,
            solver: k::JacobianIkSolver::new(0.0005, 0.005, 0.5, 120),
            limits,
            first_joint,
            reach,
            keep_out,
            attempts: 40,
            position_tolerance: 0.001,
            angle_tolerance: 0.01,
        })
    }

    /// `[lower, upper]` of each arm joint, radians.
    pub fn joint_limits(&self) -> [[f32; 2]; ARM_JOINTS] {
        self.limits
    }

    /// Clamps joint positions into the limits (non-finite values go to the middle of the range).
    pub fn clamp(&self, q: &[f32; ARM_JOINTS]) -> [f32; ARM_JOINTS] {
        let mut out = *q;
        for (i, v) in out.iter_mut().enumerate() {
            let [lo, hi] = self.limits[i];
            *v = if v.is_finite() { v.clamp(lo, hi) } else { (lo + hi) / 2.0 };
        }
        out
    }

    /// Stretched reach from `arm_joint1`, metres.
    pub fn reach(&self) -> f32 {
        self.reach
    }

    /// End-effector (`ee`) pose in the arm base frame.
    pub fn fk(&self, q: &[f32; ARM_JOINTS]) -> Pose {
        iso_to_pose(&self.fk_isometry(q))
    }

    /// End-effector (`ee`) transform in the arm base frame.
    pub fn fk_isometry(&self, q: &[f32; ARM_JOINTS]) -> na::Isometry3<f32> {
        self.arm.set_joint_positions_unchecked(q);
        self.arm.end_transform()
    }

    /// Smallest singular value of the 6x6 geometric Jacobian at `q` (0 at a singularity).
    pub fn min_singular_value(&self, q: &[f32; ARM_JOINTS]) -> f32 {
        self.arm.set_joint_positions_unchecked(q);
        self.arm.update_transforms();
        let j = k::jacobian(&self.arm);
        j.singular_values().iter().cloned().fold(f32::INFINITY, f32::min)
    }

    /// Whether the elbow, wrist or tool is inside the body at `q`.
    pub fn collides_with_body(&self, q: &[f32; ARM_JOINTS]) -> bool {
        self.arm.set_joint_positions_unchecked(q);
        self.body_contact().is_some()
    }

    fn body_contact(&self) -> Option<String> {
        // Skip the chain root and the frames of joints 1 and 2, which sit on the base.
        let frames = self.arm.update_transforms();
        for frame in frames.iter().skip(3) {
            let p = na::Point3::from(frame.translation.vector);
            if let Some(k) = self.keep_out.iter().find(|k| k.contains(&p, 0.01)) {
                return Some(k.name.clone());
            }
        }
        None
    }

    /// Joint positions within the limits that put `ee` at `target` (arm base frame), starting from `seed`;
    /// on failure retries from perturbations of the seed and random configurations.
    pub fn ik(&self, target: &Pose, seed: &[f32; ARM_JOINTS]) -> Result<[f32; ARM_JOINTS], IkError> {
        if target.position.iter().chain(target.orientation.iter()).any(|v| !v.is_finite()) {
            return Err(IkError::InvalidTarget("non-finite pose".into()));
        }
        let [x, y, z, w] = target.orientation;
        if (x * x + y * y + z * z + w * w) < 1e-6 {
            return Err(IkError::InvalidTarget("zero quaternion".into()));
        }
        let goal = pose_to_iso(target);
        let goal_pose = iso_to_pose(&goal);
        let p = na::Point3::from(goal.translation.vector);
        let distance = (p - self.first_joint).norm();
        if distance > self.reach {
            return Err(IkError::OutOfReach { distance, reach: self.reach });
        }
        if let Some(k) = self.keep_out.iter().find(|k| k.contains(&p, 0.0)) {
            return Err(IkError::InsideBody { volume: k.name.clone() });
        }

        let mut rng = XorShift::new(
            target
                .position
                .iter()
                .chain(seed.iter())
                .fold(0x9e37_79b9_7f4a_7c15, |h, v| (h ^ v.to_bits() as u64).wrapping_mul(0x100_0000_01b3)),
        );
        let seed = self.clamp(seed);
        let mut best = (f32::INFINITY, f32::INFINITY);
        for attempt in 0..self.attempts {
            let start: [f32; ARM_JOINTS] = match attempt {
                0 => seed,
                1 | 2 => self.clamp(&std::array::from_fn(|i| seed[i] + rng.uniform(-0.4, 0.4))),
                _ => std::array::from_fn(|i| rng.uniform(self.limits[i][0], self.limits[i][1])),
            };
            self.arm.set_joint_positions_unchecked(&start);
            // On failure k restores the start configuration; either way judge what the chain holds.
            let _ = self.solver.solve(&self.arm, &goal);
            let q: [f32; ARM_JOINTS] = self.clamp(&to_array(&self.arm.joint_positions()));
            let reached = self.fk(&q);
            let (dp, da) = (reached.distance(&goal_pose), reached.angle_to(&goal_pose));
            if dp < best.0 {
                best = (dp, da);
            }
            if dp <= self.position_tolerance && da <= self.angle_tolerance {
                self.arm.set_joint_positions_unchecked(&q);
                if self.body_contact().is_none() {
                    return Ok(q);
                }
            }
        }
        Err(IkError::NotConverged { attempts: self.attempts, position_error: best.0, angle_error: best.1 })
    }
}

fn to_array(v: &[f32]) -> [f32; ARM_JOINTS] {
    std::array::from_fn(|i| v[i])
}

/// Small deterministic generator for IK restarts (xorshift64*).
struct XorShift(u64);

impl XorShift {
    fn new(seed: u64) -> Self {
        Self(seed | 1)
    }

    fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
        (v >> 40) as f32 / (1u64 << 24) as f32
    }

    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn random_config(kin: &ArmKinematics, rng: &mut XorShift) -> [f32; ARM_JOINTS] {
        let l = kin.joint_limits();
        std::array::from_fn(|i| rng.uniform(l[i][0], l[i][1]))
    }

    #[test]
    fn embedded_chain_has_limits_and_a_sensible_zero_pose() {
        let kin = ArmKinematics::embedded().unwrap();
        let zero = kin.fk(&[0.0; 6]);
        assert!((zero.position[0] - 0.365).abs() < 1e-3, "{zero:?}");
        assert!(zero.position[1].abs() < 1e-4);
        assert!((zero.position[2] - 0.370).abs() < 1e-3);
        assert!(Pose::IDENTITY.angle_to(&zero) < 1e-4, "tool points forward at zero");
        assert!((0.55..0.7).contains(&kin.reach()));
        for [lo, hi] in kin.joint_limits() {
            assert!(lo < 0.0 && hi > 0.0);
        }
    }

    #[test]
    fn fk_ik_round_trip_across_the_workspace() {
        let kin = ArmKinematics::embedded().unwrap();
        let mut rng = XorShift::new(42);
        let (mut tried, mut ok, mut total) = (0, 0, std::time::Duration::ZERO);
        while tried < 200 {
            let q = random_config(&kin, &mut rng);
            if kin.min_singular_value(&q) < 0.03 || kin.collides_with_body(&q) {
                continue;
            }
            tried += 1;
            let target = kin.fk(&q);
            let seed = random_config(&kin, &mut rng);
            let start = Instant::now();
            let result = kin.ik(&target, &seed);
            total += start.elapsed();
            if let Ok(sol) = result {
                let l = kin.joint_limits();
                assert!(sol.iter().zip(l.iter()).all(|(v, [lo, hi])| v >= lo && v <= hi));
                let reached = kin.fk(&sol);
                assert!(reached.distance(&target) < 0.002, "{reached:?} vs {target:?}");
                assert!(reached.angle_to(&target) < 0.02);
                ok += 1;
            }
        }
        let rate = ok as f32 / tried as f32;
        println!(
            "IK round trip: {ok}/{tried} = {:.1}% succeeded, {:.2} ms per IK call (this build profile)",
            rate * 100.0,
            total.as_secs_f64() * 1000.0 / tried as f64
        );
        assert!(rate >= 0.95, "IK success rate {rate}");
    }

    #[test]
    fn small_moves_from_the_previous_solution_converge_on_the_first_attempt() {
        let kin = ArmKinematics::embedded().unwrap();
        let q = [0.2, 0.4, 0.3, 0.1, -0.5, 0.2];
        let mut target = kin.fk(&q);
        target.position[0] += 0.01;
        target.position[2] -= 0.01;
        let start = Instant::now();
        let n = 100;
        for _ in 0..n {
            kin.ik(&target, &q).unwrap();
        }
        println!("seeded IK (1 cm move): {:.3} ms per call", start.elapsed().as_secs_f64() * 1000.0 / n as f64);
        let sol = kin.ik(&target, &q).unwrap();
        assert!(sol.iter().zip(q.iter()).all(|(a, b)| (a - b).abs() < 0.2), "{sol:?}");
    }

    #[test]
    fn unreachable_targets_are_refused() {
        let kin = ArmKinematics::embedded().unwrap();
        let far = Pose { position: [1.5, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] };
        assert!(matches!(kin.ik(&far, &[0.0; 6]), Err(IkError::OutOfReach { .. })));
        let inside = Pose { position: [0.0, 0.0, -0.06], orientation: [0.0, 0.0, 0.0, 1.0] };
        assert!(matches!(kin.ik(&inside, &[0.0; 6]), Err(IkError::InsideBody { .. })));
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let below = Pose { position: [-0.05, 0.05, -0.1], orientation: [0.0, h, 0.0, h] };
        assert!(kin.ik(&below, &[0.0; 6]).is_err());
        // Within the crude reach sphere, but with the tool pointing back the wrist would be 0.7 m from the
        // shoulder: no solution, found out by exhausting the attempts.
        let backwards = Pose { position: [0.55, 0.0, 0.3], orientation: [0.0, 0.0, 1.0, 0.0] };
        let start = Instant::now();
        let result = kin.ik(&backwards, &[0.0; 6]);
        println!("IK failure after {} attempts took {:.1} ms", kin.attempts, start.elapsed().as_secs_f64() * 1000.0);
        assert!(result.is_err(), "{result:?}");
    }

    #[test]
    fn urdf_without_the_arm_is_refused_naming_what_is_missing() {
        let no_ee = EMBEDDED_URDF.replace("\"ee\"", "\"tool\"");
        let err = ArmKinematics::from_urdf_str(&no_ee).unwrap_err();
        assert!(err.to_string().contains("`ee`"), "{err}");
        let no_j4 = EMBEDDED_URDF.replace("arm_joint4", "forearm_roll");
        let err = ArmKinematics::from_urdf_str(&no_j4).unwrap_err();
        assert!(err.to_string().contains("arm_joint4"), "{err}");
        let err = ArmKinematics::from_urdf_path(Path::new("/nonexistent.urdf")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent.urdf"));
    }
}
