//! The gated keypoint transformer of `policy::model`, forward and backward written out by hand
//! for its one fixed architecture, and AdamW. Why not candle's autograd: for a 61k-parameter
//! model at batch 128 a training step is ~100 small ops whose overhead dominates (65–80 ms
//! per step on 2 cores), and candle's CPU kernels pick their SIMD code at run time, so the
//! same seed trained to different weights on AVX-512 and AVX2 machines (issue 16). Here every
//! product goes through `gemm` (the same f32 operations in the same order on every x86-64
//! CPU), every reduction through a fixed-order `sum`, and `exp`/`ln` through the pure-Rust
//! `libm`: the same seed gives the same weights on any CPU and any thread count.
//!
//! `policy::model::KeypointPolicy` (candle) stays the reference: `tests/native_policy.rs`
//! checks this forward against it and the gradients against candle's autograd and against
//! finite differences. Weights are one flat vector in the order of `PolicyConfig::shapes`.

pub mod adam;
mod backward;
pub mod gemm;

use std::ops::Range;

use crate::error::{Error, Result};
use crate::nn::{Params, err};
use crate::policy::PolicyConfig;
use gemm::{View, gemm, gemm_bias, transpose};

pub use adam::AdamW;
pub use backward::BackScratch;

/// Where each parameter tensor lives in the flat vector.
#[derive(Debug, Clone)]
pub struct Layout {
    pub entries: Vec<(String, Vec<usize>, Range<usize>)>,
    pub len: usize,
}

impl Layout {
    pub fn new(config: &PolicyConfig) -> Self {
        let mut off = 0;
        let entries = config
            .shapes()
            .into_iter()
            .map(|(name, shape)| {
                let n: usize = shape.iter().product();
                off += n;
                (name, shape, off - n..off)
            })
            .collect();
        Layout { entries, len: off }
    }

    pub fn range(&self, name: &str) -> Range<usize> {
        self.entries.iter().find(|e| e.0 == name).map(|e| e.2.clone()).unwrap_or_else(|| panic!("the policy has no parameter {name}"))
    }
}

/// The native policy: its configuration, layout and weights.
#[derive(Debug, Clone)]
pub struct NativePolicy {
    pub config: PolicyConfig,
    pub layout: Layout,
    pub weights: Vec<f32>,
}

/// Fixed-order sum: eight interleaved partial sums, combined pairwise. The same value on every
/// CPU, and the compiler can keep the eight lanes in one vector register.
#[inline]
pub(crate) fn sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    for (a, v) in acc.iter_mut().zip(rest) {
        *a += v;
    }
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

#[inline]
pub(crate) fn dot(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (cx, cy) = (x.chunks_exact(8), y.chunks_exact(8));
    let (rx, ry) = (cx.remainder(), cy.remainder());
    for (a, b) in cx.zip(cy) {
        for l in 0..8 {
            acc[l] += a[l] * b[l];
        }
    }
    for (l, (a, b)) in rx.iter().zip(ry).enumerate() {
        acc[l] += a * b;
    }
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

/// `out = x Wᵀ + b` for `x` `[m, k]`, `W` `[n, k]`.
/// `wt` is scratch space for `W`'s transpose.
pub(crate) fn linear(x: &[f32], m: usize, k: usize, w: &[f32], b: &[f32], out: &mut Vec<f32>, wt: &mut Vec<f32>) {
    let n = b.len();
    transpose(w, n, k, k, wt);
    // Every element is written by the product (no zeroing pass over a reused buffer).
    out.resize(m * n, 0.0);
    gemm_bias(m, n, k, View::new(x, k), View::new(wt, n), b, out, n);
}

/// Row-wise LayerNorm over `d` (biased variance, ε = 1e-5 as `nn::layer_norm`): `y`, and the
/// normalised input and reciprocal deviation the backward pass needs.
pub(crate) fn layer_norm(x: &[f32], d: usize, g: &[f32], b: &[f32], y: &mut Vec<f32>, xhat: &mut Vec<f32>, rstd: &mut Vec<f32>) {
    let rows = x.len() / d;
    y.resize(x.len(), 0.0);
    xhat.resize(x.len(), 0.0);
    rstd.resize(rows, 0.0);
    for r in 0..rows {
        let row = &x[r * d..][..d];
        let mean = sum(row) / d as f32;
        let xh = &mut xhat[r * d..][..d];
        for (h, v) in xh.iter_mut().zip(row) {
            *h = v - mean;
        }
        let var = dot(xh, xh) / d as f32;
        let s = 1.0 / (var + 1e-5).sqrt();
        rstd[r] = s;
        let yr = &mut y[r * d..][..d];
        for j in 0..d {
            xh[j] *= s;
            yr[j] = xh[j] * g[j] + b[j];
        }
    }
}

/// In-place softmax of each `n`-wide row.
pub(crate) fn softmax_rows(x: &mut [f32], n: usize) {
    for row in x.chunks_exact_mut(n) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        for v in row.iter_mut() {
            *v = libm::expf(*v - max);
        }
        let s = sum(row);
        for v in row.iter_mut() {
            *v /= s;
        }
    }
}

