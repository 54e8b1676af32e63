//! Open-loop check of a checkpoint on recorded episodes: for each policy tick of the first episodes, the
//! predicted action (first executed step) next to the recorded one. `cargo run --release -p falcon-policy
//! --example open_loop -- CHECKPOINT EPISODE_DIR [EPISODES]`.

use candle_core::Device;
use falcon_policy::dataset::Dataset;
use falcon_policy::train::to_policy_batch;
use falcon_policy::Checkpoint;
use rand::SeedableRng;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 3, "usage: open_loop CHECKPOINT EPISODE_DIR [EPISODES]");
    let ckpt = Checkpoint::load(std::path::Path::new(&args[1]), &Device::Cpu)?;
    let episodes: usize = args.get(3).map_or(Ok(1), |s| s.parse())?;
    let mut dcfg = ckpt.meta.dataset.clone();
    dcfg.val_fraction = 0.0;
    let (mut ds, _) = Dataset::load(&[args[2].clone().into()], ckpt.meta.side, &dcfg)?;
    ds.set_stats(ckpt.meta.stats.clone())?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let mut err = vec![0f64; ckpt.meta.policy.action_dim];
    let mut n = 0usize;
    for (i, s) in ds.samples().iter().enumerate() {
        if s.episode >= episodes {
            break;
        }
        let batch = ds.batch(&[i], &mut rng, false);
        let pb = to_policy_batch(&batch, &Device::Cpu)?;
        let chunk = ckpt.model.sample(&pb.obs, &mut rng)?;
        let mut pred: Vec<f32> = ckpt.model.executable_actions(&chunk)?.squeeze(0)?.get(0)?.to_vec1()?;
        ckpt.meta.stats.action.unnormalize(&mut pred);
        let a = ckpt.meta.policy.action_dim;
        let t = ckpt.meta.policy.obs_horizon - 1;
        let mut truth = batch.actions[t * a..(t + 1) * a].to_vec();
        ckpt.meta.stats.action.unnormalize(&mut truth);
        for d in 0..a {
            err[d] += ((pred[d] - truth[d]) as f64).abs();
        }
        n += 1;
        if i % 5 == 0 {
            let f = |v: &[f32]| v.iter().map(|x| format!("{x:+.3}")).collect::<Vec<_>>().join(" ");
            println!("ep {} sample {i:4}: pred [{}]  recorded [{}]", s.episode, f(&pred), f(&truth));
        }
    }
    println!("mean abs error per dim over {n} samples: {:?}", err.iter().map(|e| e / n as f64).collect::<Vec<_>>());
    Ok(())
}
