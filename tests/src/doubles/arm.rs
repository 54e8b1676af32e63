//! An arm policy double that steers to a fixed end-effector target.

use std::time::Duration;

use falcon_agent::Policy;
use falcon_agent_arm::{ArmAction, ArmObservation};
use falcon_common::msg::Pose;

pub struct ConstantArmPolicy {
    position: [Option<f32>; 3],
    gripper: Option<f32>,
    delay: Duration,
}

impl ConstantArmPolicy {
    /// `x=0.35,y=0,z=0.25,gripper=0.04,delay_ms=20`; unspecified coordinates keep the measured ones.
    pub fn parse(spec: &str) -> anyhow::Result<Self> {
        let mut p = Self { position: [None; 3], gripper: None, delay: Duration::ZERO };
        for part in spec.split(',').filter(|s| !s.is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| anyhow::anyhow!("policy double: `{part}` is not k=v"))?;
            let v: f32 = v.parse()?;
            match k {
                "x" => p.position[0] = Some(v),
                "y" => p.position[1] = Some(v),
                "z" => p.position[2] = Some(v),
                "gripper" => p.gripper = Some(v),
                "delay_ms" => p.delay = Duration::from_millis(v as u64),
                _ => anyhow::bail!("policy double: unknown channel `{k}`"),
            }
        }
        Ok(p)
    }
}

impl Policy<ArmObservation, ArmAction> for ConstantArmPolicy {
    fn name(&self) -> String {
        "test-double:constant".into()
    }
    fn checkpoint_hash(&self) -> String {
        "none".into()
    }
    fn obs_horizon(&self) -> usize {
        2
    }
    fn n_execute(&self) -> usize {
        8
    }
    fn infer(&mut self, window: &[ArmObservation]) -> anyhow::Result<Vec<ArmAction>> {
        std::thread::sleep(self.delay);
        let now = &window.last().ok_or_else(|| anyhow::anyhow!("empty observation window"))?.state;
        let mut position = now.ee_pose.position;
        for (i, p) in self.position.iter().enumerate() {
            if let Some(v) = p {
                position[i] = *v;
            }
        }
        let pose = Pose { position, orientation: now.ee_pose.orientation };
        Ok(vec![ArmAction { pose, gripper: self.gripper.unwrap_or(now.gripper) }; 16])
    }
}
