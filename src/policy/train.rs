//! Behaviour cloning on keypoint trajectories: standardised inputs and actions, keypoint noise
//! and dropout on the object points, an episode-level validation split, AdamW on the native
//! engine for a number of epochs, the best validation check kept; all seeded.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::policy::features::{KeypointFrame, Normalizer, global_features, heading, standard_global, token_features, turn};
use crate::policy::native::{self, AdamW, DeltaLoss, NativePolicy};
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
    /// Passes over the training samples; the run takes `ceil(epochs × samples / batch)` AdamW
    /// steps, so the schedule grows with the data (unless `steps` is set).
    #[serde(default = "default_epochs")]
    pub epochs: f32,
    /// A fixed step count instead (0: from `epochs`).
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
    /// Validation-loss checks over the run (evenly spaced, and the last step).
    #[serde(default = "default_checks")]
    pub checks: usize,
    /// Keep the weights of the check with the lowest validation loss instead of the last
    /// step's. Off by default: on validation seeds the best-loss check (mid-schedule, at a
    /// high learning rate) did far worse in closed loop (`results/validation/epochs/`).
    #[serde(default)]
    pub keep_best: bool,
    /// DART noise (Laskey et al., 2017) in the demonstrations: the standard deviation (m) of
    /// Gaussian noise added to each executed translation step while the label stays the
    /// expert's action, which then corrects from the perturbed state. 0: the expert's own
    /// actions are executed. Left out of the file when 0 (older files and cache keys stay).
    #[serde(default, skip_serializing_if = "crate::policy::model::is_zero")]
    pub dart: f32,
    /// Control steps a demonstration goes on after its goal was reached (the scripted expert
    /// finishing its motion), within the horizon. 0: it ends the step the rubric completes,
    /// and the action chunk's targets past the end are "stay where you are", so a policy
    /// that cannot see when the goal is reached (sweep's crumbs crossing the zone's edge)
    /// learns to slow down where it was most often reached. Left out of the file when 0.
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub demo_tail: usize,
    /// Weight of the gate's concentration Σ_t w_t² (1 / K_eff, batch mean) added to the
    /// training loss (`native::Objective`): a gate that puts its weight on a few tokens pays
    /// for it. 0 is the paper's loss; left out of the file when 0 (older files and cache keys
    /// stay). Without gating it has nothing to act on.
    #[serde(default, skip_serializing_if = "crate::policy::model::is_zero")]
    pub gate_penalty: f32,
    /// DAgger (Ross et al., 2011) rounds after the first fit: each runs the current policy on
    /// `dagger_episodes` new training-seed episodes, the scripted expert labelling every state
    /// the policy visits, and refits on everything gathered so far. 0: behaviour cloning on
    /// the demonstrations alone (the paper's). Left out of the file when 0.
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub dagger: usize,
    /// Policy episodes per DAgger round (0: as many as demonstrations were collected).
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub dagger_episodes: usize,
    /// The penalty on the normalised delta errors (`native::DeltaLoss`): `mse`, the default,
    /// or `l1`. Left out of the file when `mse` (older files and cache keys stay).
    #[serde(default, skip_serializing_if = "DeltaLoss::is_mse")]
    pub loss: DeltaLoss,
    /// Polyak averaging of the weights (an exponential moving average with this per-step
    /// decay, warmed up as `min(ema, (1 + s) / (10 + s))`): the checks and the kept weights
    /// are the average's, not the last step's. Why: the same demonstrations trained from
    /// other seeds give policies far apart in closed loop (sweep 25–43 of 60,
    /// `results/validation/train_seed/`), and the last iterate carries its last batches'
    /// luck. 0: off (the last step's weights), the default: on validation seeds the average
    /// did not hold up over six tasks (README); left out of the file when 0.
    #[serde(default, skip_serializing_if = "crate::policy::model::is_zero")]
    pub ema: f32,
    pub seed: u64,
}

fn is_zero_usize(v: &usize) -> bool {
    *v == 0
}

fn default_epochs() -> f32 {
    0.0
}

fn default_checks() -> usize {
    12
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 100.0,
            steps: 0,
            batch: 128,
            lr: 2e-3,
            weight_decay: 1e-4,
            noise_px: 1.0,
            dropout: 0.05,
            val_fraction: 0.1,
            grip_weight: 0.5,
            checks: default_checks(),
            keep_best: false,
            dart: 0.0,
            demo_tail: 0,
            gate_penalty: 0.0,
            dagger: 0,
            dagger_episodes: 0,
            ema: 0.0,
            loss: DeltaLoss::Mse,
            seed: 0,
        }
    }
}

