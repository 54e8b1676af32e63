//! The legged world: the model matches the robot description, the robot stands on its PD joints and falls
//! without them, and randomised episodes differ but repeat for a seed.

use falcon_legged::{EpisodeParams, LeggedModel, LeggedSim, PdTargets, Randomization};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

fn standing() -> [f32; 12] {
    falcon_robot::RobotModel::embedded().unwrap().standing_legs()
}

fn at(height: f32) -> Isometry3<f32> {
    Isometry3::from_parts(Translation3::new(0.0, 0.0, height), UnitQuaternion::identity())
}

#[test]
fn the_model_has_the_trunk_twelve_leg_links_and_the_arm_as_payload() {
    let m = LeggedModel::embedded().unwrap();
    assert_eq!(m.bodies.len(), 13);
    assert_eq!(m.joints.len(), 12);
    assert_eq!(m.joints[1].name, "FL_thigh_joint");
    assert_eq!(m.joints[1].parent, 1, "the thigh hangs from the hip");
    assert_eq!(m.joints[0].parent, 0);
    let feet = m.bodies.iter().flat_map(|b| &b.collisions).filter(|c| c.foot).count();
    assert_eq!(feet, 4);
    assert!(m.payload_mass > 1.0 && m.payload_mass < 6.0, "arm mass {}", m.payload_mass);
    // Calves carry their feet (0.04 kg) besides their own 0.154 kg.
    assert!((m.bodies[3].inertial.mass - 0.194).abs() < 1e-4, "{}", m.bodies[3].inertial.mass);
    assert!(m.total_mass() > 12.0 && m.total_mass() < 25.0, "{}", m.total_mass());
}

#[test]
fn standing_joint_angles_put_the_feet_on_the_floor_under_the_hips() {
    let sim = LeggedSim::new(LeggedModel::embedded().unwrap(), at(0.30), standing(), EpisodeParams::nominal());
    let q = sim.state().q;
    for (a, b) in q.iter().zip(standing()) {
        assert!((a - b).abs() < 1e-5, "joint coordinates set: {q:?}");
    }
    for f in sim.foot_positions() {
        assert!((f.z - 0.022).abs() < 2e-3, "foot centre one radius above the floor: {f:?}");
        assert!(f.x.abs() > 0.15 && f.y.abs() > 0.1, "under the hips: {f:?}");
    }
}

#[test]
fn the_robot_stands_on_its_pd_joints_and_collapses_without_them() {
    let run = |kp: f32, kd: f32| {
        let mut sim = LeggedSim::new(LeggedModel::embedded().unwrap(), at(0.31), standing(), EpisodeParams::nominal());
        for _ in 0..400 {
            sim.step(PdTargets { q: standing(), kp, kd });
        }
        sim.state()
    };
    let llc = falcon_common::config::FalconConfig::default().llc;
    let stood = run(llc.kp, llc.kd);
    assert!((0.24..0.33).contains(&stood.position.z), "trunk at {} m", stood.position.z);
    assert!(stood.projected_gravity.z < -0.98, "upright: {:?}", stood.projected_gravity);
    assert!(stood.foot_contact.iter().all(|&c| c), "four feet down: {:?}", stood.foot_contact);
    assert!(stood.linear_velocity.norm() < 0.05, "at rest: {:?}", stood.linear_velocity);
    // The default gains hold the trunk level; a quarter of them let the arm's weight tip it onto its nose.
    let weak = run(llc.kp / 4.0, llc.kd / 4.0);
    assert!(weak.projected_gravity.z > -0.9, "tipped: {:?}", weak.projected_gravity);
    let limp = run(0.0, 0.1);
    assert!(limp.position.z < stood.position.z - 0.08, "limp legs fold: {} vs {}", limp.position.z, stood.position.z);
}

#[test]
fn randomised_episodes_differ_by_seed_and_repeat_for_one() {
    let r = Randomization::default();
    r.validate().unwrap();
    let (a, b) = (r.sample(1), r.sample(2));
    assert_ne!(a, b);
    assert_eq!(a, r.sample(1));
    assert!((0.5..=1.25).contains(&a.friction) && a.latency_steps <= 2);
    let bad = Randomization { friction: [1.0, 0.5], ..Randomization::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("friction"));
}