/// Activations of one layer kept for the backward pass.
#[derive(Default)]
pub(crate) struct LayerCache {
    pub xhat1: Vec<f32>,
    pub rstd1: Vec<f32>,
    pub x1: Vec<f32>,
    pub qkv: Vec<f32>,
    /// Attention probabilities `[B, H, N, N]`.
    pub p: Vec<f32>,
    pub y: Vec<f32>,
    pub xhat2: Vec<f32>,
    pub rstd2: Vec<f32>,
    pub x2: Vec<f32>,
    /// The feed-forward's hidden layer after the ReLU.
    pub h1: Vec<f32>,
}

/// Everything a forward pass computed: the outputs and what backward needs.
#[derive(Default)]
pub struct Forward {
    pub batch: usize,
    pub(crate) tokens: Vec<f32>,
    pub(crate) layers: Vec<LayerCache>,
    pub(crate) xhatf: Vec<f32>,
    pub(crate) rstdf: Vec<f32>,
    pub(crate) zf: Vec<f32>,
    /// `[B, N]` gate weights.
    pub gate: Vec<f32>,
    pub(crate) hin: Vec<f32>,
    pub(crate) m1: Vec<f32>,
    pub(crate) m2: Vec<f32>,
    /// Dropout masks on `m1` and `m2` (0 or 1/(1-p)); `None` without dropout.
    pub(crate) masks: Option<(Vec<f32>, Vec<f32>)>,
    /// `[B, 6 · chunk]` normalised deltas.
    pub delta: Vec<f32>,
    /// `[B, chunk]` gripper logits.
    pub grip: Vec<f32>,
    pub(crate) scratch: Scratch,
}

/// The forward pass's working buffers (the residual stream, a branch's output, a transpose),
/// kept with it so that a reused `Forward` allocates nothing.
#[derive(Default)]
pub(crate) struct Scratch {
    z: Vec<f32>,
    o: Vec<f32>,
    t: Vec<f32>,
}

impl NativePolicy {
    /// From the candle parameters (a checkpoint or a fresh seeded init).
    pub fn from_params(config: &PolicyConfig, params: &Params) -> Result<Self> {
        let layout = Layout::new(config);
        let mut weights = vec![0.0f32; layout.len];
        for (name, _, range) in &layout.entries {
            let t = params.get(name).flatten_all().and_then(|t| t.to_vec1::<f32>()).map_err(err("policy"))?;
            if t.len() != range.len() {
                return Err(Error::Runtime(format!("policy parameter {name}: {} values, the layout expects {}", t.len(), range.len())));
            }
            weights[range.clone()].copy_from_slice(&t);
        }
        Ok(NativePolicy { config: config.clone(), layout, weights })
    }

