//! Training the affordance net on crops: most crops are centred on the prompt's ground-truth
//! part or on an object (the informative pixels are a few percent of a frame), some on the
//! robot's links (the gripper's fingers look like a handle: without these hard negatives the
//! net fired on them), the rest fall anywhere (table and clutter must stay dark). Prompts of other tasks on the same
//! render teach the net to follow the text (a `kick` prompt on a mug has an empty target).
//! Seeded: the same set and seed give the same weights.

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{AffordanceNet, STRIDE, TEXT_DIM, err, standardise};
use crate::error::{Error, Result};

/// One rendered frame with the ground-truth region of every affordance label.
pub struct Render {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    /// Per label (index into the set's labels), row-major.
    pub masks: Vec<Vec<bool>>,
    /// Pixel centroids of the objects in view (task object, props, clutter).
    pub objects: Vec<[f32; 2]>,
    /// Pixel centroids of things that afford nothing but look like they might (the robot's
    /// links and gripper: dark bars next to a grey block look like a handle).
    pub negatives: Vec<[f32; 2]>,
    /// Pixels of the task's own object: (flat index, part-name index, canonical coordinate),
    /// the ground truth of the descriptor net's correspondences.
    pub surface: Vec<(u32, u16, [f32; 3])>,
    pub task: usize,
}

/// A training prompt: its embedding, the label it stands for, the task it came from.
pub struct Example {
    pub text: Vec<f32>,
    pub label: usize,
    pub task: usize,
}

pub struct Crops {
    pub renders: Vec<Render>,
    pub prompts: Vec<Example>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct TrainConfig {
    pub steps: usize,
    pub batch: usize,
    /// Crop side in pixels (a multiple of 8).
    pub crop: usize,
    pub lr: f64,
    pub seed: u64,
    /// Share of prompts drawn from other tasks than the render's.
    pub other_prompts: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig { steps: 4000, batch: 12, crop: 64, lr: 3e-3, seed: 0, other_prompts: 0.3 }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainRecord {
    pub config: TrainConfig,
    pub renders: usize,
    pub prompts: usize,
    pub losses: Vec<f32>,
    pub seconds: f64,
}

fn centroid(mask: &[bool], w: usize) -> Option<[f32; 2]> {
    let (mut sx, mut sy, mut n) = (0.0f64, 0.0f64, 0usize);
    for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
        sx += (i % w) as f64;
        sy += (i / w) as f64;
        n += 1;
    }
    (n > 0).then(|| [(sx / n as f64) as f32, (sy / n as f64) as f32])
}

/// One augmented crop: CHW image, target mask, and the prompt's embedding.
fn sample(set: &Crops, cfg: &TrainConfig, rng: &mut ChaCha8Rng, img: &mut Vec<f32>, tgt: &mut Vec<f32>, txt: &mut Vec<f32>) {
    let r = &set.renders[rng.random_range(0..set.renders.len())];
    let own: Vec<&Example> = set.prompts.iter().filter(|p| p.task == r.task).collect();
    let p = if own.is_empty() || rng.random_bool(cfg.other_prompts) { &set.prompts[rng.random_range(0..set.prompts.len())] } else { own[rng.random_range(0..own.len())] };
    let (w, h, s) = (r.width as usize, r.height as usize, cfg.crop);
    let mask = &r.masks[p.label];
    let u: f64 = rng.random();
    let centre = match (u < 0.55, centroid(mask, w)) {
        (true, Some(c)) => Some(c),
        _ if u < 0.75 && !r.objects.is_empty() => Some(r.objects[rng.random_range(0..r.objects.len())]),
        _ if u < 0.9 && !r.negatives.is_empty() => Some(r.negatives[rng.random_range(0..r.negatives.len())]),
        _ => None,
    };
    let jitter = s as f32 / 3.0;
    let (cx, cy) = match centre {
        Some([x, y]) => (x + rng.random_range(-jitter..=jitter), y + rng.random_range(-jitter..=jitter)),
        None => (rng.random_range(0.0..w as f32), rng.random_range(0.0..h as f32)),
    };
    let x0 = ((cx - s as f32 / 2.0).round().max(0.0) as usize).min(w.saturating_sub(s));
    let y0 = ((cy - s as f32 / 2.0).round().max(0.0) as usize).min(h.saturating_sub(s));
    let flip = rng.random_bool(0.5);
    let gain: f32 = rng.random_range(0.75..1.25);
    let tint: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.9..1.1));
    let base = img.len();
    img.resize(base + 3 * s * s, standardise(0));
    for c in 0..3 {
        for y in 0..s.min(h) {
            for x in 0..s.min(w) {
                let sx = if flip { x0 + s.min(w) - 1 - x } else { x0 + x };
                let v = (r.rgb[3 * ((y0 + y) * w + sx) + c] as f32 * gain * tint[c]).clamp(0.0, 255.0);
                img[base + c * s * s + y * s + x] = standardise(v as u8);
            }
        }
    }
    let tb = tgt.len();
    tgt.resize(tb + s * s, 0.0);
    for y in 0..s.min(h) {
        for x in 0..s.min(w) {
            let sx = if flip { x0 + s.min(w) - 1 - x } else { x0 + x };
            tgt[tb + y * s + x] = mask[(y0 + y) * w + sx] as u8 as f32;
        }
    }
    txt.extend_from_slice(&p.text);
}