impl TrainConfig {
    /// What a training step minimises under this configuration.
    pub fn objective(&self) -> native::Objective {
        native::Objective { grip_weight: self.grip_weight, gate_penalty: self.gate_penalty, delta_loss: self.loss }
    }

    /// The AdamW steps for `samples` training samples.
    pub fn steps_for(&self, samples: usize) -> usize {
        if self.steps > 0 { self.steps } else { ((self.epochs as f64 * samples as f64 / self.batch.max(1) as f64).ceil() as usize).max(1) }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    pub train_demos: usize,
    pub val_demos: usize,
    pub samples: usize,
    /// Every ensemble member's together.
    pub parameters: usize,
    /// AdamW steps taken.
    #[serde(default)]
    pub steps: usize,
    /// (step, training loss) every 10 steps and at the end.
    pub losses: Vec<(usize, f32)>,
    /// (step, validation loss) at each check; empty without validation demos.
    pub val_losses: Vec<(usize, f32)>,
    /// The check whose weights the checkpoint holds (the last step without `keep_best` or
    /// without validation demos).
    #[serde(default)]
    pub selected_step: usize,
    /// Seconds of the whole run (every member of an ensemble).
    pub seconds: f64,
    /// The other members' summaries of an ensemble (this one is member 0's); left out of
    /// the file for a single network.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub members: Vec<TrainSummary>,
    /// Of `train_demos`, the DAgger rounds' policy-driven episodes (`TrainConfig::dagger`);
    /// left out of the file without them.
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub policy_episodes: usize,
}

/// A batch's tensors: tokens `[B, N, F]`, gripper state `[B, 1]`, delta targets
/// `[B, 6 · chunk]`, gripper targets `[B, chunk]`.
pub struct Batch {
    pub tokens: Vec<f32>,
    pub global: Vec<f32>,
    pub delta: Vec<f32>,
    pub grip: Vec<f32>,
    pub len: usize,
}

/// Metres of depth error per pixel of keypoint noise (`TrainConfig::noise_px`) for `depth`
/// policies.
const DEPTH_PER_PX: f32 = 0.004;

fn sample(config: &PolicyConfig, norm: &Normalizer, demo: &Demo, t: usize, aug: Option<(&TrainConfig, &mut ChaCha8Rng)>, b: &mut Batch) -> Result<()> {
    let h = config.history.max(1);
    let mut hist: Vec<KeypointFrame> = (0..h).map(|k| demo.frames[t.saturating_sub(h - 1 - k)].clone()).collect();
    // The first frame, for since-start tokens only (a copy per sample is the hot path's cost).
    let mut start = config.since_start.then(|| demo.frames[0].clone());
    if let Some((tc, rng)) = aug {
        // One offset per point for the whole history: tracker error drifts, it does not flicker.
        // The first frame shares it (a point matched off its part stays off it).
        let sigma = 2.0 * tc.noise_px / 224.0;
        let normal = Normal::new(0.0f32, sigma.max(1e-9)).map_err(|e| Error::Runtime(e.to_string()))?;
        for i in 0..config.k_object {
            let lost = rng.random::<f32>() < tc.dropout;
            let scale = if lost { 5.0 } else { 1.0 };
            let off = [scale * normal.sample(rng), scale * normal.sample(rng)];
            // A depth reading errs with the pixel it is read at: about 4 mm a pixel at the
            // workspace's distance. Drawn only for depth policies (the others' draws stay).
            let dz = if config.depth { scale * DEPTH_PER_PX * tc.noise_px * normal.sample(rng) / sigma.max(1e-9) } else { 0.0 };
            // A base-frame point errs by about as much on every axis (a pixel is about 4 mm
            // across at that distance too). Drawn only for `xyz` policies, after the others.
            let dxyz: [f32; 3] = if config.xyz { std::array::from_fn(|_| scale * DEPTH_PER_PX * tc.noise_px * normal.sample(rng) / sigma.max(1e-9)) } else { [0.0; 3] };
            for f in hist.iter_mut().chain(start.as_mut()) {
                f.points[i] = [f.points[i][0] + off[0], f.points[i][1] + off[1]];
                if let Some(d) = f.depth.as_mut().and_then(|d| d.get_mut(i)) {
                    *d += dz;
                }
                if let Some(x) = f.xyz.as_mut().and_then(|x| x.get_mut(i)) {
                    for (v, e) in x.iter_mut().zip(dxyz) {
                        *v += e;
                    }
                }
                if lost {
                    f.visible[i] = false;
                    f.confidence[i] = 0.0;
                }
            }
        }
    }
    let refs: Vec<&KeypointFrame> = hist.iter().collect();
    let mut row = token_features(config, start.as_ref().unwrap_or(&demo.frames[0]), &refs)?;
    norm.features(&mut row);
    b.tokens.extend(row);
    b.global.extend(standard_global(config, norm, &demo.frames[t], t)?);
    // The whole chunk in the heading frame of the step it is predicted at (the agent turns it
    // back with that step's heading).
    let psi = if config.heading_frame { heading(&demo.frames[0], &demo.frames[t])? } else { 0.0 };
    for k in 0..config.chunk() {
        let (delta, grip) = chunk_target(demo, t + k);
        let delta = if config.heading_frame { turn(&delta, -psi) } else { delta };
        b.delta.extend(norm.action(&delta));
        b.grip.push(grip);
    }
    b.len += 1;
    Ok(())
}

/// The action a chunk expects `t` steps into `demo`: the recorded one, or past the end
/// (where the episode had succeeded) "stay where you are" with the last gripper command,
/// which is what the robot does once the task is done.
fn chunk_target(demo: &Demo, t: usize) -> ([f32; 6], f32) {
    let last = demo.actions.len() - 1;
    let a = &demo.actions[t.min(last)];
    let delta = if t <= last { std::array::from_fn(|k| a[k]) } else { [0.0; 6] };
    (delta, a[6].clamp(0.0, 1.0))
}

impl Batch {
    pub fn new() -> Self {
        Batch { tokens: Vec::new(), global: Vec::new(), delta: Vec::new(), grip: Vec::new(), len: 0 }
    }

