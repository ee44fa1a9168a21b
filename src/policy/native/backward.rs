//! The backward pass of `NativePolicy::forward` for the behaviour-cloning loss: gradients of
//! every parameter, in the flat layout, accumulated into `grad` (the caller zeroes it).

use super::gemm::{View, gemm, gemm_at, transpose};
use super::{Forward, NativePolicy, dot, sum};

/// `dx = dout W`, `dW += doutᵀ x`, `db += Σ_rows dout` for `out = x Wᵀ + b`, `x` `[m, k]`.
fn linear_back(dout: &[f32], x: &[f32], m: usize, k: usize, w: &[f32], dx: Option<&mut Vec<f32>>, dw: &mut [f32], db: &mut [f32]) {
    let n = db.len();
    if let Some(dx) = dx {
        // The product writes every element (a reused buffer needs no zeroing).
        dx.resize(m * k, 0.0);
        gemm(m, k, n, View::new(dout, n), View::new(w, k), dx, k, false);
    }
    gemm_at(n, k, m, View::new(dout, n), View::new(x, k), dw, k, true);
    for row in dout.chunks_exact(n) {
        for (g, v) in db.iter_mut().zip(row) {
            *g += v;
        }
    }
}

/// LayerNorm backward: adds the input gradient to `dx` and the gain/bias gradients.
fn layer_norm_back(dy: &[f32], xhat: &[f32], rstd: &[f32], g: &[f32], d: usize, dx: &mut [f32], dg: &mut [f32], db: &mut [f32]) {
    let mut dxh = vec![0.0f32; d];
    let mut prod = vec![0.0f32; d];
    for (r, s) in rstd.iter().enumerate() {
        let (dyr, xr) = (&dy[r * d..][..d], &xhat[r * d..][..d]);
        for j in 0..d {
            dxh[j] = dyr[j] * g[j];
            prod[j] = dxh[j] * xr[j];
            dg[j] += dyr[j] * xr[j];
            db[j] += dyr[j];
        }
        let (m1, m2) = (sum(&dxh) / d as f32, sum(&prod) / d as f32);
        for (j, o) in dx[r * d..][..d].iter_mut().enumerate() {
            *o += s * (dxh[j] - m1 - xr[j] * m2);
        }
    }
}

