//! `falcon pretrain-clip` and `falcon clip-phase-accuracy`: the embedded CLIP (`models/clip`), pretrained on
//! simulator scenes and their state captions, and its zero-shot phase accuracy against the simulator's ground
//! truth on held-out episodes.
//!
//! Zero-shot phase prediction, as the coordinator's phase head starts out: `f_t` = [`scene_embedding`] of the
//! three camera views, `e_k` = unit text features of each phase's `ongoing` prompt of the task file, prediction
//! `argmax_k <f_t, e_k>`, compared with `falcon_sim::phase_truth::true_phase`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use candle_core::{Device, Tensor};
use clap::Args;
use falcon_clip::pretrain::{init_varmap, pretrain, PairData, PretrainOptions};
use falcon_clip::{scene_embedding, unit, ClipConfig, ClipModel, ClipTokenizer};
use falcon_common::config::FalconConfig;
use falcon_sim::clip_data::{collect_clip_data, ClipDataSpec, ClipSample};
use serde_json::json;

#[derive(Debug, Args)]
pub struct PretrainClipArgs {
    /// Model folder to write (config.json, model.safetensors f16, README.md, train.json, loss.png).
    #[arg(long, default_value = "models/clip")]
    pub out: PathBuf,
    /// Seed of the weights, the batches and the first training episode (episode i uses seed + i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Training episodes (both tasks, every start region, in turn).
    #[arg(long, default_value_t = 60)]
    pub episodes: u64,
    /// Optimizer steps.
    #[arg(long, default_value_t = 1500)]
    pub steps: usize,
    #[arg(long, default_value_t = 128)]
    pub batch_size: usize,
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 0.1)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = 100)]
    pub warmup_steps: usize,
    /// A scene (three views and a caption) every this many 10 ms world steps.
    #[arg(long, default_value_t = 40)]
    pub every_steps: u64,
    /// Held-out episodes for the zero-shot phase accuracy printed at the end (seeds after the training ones).
    #[arg(long, default_value_t = 12)]
    pub eval_episodes: u64,
}

#[derive(Debug, Args)]
pub struct ClipPhaseAccuracyArgs {
    /// Model folder (config.json + model.safetensors).
    #[arg(long, default_value = "models/clip")]
    pub model: PathBuf,
    /// Held-out episodes (both tasks, every start region, in turn).
    #[arg(long, default_value_t = 12)]
    pub episodes: u64,
    /// First seed; must not overlap the training seeds recorded in the folder's train.json.
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    #[arg(long, default_value_t = 40)]
    pub every_steps: u64,
}

/// Zero-shot phase results of one task.
#[derive(Debug, Clone)]
pub struct PhaseAccuracy {
    pub task: String,
    pub phases: Vec<String>,
    /// `confusion[true][predicted]` scene counts.
    pub confusion: Vec<Vec<u64>>,
}

impl PhaseAccuracy {
    pub fn total(&self) -> u64 {
        self.confusion.iter().flatten().sum()
    }

    pub fn correct(&self) -> u64 {
        (0..self.phases.len()).map(|k| self.confusion[k][k]).sum()
    }

    pub fn accuracy(&self) -> f64 {
        self.correct() as f64 / self.total().max(1) as f64
    }

    /// Uniform guessing.
    pub fn chance(&self) -> f64 {
        1.0 / self.phases.len() as f64
    }

    /// Always predicting the most frequent true phase.
    pub fn majority(&self) -> f64 {
        let most = self.confusion.iter().map(|row| row.iter().sum::<u64>()).max().unwrap_or(0);
        most as f64 / self.total().max(1) as f64
    }

    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "task": self.task,
            "phases": self.phases,
            "scenes": self.total(),
            "accuracy": self.accuracy(),
            "chance": self.chance(),
            "majority_class": self.majority(),
            "confusion_true_by_predicted": self.confusion,
        })
    }
}

