//! The learned dense descriptors (Dense Object Nets style): the shared U-Net with
//! `DESC_DIM` output channels, L2-normalised per pixel, trained with a pixel-contrastive
//! (InfoNCE) loss on ground-truth correspondences between two renders of a task's seen
//! objects: two pixels correspond when they lie on parts of the same name at nearly the same
//! canonical surface coordinate, so matches hold within an instance across poses and across
//! instances of a category. Only renders of seen instances are used.

use std::path::Path;

use candle_core::{D, Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Crops, Render, STRIDE, UNet, err, image_tensor, standardise};
use crate::types::Observation;
use crate::error::{Error, Result};
use crate::keypoints::{DenseFeatures, FeatureMap, Roi};

pub const DESC_DIM: usize = 16;

pub struct DescriptorNet {
    net: UNet,
}

impl DescriptorNet {
    pub fn init(seed: u64) -> Result<Self> {
        Ok(DescriptorNet { net: UNet::init(DESC_DIM, false, seed)? })
    }

    pub fn load(path: &Path) -> Result<Self> {
        Ok(DescriptorNet { net: UNet::load(path, DESC_DIM, false)? })
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        self.net.save(path)
    }

    pub fn parameters(&self) -> usize {
        self.net.parameters()
    }

    /// Normalised descriptors of a whole frame.
    pub fn compute(&self, width: u32, height: u32, rgb: &[u8]) -> Result<FeatureMap> {
        let (img, pw, ph) = image_tensor(width, height, rgb);
        let run = || -> candle_core::Result<Vec<f32>> {
            let img = Tensor::from_vec(img, (1, 3, ph, pw), &Device::Cpu)?;
            let d = self.net.forward(&img, None)?;
            d.narrow(2, 0, height as usize)?.narrow(3, 0, width as usize)?.squeeze(0)?.permute((1, 2, 0))?.flatten_all()?.to_vec1::<f32>()
        };
        FeatureMap::new(width, height, DESC_DIM, run().map_err(err)?)
    }
}

/// The trained descriptor net as the pipeline's `DenseFeatures`.
pub struct LearnedFeatures {
    pub net: DescriptorNet,
}

impl DenseFeatures for LearnedFeatures {
    fn compute(&mut self, obs: &Observation, roi: Roi) -> Result<FeatureMap> {
        let f = &obs.frame;
        let data = super::on_region(f.width, f.height, &f.rgb, roi, DESC_DIM, 0.0, |w, h, rgb| Ok(self.net.compute(w, h, rgb)?.data))?;
        FeatureMap::new(f.width, f.height, DESC_DIM, data)
    }

    fn name(&self) -> &'static str {
        "learned"
    }
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct DescriptorTrainConfig {
    pub steps: usize,
    /// Render pairs per step.
    pub pairs: usize,
    pub crop: usize,
    /// Anchor pixels per pair, and as many non-matching pixels of the second crop.
    pub anchors: usize,
    /// Canonical-coordinate distance under which two pixels of one part correspond.
    pub match_radius: f32,
    pub temperature: f64,
    pub lr: f64,
    pub seed: u64,
}

impl Default for DescriptorTrainConfig {
    fn default() -> Self {
        DescriptorTrainConfig { steps: 1200, pairs: 4, crop: 80, anchors: 48, match_radius: 0.04, temperature: 0.1, lr: 3e-3, seed: 0 }
    }
}

fn crop_origin(r: &Render, s: usize, rng: &mut ChaCha8Rng) -> (usize, usize) {
    let n = r.surface.len().max(1) as f32;
    let cx = r.surface.iter().map(|p| (p.0 % r.width) as f32).sum::<f32>() / n + rng.random_range(-8.0..=8.0);
    let cy = r.surface.iter().map(|p| (p.0 / r.width) as f32).sum::<f32>() / n + rng.random_range(-8.0..=8.0);
    let clamp = |c: f32, size: u32| ((c - s as f32 / 2.0).round().max(0.0) as usize).min((size as usize).saturating_sub(s));
    (clamp(cx, r.width), clamp(cy, r.height))
}

fn fill_crop(r: &Render, (x0, y0): (usize, usize), s: usize, rng: &mut ChaCha8Rng, img: &mut Vec<f32>) {
    let gain: f32 = rng.random_range(0.8..1.2);
    let base = img.len();
    img.resize(base + 3 * s * s, standardise(0));
    let w = r.width as usize;
    for c in 0..3 {
        for y in 0..s.min(r.height as usize) {
            for x in 0..s.min(w) {
                let v = (r.rgb[3 * ((y0 + y) * w + x0 + x) + c] as f32 * gain).clamp(0.0, 255.0);
                img[base + c * s * s + y * s + x] = standardise(v as u8);
            }
        }
    }
}

/// One training pair: crop origins, anchor pixels of A (crop-local flat indices), their
/// matches in B, and non-matching pixels of B.
struct Pair {
    a: usize,
    b: usize,
    oa: (usize, usize),
    ob: (usize, usize),
    anchors: Vec<u32>,
    matches: Vec<u32>,
    negatives: Vec<u32>,
}

