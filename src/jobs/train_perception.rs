//! `train-perception`: the learned affordance net's training set (renders of seen instances
//! only, in randomised scenes with clutter families, with the ground-truth affordance masks of
//! every `train` paraphrase) and its training run, saved to `models/`.

use std::path::Path;
use std::sync::Arc;

use indicatif::ProgressBar;
use serde::Serialize;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::keypoints::learned::descriptors::{DescriptorNet, DescriptorTrainConfig};
use crate::keypoints::learned::{AffordanceNet, Crops, Example, Render, TrainConfig, TrainRecord, train_saving};
use crate::keypoints::grounding::Phrase;
use crate::keypoints::normalize_prompt;
use crate::keypoints::oracle::OracleAffordance;
use crate::keypoints::text::{TextEncoder, prompt_sentence};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::sim::view::{SceneView, observe};
use crate::task::{Task, episode};


/// `per_task` renders per task of its seen instances in `scene`, each with the ground-truth
/// region of every task's affordance label, and every task's `train` paraphrases embedded.
/// Also returns every object family in the renders (task objects and clutter), which the split
/// check (`task::hygiene`) reads back from the models' records, and the phrases trained on
/// with their labels (the net's vocabulary, `keypoints::grounding`).
pub fn dataset(tasks: &[Arc<dyn Task>], scene: &SceneConfig, robot: &Arc<Robot>, per_task: usize, text: &TextEncoder, bar: &ProgressBar) -> Result<Dataset> {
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
    let mut phrases: Vec<Phrase> = labels.iter().map(|l| Phrase { phrase: l.clone(), label: l.clone() }).collect();
    for (ti, t) in tasks.iter().enumerate() {
        let train = &t.config().prompts.train;
        let emb = text.embed(&train.iter().map(|p| prompt_sentence(p)).collect::<Vec<_>>())?;
        for (p, v) in train.iter().zip(emb) {
            let l = t.config().prompts.label_of(p);
            let label = labels.iter().position(|x| *x == l).ok_or_else(|| Error::Runtime(format!("prompt '{p}' has no label")))?;
            prompts.push(Example { text: v, label, task: ti });
            let phrase = normalize_prompt(p);
            if !phrases.iter().any(|q| q.phrase == phrase) {
                phrases.push(Phrase { phrase, label: l });
            }
        }
    }
    let mut r = Renderer::new(Backend::Auto)?;
    let mut renders = Vec::new();
    let mut part_names: Vec<String> = Vec::new();
    let mut families = std::collections::BTreeSet::new();
    for (ti, t) in tasks.iter().enumerate() {
        let n = t.config().objects.get(Split::Seen).len();
        for e in 0..per_task {
            let (world, ep, _) = episode::reset(t, scene, robot, Split::Seen, e % n, crate::eval::protocol::TRAIN_PERCEPTION.seed(e))?;
            families.extend(world.objects().map(|(_, s)| s.family.clone()));
            let mut view = SceneView::new(&mut r, &world);
            let obs = observe(&mut r, &mut view, &world, true, false)?;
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
            let main = crate::sim::view::FIRST_OBJECT + ep.state().main.0 as u16;
            let gt = obs.truth.as_ref().ok_or_else(|| Error::Runtime("training renders need ground truth".into()))?;
            let mut surface = Vec::new();
            for (i, (&id, &pid)) in f.instance_id.iter().zip(&f.part_id).enumerate() {
                let Some(part) = gt.part(id, pid).filter(|_| id == main) else { continue };
                let k = match part_names.iter().position(|n| *n == part.part) {
                    Some(k) => k,
                    None => {
                        part_names.push(part.part.clone());
                        part_names.len() - 1
                    }
                };
                surface.push((i as u32, k as u16, f.surface_coord[i]));
            }
            renders.push(Render { width: f.width, height: f.height, rgb: f.rgb.clone(), masks, objects, negatives, surface, task: ti });
            bar.inc(1);
        }
    }
    Ok(Dataset { labels, set: Crops { renders, prompts }, families: families.into_iter().collect(), phrases })
}

pub struct Dataset {
    pub labels: Vec<String>,
    pub set: Crops,
    pub families: Vec<String>,
    pub phrases: Vec<Phrase>,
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
    /// Every object family in the training renders (the split check's perception side).
    pub families: Vec<String>,
    /// The phrases the affordance net was trained on and their labels: its vocabulary, in
    /// which `--perception learned` grounds a prompt (`keypoints::grounding`). The affordance
    /// record's only: the descriptor net is not prompted.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub phrases: Vec<Phrase>,
    pub render_seconds: f64,
    pub train: serde_json::Value,
    pub git_commit: String,
}

/// Which learned perception models `train-perception` trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Models {
    Affordance,
    Descriptors,
    Both,
}