impl std::fmt::Display for PhaseAccuracy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{}: zero-shot phase accuracy {:.1}% ({}/{} scenes); chance {:.1}%, majority class {:.1}%",
            self.task,
            100.0 * self.accuracy(),
            self.correct(),
            self.total(),
            100.0 * self.chance(),
            100.0 * self.majority()
        )?;
        write!(f, "  {:>10} |", "true \\ pred")?;
        for p in &self.phases {
            write!(f, " {p:>7}")?;
        }
        writeln!(f)?;
        for (k, row) in self.confusion.iter().enumerate() {
            write!(f, "  {:>11} |", self.phases[k])?;
            for n in row {
                write!(f, " {n:>7}")?;
            }
            writeln!(f)?;
        }
        Ok(())
    }
}

/// The views of `samples` preprocessed for `model`: one `[B, 3, S, S]` tensor per camera.
fn view_tensors(model: &ClipModel, samples: &[&ClipSample]) -> Result<Vec<Tensor>> {
    (0..3)
        .map(|v| {
            let one: Vec<Tensor> = samples
                .iter()
                .map(|s| model.preprocess(&s.views[v], s.side as usize, s.side as usize))
                .collect::<Result<_>>()?;
            Ok(Tensor::stack(&one, 0)?)
        })
        .collect()
}

/// Zero-shot phase accuracy of `model` on `samples`, per task (in first-seen order).
pub fn phase_accuracy(model: &ClipModel, tok: &ClipTokenizer, samples: &[ClipSample]) -> Result<Vec<PhaseAccuracy>> {
    let mut tasks: Vec<String> = Vec::new();
    for s in samples {
        if !tasks.contains(&s.task) {
            tasks.push(s.task.clone());
        }
    }
    let mut out = Vec::new();
    for id in tasks {
        let task = falcon_tasks::Task::load(&id)?;
        let prompts: Vec<&str> = task.phases.iter().map(|p| p.ongoing.as_str()).collect();
        let e = unit(&model.encode_text(tok, &prompts)?)?; // [K, P]
        let k = prompts.len();
        let mut confusion = vec![vec![0u64; k]; k];
        let mine: Vec<&ClipSample> = samples.iter().filter(|s| s.task == id).collect();
        for chunk in mine.chunks(64) {
            let f = scene_embedding(model, &view_tensors(model, chunk)?)?; // [B, P]
            let predicted: Vec<u32> = f.matmul(&e.t()?)?.argmax(1)?.to_vec1()?;
            for (s, p) in chunk.iter().zip(predicted) {
                ensure!(s.phase < k, "sample of {id} seed {} has phase {} of {k}", s.seed, s.phase);
                confusion[s.phase][p as usize] += 1;
            }
        }
        out.push(PhaseAccuracy { task: id, phases: task.phases.iter().map(|p| p.name.clone()).collect(), confusion });
    }
    Ok(out)
}

/// Image-caption pairs of `samples`: every view with its scene's caption (captions de-duplicated).
pub fn pairs(samples: &[ClipSample], image_size: usize) -> Result<PairData> {
    let mut captions: Vec<String> = Vec::new();
    let mut index: HashMap<String, usize> = HashMap::new();
    let mut images = Vec::with_capacity(samples.len() * 3);
    let mut caption_of = Vec::with_capacity(samples.len() * 3);
    for s in samples {
        let c = *index.entry(s.caption.clone()).or_insert_with(|| {
            captions.push(s.caption.clone());
            captions.len() - 1
        });
        for v in &s.views {
            images.push(falcon_clip::preprocess(v, s.side as usize, s.side as usize, image_size)?);
            caption_of.push(c);
        }
    }
    ensure!(!images.is_empty(), "no scenes collected");
    Ok(PairData { images: Tensor::stack(&images, 0)?, caption_of, captions })
}

fn collect(episodes: u64, first_seed: u64, every_steps: u64, image_size: u32) -> Result<Vec<ClipSample>> {
    let spec = ClipDataSpec::shipped(episodes, first_seed, every_steps, image_size);
    Ok(collect_clip_data(&spec, &FalconConfig::default(), true)?.samples)
}

