//! The shipped [`LatentEncoder`]: the frozen CLIP, the trained adapter and the language-defined phase head of
//! a coordinator checkpoint (`falcon train`), turning one tick of cameras and states into `z_t`.

use std::path::Path;

use anyhow::{ensure, Context};
use candle_core::{Device, Tensor};
use falcon_policy::dataset::spaces::{arm_proprio, base_proprio};
use falcon_tasks::Task;

use crate::encoder::{CoordinatorObservation, LatentEncoder, LatentParts};
use crate::model::config::{PROPRIO_DIM, VIEWS};
use crate::model::frozen_clip::{scene_embedding_of, FrozenClip};
use crate::model::{CoordinatorCheckpoint, PhaseHead};

pub struct ClipCoordinator {
    checkpoint: CoordinatorCheckpoint,
    clip: FrozenClip,
    head: PhaseHead,
    instruction: Tensor,
    device: Device,
}

impl ClipCoordinator {
    /// Loads the checkpoint in `dir` and the CLIP it names, for `task` (which must be the one it was trained
    /// for, prompts included). Refuses another CLIP than the one it was trained on, naming both digests.
    pub fn load(dir: &Path, task: &Task) -> anyhow::Result<Self> {
        let device = Device::Cpu;
        let checkpoint = CoordinatorCheckpoint::load(dir, &device)?;
        checkpoint
            .meta
            .task
            .check_matches(task)
            .with_context(|| format!("coordinator checkpoint {}", dir.display()))?;
        let clip_dir = checkpoint.clip_dir();
        let clip = FrozenClip::load(&clip_dir, &device)
            .with_context(|| format!("loading the CLIP of coordinator checkpoint {}", dir.display()))?;
        ensure!(
            clip.weights_sha256 == checkpoint.meta.clip.weights_sha256,
            "CLIP in {} has weights {}, but coordinator checkpoint {} was trained on CLIP weights {}",
            clip_dir.display(),
            &clip.weights_sha256[..16],
            dir.display(),
            &checkpoint.meta.clip.weights_sha256[..16]
        );
        let meta = &checkpoint.meta;
        let prompts = |f: fn(&crate::model::checkpoint::PhasePrompts) -> &str| -> Vec<&str> {
            meta.task.phases.iter().map(f).collect()
        };
        let head = PhaseHead {
            ongoing: clip.text_embeddings(&prompts(|p| &p.ongoing))?,
            done: clip.text_embeddings(&prompts(|p| &p.done))?,
            logit_scale: meta.phase_logit_scale(),
            alpha: meta.config.phase.alpha,
            enabled: meta.config.phase.enabled,
        };
        let instruction = Tensor::new(clip.text_embeddings(&[&meta.task.instruction])?.remove(0), &device)?;
        Ok(Self { checkpoint, clip, head, instruction, device })
    }

    /// The phase head's belief and progress for the last encoded observation's scene embedding, exposed for
    /// tests and plots.
    pub fn phase_head(&self) -> &PhaseHead {
        &self.head
    }
}

impl LatentEncoder for ClipCoordinator {
    fn name(&self) -> String {
        format!("clip-coordinator:{}", self.checkpoint.dir.display())
    }

    fn model_hash(&self) -> String {
        self.checkpoint.hash.clone()
    }

    fn task_id(&self) -> String {
        self.checkpoint.meta.task.id.clone()
    }

    fn encode(&mut self, obs: &CoordinatorObservation) -> anyhow::Result<LatentParts> {
        // The views in the adapter's order (VIEWS: wrist, body, head).
        let frames = [&obs.wrist, &obs.body, &obs.head];
        debug_assert_eq!(frames.len(), VIEWS.len());
        let pixels: Vec<(&[u8], usize, usize)> =
            frames.iter().map(|f| (f.rgb8.as_slice(), f.width as usize, f.height as usize)).collect();
        let views = self.clip.image_embeddings(&pixels)?.unsqueeze(0)?; // [1, 3, P]
        let f: Vec<f32> = scene_embedding_of(&views)?.flatten_all()?.to_vec1()?;
        let (rho, progress) = self.head.evaluate(&f);
        let mut proprio: Vec<f32> = arm_proprio(&obs.arm).iter().chain(&base_proprio(&obs.base)).copied().collect();
        debug_assert_eq!(proprio.len(), PROPRIO_DIM);
        self.checkpoint.meta.proprio_stats.normalize(&mut proprio);
        let proprio = Tensor::from_vec(proprio, (1, PROPRIO_DIM), &self.device)?;
        let h = self.checkpoint.adapter.forward(&views, &proprio, &self.instruction)?;
        Ok(LatentParts { h: h.flatten_all()?.to_vec1()?, rho, progress })
    }
}
