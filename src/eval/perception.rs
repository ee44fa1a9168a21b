//! `train-perception`: the learned affordance net's training set (renders of seen instances
//! only, in randomised scenes with clutter families, with the ground-truth affordance masks of
//! every `train` paraphrase) and its training run, saved to `models/`.

use std::path::Path;
use std::sync::Arc;

use indicatif::ProgressBar;
use serde::Serialize;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::env::observe;
use crate::error::{Error, Result};
use crate::keypoints::learned::{AffordanceNet, Crops, Example, Render, TrainConfig, TrainRecord, train};
use crate::keypoints::normalize_prompt;
use crate::keypoints::oracle::OracleAffordance;
use crate::keypoints::text::{TextEncoder, prompt_sentence};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::sim::view::SceneView;
use crate::task::{Task, episode};

/// Seeds of training renders start here: disjoint from demos (0…) and evaluation (100000…).
pub const TRAIN_SEED_BASE: u64 = 500_000;

/// The affordance a paraphrase stands for in its task (as `eval::prompts` labels them).
fn label(task: &dyn Task, p: &str) -> String {
    let c = &task.config().prompts.canonical;
    let n = normalize_prompt(p);
    c.iter().find(|x| normalize_prompt(x) == n).or(c.last()).map(|x| normalize_prompt(x)).unwrap_or(n)
}

/// `per_task` renders per task of its seen instances in `scene`, each with the ground-truth
/// region of every task's affordance label, and every task's `train` paraphrases embedded.
pub fn dataset(tasks: &[Arc<dyn Task>], scene: &SceneConfig, robot: &Arc<Robot>, per_task: usize, text: &TextEncoder, bar: &ProgressBar) -> Result<(Vec<String>, Crops)> {
    let mut labels: Vec<String> = Vec::new();
    for t in tasks {
        for c in &t.config().prompts.canonical {
            let c = normalize_prompt(c);
            if !labels.contains(&c) {
                labels.push(c);
            }
        }
    }
    let mut prompts = Vec::new();
    for (ti, t) in tasks.iter().enumerate() {
        let train = &t.config().prompts.train;
        let emb = text.embed(&train.iter().map(|p| prompt_sentence(p)).collect::<Vec<_>>())?;
        for (p, v) in train.iter().zip(emb) {
            let l = label(t.as_ref(), p);
            let label = labels.iter().position(|x| *x == l).ok_or_else(|| Error::Runtime(format!("prompt '{p}' has no label")))?;
            prompts.push(Example { text: v, label, task: ti });
        }
    }
    let mut r = Renderer::new(Backend::Auto)?;
    let mut renders = Vec::new();
    for (ti, t) in tasks.iter().enumerate() {
        let n = t.config().objects.get(Split::Seen).len();
        for e in 0..per_task {
            let (world, _, _) = episode::reset(t.as_ref(), scene, robot, Split::Seen, e % n, TRAIN_SEED_BASE + e as u64)?;
            let mut view = SceneView::new(&mut r, &world);
            let obs = observe(&mut r, &mut view, &world, true)?;
            let f = &obs.frame;
            // A label no part in view carries is an empty target (a negative for that prompt).
            let masks = labels.iter().map(|l| OracleAffordance::region(&obs, l).map(|h| h.data.iter().map(|&v| v > 0.5).collect()).unwrap_or_else(|_| vec![false; f.rgb.len() / 3])).collect();
            let w = f.width as usize;
            let centroids = |keys: Vec<(usize, u32)>| -> Vec<[f32; 2]> {
                // Mean pixel of each key's pixels (keys in first-seen order, deterministic).
                let mut acc: Vec<(u32, f64, f64, usize)> = Vec::new();
                for (i, k) in keys {
                    match acc.iter_mut().find(|a| a.0 == k) {
                        Some(a) => {
                            a.1 += (i % w) as f64;
                            a.2 += (i / w) as f64;
                            a.3 += 1;
                        }
                        None => acc.push((k, (i % w) as f64, (i / w) as f64, 1)),
                    }
                }
                acc.iter().map(|a| [(a.1 / a.3 as f64) as f32, (a.2 / a.3 as f64) as f32]).collect()
            };
            let objects = centroids(f.instance_id.iter().enumerate().filter(|(_, v)| **v >= 16).map(|(i, v)| (i, *v as u32)).collect());
            let negatives = centroids(f.instance_id.iter().zip(&f.part_id).enumerate().filter(|(_, (v, _))| **v == 1).map(|(i, (_, p))| (i, *p as u32)).collect());
            renders.push(Render { width: f.width, height: f.height, rgb: f.rgb.clone(), masks, objects, negatives, task: ti });
            bar.inc(1);
        }
    }
    Ok((labels, Crops { renders, prompts }))
}

#[derive(Debug, Clone, Serialize)]
pub struct ModelRecord {
    pub model: String,
    pub architecture: String,
    pub parameters: usize,
    pub trained_on: String,
    pub scene: String,
    pub tasks: Vec<String>,
    pub labels: Vec<String>,
    pub renders_per_task: usize,
    pub train: TrainRecord,
    pub git_commit: String,
}

/// Builds the set, trains, writes `<dir>/affordance.safetensors` and `<dir>/affordance.json`.
pub fn train_affordance(tasks: &[Arc<dyn Task>], scene: &SceneConfig, robot: &Arc<Robot>, per_task: usize, cfg: &TrainConfig, dir: &Path, bar: &ProgressBar) -> Result<ModelRecord> {
    let text = TextEncoder::installed()?;
    let t0 = std::time::Instant::now();
    let (labels, set) = dataset(tasks, scene, robot, per_task, &text, bar)?;
    bar.set_length(bar.length().unwrap_or(0) + cfg.steps as u64);
    let net = AffordanceNet::init(cfg.seed)?;
    let losses = train(&net, &set, cfg, &|step, l| {
        bar.set_message(format!("training, loss {l:.3}"));
        bar.set_position(bar.position().max((tasks.len() * per_task + step) as u64));
    })?;
    let record = ModelRecord {
        model: "affordance".into(),
        architecture: format!("U-Net, channels {:?} at 1, 1/2, 1/4, 1/8 resolution, FiLM from the MiniLM prompt embedding after every encoder stage, 2 residual dilated convs (d = 2, 4) at 1/8, nearest-upsampling decoder with skips, 1x1 head, full-resolution logits", crate::keypoints::learned::CH),
        parameters: net.parameters(),
        trained_on: "ground-truth affordance masks of every task's train paraphrases on renders of seen instances (and clutter families); never unseen or novel instances".into(),
        scene: scene.name.clone(),
        tasks: tasks.iter().map(|t| t.config().name.clone()).collect(),
        labels,
        renders_per_task: per_task,
        train: TrainRecord { config: *cfg, renders: set.renders.len(), prompts: set.prompts.len(), losses, seconds: t0.elapsed().as_secs_f64() },
        git_commit: crate::policy::checkpoint::git_commit(),
    };
    net.save(&dir.join("affordance.safetensors"))?;
    let jp = dir.join("affordance.json");
    std::fs::write(&jp, serde_json::to_string_pretty(&record).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))?;
    Ok(record)
}