/// A path for the record: as given when relative, else only its last component (no machine paths in
/// committed files).
fn relative(p: &Path) -> String {
    if p.is_relative() {
        p.display().to_string()
    } else {
        p.file_name().map_or_else(|| ".".to_string(), |n| n.to_string_lossy().into_owned())
    }
}

pub fn pretrain_clip(a: &PretrainClipArgs) -> Result<()> {
    let started = Instant::now();
    let cfg = ClipConfig::falcon_small();
    let device = Device::Cpu;
    let tok = ClipTokenizer::new()?;
    let side = cfg.vision.image_size as u32;
    println!(
        "collecting {} training episodes (seeds {}..{}), a scene every {} steps",
        a.episodes,
        a.seed,
        a.seed + a.episodes,
        a.every_steps
    );
    let samples = collect(a.episodes, a.seed, a.every_steps, side)?;
    let collect_s = started.elapsed().as_secs_f64();
    let data = pairs(&samples, cfg.vision.image_size)?;
    println!(
        "{} scenes, {} images, {} distinct captions ({collect_s:.0} s)",
        samples.len(),
        data.len(),
        data.captions.len()
    );
    let varmap = init_varmap(&cfg, a.seed, &device)?;
    let opts = PretrainOptions {
        steps: a.steps,
        batch_size: a.batch_size,
        lr: a.lr,
        weight_decay: a.weight_decay,
        warmup_steps: a.warmup_steps,
        seed: a.seed,
        progress: true,
    };
    let report = pretrain(&varmap, &cfg, &data, &tok, &opts)?;
    let final_loss = report.tail_loss(50);
    println!(
        "trained {} steps in {:.0} s: loss {:.3} -> {final_loss:.3} (mean of the last 50)",
        a.steps, report.wall_s, report.losses[0]
    );
    drop(data);
    falcon_clip::save_model_folder(&a.out, &cfg, &varmap)?;
    falcon_clip::plot::loss_curve_png(&a.out.join("loss.png"), "falcon-small CLIP pretraining", &report.losses, 50)?;

    let eval_seed = a.seed + a.episodes;
    println!("held-out episodes: {} (seeds {eval_seed}..{})", a.eval_episodes, eval_seed + a.eval_episodes);
    let model = ClipModel::load(&a.out, &device)?;
    let held_out = collect(a.eval_episodes, eval_seed, a.every_steps, side)?;
    let acc = phase_accuracy(&model, &tok, &held_out)?;
    for t in &acc {
        print!("{t}");
    }
    let wall_s = started.elapsed().as_secs_f64();
    let command = format!(
        "falcon pretrain-clip --out {} --seed {} --episodes {} --steps {} --batch-size {} --lr {} --weight-decay {} \
         --warmup-steps {} --every-steps {} --eval-episodes {}",
        relative(&a.out),
        a.seed,
        a.episodes,
        a.steps,
        a.batch_size,
        a.lr,
        a.weight_decay,
        a.warmup_steps,
        a.every_steps,
        a.eval_episodes
    );
    let record = json!({
        "command": command,
        "seed": a.seed,
        "train_seeds": [a.seed, a.seed + a.episodes],
        "train_episodes": a.episodes,
        "train_scenes": samples.len(),
        "train_images": samples.len() * 3,
        "distinct_captions": samples.iter().map(|s| &s.caption).collect::<std::collections::HashSet<_>>().len(),
        "every_steps": a.every_steps,
        "steps": a.steps,
        "batch_size": a.batch_size,
        "lr": a.lr,
        "weight_decay": a.weight_decay,
        "warmup_steps": a.warmup_steps,
        "first_loss": report.losses[0],
        "final_loss_mean_last_50": final_loss,
        "final_logit_scale": report.logit_scales.last(),
        "collect_s": collect_s,
        "train_s": report.wall_s,
        "wall_s": wall_s,
        "threads": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        "held_out_seeds": [eval_seed, eval_seed + a.eval_episodes],
        "held_out_scenes": held_out.len(),
        "zero_shot_phase_accuracy": acc.iter().map(PhaseAccuracy::to_json).collect::<Vec<_>>(),
    });
    std::fs::write(a.out.join("train.json"), serde_json::to_string_pretty(&record)? + "\n")?;
    std::fs::write(a.out.join("README.md"), readme(&cfg, &record, &acc))?;
    println!("wrote {} ({wall_s:.0} s in all)", a.out.display());
    Ok(())
}

