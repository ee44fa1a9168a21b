//! The learned affordance backend: a small prompt-conditioned U-Net. The prompt's MiniLM
//! embedding (in the template sentence) modulates every encoder stage by FiLM (per-channel
//! scale and shift); the decoder brings the coarse context (is this thin loop attached to a
//! cup?) back to full resolution through skip connections, because the parts that afford an
//! action are a few pixels wide at the camera's 224 px (a mug handle is 3–5 px). Fully
//! convolutional: trained on crops around the objects (`train.rs`), run on whole frames.

pub mod descriptors;
pub mod train;

use std::path::Path;

use candle_core::{Device, Tensor, Var};

use crate::types::Observation;
use crate::error::{Error, Result};
use crate::keypoints::text::{PromptEmbeddings, TextEncoder};
use crate::keypoints::{Affordance, Heatmap, Roi};
use crate::nn::Params;

pub use train::{Crops, Example, Render, TrainConfig, TrainRecord, train, train_saving};

pub const TEXT_DIM: usize = 384;
/// Channels at full, 1/2, 1/4 and 1/8 resolution.
pub const CH: [usize; 4] = [12, 20, 32, 48];
/// Inputs are padded to a multiple of this (three stride-2 stages).
pub const STRIDE: usize = 8;

pub(crate) fn err(e: impl std::fmt::Display) -> Error {
    Error::Runtime(format!("affordance net: {e}"))
}

/// The loop both learned nets train with: AdamW (weight decay 1e-4) with a cosine-decayed
/// learning rate. `loss(step)` builds the step's batch and returns its loss, back-propagated
/// here; a non-finite loss stops training naming `what` and the step; the loss is recorded
/// (and `progress` called) every 10 steps and at the last.
pub(crate) fn optimise(what: &str, vars: Vec<Var>, lr: f64, steps: usize, progress: &dyn Fn(usize, f32), mut loss: impl FnMut(usize) -> Result<Tensor>) -> Result<Vec<f32>> {
    let e = |x: candle_core::Error| Error::Runtime(format!("{what}: {x}"));
    use candle_nn::Optimizer;
    let mut opt = candle_nn::AdamW::new(vars, candle_nn::ParamsAdamW { lr, weight_decay: 1e-4, ..Default::default() }).map_err(e)?;
    let mut losses = Vec::new();
    for step in 0..steps {
        opt.set_learning_rate(crate::nn::cosine_lr(lr, step, steps, 0.0));
        let l = loss(step)?;
        opt.backward_step(&l).map_err(e)?;
        let l = l.to_scalar::<f32>().map_err(e)?;
        if !l.is_finite() {
            return Err(Error::Runtime(format!("{what}: the loss became {l} at step {step}")));
        }
        if step % 10 == 0 || step + 1 == steps {
            losses.push(l);
            progress(step, l);
        }
    }
    Ok(losses)
}

/// (name, [out, in, k, k]) of every conv, in a fixed order; FiLM layers `f<i>` map the text
/// embedding to 2·C_i (scale, shift) for encoder stage i.
fn convs(out: usize) -> Vec<(&'static str, usize, usize, usize)> {
    let [c0, c1, c2, c3] = CH;
    vec![
        ("e0", c0, 3, 3),
        ("e1a", c1, c0, 3),
        ("e1b", c1, c1, 3),
        ("e2a", c2, c1, 3),
        ("e2b", c2, c2, 3),
        ("e3a", c3, c2, 3),
        ("e3b", c3, c3, 3),
        ("e3c", c3, c3, 3),
        ("d2", c2, c3 + c2, 3),
        ("d1", c1, c2 + c1, 3),
        ("d0", c0, c1 + c0, 3),
        ("head", out, c0, 1),
    ]
}

fn shapes(out: usize, film: bool) -> Vec<(String, Vec<usize>)> {
    let mut s = Vec::new();
    for (n, o, i, k) in convs(out) {
        s.push((format!("{n}.w"), vec![o, i, k, k]));
        s.push((format!("{n}.b"), vec![o]));
    }
    if film {
        for (i, c) in CH.iter().enumerate() {
            s.push((format!("f{i}.w"), vec![2 * c, TEXT_DIM]));
            s.push((format!("f{i}.b"), vec![2 * c]));
        }
    }
    s
}