/// Splits the flat gradient into the named parameters' slices (disjoint; `names` in any order).
fn grads<'a, const N: usize>(p: &NativePolicy, grad: &'a mut [f32], names: [&str; N]) -> [&'a mut [f32]; N] {
    let mut order: [(usize, std::ops::Range<usize>); N] = std::array::from_fn(|i| (i, p.layout.range(names[i])));
    order.sort_by_key(|r| r.1.start);
    let mut out: [&'a mut [f32]; N] = std::array::from_fn(|_| <&mut [f32]>::default());
    let (mut rest, mut at) = (grad, 0);
    for (i, r) in order {
        let (_, tail) = rest.split_at_mut(r.start - at);
        let (mine, tail) = tail.split_at_mut(r.len());
        out[i] = mine;
        rest = tail;
        at = r.end;
    }
    out
}

/// The backward pass's working buffers, lent to the gradient chunks by the trainer's
/// `train::Workspace` so that a step allocates nothing.
#[derive(Default)]
pub struct BackScratch {
    ddelta: Vec<f32>,
    dgrip: Vec<f32>,
    dm2: Vec<f32>,
    dm2g: Vec<f32>,
    dm1: Vec<f32>,
    dhin: Vec<f32>,
    dzf: Vec<f32>,
    dgate: Vec<f32>,
    dz: Vec<f32>,
    dh1: Vec<f32>,
    dx2: Vec<f32>,
    dy: Vec<f32>,
    dqkv: Vec<f32>,
    dp: Vec<f32>,
    t1: Vec<f32>,
    tmp: Vec<f32>,
}

impl NativePolicy {
    /// Accumulates into `grad` the gradient of `super::objective(fw, delta, grip, obj)`, with
    /// the means taken over `norm` samples (`fw.batch`, or the whole batch when `fw` is one
    /// chunk of it).
    pub fn backward(&self, fw: &Forward, delta: &[f32], grip: &[f32], obj: super::Objective, norm: usize, grad: &mut [f32]) {
        self.backward_with(fw, delta, grip, obj, norm, grad, &mut BackScratch::default())
    }

    /// `backward` with its buffers in `s`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward_with(&self, fw: &Forward, delta: &[f32], grip: &[f32], obj: super::Objective, norm: usize, grad: &mut [f32], s: &mut BackScratch) {
        let BackScratch { ddelta, dgrip, dm2, dm2g, dm1, dhin, dzf, dgate, dz, dh1, dx2, dy, dqkv, dp, t1, tmp } = s;
        let grip_weight = obj.grip_weight;
        let c = &self.config;
        let (b, n, d, hd, f) = (fw.batch, c.tokens(), c.d_model, c.mlp_hidden, c.token_dim());
        let rows = b * n;
        let gd = d + c.global_dim();

        // Heads.
        let ch = c.chunk();
        ddelta.clear();
        ddelta.extend(fw.delta.iter().zip(delta).map(|(p, t)| obj.delta_loss.grad(p - t) / (6 * ch * norm) as f32));
        dgrip.clear();
        dgrip.extend(fw.grip.iter().zip(grip).map(|(x, y)| grip_weight * (1.0 / (1.0 + libm::expf(-x)) - y) / (ch * norm) as f32));
        {
            let [dw, db, gw, gb] = grads(self, grad, ["delta.w", "delta.b", "grip.w", "grip.b"]);
            linear_back(ddelta, &fw.m2, b, hd, self.w("delta.w"), Some(dm2), dw, db);
            linear_back(dgrip, &fw.m2, b, hd, self.w("grip.w"), Some(dm2g), gw, gb);
        }
        // Through the ReLU (and the dropout mask, which scales the kept units: `m` is after it,
        // so a dropped unit reads 0 like an inactive one).
        let (mask1, mask2) = match &fw.masks {
            Some((a, b)) => (Some(a), Some(b)),
            None => (None, None),
        };
        for (i, ((v, w), m)) in dm2.iter_mut().zip(dm2g.iter()).zip(&fw.m2).enumerate() {
            *v = if *m > 0.0 { (*v + w) * mask2.map_or(1.0, |k| k[i]) } else { 0.0 };
        }
        {
            let [dw, db] = grads(self, grad, ["mlp2.w", "mlp2.b"]);
            linear_back(dm2, &fw.m1, b, hd, self.w("mlp2.w"), Some(dm1), dw, db);
        }
        for (i, (v, m)) in dm1.iter_mut().zip(&fw.m1).enumerate() {
            *v = if *m > 0.0 { *v * mask1.map_or(1.0, |k| k[i]) } else { 0.0 };
        }
        {
            let [dw, db] = grads(self, grad, ["mlp1.w", "mlp1.b"]);
            linear_back(dm1, &fw.hin, b, gd, self.w("mlp1.w"), Some(dhin), dw, db);
        }

        // Gated pooling: h_b = Σ_t gate_bt zf_bt.
        // Both written whole by the loop.
        dzf.resize(rows * d, 0.0);
        dgate.resize(rows, 0.0);
        for bi in 0..b {
            let dh = &dhin[bi * gd..][..d];
            for t in 0..n {
                let r = bi * n + t;
                let g = fw.gate[r];
                dgate[r] = dot(dh, &fw.zf[r * d..][..d]);
                for (o, v) in dzf[r * d..][..d].iter_mut().zip(dh) {
                    *o = g * v;
                }
            }
        }
        if c.gating {
            let [gw, gb] = grads(self, grad, ["gate.w", "gate.b"]);
            let wg = self.w("gate.w");
            for bi in 0..b {
                let (gr, dgr) = (&fw.gate[bi * n..][..n], &dgate[bi * n..][..n]);
                let s = dot(gr, dgr);
                // The penalty λ Σ w² / norm adds 2 λ w_t / norm to each weight's gradient; the
                // softmax's Jacobian then gives w_t (2 λ (w_t - Σ w²)) / norm for its score.
                let pen = 2.0 * obj.gate_penalty / norm as f32;
                let conc = if pen != 0.0 { dot(gr, gr) } else { 0.0 };
                for t in 0..n {
                    let r = bi * n + t;
                    let mut ds = gr[t] * (dgr[t] - s);
                    if pen != 0.0 {
                        ds += pen * gr[t] * (gr[t] - conc);
                    }
                    let zr = &fw.zf[r * d..][..d];
                    for j in 0..d {
                        dzf[r * d + j] += ds * wg[j];
                        gw[j] += ds * zr[j];
                    }
                    gb[0] += ds;
                }
            }
        }
        dz.clear();
        dz.resize(rows * d, 0.0);
        {
            let [dg, db] = grads(self, grad, ["lnf.g", "lnf.b"]);
            layer_norm_back(dzf, &fw.xhatf, &fw.rstdf, self.w("lnf.g"), d, dz, dg, db);
        }

        let (heads, dh) = (c.heads, d / c.heads);
        let scale = (dh as f64).sqrt() as f32;
        for l in (0..c.layers).rev() {
            let lc = &fw.layers[l];
            let nm = |s: &str| format!("l{l}.{s}");
            let names = ["ln1.g", "ln1.b", "qkv.w", "qkv.b", "out.w", "out.b", "ln2.g", "ln2.b", "ff1.w", "ff1.b", "ff2.w", "ff2.b"].map(nm);
            let [dln1g, dln1b, dqkvw, dqkvb, doutw, doutb, dln2g, dln2b, dff1w, dff1b, dff2w, dff2b] = grads(self, grad, names.each_ref().map(|n| n.as_str()));
            // Feed-forward residual branch.
            linear_back(dz, &lc.h1, rows, 2 * d, self.w(&nm("ff2.w")), Some(dh1), dff2w, dff2b);
            // A select, not a branch: a ReLU's signs are a coin toss the predictor loses.
            for (v, h) in dh1.iter_mut().zip(&lc.h1) {
                *v = if *h <= 0.0 { 0.0 } else { *v };
            }
            linear_back(dh1, &lc.x2, rows, d, self.w(&nm("ff1.w")), Some(dx2), dff1w, dff1b);
            layer_norm_back(dx2, &lc.xhat2, &lc.rstd2, self.w(&nm("ln2.g")), d, dz, dln2g, dln2b);
            // Attention residual branch.
            linear_back(dz, &lc.y, rows, d, self.w(&nm("out.w")), Some(dy), doutw, doutb);
            dqkv.clear();
            dqkv.resize(rows * 3 * d, 0.0);
            dp.resize(n * n, 0.0);
            for bi in 0..b {
                let base = bi * n * 3 * d;
                for h in 0..heads {
                    let p = &lc.p[(bi * heads + h) * n * n..][..n * n];
                    let dyv = View::new(&dy[bi * n * d + h * dh..], d);
                    // dP = dY Vᵀ, dV = Pᵀ dY.
                    transpose(&lc.qkv[base + 2 * d + h * dh..], n, dh, 3 * d, t1);
                    gemm(n, n, dh, dyv, View::new(t1, n), dp, n, false);
                    gemm_at(n, dh, n, View::new(p, n), dyv, &mut dqkv[base + 2 * d + h * dh..], 3 * d, false);
                    // Softmax, then the 1/√dh scale.
                    for i in 0..n {
                        let (pr, dr) = (&p[i * n..][..n], &mut dp[i * n..][..n]);
                        let s = dot(pr, dr);
                        for j in 0..n {
                            dr[j] = pr[j] * (dr[j] - s) / scale;
                        }
                    }
                    // dQ = dS K, dK = dSᵀ Q.
                    gemm(n, dh, n, View::new(dp, n), View::new(&lc.qkv[base + d + h * dh..], 3 * d), &mut dqkv[base + h * dh..], 3 * d, false);
                    gemm_at(n, dh, n, View::new(dp, n), View::new(&lc.qkv[base + h * dh..], 3 * d), &mut dqkv[base + d + h * dh..], 3 * d, false);
                }
            }
            linear_back(dqkv, &lc.x1, rows, d, self.w(&nm("qkv.w")), Some(tmp), dqkvw, dqkvb);
            layer_norm_back(tmp, &lc.xhat1, &lc.rstd1, self.w(&nm("ln1.g")), d, dz, dln1g, dln1b);
        }

        // Embedding and index embedding.
        let [dw, db, di] = grads(self, grad, ["embed.w", "embed.b", "index"]);
        linear_back(dz, &fw.tokens, rows, f, self.w("embed.w"), None, dw, db);
        for (r, row) in dz.chunks_exact(d).enumerate() {
            for (o, v) in di[(r % n) * d..][..d].iter_mut().zip(row) {
                *o += v;
            }
        }
    }
}