fn readme(cfg: &ClipConfig, r: &serde_json::Value, acc: &[PhaseAccuracy]) -> String {
    let mut s = String::new();
    s.push_str("# falcon-small CLIP\n\n");
    s.push_str(&format!(
        "The embedded CLIP of FALCON's coordinator (`ClipConfig::falcon_small()`: {} parameters, {} px images, \
         patch {}, width {}/{} text/vision, {} layers, projection {}), pretrained from scratch on simulator \
         scenes (the three camera views) paired with captions written from the scene state \
         (`falcon_sim::caption`), with the symmetric InfoNCE loss. Weights in f16 (`model.safetensors`, HF \
         `CLIPModel` names), OpenAI's tokenizer vocabulary.\n\n",
        cfg.parameter_count(),
        cfg.vision.image_size,
        cfg.vision.patch_size,
        cfg.text.encoder.hidden_size,
        cfg.vision.encoder.hidden_size,
        cfg.vision.encoder.num_hidden_layers,
        cfg.projection_dim
    ));
    s.push_str(&format!("Command (release build): `{}`\n\n", r["command"].as_str().unwrap_or("")));
    s.push_str(&format!(
        "- seed {}, training episodes {} (seeds {}..{}), {} scenes / {} images, {} distinct captions\n",
        r["seed"],
        r["train_episodes"],
        r["train_seeds"][0],
        r["train_seeds"][1],
        r["train_scenes"],
        r["train_images"],
        r["distinct_captions"]
    ));
    s.push_str(&format!(
        "- {} steps, batch {}, lr {}, weight decay {}; loss {:.3} -> {:.3} (mean of the last 50 steps), final logit scale {:.1}\n",
        r["steps"], r["batch_size"], r["lr"], r["weight_decay"],
        r["first_loss"].as_f64().unwrap_or(0.0), r["final_loss_mean_last_50"].as_f64().unwrap_or(0.0),
        r["final_logit_scale"].as_f64().unwrap_or(0.0)
    ));
    s.push_str(&format!(
        "- wall time {:.0} s ({:.0} s collecting, {:.0} s training) on {} threads\n\n",
        r["wall_s"].as_f64().unwrap_or(0.0),
        r["collect_s"].as_f64().unwrap_or(0.0),
        r["train_s"].as_f64().unwrap_or(0.0),
        r["threads"]
    ));
    s.push_str(&format!(
        "Zero-shot phase accuracy on {} held-out episodes (seeds {}..{}, {} scenes): prediction \
         `argmax_k <f_t, e_k>` with `f_t` the scene embedding of the three views and `e_k` the unit text features \
         of each phase's `ongoing` prompt, against `falcon_sim::phase_truth::true_phase`.\n\n",
        r["held_out_seeds"][1].as_u64().unwrap_or(0) - r["held_out_seeds"][0].as_u64().unwrap_or(0),
        r["held_out_seeds"][0],
        r["held_out_seeds"][1],
        r["held_out_scenes"]
    ));
    s.push_str("| task | scenes | accuracy | chance | majority class |\n|---|---|---|---|---|\n");
    for t in acc {
        s.push_str(&format!(
            "| {} | {} | {:.1}% | {:.1}% | {:.1}% |\n",
            t.task,
            t.total(),
            100.0 * t.accuracy(),
            100.0 * t.chance(),
            100.0 * t.majority()
        ));
    }
    s.push_str("\nConfusion (rows true phase, columns predicted):\n\n```\n");
    for t in acc {
        s.push_str(&t.to_string());
    }
    s.push_str("```\n\n`loss.png`: the loss per step and its 50-step running mean. `train.json`: all of the above.\n");
    s
}