fn sample_pair(set: &Crops, cfg: &DescriptorTrainConfig, rng: &mut ChaCha8Rng) -> Option<Pair> {
    let with: Vec<usize> = (0..set.renders.len()).filter(|&i| set.renders[i].surface.len() > 20).collect();
    let a = *with.get(rng.random_range(0..with.len().max(1)))?;
    let same: Vec<usize> = with.iter().copied().filter(|&i| set.renders[i].task == set.renders[a].task && i != a).collect();
    let b = *same.get(rng.random_range(0..same.len().max(1)))?;
    let (ra, rb, s) = (&set.renders[a], &set.renders[b], cfg.crop);
    let (oa, ob) = (crop_origin(ra, s, rng), crop_origin(rb, s, rng));
    let local = |r: &Render, o: (usize, usize), i: u32| -> Option<u32> {
        let (x, y) = ((i % r.width) as usize, (i / r.width) as usize);
        (x >= o.0 && y >= o.1 && x < o.0 + s && y < o.1 + s).then(|| ((y - o.1) * s + x - o.0) as u32)
    };
    let in_b: Vec<(u32, u16, [f32; 3])> = rb.surface.iter().filter_map(|&(i, p, c)| local(rb, ob, i).map(|l| (l, p, c))).collect();
    let (mut anchors, mut matches) = (Vec::new(), Vec::new());
    for _ in 0..cfg.anchors * 3 {
        if anchors.len() == cfg.anchors {
            break;
        }
        let (i, part, c) = ra.surface[rng.random_range(0..ra.surface.len())];
        let Some(la) = local(ra, oa, i) else { continue };
        let best = in_b.iter().filter(|q| q.1 == part).map(|q| (q.0, (0..3).map(|k| (q.2[k] - c[k]).powi(2)).sum::<f32>())).min_by(|x, y| x.1.total_cmp(&y.1));
        if let Some((lb, d2)) = best
            && d2 < cfg.match_radius * cfg.match_radius
            && !anchors.contains(&la)
        {
            anchors.push(la);
            matches.push(lb);
        }
    }
    if anchors.len() < 8 {
        return None;
    }
    let negatives = (0..cfg.anchors).map(|_| rng.random_range(0..(s * s) as u32)).collect();
    Some(Pair { a, b, oa, ob, anchors, matches, negatives })
}

/// AdamW with cosine decay on InfoNCE over matched pixels: each anchor must be closer to its
/// match than to the other anchors' matches and to random pixels of the second crop.
pub fn train(net: &DescriptorNet, set: &Crops, cfg: &DescriptorTrainConfig, progress: &dyn Fn(usize, f32)) -> Result<Vec<f32>> {
    if cfg.crop == 0 || cfg.crop % STRIDE != 0 || cfg.pairs == 0 {
        return Err(Error::Runtime(format!("descriptor net: crop {} must be a positive multiple of {STRIDE}, pairs positive", cfg.crop)));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (s, dev) = (cfg.crop, Device::Cpu);
    let e = |x: candle_core::Error| Error::Runtime(format!("descriptor net: {x}"));
    super::optimise("descriptor net", net.net.vars(), cfg.lr, cfg.steps, progress, |_| {
        let mut pairs = Vec::new();
        for _ in 0..cfg.pairs * 20 {
            if pairs.len() == cfg.pairs {
                break;
            }
            if let Some(p) = sample_pair(set, cfg, &mut rng) {
                pairs.push(p);
            }
        }
        if pairs.is_empty() {
            return Err(Error::Runtime("descriptor net: no render pair has enough ground-truth correspondences".into()));
        }
        let mut img = Vec::new();
        for p in &pairs {
            fill_crop(&set.renders[p.a], p.oa, s, &mut rng, &mut img);
            fill_crop(&set.renders[p.b], p.ob, s, &mut rng, &mut img);
        }
        let n = pairs.len();
        let run = || -> candle_core::Result<Tensor> {
            let x = Tensor::from_vec(img, (2 * n, 3, s, s), &dev)?;
            let d = net.net.forward(&x, None)?.permute((0, 2, 3, 1))?.reshape((2 * n * s * s, DESC_DIM))?;
            let d = d.broadcast_div(&(d.sqr()?.sum_keepdim(D::Minus1)? + 1e-8)?.sqrt()?)?;
            // 0 + l is exact: the sum is the same as folding from the first pair's loss.
            let mut total = Tensor::zeros((), candle_core::DType::F32, &dev)?;
            for (k, p) in pairs.iter().enumerate() {
                let (ba, bb) = ((2 * k * s * s) as u32, ((2 * k + 1) * s * s) as u32);
                let ia: Vec<u32> = p.anchors.iter().map(|i| i + ba).collect();
                let ib: Vec<u32> = p.matches.iter().chain(&p.negatives).map(|i| i + bb).collect();
                let da = d.index_select(&Tensor::from_vec(ia.clone(), ia.len(), &dev)?, 0)?;
                let db = d.index_select(&Tensor::from_vec(ib.clone(), ib.len(), &dev)?, 0)?;
                let logits = (da.matmul(&db.t()?)? / cfg.temperature)?;
                let target = Tensor::from_vec((0..ia.len() as u32).collect::<Vec<_>>(), ia.len(), &dev)?;
                total = (total + candle_nn::loss::cross_entropy(&logits, &target)?)?;
            }
            total / n as f64
        };
        run().map_err(e)
    })
}
