//! The learned affordance backend: a small prompt-conditioned CNN. The prompt's MiniLM
//! embedding (in the template sentence) modulates two conv stages by FiLM (per-channel scale
//! and shift), two residual dilated convs add context, and the net predicts per-pixel logits of
//! "this pixel is on a part affording the prompt" at half resolution. Trained by `train-perception` on renders of seen instances with
//! their ground-truth affordance masks, saved as safetensors + a JSON record in `models/`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Module, Tensor, Var};
use candle_nn::{Conv2d, Conv2dConfig, Linear, Optimizer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::env::Observation;
use crate::error::{Error, Result};
use crate::keypoints::text::{TextEncoder, prompt_sentence};
use crate::keypoints::{Affordance, Heatmap};
use crate::nn::Params;

/// Input side of the net (frames are averaged down to it) and the text embedding size.
pub const SIDE: usize = 112;
pub const TEXT_DIM: usize = 384;
const CH: [usize; 4] = [3, 16, 32, 32];

fn err(e: impl std::fmt::Display) -> Error {
    Error::Runtime(format!("affordance net: {e}"))
}

/// Parameter names and shapes, in a fixed order (the checkpoint's keys).
fn shapes() -> Vec<(String, Vec<usize>)> {
    [
        ("c1.w", vec![CH[1], CH[0], 3, 3]),
        ("c1.b", vec![CH[1]]),
        ("c2.w", vec![CH[2], CH[1], 3, 3]),
        ("c2.b", vec![CH[2]]),
        ("c3.w", vec![CH[3], CH[2], 3, 3]),
        ("c3.b", vec![CH[3]]),
        ("c4.w", vec![CH[3], CH[3], 3, 3]),
        ("c4.b", vec![CH[3]]),
        ("c5.w", vec![CH[3], CH[3], 3, 3]),
        ("c5.b", vec![CH[3]]),
        ("f1.w", vec![2 * CH[1], TEXT_DIM]),
        ("f1.b", vec![2 * CH[1]]),
        ("f2.w", vec![2 * CH[2], TEXT_DIM]),
        ("f2.b", vec![2 * CH[2]]),
        ("head.w", vec![1, CH[3], 1, 1]),
        ("head.b", vec![1]),
    ]
    .into_iter()
    .map(|(n, s)| (n.to_string(), s))
    .collect()
}

pub struct AffordanceNet {
    params: Params,
}

impl AffordanceNet {
    /// Seeded He-normal weights, zero biases (FiLM starts as the identity).
    pub fn init(seed: u64) -> Result<Self> {
        let params = Params::init(&shapes(), seed, |name, shape| {
            let fan_in: usize = shape[1..].iter().product::<usize>().max(1);
            if name.ends_with(".b") || name.starts_with('f') { 0.0 } else { (2.0 / fan_in as f32).sqrt() }
        })?;
        Ok(AffordanceNet { params })
    }

    fn get(&self, name: &str) -> &Tensor {
        self.params.get(name)
    }

    /// Logits `[B, 1, SIDE, SIDE]` for images `[B, 3, SIDE, SIDE]` and embeddings `[B, 384]`.
    pub fn forward(&self, img: &Tensor, text: &Tensor) -> candle_core::Result<Tensor> {
        let conv = |n: &str, stride: usize| Conv2d::new(self.get(&format!("{n}.w")).clone(), Some(self.get(&format!("{n}.b")).clone()), Conv2dConfig { padding: 1, stride, ..Default::default() });
        // Dilated stages widen the view to a whole object (a handle is told from a rim by context).
        let dil = |n: &str, d: usize| Conv2d::new(self.get(&format!("{n}.w")).clone(), Some(self.get(&format!("{n}.b")).clone()), Conv2dConfig { padding: d, dilation: d, ..Default::default() });
        let film = |x: Tensor, n: &str, c: usize| -> candle_core::Result<Tensor> {
            let gb = Linear::new(self.get(&format!("{n}.w")).clone(), Some(self.get(&format!("{n}.b")).clone())).forward(text)?;
            let g = gb.narrow(1, 0, c)?.unsqueeze(2)?.unsqueeze(3)?;
            let b = gb.narrow(1, c, c)?.unsqueeze(2)?.unsqueeze(3)?;
            x.broadcast_mul(&(g + 1.0)?)?.broadcast_add(&b)
        };
        let x = conv("c1", 2).forward(img)?.relu()?;
        let x = film(x, "f1", CH[1])?;
        let x = conv("c2", 2).forward(&x)?.relu()?;
        let x = film(x, "f2", CH[2])?;
        let x = conv("c3", 1).forward(&x)?.relu()?;
        let x = (dil("c4", 2).forward(&x)?.relu()? + &x)?;
        let x = (dil("c5", 4).forward(&x)?.relu()? + &x)?;
        let head = Conv2d::new(self.get("head.w").clone(), Some(self.get("head.b").clone()), Conv2dConfig::default());
        head.forward(&x)?.upsample_nearest2d(SIDE, SIDE)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        self.params.save(path)
    }

    /// Loads a checkpoint, checking every tensor's presence and shape (errors name the file
    /// and the tensor).
    pub fn load(path: &Path) -> Result<Self> {
        Ok(AffordanceNet { params: Params::load(path, &shapes())? })
    }

    pub fn vars(&self) -> Vec<Var> {
        self.params.vars()
    }
}

/// A frame's RGB averaged down to `SIDE`×`SIDE`, CHW in [0, 1].
pub fn image_tensor(width: u32, height: u32, rgb: &[u8]) -> Vec<f32> {
    let (w, h) = (width as usize, height as usize);
    let mut out = vec![0.0f32; 3 * SIDE * SIDE];
    for y in 0..SIDE {
        for x in 0..SIDE {
            let (x0, x1, y0, y1) = (x * w / SIDE, ((x + 1) * w / SIDE).max(x * w / SIDE + 1), y * h / SIDE, ((y + 1) * h / SIDE).max(y * h / SIDE + 1));
            for c in 0..3 {
                let mut s = 0.0;
                for yy in y0..y1 {
                    for xx in x0..x1 {
                        s += rgb[3 * (yy * w + xx) + c] as f32;
                    }
                }
                out[c * SIDE * SIDE + y * SIDE + x] = s / (255.0 * ((x1 - x0) * (y1 - y0)) as f32);
            }
        }
    }
    out
}

/// A ground-truth mask at the net's resolution: the share of each cell's pixels in the mask.
pub fn mask_tensor(width: u32, height: u32, mask: &[f32]) -> Vec<f32> {
    let (w, h) = (width as usize, height as usize);
    (0..SIDE * SIDE)
        .map(|i| {
            let (x, y) = (i % SIDE, i / SIDE);
            let (x0, x1, y0, y1) = (x * w / SIDE, ((x + 1) * w / SIDE).max(x * w / SIDE + 1), y * h / SIDE, ((y + 1) * h / SIDE).max(y * h / SIDE + 1));
            let mut s = 0.0;
            for yy in y0..y1 {
                for xx in x0..x1 {
                    s += mask[yy * w + xx];
                }
            }
            s / ((x1 - x0) * (y1 - y0)) as f32
        })
        .collect()
}

/// One training example: image and target mask at `SIDE`, and the prompt's embedding.
pub struct Example {
    pub image: Vec<f32>,
    pub mask: Vec<f32>,
    pub text: Vec<f32>,
}

/// Positive-weighted BCE with logits (affordance parts cover a few percent of the image).
fn loss(logits: &Tensor, target: &Tensor, pos_weight: f64) -> candle_core::Result<Tensor> {
    let softplus = |x: &Tensor| -> candle_core::Result<Tensor> { x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()? };
    let pos = (target * softplus(&logits.neg()?)?)?;
    let neg = ((target.neg()? + 1.0)? * softplus(logits)?)?;
    ((pos * pos_weight)? + neg)?.mean_all()
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainRecord {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    pub examples: usize,
    pub losses: Vec<f32>,
    pub seconds: f64,
}

/// AdamW on shuffled batches, seeded; returns the loss every 10 steps.
pub fn train(net: &AffordanceNet, data: &[Example], steps: usize, batch: usize, lr: f64, seed: u64, progress: &dyn Fn(usize, f32)) -> Result<Vec<f32>> {
    if data.is_empty() {
        return Err(Error::Runtime("no training examples".into()));
    }
    let pos: f64 = data.iter().map(|e| e.mask.iter().map(|&v| v as f64).sum::<f64>()).sum();
    let all = (data.len() * SIDE * SIDE) as f64;
    let pos_weight = ((all - pos) / pos.max(1.0)).clamp(1.0, 30.0);
    let mut opt = candle_nn::AdamW::new(net.vars(), candle_nn::ParamsAdamW { lr, weight_decay: 1e-4, ..Default::default() }).map_err(err)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut losses = Vec::new();
    let dev = Device::Cpu;
    for step in 0..steps {
        let idx: Vec<usize> = (0..batch).map(|_| rand::Rng::random_range(&mut rng, 0..data.len())).collect();
        let img: Vec<f32> = idx.iter().flat_map(|&i| data[i].image.iter().copied()).collect();
        let msk: Vec<f32> = idx.iter().flat_map(|&i| data[i].mask.iter().copied()).collect();
        let txt: Vec<f32> = idx.iter().flat_map(|&i| data[i].text.iter().copied()).collect();
        let mut run = || -> candle_core::Result<f32> {
            let img = Tensor::from_vec(img.clone(), (batch, 3, SIDE, SIDE), &dev)?;
            let msk = Tensor::from_vec(msk.clone(), (batch, 1, SIDE, SIDE), &dev)?;
            let txt = Tensor::from_vec(txt.clone(), (batch, TEXT_DIM), &dev)?;
            let l = loss(&net.forward(&img, &txt)?, &msk, pos_weight)?;
            opt.backward_step(&l)?;
            l.to_scalar::<f32>()
        };
        let l = run().map_err(err)?;
        if !l.is_finite() {
            return Err(Error::Runtime(format!("affordance net: the loss became {l} at step {step}")));
        }
        if step % 10 == 0 || step + 1 == steps {
            losses.push(l);
            progress(step, l);
        }
    }
    Ok(losses)
}

/// The trained net as the pipeline's `Affordance`: prompts go through the template sentence
/// and MiniLM (embeddings cached per prompt).
pub struct LearnedAffordance {
    pub net: AffordanceNet,
    pub text: TextEncoder,
    cache: HashMap<String, Vec<f32>>,
}

impl LearnedAffordance {
    pub fn new(net: AffordanceNet, text: TextEncoder) -> Self {
        LearnedAffordance { net, text, cache: HashMap::new() }
    }

    pub fn embedding(&mut self, prompt: &str) -> Result<Vec<f32>> {
        let key = super::normalize_prompt(prompt);
        if key.is_empty() {
            return Err(Error::Runtime(format!("prompt '{prompt}' is empty")));
        }
        if let Some(v) = self.cache.get(&key) {
            return Ok(v.clone());
        }
        let v = self.text.embed(&[prompt_sentence(prompt)])?.remove(0);
        self.cache.insert(key, v.clone());
        Ok(v)
    }
}

impl Affordance for LearnedAffordance {
    fn predict(&mut self, obs: &Observation, prompt: &str) -> Result<Heatmap> {
        let f = &obs.frame;
        let e = self.embedding(prompt)?;
        let dev = Device::Cpu;
        let run = || -> candle_core::Result<Vec<f32>> {
            let img = Tensor::from_vec(image_tensor(f.width, f.height, &f.rgb), (1, 3, SIDE, SIDE), &dev)?;
            let txt = Tensor::from_vec(e.clone(), (1, TEXT_DIM), &dev)?;
            candle_nn::ops::sigmoid(&self.net.forward(&img, &txt)?)?.flatten_all()?.to_vec1::<f32>()
        };
        let p = run().map_err(err)?;
        // Back to the frame's resolution (nearest cell).
        let (w, h) = (f.width as usize, f.height as usize);
        let data = (0..w * h).map(|i| p[((i / w) * SIDE / h) * SIDE + (i % w) * SIDE / w]).collect();
        Heatmap::new(f.width, f.height, data)
    }

    fn name(&self) -> &'static str {
        "learned"
    }
}