/// The U-Net both learned models share: `out` channels at full resolution, optionally
/// conditioned on a text embedding by FiLM after every encoder stage.
pub struct UNet {
    params: Params,
    out: usize,
    film: bool,
}

impl UNet {
    /// Seeded He-normal conv weights, zero biases; FiLM starts as the identity.
    pub fn init(out: usize, film: bool, seed: u64) -> Result<Self> {
        let params = Params::init(&shapes(out, film), seed, |name, shape| {
            let fan_in: usize = shape[1..].iter().product::<usize>().max(1);
            if name.ends_with(".b") || name.starts_with('f') { 0.0 } else { (2.0 / fan_in as f32).sqrt() }
        })?;
        Ok(UNet { params, out, film })
    }

    pub fn load(path: &Path, out: usize, film: bool) -> Result<Self> {
        Ok(UNet { params: Params::load(path, &shapes(out, film))?, out, film })
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        self.params.save(path)
    }

    pub fn vars(&self) -> Vec<Var> {
        self.params.vars()
    }

    pub fn parameters(&self) -> usize {
        self.params.count()
    }

    pub fn out(&self) -> usize {
        self.out
    }

    fn conv(&self, name: &str, x: &Tensor, stride: usize, dilation: usize) -> candle_core::Result<Tensor> {
        let w = self.params.get(&format!("{name}.w"));
        let k = w.dim(3)?;
        // Summed in blocks of at most `GEMM_K_BLOCK` inputs (the decoder's first stage reads
        // 80 channels, 720 inputs a pixel): the same bits on every CPU.
        crate::nn::conv2d(x, w, self.params.get(&format!("{name}.b")), dilation * (k / 2), stride, dilation)
    }

    fn film(&self, x: Tensor, stage: usize, text: Option<&Tensor>) -> candle_core::Result<Tensor> {
        let Some(text) = text.filter(|_| self.film) else { return Ok(x) };
        let c = CH[stage];
        let gb = crate::nn::linear(text, self.params.get(&format!("f{stage}.w")), self.params.get(&format!("f{stage}.b")))?;
        let g = gb.narrow(1, 0, c)?.unsqueeze(2)?.unsqueeze(3)?;
        let b = gb.narrow(1, c, c)?.unsqueeze(2)?.unsqueeze(3)?;
        x.broadcast_mul(&(g + 1.0)?)?.broadcast_add(&b)
    }

    /// `[B, out, H, W]` for images `[B, 3, H, W]` (H, W multiples of `STRIDE`, values
    /// standardised by `image_tensor`) and, for a FiLM net, embeddings `[B, 384]`.
    pub fn forward(&self, img: &Tensor, text: Option<&Tensor>) -> candle_core::Result<Tensor> {
        let (_, _, h, w) = img.dims4()?;
        if h % STRIDE != 0 || w % STRIDE != 0 {
            candle_core::bail!("input of {w}x{h} is not a multiple of {STRIDE}");
        }
        if self.film && text.is_none() {
            candle_core::bail!("this net is conditioned on a prompt embedding");
        }
        let e0 = self.film(self.conv("e0", img, 1, 1)?.relu()?, 0, text)?;
        let e1 = self.conv("e1a", &e0, 2, 1)?.relu()?;
        let e1 = self.film(self.conv("e1b", &e1, 1, 1)?.relu()?, 1, text)?;
        let e2 = self.conv("e2a", &e1, 2, 1)?.relu()?;
        let e2 = self.film(self.conv("e2b", &e2, 1, 1)?.relu()?, 2, text)?;
        let e3 = self.conv("e3a", &e2, 2, 1)?.relu()?;
        // Dilated residual stages: the bottleneck sees a whole object and its surroundings.
        let e3 = (self.conv("e3b", &e3, 1, 2)?.relu()? + &e3)?;
        let e3 = (self.conv("e3c", &e3, 1, 4)?.relu()? + &e3)?;
        let e3 = self.film(e3, 3, text)?;
        let up = |x: &Tensor, skip: &Tensor| -> candle_core::Result<Tensor> {
            let (_, _, sh, sw) = skip.dims4()?;
            Tensor::cat(&[&x.upsample_nearest2d(sh, sw)?, skip], 1)
        };
        let d2 = self.conv("d2", &up(&e3, &e2)?, 1, 1)?.relu()?;
        let d1 = self.conv("d1", &up(&d2, &e1)?, 1, 1)?.relu()?;
        let d0 = self.conv("d0", &up(&d1, &e0)?, 1, 1)?.relu()?;
        self.conv("head", &d0, 1, 1)
    }
}