    /// Back to candle parameters (for the safetensors checkpoint and the reference model).
    pub fn to_params(&self) -> Result<Params> {
        Params::from_flat(&self.layout.entries.iter().map(|(n, s, r)| (n.clone(), s.clone(), &self.weights[r.clone()])).collect::<Vec<_>>())
    }

    pub(crate) fn w(&self, name: &str) -> &[f32] {
        &self.weights[self.layout.range(name)]
    }

    /// Forward pass on `batch` samples: `tokens` `[B, N, F]` (normalised), `global` `[B, 1]`.
    pub fn forward(&self, tokens: &[f32], global: &[f32], batch: usize) -> Result<Forward> {
        self.forward_masked(tokens, global, batch, None)
    }

    /// Inverted-dropout masks for the head MLP's hidden layers of `batch` samples: each unit
    /// dropped with probability `p`, kept ones scaled by 1/(1-p).
    pub fn dropout_masks(&self, batch: usize, p: f32, rng: &mut impl rand::Rng) -> (Vec<f32>, Vec<f32>) {
        let keep = 1.0 / (1.0 - p);
        let mut draw = || (0..batch * self.config.mlp_hidden).map(|_| if rng.random::<f32>() < p { 0.0 } else { keep }).collect::<Vec<f32>>();
        let m1 = draw();
        (m1, draw())
    }

    /// The forward pass with the head MLP's dropout `masks` applied (training).
    pub fn forward_masked(&self, tokens: &[f32], global: &[f32], batch: usize, masks: Option<(Vec<f32>, Vec<f32>)>) -> Result<Forward> {
        let mut out = Forward::default();
        self.forward_into(tokens, global, batch, masks, &mut out)?;
        Ok(out)
    }

