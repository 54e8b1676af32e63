//! Test doubles (feature `test-doubles` only): a constant policy with optional inference delay.

use std::time::Duration;

use falcon_common::agent::Policy;

use crate::{BaseAction, BaseObservation};

pub struct ConstantPolicy {
    action: BaseAction,
    delay: Duration,
}

impl ConstantPolicy {
    /// `vx=0.2,vy=0,wz=0.1,pitch=0,height=0.3,delay_ms=20`; unspecified channels are zero (height 0.3).
    pub fn parse(spec: &str) -> anyhow::Result<Self> {
        let mut action = [0.0, 0.0, 0.0, 0.0, 0.3];
        let mut delay = Duration::ZERO;
        for part in spec.split(',').filter(|p| !p.is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| anyhow::anyhow!("policy double: `{part}` is not k=v"))?;
            let v: f32 = v.parse()?;
            match k {
                "delay_ms" => delay = Duration::from_millis(v as u64),
                _ => {
                    let i = crate::teleop::CHANNELS
                        .iter()
                        .position(|c| *c == k)
                        .ok_or_else(|| anyhow::anyhow!("policy double: unknown channel `{k}`"))?;
                    action[i] = v;
                }
            }
        }
        Ok(Self { action, delay })
    }
}

impl Policy<BaseObservation, BaseAction> for ConstantPolicy {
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
    fn infer(&mut self, _window: &[BaseObservation]) -> anyhow::Result<Vec<BaseAction>> {
        std::thread::sleep(self.delay);
        Ok(vec![self.action; 16])
    }
}