/// Saved weights to fine-tune from, per model (None: a fresh seeded initialisation).
#[derive(Debug, Clone, Default)]
pub struct Init {
    pub affordance: Option<std::path::PathBuf>,
    pub descriptors: Option<std::path::PathBuf>,
}

/// What a fine-tuning run started from: the weights' path and, where a JSON record lies beside
/// them, its training (`null` without one: weights from elsewhere).
fn init_record(weights: &Path) -> Result<serde_json::Value> {
    let jp = weights.with_extension("json");
    let record = match std::fs::read_to_string(&jp) {
        Ok(text) => serde_json::from_str::<serde_json::Value>(&text).map_err(|e| Error::invalid(&jp, "record", &e.to_string()))?,
        Err(_) => serde_json::Value::Null,
    };
    let field = |k: &str| record.get(k).cloned().unwrap_or(serde_json::Value::Null);
    Ok(serde_json::json!({ "weights": weights.display().to_string(), "git_commit": field("git_commit"), "renders_per_task": field("renders_per_task"), "train": field("train") }))
}

fn write_record(dir: &Path, stem: &str, record: &ModelRecord) -> Result<()> {
    let jp = dir.join(format!("{stem}.json"));
    std::fs::write(&jp, serde_json::to_string_pretty(record).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))
}

/// Builds the set once and trains the chosen models on it, writing
/// `<dir>/{affordance,descriptors}.{safetensors,json}`.
#[allow(clippy::too_many_arguments)]
///
/// `init` continues training from saved weights instead of a seeded initialisation
/// (fine-tuning); their JSON record, where there is one beside them, is kept in the new record
/// under `train.init`, so a chain of runs stays traceable. `save_every` > 0 also writes the
/// affordance net every that many steps to `<dir>/checkpoints/affordance.step<n>.safetensors`
/// (the candidates `scripts/affordance_schedule.sh` scores on validation renders).
pub fn train_perception(tasks: &[Arc<dyn Task>], scene: &SceneConfig, robot: &Arc<Robot>, per_task: usize, which: Models, cfg: &TrainConfig, dcfg: &DescriptorTrainConfig, init: &Init, save_every: usize, dir: &Path, bar: &ProgressBar) -> Result<Vec<ModelRecord>> {
    // Loaded before any rendering, so a bad path fails at once (and before `dir` is written,
    // which may be where they came from).
    // Only for the models this run trains.
    let init_aff = match (&init.affordance, matches!(which, Models::Affordance | Models::Both)) {
        (Some(p), true) => Some((AffordanceNet::load(p)?, init_record(p)?)),
        _ => None,
    };
    let init_desc = match (&init.descriptors, matches!(which, Models::Descriptors | Models::Both)) {
        (Some(p), true) => Some((DescriptorNet::load(p)?, init_record(p)?)),
        _ => None,
    };
    // The renders about to be made are every task's seen instances and props in `scene` with
    // its clutter: nothing a task calls unseen or never-seen may be among them.
    let configs: Vec<&crate::config::task::TaskConfig> = tasks.iter().map(|t| t.config()).collect();
    for t in &configs {
        crate::task::hygiene::check(t, &crate::task::hygiene::TrainingSets { tasks: &configs, scenes: &[scene], perception: &[] })?;
    }
    let text = TextEncoder::installed()?;
    let commit = crate::policy::checkpoint::git_commit();
    let t0 = std::time::Instant::now();
    let Dataset { labels, set, families, phrases } = dataset(tasks, scene, robot, per_task, &text, bar)?;
    let render_s = t0.elapsed().as_secs_f64();
    let base = |model: &str, architecture: String, parameters: usize, train: serde_json::Value| ModelRecord {
        model: model.into(),
        architecture,
        parameters,
        trained_on: "ground truth (affordance part masks of every task's train paraphrases; canonical part coordinates) on renders of seen instances and the scene's clutter (families listed in `families`); never unseen or novel instances".into(),
        scene: scene.name.clone(),
        tasks: tasks.iter().map(|t| t.config().name.clone()).collect(),
        labels: labels.clone(),
        renders_per_task: per_task,
        families: families.clone(),
        phrases: Vec::new(),
        render_seconds: render_s,
        train,
        git_commit: commit.clone(),
    };
    let unet = format!("U-Net, channels {:?} at 1, 1/2, 1/4, 1/8 resolution, 2 residual dilated convs (d = 2, 4) at 1/8, nearest-upsampling decoder with skips", crate::keypoints::learned::CH);
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = Vec::new();
    let mut done = tasks.len() * per_task;
    if matches!(which, Models::Affordance | Models::Both) {
        bar.set_length(bar.length().unwrap_or(0) + cfg.steps as u64);
        let t = std::time::Instant::now();
        let (net, from) = match init_aff {
            Some((net, from)) => (net, Some(from)),
            None => (AffordanceNet::init(cfg.seed)?, None),
        };
        let ckpt = dir.join("checkpoints");
        let save = |n: usize| -> Result<()> {
            std::fs::create_dir_all(&ckpt).map_err(|e| Error::io(&ckpt, e))?;
            net.save(&ckpt.join(format!("affordance.step{n:05}.safetensors")))
        };
        let progress = |step: usize, l: f32| {
            bar.set_message(format!("affordance net, loss {l:.3}"));
            bar.set_position((done + step) as u64);
        };
        let losses = train_saving(&net, &set, cfg, &progress, save_every, &save)?;
        done += cfg.steps;
        net.save(&dir.join("affordance.safetensors"))?;
        let rec = TrainRecord { config: *cfg, renders: set.renders.len(), prompts: set.prompts.len(), losses, seconds: t.elapsed().as_secs_f64() };
        let mut train = serde_json::to_value(rec).map_err(|e| Error::Runtime(e.to_string()))?;
        if let Some(from) = from {
            train["init"] = from;
        }
        if save_every > 0 {
            train["checkpoints_every"] = save_every.into();
        }
        let r = ModelRecord { phrases: phrases.clone(), ..base("affordance", format!("{unet}, FiLM from the MiniLM prompt embedding after every encoder stage, 1 logit per pixel"), net.parameters(), train) };
        write_record(dir, "affordance", &r)?;
        out.push(r);
    }
    if matches!(which, Models::Descriptors | Models::Both) {
        bar.set_length(bar.length().unwrap_or(0) + dcfg.steps as u64);
        let t = std::time::Instant::now();
        let (net, from) = match init_desc {
            Some((net, from)) => (net, Some(from)),
            None => (DescriptorNet::init(dcfg.seed)?, None),
        };
        let losses = crate::keypoints::learned::descriptors::train(&net, &set, dcfg, &|step, l| {
            bar.set_message(format!("descriptor net, loss {l:.3}"));
            bar.set_position((done + step) as u64);
        })?;
        net.save(&dir.join("descriptors.safetensors"))?;
        let mut train = serde_json::json!({ "config": dcfg, "renders": set.renders.len(), "losses": losses, "seconds": t.elapsed().as_secs_f64() });
        if let Some(from) = from {
            train["init"] = from;
        }
        let r = base("descriptors", format!("{unet}, {} channels per pixel, L2-normalised; InfoNCE on ground-truth correspondences", crate::keypoints::learned::descriptors::DESC_DIM), net.parameters(), train);
        write_record(dir, "descriptors", &r)?;
        out.push(r);
    }
    Ok(out)
}