    /// `forward_masked` into `out`, reusing its buffers (the trainer lends its chunks reused
    /// ones: fresh ones cost a page fault per 4 KiB and a zeroing pass every step).
    pub fn forward_into(&self, tokens: &[f32], global: &[f32], batch: usize, masks: Option<(Vec<f32>, Vec<f32>)>, out: &mut Forward) -> Result<()> {
        let c = &self.config;
        let (n, f, d) = (c.tokens(), c.token_dim(), c.d_model);
        if tokens.len() != batch * n * f || global.len() != batch * c.global_dim() || c.heads == 0 || d % c.heads != 0 {
            return Err(Error::Runtime(format!("policy input: {} token values and {} global for batch {batch} of {n} tokens × {f} features", tokens.len(), global.len())));
        }
        let hd = c.mlp_hidden;
        if masks.as_ref().is_some_and(|(a, b)| a.len() != batch * hd || b.len() != batch * hd) {
            return Err(Error::Runtime(format!("policy dropout masks: expected {} values per layer", batch * hd)));
        }
        let rows = batch * n;
        out.batch = batch;
        out.tokens.clear();
        out.tokens.extend_from_slice(tokens);
        out.layers.resize_with(c.layers, LayerCache::default);
        let Scratch { z, o, t: kt } = &mut out.scratch;
        linear(tokens, rows, f, self.w("embed.w"), self.w("embed.b"), z, kt);
        let index = self.w("index");
        for (r, row) in z.chunks_exact_mut(d).enumerate() {
            for (v, e) in row.iter_mut().zip(&index[(r % n) * d..][..d]) {
                *v += e;
            }
        }
        let (heads, dh) = (c.heads, d / c.heads);
        let scale = (dh as f64).sqrt() as f32;
        for (l, lc) in out.layers.iter_mut().enumerate() {
            let q = |s: &str| self.w(&format!("l{l}.{s}"));
            layer_norm(z, d, q("ln1.g"), q("ln1.b"), &mut lc.x1, &mut lc.xhat1, &mut lc.rstd1);
            linear(&lc.x1, rows, d, q("qkv.w"), q("qkv.b"), &mut lc.qkv, kt);
            // Both are written whole below (each head's product fills its block).
            lc.p.resize(batch * heads * n * n, 0.0);
            lc.y.resize(rows * d, 0.0);
            for b in 0..batch {
                let base = b * n * 3 * d;
                for h in 0..heads {
                    let s = &mut lc.p[(b * heads + h) * n * n..][..n * n];
                    transpose(&lc.qkv[base + d + h * dh..], n, dh, 3 * d, kt);
                    gemm(n, n, dh, View::new(&lc.qkv[base + h * dh..], 3 * d), View::new(kt, n), s, n, false);
                    for v in s.iter_mut() {
                        *v /= scale;
                    }
                    softmax_rows(s, n);
                    gemm(n, dh, n, View::new(s, n), View::new(&lc.qkv[base + 2 * d + h * dh..], 3 * d), &mut lc.y[b * n * d + h * dh..], d, false);
                }
            }
            linear(&lc.y, rows, d, q("out.w"), q("out.b"), o, kt);
            for (v, a) in z.iter_mut().zip(o.iter()) {
                *v += a;
            }
            layer_norm(z, d, q("ln2.g"), q("ln2.b"), &mut lc.x2, &mut lc.xhat2, &mut lc.rstd2);
            linear(&lc.x2, rows, d, q("ff1.w"), q("ff1.b"), &mut lc.h1, kt);
            for v in lc.h1.iter_mut() {
                *v = v.max(0.0);
            }
            linear(&lc.h1, rows, 2 * d, q("ff2.w"), q("ff2.b"), o, kt);
            for (v, a) in z.iter_mut().zip(o.iter()) {
                *v += a;
            }
        }
        layer_norm(z, d, self.w("lnf.g"), self.w("lnf.b"), &mut out.zf, &mut out.xhatf, &mut out.rstdf);
        out.gate.clear();
        if c.gating {
            let (wg, bg) = (self.w("gate.w"), self.w("gate.b")[0]);
            out.gate.extend(out.zf.chunks_exact(d).map(|row| dot(row, wg) + bg));
            softmax_rows(&mut out.gate, n);
        } else {
            out.gate.resize(rows, 1.0 / n as f32);
        }
        let gd = d + c.global_dim();
        out.hin.clear();
        out.hin.resize(batch * gd, 0.0);
        for b in 0..batch {
            let h = &mut out.hin[b * gd..][..gd];
            for t in 0..n {
                let g = out.gate[b * n + t];
                for (v, x) in h[..d].iter_mut().zip(&out.zf[(b * n + t) * d..][..d]) {
                    *v += g * x;
                }
            }
            h[d..].copy_from_slice(&global[b * c.global_dim()..][..c.global_dim()]);
        }
        linear(&out.hin, batch, gd, self.w("mlp1.w"), self.w("mlp1.b"), &mut out.m1, kt);
        out.m1.iter_mut().for_each(|v| *v = v.max(0.0));
        if let Some((m, _)) = &masks {
            out.m1.iter_mut().zip(m).for_each(|(v, k)| *v *= k);
        }
        linear(&out.m1, batch, hd, self.w("mlp2.w"), self.w("mlp2.b"), &mut out.m2, kt);
        out.m2.iter_mut().for_each(|v| *v = v.max(0.0));
        if let Some((_, m)) = &masks {
            out.m2.iter_mut().zip(m).for_each(|(v, k)| *v *= k);
        }
        out.masks = masks;
        linear(&out.m2, batch, hd, self.w("delta.w"), self.w("delta.b"), &mut out.delta, kt);
        linear(&out.m2, batch, hd, self.w("grip.w"), self.w("grip.b"), &mut out.grip, kt);
        Ok(())
    }
}