    /// The behaviour-cloning loss on the candle reference model (the benchmark's comparison;
    /// training runs on `native`).
    pub fn candle_loss(&self, policy: &KeypointPolicy, grip_weight: f32, dl: DeltaLoss) -> candle_core::Result<Tensor> {
        let c = &policy.config;
        let dev = Device::Cpu;
        let tokens = Tensor::from_slice(&self.tokens, (self.len, c.tokens(), c.token_dim()), &dev)?;
        let global = Tensor::from_slice(&self.global, (self.len, c.global_dim()), &dev)?;
        let out = policy.forward(&tokens, &global)?;
        let delta = Tensor::from_slice(&self.delta, (self.len, 6 * c.chunk()), &dev)?;
        let grip = Tensor::from_slice(&self.grip, (self.len, c.chunk()), &dev)?;
        let err = (out.delta - delta)?;
        let penalty = match dl {
            DeltaLoss::Mse => err.sqr()?,
            DeltaLoss::L1 => err.abs()?,
        }
        .mean_all()?;
        // BCE with logits, soft targets: softplus(x) - y x.
        let x = &out.grip;
        let softplus = (x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?)?;
        let bce = (softplus - (x * &grip)?)?.mean_all()?;
        penalty + (bce * grip_weight as f64)?
    }

