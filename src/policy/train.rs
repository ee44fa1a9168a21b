//! Behaviour cloning on keypoint trajectories: standardised inputs and actions, keypoint noise
//! and dropout on the object points, an episode-level validation split, AdamW, all seeded.

use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::Optimizer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::nn::err;
use crate::policy::features::{KeypointFrame, Normalizer, token_features};
use crate::policy::{KeypointPolicy, PolicyConfig};

/// One demonstration as keypoint frames and the expert's actions (ee_delta, gripper).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Demo {
    pub seed: u64,
    pub instance: String,
    pub frames: Vec<KeypointFrame>,
    pub actions: Vec<[f32; 7]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub weight_decay: f64,
    /// Gaussian noise on object keypoints, pixels (of a 224-pixel image).
    pub noise_px: f32,
    /// Probability that an object keypoint is marked lost (invisible, confidence 0, position
    /// jittered by 5× the noise) in a sample.
    pub dropout: f32,
    /// Share of demonstrations held out for validation (at least one when there are ≥ 4).
    pub val_fraction: f32,
    /// Weight of the gripper's BCE against the delta's MSE.
    pub grip_weight: f32,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig { steps: 600, batch: 128, lr: 2e-3, weight_decay: 1e-4, noise_px: 1.0, dropout: 0.05, val_fraction: 0.1, grip_weight: 0.5, seed: 0 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    pub train_demos: usize,
    pub val_demos: usize,
    pub samples: usize,
    pub parameters: usize,
    /// (step, training loss) every 10 steps and at the end.
    pub losses: Vec<(usize, f32)>,
    /// (step, validation loss) every 50 steps and at the end; empty without validation demos.
    pub val_losses: Vec<(usize, f32)>,
    pub seconds: f64,
}

/// A batch's tensors: tokens `[B, N, F]`, gripper state `[B, 1]`, delta targets `[B, 6]`,
/// gripper targets `[B, 1]`.
struct Batch {
    tokens: Vec<f32>,
    global: Vec<f32>,
    delta: Vec<f32>,
    grip: Vec<f32>,
    len: usize,
}

fn sample(config: &PolicyConfig, norm: &Normalizer, demo: &Demo, t: usize, aug: Option<(&TrainConfig, &mut ChaCha8Rng)>, b: &mut Batch) -> Result<()> {
    let h = config.history.max(1);
    let mut hist: Vec<KeypointFrame> = (0..h).map(|k| demo.frames[t.saturating_sub(h - 1 - k)].clone()).collect();
    if let Some((tc, rng)) = aug {
        // One offset per point for the whole history: tracker error drifts, it does not flicker.
        let sigma = 2.0 * tc.noise_px / 224.0;
        let normal = Normal::new(0.0f32, sigma.max(1e-9)).map_err(|e| Error::Runtime(e.to_string()))?;
        for i in 0..config.k_object {
            let lost = rng.random::<f32>() < tc.dropout;
            let scale = if lost { 5.0 } else { 1.0 };
            let off = [scale * normal.sample(rng), scale * normal.sample(rng)];
            for f in hist.iter_mut() {
                f.points[i] = [f.points[i][0] + off[0], f.points[i][1] + off[1]];
                if lost {
                    f.visible[i] = false;
                    f.confidence[i] = 0.0;
                }
            }
        }
    }
    let refs: Vec<&KeypointFrame> = hist.iter().collect();
    let mut row = token_features(config, &refs)?;
    norm.features(&mut row);
    b.tokens.extend(row);
    b.global.push(demo.frames[t].gripper);
    b.delta.extend(norm.action(&demo.actions[t]));
    b.grip.push(demo.actions[t][6].clamp(0.0, 1.0));
    b.len += 1;
    Ok(())
}

impl Batch {
    fn new() -> Self {
        Batch { tokens: Vec::new(), global: Vec::new(), delta: Vec::new(), grip: Vec::new(), len: 0 }
    }