/// What training minimises: the behaviour-cloning loss (`loss`, its gripper term weighted by
/// `grip_weight`) plus `gate_penalty` × the gate's mean concentration Σ_t w_t² (= 1 / K_eff,
/// `gate_concentration`). The penalty (0: the paper's objective) pushes back against a gate
/// that collapses onto a few tokens; the architecture is the same either way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Objective {
    pub grip_weight: f32,
    pub gate_penalty: f32,
    pub delta_loss: DeltaLoss,
}

impl Objective {
    /// The behaviour-cloning loss alone (squared errors on the deltas).
    pub fn bc(grip_weight: f32) -> Self {
        Objective { grip_weight, gate_penalty: 0.0, delta_loss: DeltaLoss::Mse }
    }
}

/// The penalty on each normalised delta error: `mse` (the default) or `l1`, the absolute error
/// ACT trains its action chunks with (its ablation found it more precise than L2): a small error
/// near a target costs in proportion, not in its square, so the fit does not trade precision at
/// the goal for the large moves between waypoints. Here it did worse on validation seeds (cut's
/// and sweep's approaches most, stop 48), so `mse` is the default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeltaLoss {
    #[default]
    Mse,
    L1,
}

impl std::str::FromStr for DeltaLoss {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "mse" => Ok(DeltaLoss::Mse),
            "l1" => Ok(DeltaLoss::L1),
            other => Err(format!("loss '{other}' is not mse or l1")),
        }
    }
}

impl DeltaLoss {
    pub fn is_mse(&self) -> bool {
        *self == DeltaLoss::Mse
    }

    /// The penalty on one error (prediction − target).
    pub fn value(self, e: f32) -> f32 {
        match self {
            DeltaLoss::Mse => e * e,
            DeltaLoss::L1 => e.abs(),
        }
    }

    /// Its derivative (L1's subgradient is 0 at 0).
    pub fn grad(self, e: f32) -> f32 {
        match self {
            DeltaLoss::Mse => 2.0 * e,
            DeltaLoss::L1 => (e > 0.0) as i32 as f32 - (e < 0.0) as i32 as f32,
        }
    }
}

/// Σ over the batch of each sample's Σ_t w_t² (the gate's concentration; uniform weights give
/// 1/N per sample, one token 1).
pub fn gate_concentration_sum(fw: &Forward) -> f32 {
    sum(&fw.gate.iter().map(|w| w * w).collect::<Vec<_>>())
}

/// `objective`'s value on a forward pass: `loss` plus the gate penalty on the batch mean.
pub fn objective(fw: &Forward, delta: &[f32], grip: &[f32], o: Objective) -> f32 {
    loss(fw, delta, grip, o) + o.gate_penalty * gate_concentration_sum(fw) / fw.batch.max(1) as f32
}

/// Behaviour-cloning loss on a forward pass: the mean of `o.delta_loss` over the normalised
/// deltas plus `o.grip_weight` × BCE-with-logits on the gripper (soft targets), as
/// `policy::train`'s candle loss. Without the gate penalty.
pub fn loss(fw: &Forward, delta: &[f32], grip: &[f32], o: Objective) -> f32 {
    let (sq, bce) = loss_sums(fw, delta, grip, o.delta_loss);
    sq / fw.delta.len().max(1) as f32 + o.grip_weight * (bce / fw.grip.len().max(1) as f32)
}

/// The loss's two sums (delta penalties, gripper BCE) before the means, so the chunks of a
/// batch combine into its loss.
pub fn loss_sums(fw: &Forward, delta: &[f32], grip: &[f32], dl: DeltaLoss) -> (f32, f32) {
    let sq: Vec<f32> = fw.delta.iter().zip(delta).map(|(p, t)| dl.value(p - t)).collect();
    let bce: Vec<f32> = fw.grip.iter().zip(grip).map(|(x, y)| x.max(0.0) + libm::log1pf(libm::expf(-x.abs())) - x * y).collect();
    (sum(&sq), sum(&bce))
}