    fn loss(&self, net: &NativePolicy, obj: native::Objective) -> Result<f32> {
        let fw = net.forward(&self.tokens, &self.global, self.len)?;
        Ok(native::loss(&fw, &self.delta, &self.grip, obj))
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
    let mut globals = Vec::new();
    let mut actions = Vec::new();
    for d in demos {
        for t in 0..d.frames.len() {
            let hist: Vec<&KeypointFrame> = (0..h).map(|k| &d.frames[t.saturating_sub(h - 1 - k)]).collect();
            rows.push(token_features(config, &d.frames[0], &hist)?);
            globals.push(global_features(config, &d.frames[t], t)?);
            let mut a = d.actions[t];
            if config.heading_frame {
                let turned = turn(&std::array::from_fn(|k| a[k]), -heading(&d.frames[0], &d.frames[t])?);
                a[..6].copy_from_slice(&turned);
            }
            actions.push(a);
        }
    }
    if rows.is_empty() {
        return Err(Error::Runtime("no demonstration steps to train on".into()));
    }
    Ok(Normalizer::fit(config, &rows, &globals, &actions))
}

/// A batch of `size` augmented samples drawn with `rng` (the training loop's, and the
/// benchmark's so both trainers time the same work).
pub fn draw(policy: &PolicyConfig, norm: &Normalizer, train: &[Demo], index: &[(usize, usize)], tc: &TrainConfig, rng: &mut ChaCha8Rng) -> Result<Batch> {
    let mut b = Batch::new();
    for _ in 0..tc.batch {
        let (d, t) = index[rng.random_range(0..index.len())];
        sample(policy, norm, &train[d], t, Some((tc, &mut *rng)), &mut b)?;
    }
    Ok(b)
}

/// Every (demo, step) of `demos`.
pub fn sample_index(demos: &[Demo]) -> Vec<(usize, usize)> {
    demos.iter().enumerate().flat_map(|(d, demo)| (0..demo.frames.len()).map(move |t| (d, t))).collect()
}

/// Samples per gradient chunk. The batch is split into chunks of this fixed size, whatever the
/// thread count, and their gradients are added in chunk order: the step is the same on 1 or 16
/// threads, and the chunks run in parallel.
pub const CHUNK: usize = 32;

/// A training step's buffers: the summed gradient, each gradient chunk's partial gradient, and
/// forward/backward buffers lent to the chunks as they run (a stack, so one thread reuses one
/// set, still in its cache). Kept across steps (one per run): fresh buffers cost a page fault per
/// 4 KiB touched, about a tenth of a step.
#[derive(Default)]
pub struct Workspace {
    grad: Vec<f32>,
    parts: Vec<Vec<f32>>,
    lent: std::sync::Mutex<Vec<(native::Forward, native::BackScratch)>>,
}

/// One AdamW step of the native trainer on `b` minimising `obj`: the behaviour-cloning loss
/// before the step (without the gate penalty, so runs with and without it report the same
/// quantity). With the policy's head dropout on, each gradient chunk draws its masks from
/// `dropout_seed` and its index (so the step stays the same at any thread count).
pub fn step(net: &mut NativePolicy, opt: &mut AdamW, ws: &mut Workspace, b: &Batch, obj: native::Objective, dropout_seed: u64) -> Result<f32> {
    let grip_weight = obj.grip_weight;
    let per = net.config.tokens() * net.config.token_dim();
    let (g, ch) = (net.config.global_dim(), net.config.chunk());
    let chunks: Vec<std::ops::Range<usize>> = (0..b.len).step_by(CHUNK).map(|s| s..(s + CHUNK).min(b.len)).collect();
    ws.parts.resize_with(chunks.len(), Vec::new);
    let model: &NativePolicy = net;
    let p = model.config.dropout;
    let lent = &ws.lent;
    let results = ws
        .parts
        .par_iter_mut()
        .zip(chunks.par_iter())
        .enumerate()
        .map(|(i, (part, r))| -> Result<(f32, f32)> {
            let masks = (p > 0.0).then(|| model.dropout_masks(r.len(), p, &mut ChaCha8Rng::seed_from_u64(dropout_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ i as u64)));
            // A poisoned lock only means another chunk panicked; its buffers are as good.
            let (mut fw, mut back) = lent.lock().unwrap_or_else(|e| e.into_inner()).pop().unwrap_or_default();
            let out = (|| {
                model.forward_into(&b.tokens[r.start * per..r.end * per], &b.global[r.start * g..r.end * g], r.len(), masks, &mut fw)?;
                let (delta, grip) = (&b.delta[r.start * 6 * ch..r.end * 6 * ch], &b.grip[r.start * ch..r.end * ch]);
                let sums = native::loss_sums(&fw, delta, grip, obj.delta_loss);
                part.clear();
                part.resize(model.weights.len(), 0.0);
                model.backward_with(&fw, delta, grip, obj, b.len, part, &mut back);
                Ok(sums)
            })();
            lent.lock().unwrap_or_else(|e| e.into_inner()).push((fw, back));
            out
        })
        .collect::<Vec<_>>();
    let (mut sq, mut bce) = (0.0f32, 0.0f32);
    let grad = &mut ws.grad;
    grad.clear();
    grad.resize(net.weights.len(), 0.0);
    for (res, part) in results.into_iter().zip(&ws.parts) {
        let (s, e) = res?;
        sq += s;
        bce += e;
        for (a, v) in grad.iter_mut().zip(part) {
            *a += v;
        }
    }
    opt.step(&mut net.weights, grad);
    Ok(sq / (6 * ch * b.len) as f32 + grip_weight * (bce / (ch * b.len) as f32))
}

/// Trains `policy` in place on the native engine (`policy::native`): `tc.steps_for(samples)`
/// AdamW steps with cosine decay, the validation loss at `tc.checks` evenly spaced steps, and
/// the best check's weights kept when `tc.keep_best` (else the last step's). `progress(step, steps, loss)` is called
/// every 10 steps.
///
/// An ensemble (`PolicyConfig::members`) trains its members side by side on the rayon pool,
/// member `i` on batches drawn from `tc.seed + i` (member 0's run is the single network's;
/// each run is the same at any thread count, so the weights are what training them one after
/// the other gives); the summary is member 0's, with the others' in `TrainSummary::members`
/// and the wall time of all. `progress` then sees the members' steps summed.
pub fn train(policy: &mut KeypointPolicy, norm: &Normalizer, train: &[Demo], val: &[Demo], tc: &TrainConfig, progress: &(dyn Fn(usize, usize, f32) + Sync)) -> Result<TrainSummary> {
    if let Some((field, why)) = policy.config.proprio_problem() {
        return Err(Error::Runtime(format!("{field} {why}")));
    }
    if !PolicyConfig::MEMBERS.contains(&policy.config.members) {
        return Err(Error::Runtime(format!("policy.members is {}: an ensemble holds {} to {} networks", policy.config.members, PolicyConfig::MEMBERS.start(), PolicyConfig::MEMBERS.end())));
    }
    if !(0.0..1.0).contains(&tc.ema) {
        return Err(Error::Runtime(format!("train.ema is {}: the averaging decay must be in [0, 1)", tc.ema)));
    }
    if !(1..=8).contains(&policy.config.layers) {
        return Err(Error::Runtime(format!("policy.layers is {}: the transformer holds 1 to 8 layers", policy.config.layers)));
    }
    let m = policy.config.members();
    if m == 1 {
        return train_one(policy, norm, train, val, tc, progress);
    }
    let start = Instant::now();
    let done: Vec<AtomicUsize> = (0..m).map(|_| AtomicUsize::new(0)).collect();
    let runs = (0..m)
        .into_par_iter()
        .map(|i| {
            let mut net = policy.member(i)?;
            let tci = TrainConfig { seed: tc.seed.wrapping_add(i as u64), ..tc.clone() };
            let at = |s: usize, steps: usize, l: f32| {
                done[i].store(s + 1, Ordering::Relaxed);
                let all: usize = done.iter().map(|d| d.load(Ordering::Relaxed)).sum();
                progress(all.saturating_sub(1), m * steps, l)
            };
            let summary = train_one(&mut net, norm, train, val, &tci, &at)?;
            Ok((net, summary))
        })
        .collect::<Result<Vec<_>>>()?;
    let (nets, mut summaries): (Vec<KeypointPolicy>, Vec<TrainSummary>) = runs.into_iter().unzip();
    *policy = KeypointPolicy::join(policy.config.clone(), &nets)?;
    let mut summary = summaries.remove(0);
    summary.parameters = policy.params.count();
    summary.seconds = start.elapsed().as_secs_f64();
    summary.members = summaries;
    Ok(summary)
}

fn train_one(policy: &mut KeypointPolicy, norm: &Normalizer, train: &[Demo], val: &[Demo], tc: &TrainConfig, progress: &(dyn Fn(usize, usize, f32) + Sync)) -> Result<TrainSummary> {
    let start = Instant::now();
    let index = sample_index(train);
    if index.is_empty() {
        return Err(Error::Runtime("no demonstration steps to train on".into()));
    }
    let c = policy.config.clone();
    let mut val_batch = Batch::new();
    for d in val {
        for t in 0..d.frames.len() {
            sample(&c, norm, d, t, None, &mut val_batch)?;
        }
    }
    let steps = tc.steps_for(index.len());
    let mut net = NativePolicy::from_params(&c, &policy.params)?;
    let mut opt = AdamW::new(net.weights.len(), tc.lr, tc.weight_decay);
    let mut ws = Workspace::default();
    let mut rng = ChaCha8Rng::seed_from_u64(tc.seed);
    let (mut losses, mut val_losses) = (Vec::new(), Vec::new());
    let checks: Vec<usize> = (1..=tc.checks.max(1)).map(|k| (k * steps).div_ceil(tc.checks.max(1)) - 1).collect();
    let mut best: Option<(f32, usize, Vec<f32>)> = None;
    let mut ema = (tc.ema > 0.0).then(|| net.weights.clone());
    for s in 0..steps {
        // Cosine decay to a tenth: the last steps settle instead of bouncing.
        opt.lr = crate::nn::cosine_lr(tc.lr, s, steps, 0.1);
        let b = draw(&c, norm, train, &index, tc, &mut rng)?;
        let l = step(&mut net, &mut opt, &mut ws, &b, tc.objective(), tc.seed.wrapping_add(1 + s as u64))?;
        if !l.is_finite() {
            return Err(Error::Runtime(format!("policy training: the loss became {l} at step {s}")));
        }
        if let Some(avg) = ema.as_mut() {
            let d = tc.ema.min((1 + s) as f32 / (10 + s) as f32);
            for (a, w) in avg.iter_mut().zip(&net.weights) {
                *a = d * *a + (1.0 - d) * w;
            }
        }
        let last = s + 1 == steps;
        if s % 10 == 0 || last {
            losses.push((s, l));
            progress(s, steps, l);
        }
        if val_batch.len > 0 && checks.contains(&s) {
            // The averaged weights are the ones checked (and kept): swapped in for the check
            // (an error abandons the run, so it needs no swap back).
            if let Some(avg) = ema.as_mut() {
                std::mem::swap(&mut net.weights, avg);
            }
            let v = val_batch.loss(&net, tc.objective())?;
            val_losses.push((s + 1, v));
            if tc.keep_best && best.as_ref().is_none_or(|b| v < b.0) {
                best = Some((v, s + 1, net.weights.clone()));
            }
            if let Some(avg) = ema.as_mut() {
                std::mem::swap(&mut net.weights, avg);
            }
        }
    }
    if let Some(avg) = ema {
        net.weights = avg;
    }
    let selected_step = match best {
        Some((_, at, w)) => {
            net.weights = w;
            at
        }
        None => steps,
    };
    policy.params = net.to_params()?;
    Ok(TrainSummary {
        train_demos: train.len(),
        val_demos: val.len(),
        samples: index.len(),
        parameters: policy.params.count(),
        steps,
        losses,
        val_losses,
        selected_step,
        seconds: start.elapsed().as_secs_f64(),
        members: Vec::new(),
        policy_episodes: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::{Batch, Demo, fit_normalizer, sample};
    use crate::policy::PolicyConfig;
    use crate::policy::features::{KeypointFrame, turn};

    #[test]
    fn a_heading_frame_policy_learns_each_chunk_in_the_heading_of_its_step() -> crate::error::Result<()> {
        use nalgebra::{UnitQuaternion, Vector3};
        let home = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let frame = |yaw: f64| {
            let kp = crate::keypoints::Keypoints { points: vec![[10.0, 10.0]; 19], confidence: vec![1.0; 19], visible: vec![true; 19], n_object: 15 };
            KeypointFrame::new(&kp, 224, 224, 0.0, &crate::math::Iso::from_parts(Default::default(), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * home))
        };
        let a = [0.01, 0.0, 0.0, 0.0, 0.0, 0.2];
        let demo = Demo { seed: 0, instance: "x".into(), frames: vec![frame(0.0), frame(0.5), frame(0.5)], actions: vec![[a[0], a[1], a[2], a[3], a[4], a[5], 0.0]; 3] };
        let labels = |heading_frame: bool| {
            let config = PolicyConfig { depth: false, chunk: 2, heading_frame, ..PolicyConfig::default() };
            let norm = fit_normalizer(&config, std::slice::from_ref(&demo))?;
            let mut b = Batch::new();
            sample(&config, &norm, &demo, 1, None, &mut b)?;
            Ok::<_, crate::error::Error>((norm.clone(), b.delta.chunks(6).map(|d| norm.denorm_action(d)).collect::<Vec<_>>()))
        };
        // Step 1 is turned 0.5 rad from the first frame: its whole chunk is in that heading.
        let (norm, chunk) = labels(true)?;
        let want = turn(&a, -0.5);
        for got in &chunk {
            assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-6), "{got:?} against {want:?}");
        }
        // The statistics are the turned labels' (step 0 in the base frame, 1 and 2 turned).
        assert!((norm.action_mean[0] - (0.01 + 2.0 * 0.01 * 0.5f32.cos()) / 3.0).abs() < 1e-6, "{:?}", norm.action_mean);
        // In the base frame the labels are the actions as they were.
        let (_, chunk) = labels(false)?;
        assert!(chunk.iter().all(|got| got.iter().zip(a).all(|(g, w)| (g - w).abs() < 1e-6)), "{chunk:?}");
        Ok(())
    }
}
