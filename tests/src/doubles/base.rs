//! A base policy double: a constant `a_quad` with optional inference delay.

use std::time::Duration;

use falcon_agent::Policy;
use falcon_agent_base::teleop::CHANNELS;
use falcon_agent_base::{BaseAction, BaseObservation};

pub struct ConstantBasePolicy {
    action: BaseAction,
    delay: Duration,
}

impl ConstantBasePolicy {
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
                    let i = CHANNELS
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

impl Policy<BaseObservation, BaseAction> for ConstantBasePolicy {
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