/// The prompt-conditioned affordance net: one logit per pixel.
pub struct AffordanceNet {
    net: UNet,
}

impl AffordanceNet {
    pub fn init(seed: u64) -> Result<Self> {
        Ok(AffordanceNet { net: UNet::init(1, true, seed)? })
    }

    pub fn parameters(&self) -> usize {
        self.net.parameters()
    }

    /// Logits `[B, 1, H, W]` for images `[B, 3, H, W]` and prompt embeddings `[B, 384]`.
    pub fn forward(&self, img: &Tensor, text: &Tensor) -> candle_core::Result<Tensor> {
        self.net.forward(img, Some(text))
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        self.net.save(path)
    }

    /// Loads a checkpoint, checking every tensor's presence and shape (errors name the file
    /// and the tensor).
    pub fn load(path: &Path) -> Result<Self> {
        Ok(AffordanceNet { net: UNet::load(path, 1, true)? })
    }

    pub fn vars(&self) -> Vec<Var> {
        self.net.vars()
    }
}

/// Per-channel standardisation of 8-bit RGB (fixed constants, so training and inference agree).
pub fn standardise(v: u8) -> f32 {
    (v as f32 / 255.0 - 0.5) / 0.25
}

/// A frame's RGB as CHW floats, zero-padded right and bottom to a multiple of `STRIDE`;
/// returns the tensor data and the padded (width, height).
pub fn image_tensor(width: u32, height: u32, rgb: &[u8]) -> (Vec<f32>, usize, usize) {
    let (w, h) = (width as usize, height as usize);
    let (pw, ph) = (w.div_ceil(STRIDE) * STRIDE, h.div_ceil(STRIDE) * STRIDE);
    let mut out = vec![0.0f32; 3 * pw * ph];
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                out[c * pw * ph + y * pw + x] = standardise(rgb[3 * (y * w + x) + c]);
            }
        }
    }
    (out, pw, ph)
}

/// Runs a fully convolutional net (`run(width, height, rgb)` → `per_pixel` values a pixel) on
/// the region only: cropped to it, widened to the nets' stride so they see real pixels rather
/// than padding, and pasted back into a full-frame map that is `fill` outside the region.
pub(crate) fn on_region(width: u32, height: u32, rgb: &[u8], roi: Roi, per_pixel: usize, fill: f32, run: impl FnOnce(u32, u32, &[u8]) -> Result<Vec<f32>>) -> Result<Vec<f32>> {
    if roi.is_empty() {
        return Ok(vec![fill; (width * height) as usize * per_pixel]);
    }
    let a = roi.aligned(STRIDE as u32, width, height);
    let out = run(a.width(), a.height(), &a.crop(width, rgb, 3))?;
    // The region inside the widened crop, pasted once.
    let inner = Roi { x0: roi.x0 - a.x0, y0: roi.y0 - a.y0, x1: roi.x1 - a.x0, y1: roi.y1 - a.y0 };
    Ok(roi.paste(width, height, &inner.crop(a.width(), &out, per_pixel), per_pixel, fill))
}

/// The trained net as the pipeline's `Affordance`: prompts go through the template sentence
/// and MiniLM (embeddings cached per prompt), grounded in the net's training phrases where its
/// record lists them (`keypoints::grounding`).
pub struct LearnedAffordance {
    pub net: AffordanceNet,
    pub text: PromptEmbeddings,
}

impl LearnedAffordance {
    /// Prompts condition the net as they are (no grounding).
    pub fn new(net: AffordanceNet, text: TextEncoder) -> Self {
        LearnedAffordance { net, text: PromptEmbeddings::new(text) }
    }

    /// The net at `weights`, its prompts grounded in the vocabulary its record beside the
    /// weights lists (none: as they are).
    pub fn load(weights: &std::path::Path, text: TextEncoder) -> Result<Self> {
        let net = AffordanceNet::load(weights)?;
        Ok(LearnedAffordance { net, text: PromptEmbeddings::new(text).with_vocabulary(crate::keypoints::grounding::Vocabulary::beside(weights)?) })
    }