    fn loss(&self, policy: &KeypointPolicy, grip_weight: f32) -> candle_core::Result<Tensor> {
        let c = &policy.config;
        let dev = Device::Cpu;
        let tokens = Tensor::from_slice(&self.tokens, (self.len, c.tokens(), c.token_dim()), &dev)?;
        let global = Tensor::from_slice(&self.global, (self.len, PolicyConfig::GLOBAL_DIM), &dev)?;
        let out = policy.forward(&tokens, &global)?;
        let delta = Tensor::from_slice(&self.delta, (self.len, 6), &dev)?;
        let grip = Tensor::from_slice(&self.grip, (self.len, 1), &dev)?;
        let mse = (out.delta - delta)?.sqr()?.mean_all()?;
        // BCE with logits, soft targets: softplus(x) - y x.
        let x = &out.grip;
        let softplus = (x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?)?;
        let bce = (softplus - (x * &grip)?)?.mean_all()?;
        mse + (bce * grip_weight as f64)?
    }
}

/// Splits demonstrations into training and validation sets (the last ones validate).
pub fn split_demos<'a>(demos: &'a [Demo], val_fraction: f32) -> (&'a [Demo], &'a [Demo]) {
    let n_val = if demos.len() >= 4 { ((demos.len() as f32 * val_fraction).round() as usize).max(1) } else { 0 };
    demos.split_at(demos.len() - n_val)
}

/// The normalisation statistics of the (un-augmented) training demonstrations.
pub fn fit_normalizer(config: &PolicyConfig, demos: &[Demo]) -> Result<Normalizer> {
    let h = config.history.max(1);
    let mut rows = Vec::new();
    let mut actions = Vec::new();
    for d in demos {
        for t in 0..d.frames.len() {
            let hist: Vec<&KeypointFrame> = (0..h).map(|k| &d.frames[t.saturating_sub(h - 1 - k)]).collect();
            rows.push(token_features(config, &hist)?);
            actions.push(d.actions[t]);
        }
    }
    if rows.is_empty() {
        return Err(Error::Runtime("no demonstration steps to train on".into()));
    }
    Ok(Normalizer::fit(config, &rows, &actions))
}

/// Trains `policy` in place; `progress(step, loss)` is called every 10 steps.
pub fn train(policy: &KeypointPolicy, norm: &Normalizer, train: &[Demo], val: &[Demo], tc: &TrainConfig, progress: &dyn Fn(usize, f32)) -> Result<TrainSummary> {
    let start = Instant::now();
    let index: Vec<(usize, usize)> = train.iter().enumerate().flat_map(|(d, demo)| (0..demo.frames.len()).map(move |t| (d, t))).collect();
    if index.is_empty() {
        return Err(Error::Runtime("no demonstration steps to train on".into()));
    }
    let c = &policy.config;
    let mut val_batch = Batch::new();
    for d in val {
        for t in 0..d.frames.len() {
            sample(c, norm, d, t, None, &mut val_batch)?;
        }
    }
    let mut opt = candle_nn::AdamW::new(policy.params.vars(), candle_nn::ParamsAdamW { lr: tc.lr, weight_decay: tc.weight_decay, ..Default::default() }).map_err(err("policy"))?;
    let mut rng = ChaCha8Rng::seed_from_u64(tc.seed);
    let (mut losses, mut val_losses) = (Vec::new(), Vec::new());
    for step in 0..tc.steps {
        // Cosine decay to a tenth: the last steps settle instead of bouncing.
        let lr = crate::nn::cosine_lr(tc.lr, step, tc.steps, 0.1);
        opt.set_learning_rate(lr);
        let mut b = Batch::new();
        for _ in 0..tc.batch {
            let (d, t) = index[rng.random_range(0..index.len())];
            sample(c, norm, &train[d], t, Some((tc, &mut rng)), &mut b)?;
        }
        let l = b.loss(policy, tc.grip_weight).map_err(err("policy"))?;
        opt.backward_step(&l).map_err(err("policy"))?;
        let l = l.to_scalar::<f32>().map_err(err("policy"))?;
        if !l.is_finite() {
            return Err(Error::Runtime(format!("policy training: the loss became {l} at step {step}")));
        }
        let last = step + 1 == tc.steps;
        if step % 10 == 0 || last {
            losses.push((step, l));
            progress(step, l);
        }
        if val_batch.len > 0 && (step % 50 == 0 || last) {
            let v = val_batch.loss(policy, tc.grip_weight).and_then(|v| v.to_scalar::<f32>()).map_err(err("policy"))?;
            val_losses.push((step, v));
        }
    }
    Ok(TrainSummary {
        train_demos: train.len(),
        val_demos: val.len(),
        samples: index.len(),
        parameters: policy.params.count(),
        losses,
        val_losses,
        seconds: start.elapsed().as_secs_f64(),
    })
}
