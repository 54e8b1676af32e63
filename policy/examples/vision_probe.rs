//! How much each camera moves a checkpoint's conditioning: the observation encoder's output on recorded
//! samples next to the same samples with one camera's images mirrored left to right, per feature slot
//! (cameras, proprio, `z_t`; a zero `z_t` where the policy takes one). `cargo run --release -p falcon-policy
//! --example vision_probe -- CHECKPOINT EPISODE_DIR`.

use candle_core::{Device, Tensor};
use falcon_policy::dataset::Dataset;
use falcon_policy::train::to_policy_batch;
use falcon_policy::Checkpoint;
use rand::SeedableRng;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 3, "usage: vision_probe CHECKPOINT EPISODE_DIR");
    let device = Device::Cpu;
    let ckpt = Checkpoint::load(std::path::Path::new(&args[1]), &device)?;
    let mut dcfg = ckpt.meta.dataset.clone();
    dcfg.val_fraction = 0.0;
    let (mut ds, _) = Dataset::load(&[args[2].clone().into()], ckpt.meta.side, &dcfg)?;
    ds.set_stats(ckpt.meta.stats.clone())?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let picks: Vec<usize> = (0..ds.samples().len()).step_by(97).take(16).collect();
    let cfg = &ckpt.meta.policy;
    let encode = |batch: &falcon_policy::dataset::Batch| -> anyhow::Result<Vec<f32>> {
        let mut pb = to_policy_batch(batch, &device)?;
        if cfg.latent_dim > 0 {
            pb.obs.latent =
                Some(Tensor::zeros((picks.len(), cfg.obs_horizon, cfg.latent_dim), candle_core::DType::F32, &device)?);
        }
        Ok(ckpt.model.encoder.forward(&pb.obs, None)?.flatten_all()?.to_vec1()?)
    };
    let batch = ds.batch(&picks, &mut rng, false);
    let plain = encode(&batch)?;
    let width = plain.len() / picks.len() / cfg.obs_horizon;
    let f = cfg.vision.feature_dim;
    let mut slots: Vec<(String, usize, usize)> =
        cfg.cameras.iter().enumerate().map(|(i, c)| (c.name.clone(), i * f, f)).collect();
    let at = cfg.cameras.len() * f;
    slots.push(("proprio".into(), at, cfg.proprio_embed_dim));
    if cfg.latent_dim > 0 {
        slots.push(("z_t".into(), at + cfg.proprio_embed_dim, cfg.latent_embed_dim));
    }
    for &camera in &batch.cameras {
        let mut mirrored = batch.clone();
        mirrored.mirror(camera);
        let other = encode(&mirrored)?;
        let mut line = format!("{} mirrored:", camera.name());
        for (name, start, len) in &slots {
            let (mut diff, mut scale) = (0f32, 0f32);
            for step in 0..plain.len() / width {
                for k in start + step * width..start + len + step * width {
                    diff = diff.max((plain[k] - other[k]).abs());
                    scale = scale.max(plain[k].abs());
                }
            }
            line.push_str(&format!(" {name} max |change| {diff:.2e} (max |value| {scale:.2e});"));
        }
        println!("{line}");
    }
    Ok(())
}