pub fn clip_phase_accuracy(a: &ClipPhaseAccuracyArgs) -> Result<()> {
    let record = a.model.join("train.json");
    if record.is_file() {
        let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&record)?)
            .with_context(|| format!("parsing {}", record.display()))?;
        if let (Some(lo), Some(hi)) = (r["train_seeds"][0].as_u64(), r["train_seeds"][1].as_u64()) {
            if a.seed < hi && lo < a.seed + a.episodes {
                bail!(
                    "seeds {}..{} overlap the training seeds {lo}..{hi} of {}: pick held-out seeds",
                    a.seed,
                    a.seed + a.episodes,
                    record.display()
                );
            }
        }
    } else {
        eprintln!("note: {} has no train.json; cannot check that the seeds are held out", a.model.display());
    }
    let model = ClipModel::load(&a.model, &Device::Cpu)?;
    let tok = ClipTokenizer::new()?;
    let side = model.config().vision.image_size as u32;
    let samples = collect(a.episodes, a.seed, a.every_steps, side)?;
    println!(
        "{} held-out scenes from {} episodes (seeds {}..{})",
        samples.len(),
        a.episodes,
        a.seed,
        a.seed + a.episodes
    );
    for t in phase_accuracy(&model, &tok, &samples)? {
        print!("{t}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use falcon_sim::caption::CaptionFacts;

    #[test]
    fn every_caption_fits_the_small_clip_context() {
        let tok = ClipTokenizer::new().unwrap();
        let context = ClipConfig::falcon_small().text.max_position_embeddings;
        let longest = CaptionFacts::all().iter().map(|f| tok.tokens(&f.text()).len()).max().unwrap();
        assert!(longest + 2 <= context, "longest caption {longest} tokens + start/end > {context}");
        for id in ["t1", "t2"] {
            for p in falcon_tasks::Task::load(id).unwrap().phases {
                assert!(tok.tokens(&p.ongoing).len() + 2 <= context, "{id} {}: {}", p.name, p.ongoing);
            }
        }
    }

    #[test]
    fn accuracy_counts_the_confusion_matrix() {
        let acc = PhaseAccuracy {
            task: "t1".into(),
            phases: vec!["a".into(), "b".into()],
            confusion: vec![vec![3, 1], vec![2, 4]],
        };
        assert_eq!((acc.total(), acc.correct()), (10, 7));
        assert!((acc.accuracy() - 0.7).abs() < 1e-12 && acc.chance() == 0.5 && (acc.majority() - 0.6).abs() < 1e-12);
        assert!(acc.to_string().contains("70.0%"));
    }

    #[test]
    fn zero_shot_accuracy_runs_on_a_tiny_model_and_short_episodes() {
        // A random falcon_small-shaped model on two short episodes: the pipeline end to end (not its accuracy).
        let mut cfg = ClipConfig::tiny();
        cfg.text.vocab_size = 49408;
        cfg.vision.image_size = 16;
        let varmap = init_varmap(&cfg, 0, &Device::Cpu).unwrap();
        let model =
            ClipModel::new(candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu), &cfg)
                .unwrap();
        let tok = ClipTokenizer::new().unwrap();
        let mut samples = Vec::new();
        for (task, seed) in [("t1", 1), ("t2", 2)] {
            let mut def = falcon_sim::task::TaskDef::load(task).unwrap();
            def.time_limit_s = 0.5;
            let spec = falcon_sim::sim::EpisodeSpec { task: def, region: "center".into(), seed };
            let (s, _) = falcon_sim::clip_data::episode_samples(&spec, &FalconConfig::default(), 10, 16).unwrap();
            samples.extend(s);
        }
        let acc = phase_accuracy(&model, &tok, &samples).unwrap();
        assert_eq!(acc.len(), 2);
        assert_eq!(acc.iter().map(PhaseAccuracy::total).sum::<u64>(), samples.len() as u64);
        assert_eq!(acc[0].phases, ["move", "open", "pick", "place"]);
        assert_eq!(acc[1].phases, ["move", "align", "place", "close"]);
        let data = pairs(&samples, 16).unwrap();
        assert_eq!(data.len(), 3 * samples.len());
        assert!(data.captions.len() <= samples.len());
    }
}
