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
use crate::keypoints::learned::{AffordanceNet, Example, TrainRecord, image_tensor, mask_tensor, train};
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
    if c.iter().any(|x| x == p) { p.to_string() } else { c.last().expect("validated").clone() }
}

/// `per_task` renders per task of its seen instances in `scene`, one example per `train`
/// paraphrase.
pub fn dataset(tasks: &[Arc<dyn Task>], scene: &SceneConfig, robot: &Arc<Robot>, per_task: usize, text: &TextEncoder, bar: &ProgressBar) -> Result<Vec<Example>> {
    let mut r = Renderer::new(Backend::Auto)?;
    let mut out = Vec::new();
    for t in tasks {
        let prompts = &t.config().prompts.train;
        let emb = text.embed(&prompts.iter().map(|p| prompt_sentence(p)).collect::<Vec<_>>())?;
        let n = t.config().objects.get(Split::Seen).len();
        for e in 0..per_task {
            let (world, _, _) = episode::reset(t.as_ref(), scene, robot, Split::Seen, e % n, TRAIN_SEED_BASE + e as u64)?;
            let mut view = SceneView::new(&mut r, &world);
            let obs = observe(&mut r, &mut view, &world, true)?;
            let image = image_tensor(obs.frame.width, obs.frame.height, &obs.frame.rgb);
            for (p, v) in prompts.iter().zip(&emb) {
                let gt = OracleAffordance::region(&obs, &label(t.as_ref(), p))?;
                out.push(Example { image: image.clone(), mask: mask_tensor(gt.width, gt.height, &gt.data), text: v.clone() });
            }
            bar.inc(1);
        }
    }
    Ok(out)
}

#[derive(Debug, Clone, Serialize)]
pub struct ModelRecord {
    pub model: String,
    pub architecture: String,
    pub trained_on: String,
    pub scene: String,
    pub tasks: Vec<String>,
    pub renders_per_task: usize,
    pub train: TrainRecord,
}

/// Builds the set, trains, writes `<dir>/affordance.safetensors` and `<dir>/affordance.json`.
#[allow(clippy::too_many_arguments)]
pub fn train_affordance(tasks: &[Arc<dyn Task>], scene: &SceneConfig, robot: &Arc<Robot>, per_task: usize, steps: usize, batch: usize, seed: u64, dir: &Path, bar: &ProgressBar) -> Result<ModelRecord> {
    let text = TextEncoder::installed()?;
    let t0 = std::time::Instant::now();
    let data = dataset(tasks, scene, robot, per_task, &text, bar)?;
    bar.set_length(bar.length().unwrap_or(0) + steps as u64);
    let net = AffordanceNet::init(seed)?;
    let lr = 3e-3;
    let losses = train(&net, &data, steps, batch, lr, seed, &|step, l| {
        bar.set_message(format!("training, loss {l:.3}"));
        bar.set_position(bar.position().max((tasks.len() * per_task + step) as u64));
    })?;
    let record = ModelRecord {
        model: "affordance".into(),
        architecture: "3 conv (16/32/32 ch, strides 2/2/1) with FiLM from the MiniLM prompt embedding after the first two, 2 residual dilated convs (d = 2, 4), 1x1 head, 112x112 logits".into(),
        trained_on: "ground-truth affordance masks of the tasks' train paraphrases on renders of seen instances (and clutter families); never unseen or novel instances".into(),
        scene: scene.name.clone(),
        tasks: tasks.iter().map(|t| t.config().name.clone()).collect(),
        renders_per_task: per_task,
        train: TrainRecord { steps, batch, lr, seed, examples: data.len(), losses, seconds: t0.elapsed().as_secs_f64() },
    };
    net.save(&dir.join("affordance.safetensors"))?;
    let jp = dir.join("affordance.json");
    std::fs::write(&jp, serde_json::to_string_pretty(&record).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))?;
    Ok(record)
}