    pub fn embedding(&mut self, prompt: &str) -> Result<Vec<f32>> {
        self.text.get(prompt)
    }

    /// Per-pixel probabilities for an RGB image (any size) and a prompt embedding.
    pub fn probabilities(net: &AffordanceNet, width: u32, height: u32, rgb: &[u8], text: &[f32]) -> Result<Vec<f32>> {
        Self::probabilities_batch(net, width, height, rgb, &[text.to_vec()])
    }

    /// Per-pixel probabilities for one image and several prompt embeddings, run as one batch;
    /// the maps follow one another in the result.
    pub fn probabilities_batch(net: &AffordanceNet, width: u32, height: u32, rgb: &[u8], texts: &[Vec<f32>]) -> Result<Vec<f32>> {
        let (img, pw, ph) = image_tensor(width, height, rgb);
        let dev = Device::Cpu;
        let b = texts.len();
        let run = || -> candle_core::Result<Vec<f32>> {
            let img = Tensor::from_vec(img, (1, 3, ph, pw), &dev)?.repeat((b, 1, 1, 1))?;
            let txt = Tensor::from_vec(texts.concat(), (b, TEXT_DIM), &dev)?;
            let p = candle_nn::ops::sigmoid(&net.forward(&img, &txt)?)?;
            p.narrow(2, 0, height as usize)?.narrow(3, 0, width as usize)?.flatten_all()?.to_vec1::<f32>()
        };
        run().map_err(err)
    }
}

impl Affordance for LearnedAffordance {
    fn predict(&mut self, obs: &Observation, prompt: &str, roi: Roi) -> Result<Heatmap> {
        Ok(self.predict_all(obs, &[prompt.to_string()], roi)?.remove(0))
    }

    /// Every prompt in one batch of the net: one image, one embedding per prompt.
    fn predict_all(&mut self, obs: &Observation, prompts: &[String], roi: Roi) -> Result<Vec<Heatmap>> {
        let texts = prompts.iter().map(|p| self.embedding(p)).collect::<Result<Vec<_>>>()?;
        let (f, k) = (&obs.frame, texts.len());
        let n = (f.width * f.height) as usize;
        // The batch's maps interleaved as one map of k values a pixel, for `on_region`.
        let maps = on_region(f.width, f.height, &f.rgb, roi, k, 0.0, |w, h, rgb| {
            let p = Self::probabilities_batch(&self.net, w, h, rgb, &texts)?;
            let (m, p) = ((w * h) as usize, &p);
            Ok((0..m).flat_map(|i| (0..k).map(move |j| p[j * m + i])).collect())
        })?;
        (0..k).map(|j| Heatmap::new(f.width, f.height, (0..n).map(|i| maps[i * k + j]).collect())).collect()
    }

    fn name(&self) -> &'static str {
        "learned"
    }

    fn labels(&self) -> Option<Vec<String>> {
        self.text.labels()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_net_on_a_region_sees_stride_aligned_real_pixels_and_fills_only_the_region() {
        let (w, h) = (40u32, 30u32);
        // Pixel (x, y) has red = x and green = y, so the net's input says where it was cut.
        let rgb: Vec<u8> = (0..w * h).flat_map(|i| [(i % w) as u8, (i / w) as u8, 0]).collect();
        let roi = Roi { x0: 30, y0: 3, x1: 35, y1: 9 };
        let out = on_region(w, h, &rgb, roi, 2, -1.0, |cw, ch, crop| {
            assert!(cw as usize % STRIDE == 0 && ch as usize % STRIDE == 0, "{cw}x{ch}");
            assert_eq!(crop.len(), (3 * cw * ch) as usize);
            Ok(crop.chunks(3).flat_map(|c| [c[0] as f32, c[1] as f32]).collect())
        })
        .unwrap();
        for y in 0..h {
            for x in 0..w {
                let i = 2 * (y * w + x) as usize;
                let want = if roi.contains(x, y) { [x as f32, y as f32] } else { [-1.0, -1.0] };
                assert_eq!([out[i], out[i + 1]], want, "({x}, {y})");
            }
        }
    }
}