/// `train-perception`: the learned nets on renders of every shipped task's seen instances in
/// `scene`, written to `out` with their training records.
#[allow(clippy::too_many_arguments)]
pub fn run(scene: &Path, per_task: usize, which: Models, cfg: &TrainConfig, dcfg: &DescriptorTrainConfig, init: &Init, save_every: usize, out: &Path) -> Result<()> {
    let scene = SceneConfig::load(scene)?;
    let robot = Arc::new(Robot::load(&scene.robot_path())?);
    let tasks = crate::task::shipped_paths().iter().map(|p| crate::task::load(p)).collect::<Result<Vec<_>>>()?;
    let bar = crate::jobs::bar((tasks.len() * per_task) as u64, "renders");
    let records = train_perception(&tasks, &scene, &robot, per_task, which, cfg, dcfg, init, save_every, out, &bar)?;
    bar.finish_and_clear();
    for r in &records {
        let l: Vec<f32> = serde_json::from_value(r.train["losses"].clone()).unwrap_or_default();
        println!(
            "{} net: {} parameters, loss {:.3} -> {:.3}, {:.0} s training; written to {}",
            r.model,
            r.parameters,
            l.first().unwrap_or(&f32::NAN),
            l.last().unwrap_or(&f32::NAN),
            r.train["seconds"].as_f64().unwrap_or(0.0),
            out.join(format!("{}.safetensors", r.model)).display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fine_tuning_run_keeps_its_starting_points_record_and_a_corrupt_one_is_named() {
        let scratch = crate::testing::scratch();
        let dir = scratch.path().to_path_buf();
        let weights = dir.join("affordance.safetensors");
        // Weights without a record: traceable by path only.
        let bare = init_record(&weights).unwrap();
        assert_eq!(bare["weights"], weights.display().to_string());
        assert!(bare["train"].is_null() && bare["git_commit"].is_null());
        std::fs::write(dir.join("affordance.json"), r#"{"git_commit": "abc123", "renders_per_task": 100, "train": {"config": {"steps": 4000}}}"#).unwrap();
        let rec = init_record(&weights).unwrap();
        assert_eq!(rec["git_commit"], "abc123");
        assert_eq!(rec["train"]["config"]["steps"], 4000);
        std::fs::write(dir.join("affordance.json"), "{ not json").unwrap();
        let e = init_record(&weights).unwrap_err().to_string();
        assert!(e.contains("affordance.json"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