/// Positive-weighted BCE with logits plus a soft Dice term per crop (parts are thin: Dice
/// rewards overlap directly, as the mask IoU it is judged by).
fn loss(logits: &Tensor, target: &Tensor, pos_weight: f64) -> candle_core::Result<Tensor> {
    let softplus = |x: &Tensor| -> candle_core::Result<Tensor> { x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()? };
    let pos = (target * softplus(&logits.neg()?)?)?;
    let neg = ((target.neg()? + 1.0)? * softplus(logits)?)?;
    let bce = ((pos * pos_weight)? + neg)?.mean_all()?;
    let p = candle_nn::ops::sigmoid(logits)?.flatten_from(1)?;
    let t = target.flatten_from(1)?;
    let inter = (&p * &t)?.sum(1)?;
    let dice = ((inter * 2.0)? + 1.0)?.div(&((p.sum(1)? + t.sum(1)?)? + 1.0)?)?;
    bce + (1.0 - dice)?.mean_all()?
}

/// AdamW with a cosine-decayed learning rate on seeded, augmented crops; calls `progress`
/// and records the loss every 10 steps.
pub fn train(net: &AffordanceNet, set: &Crops, cfg: &TrainConfig, progress: &dyn Fn(usize, f32)) -> Result<Vec<f32>> {
    train_saving(net, set, cfg, progress, 0, &|_| Ok(()))
}

/// `train`, calling `save(n)` whenever the net has taken `n` updates, `n` a positive multiple
/// of `every` short of the last (0: never): the checkpoints a schedule is chosen from on
/// validation renders. The run is the same with or without them.
pub fn train_saving(net: &AffordanceNet, set: &Crops, cfg: &TrainConfig, progress: &dyn Fn(usize, f32), every: usize, save: &dyn Fn(usize) -> Result<()>) -> Result<Vec<f32>> {
    if set.renders.is_empty() || set.prompts.is_empty() {
        return Err(Error::Runtime("affordance net: no training renders or prompts".into()));
    }
    if cfg.crop == 0 || cfg.crop % STRIDE != 0 || cfg.batch == 0 {
        return Err(Error::Runtime(format!("affordance net: crop {} must be a positive multiple of {STRIDE} and batch {} positive", cfg.crop, cfg.batch)));
    }
    let (s, b) = (cfg.crop, cfg.batch);
    let pos: usize = set.renders.iter().flat_map(|r| r.masks.iter()).map(|m| m.iter().filter(|v| **v).count()).sum();
    let all: usize = set.renders.iter().map(|r| r.masks.len() * r.masks.first().map_or(0, Vec::len)).sum();
    // Crops are centred on parts, so positives are denser than in whole frames: a milder
    // weight than the frame's ratio (a cap of 3 instead of 10 lost the knives' thin blades).
    let pos_weight = ((all - pos) as f64 / pos.max(1) as f64 / 8.0).clamp(1.0, 10.0);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let dev = Device::Cpu;
    super::optimise("affordance net", net.vars(), cfg.lr, cfg.steps, progress, |step| {
        // Before step `step`'s update the net has taken `step` of them.
        if every > 0 && step > 0 && step % every == 0 {
            save(step)?;
        }
        let (mut img, mut tgt, mut txt) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..b {
            sample(set, cfg, &mut rng, &mut img, &mut tgt, &mut txt);
        }
        let run = || -> candle_core::Result<Tensor> {
            let img = Tensor::from_vec(img, (b, 3, s, s), &dev)?;
            let tgt = Tensor::from_vec(tgt, (b, 1, s, s), &dev)?;
            let txt = Tensor::from_vec(txt, (b, TEXT_DIM), &dev)?;
            loss(&net.forward(&img, &txt)?, &tgt, pos_weight)
        };
        run().map_err(err)
    })
}
