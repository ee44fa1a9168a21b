//! Named, seeded parameters for the small candle models (the affordance net, the policy):
//! a fixed list of (name, shape), initialised from a ChaCha stream (candle's CPU RNG cannot be
//! seeded), saved as safetensors and loaded back with every tensor's presence and shape
//! checked, so a truncated or mismatched checkpoint is an error naming the file and tensor.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::error::{Error, Result};

pub fn err(what: &str) -> impl Fn(candle_core::Error) -> Error + '_ {
    move |e| Error::Runtime(format!("{what}: {e}"))
}

pub struct Params {
    vars: Vec<(String, Var)>,
}

impl Params {
    /// Normal(0, `std(name, shape)`) weights from `seed`; a std of 0 gives zeros, and a
    /// negative one gives the constant `-std` (for LayerNorm gains).
    pub fn init(shapes: &[(String, Vec<usize>)], seed: u64, std: impl Fn(&str, &[usize]) -> f32) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let vars = shapes
            .iter()
            .map(|(name, shape)| {
                let n: usize = shape.iter().product();
                let s = std(name, shape);
                let data: Vec<f32> = if s > 0.0 {
                    let normal = Normal::new(0.0f32, s).map_err(|e| Error::Runtime(format!("{name}: {e}")))?;
                    (0..n).map(|_| normal.sample(&mut rng)).collect()
                } else {
                    vec![-s; n]
                };
                let t = Tensor::from_vec(data, shape.clone(), &Device::Cpu).map_err(err(name))?;
                Ok((name.clone(), Var::from_tensor(&t).map_err(err(name))?))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Params { vars })
    }

    /// From named flat values (the native policy's weights back into tensors).
    pub fn from_flat(entries: &[(String, Vec<usize>, &[f32])]) -> Result<Self> {
        let vars = entries
            .iter()
            .map(|(name, shape, data)| {
                let t = Tensor::from_slice(data, shape.clone(), &Device::Cpu).map_err(err(name))?;
                Ok((name.clone(), Var::from_tensor(&t).map_err(err(name))?))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Params { vars })
    }

    /// The tensors `from` under the names `to`, for each `(from, to)` (an error names a
    /// missing one).
    pub fn renamed(&self, names: &[(String, String)]) -> Result<Self> {
        let vars = names
            .iter()
            .map(|(from, to)| {
                let v = self.vars.iter().find(|(n, _)| n == from).map(|(_, v)| v.as_tensor().clone()).ok_or_else(|| Error::Runtime(format!("model has no parameter {from}")))?;
                Ok((to.clone(), Var::from_tensor(&v).map_err(err(to))?))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Params { vars })
    }

    /// Every tensor of `parts`, in order (their names must differ).
    pub fn concat(parts: Vec<Params>) -> Self {
        Params { vars: parts.into_iter().flat_map(|p| p.vars).collect() }
    }

    /// Sets the parameter `name` to zeros (after `init`, so the other tensors keep their
    /// draws from the stream).
    pub fn zero(&mut self, name: &str) -> Result<()> {
        let (_, v) = self.vars.iter().find(|(n, _)| n == name).ok_or_else(|| Error::Runtime(format!("model has no parameter {name}")))?;
        v.set(&v.as_tensor().zeros_like().map_err(err(name))?).map_err(err(name))
    }

    /// A parameter by name; the names are the model's own fixed list.
    pub fn get(&self, name: &str) -> &Tensor {
        self.vars.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_tensor()).unwrap_or_else(|| panic!("model has no parameter {name}"))
    }

    pub fn vars(&self) -> Vec<Var> {
        self.vars.iter().map(|(_, v)| v.clone()).collect()
    }

    pub fn count(&self) -> usize {
        self.vars.iter().map(|(_, v)| v.as_tensor().elem_count()).sum()
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.vars.iter().map(|(n, v)| (n.as_str(), v.as_tensor()))
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let map: HashMap<String, Tensor> = self.vars.iter().map(|(n, v)| (n.clone(), v.as_tensor().clone())).collect();
        if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
        }
        candle_core::safetensors::save(&map, path).map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))
    }

    /// Loads `path`, which must hold exactly the tensors of `shapes` (f32, same shapes).
    pub fn load(path: &Path, shapes: &[(String, Vec<usize>)]) -> Result<Self> {
        let map = candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| Error::Parse { path: path.to_path_buf(), message: format!("not a readable safetensors file ({e})") })?;
        let vars = shapes
            .iter()
            .map(|(name, shape)| {
                let t = map.get(name).ok_or_else(|| Error::invalid(path, name, "tensor missing"))?;
                if t.dims() != shape.as_slice() || t.dtype() != DType::F32 {
                    return Err(Error::invalid(path, name, format!("expected f32 {shape:?}, found {:?} {:?}", t.dtype(), t.dims())));
                }
                let finite = t.flatten_all().and_then(|f| f.to_vec1::<f32>()).map_err(err(name))?.iter().all(|v| v.is_finite());
                if !finite {
                    return Err(Error::invalid(path, name, "holds NaN or infinite values"));
                }
                Ok((name.clone(), Var::from_tensor(t).map_err(err(name))?))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Params { vars })
    }
}

/// LayerNorm over the last dimension from primitive ops (candle-nn's fused LayerNorm has no
/// backward pass: gradients would silently stop there).
pub fn layer_norm(x: &Tensor, gain: &Tensor, bias: &Tensor) -> candle_core::Result<Tensor> {
    let d = candle_core::D::Minus1;
    let mean = x.mean_keepdim(d)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(d)?;
    xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?.broadcast_mul(gain)?.broadcast_add(bias)
}

/// `x W^T + b` for `x` of any rank ≥ 2 (the last dimension is the input features).
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    let dims = x.dims().to_vec();
    let (last, lead) = dims.split_last().ok_or_else(|| candle_core::Error::Msg("linear: a scalar input has no feature dimension".into()))?;
    let rows: usize = lead.iter().product();
    let y = matmul_t(&x.reshape((rows, *last))?, w)?.broadcast_add(b)?;
    let mut out = lead.to_vec();
    out.push(w.dim(0)?);
    y.reshape(out)
}

/// The longest inner dimension one gemm call may sum over and give the same bits on every
/// x86-64 CPU with FMA. gemm (0.19, candle's CPU matrix multiply) cuts a longer one into
/// blocks sized from the L1 data cache: 512 on a 32 KiB 8-way L1 (Zen 3, Skylake), 1024 on a
/// 48 KiB 12-way one (Zen 5, Ice Lake and later), and never fewer than 512. The blocks' partial
/// sums round differently, which is why the learned nets' outputs, and every learned table,
/// differed across the CPUs measured. Its AVX-512 kernels are not built (gemm's `x86-v4`
/// feature is off), so within one block every FMA CPU runs the same instructions in the same
/// order; the thread pool splits rows and columns, never this dimension.
pub const GEMM_K_BLOCK: usize = 512;

/// Names the learned nets' arithmetic (the blocking above); the sweep's policy cache hashes
/// it into the key of every policy trained on learned keypoints. Change it whenever their
/// outputs' bits change.
pub const LEARNED_ARITHMETIC: &str = "gemm products in blocks of at most 512 inputs (stop 47)";

/// The block boundaries `[0, k)` is summed in: `ceil(k / GEMM_K_BLOCK)` near-equal blocks.
pub fn k_blocks(k: usize) -> Vec<(usize, usize)> {
    let n = k.div_ceil(GEMM_K_BLOCK).max(1);
    let len = k.div_ceil(n);
    (0..n).map(|i| (i * len, ((i + 1) * len).min(k))).filter(|(a, b)| b > a).collect()
}

/// `a W^T` for `a` `[m, k]` and `w` `[n, k]`, one gemm call per block of `k_blocks(k)`, the
/// partial products added in block order: the same bits on every FMA CPU (`GEMM_K_BLOCK`).
/// With `k ≤ GEMM_K_BLOCK` it is exactly `a.matmul(w.t())`.
pub fn matmul_t(a: &Tensor, w: &Tensor) -> candle_core::Result<Tensor> {
    let k = a.dim(1)?;
    sum_blocks(k, "matmul_t", |from, len| if len == k { a.matmul(&w.t()?) } else { a.narrow(1, from, len)?.matmul(&w.narrow(1, from, len)?.t()?) })
}

/// Σ over the blocks of `k_blocks(k)` of `part(from, len)`, added in block order (the order is
/// what fixes the bits).
fn sum_blocks(k: usize, what: &str, mut part: impl FnMut(usize, usize) -> candle_core::Result<Tensor>) -> candle_core::Result<Tensor> {
    let mut acc: Option<Tensor> = None;
    for (from, to) in k_blocks(k) {
        let p = part(from, to - from)?;
        acc = Some(match acc {
            None => p,
            Some(s) => (s + p)?,
        });
    }
    acc.ok_or_else(|| candle_core::Error::Msg(format!("{what}: no inputs")))
}

/// A 2-D convolution (`[B, C_in, H, W]` by `[C_out, C_in, k, k]`, then the bias). Up to
/// `GEMM_K_BLOCK` inputs a pixel (`C_in·k²`) it is candle-nn's `Conv2d`, whose im2col product
/// is then one gemm block on every CPU. Past it, the product is written out here: the patches
/// in candle's im2col order (kernel row, column, then channel) and the weights to match, summed
/// in `k_blocks` — the blocks gemm makes itself on a 32 KiB 8-way L1, so the result is the
/// one those CPUs gave, now on every CPU. Built from differentiable ops, so training goes
/// through it too. Only stride 1 is needed past the limit (the decoder's stages).
pub fn conv2d(x: &Tensor, w: &Tensor, b: &Tensor, padding: usize, stride: usize, dilation: usize) -> candle_core::Result<Tensor> {
    let (c_out, c_in, kh, kw) = w.dims4()?;
    let bias = b.reshape((1, b.dim(0)?, 1, 1))?;
    if c_in * kh * kw <= GEMM_K_BLOCK {
        return x.conv2d(w, padding, stride, dilation, 1)?.broadcast_add(&bias);
    }
    if stride != 1 {
        candle_core::bail!("conv2d: {} inputs a pixel at stride {stride} (past {GEMM_K_BLOCK} only stride 1 is supported)", c_in * kh * kw);
    }
    let (n, _, h, wd) = x.dims4()?;
    let (oh, ow) = ((h + 2 * padding).checked_sub(dilation * (kh - 1)), (wd + 2 * padding).checked_sub(dilation * (kw - 1)));
    let (Some(oh), Some(ow)) = (oh, ow) else { candle_core::bail!("conv2d: a {kh}x{kw} kernel does not fit a {wd}x{h} input") };
    let padded = x.pad_with_zeros(2, padding, padding)?.pad_with_zeros(3, padding, padding)?;
    let mut taps = Vec::with_capacity(kh * kw);
    for i in 0..kh {
        for j in 0..kw {
            taps.push(padded.narrow(2, i * dilation, oh)?.narrow(3, j * dilation, ow)?);
        }
    }
    // [B, taps·C_in, H·W], tap-major like candle's im2col rows.
    let cols = Tensor::stack(&taps, 1)?.reshape((n, kh * kw * c_in, oh * ow))?;
    let wf = w.permute((0, 2, 3, 1))?.contiguous()?.reshape((c_out, kh * kw * c_in))?;
    let y = sum_blocks(kh * kw * c_in, "conv2d", |from, len| wf.narrow(1, from, len)?.contiguous()?.broadcast_left(n)?.matmul(&cols.narrow(1, from, len)?.contiguous()?))?;
    y.reshape((n, c_out, oh, ow))?.broadcast_add(&bias)
}

/// Cosine decay from `lr` at step 0 to `lr · floor` at the last step.
pub fn cosine_lr(lr: f64, step: usize, steps: usize, floor: f64) -> f64 {
    lr * (floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * step as f64 / steps.max(1) as f64).cos()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensor(shape: &[usize], seed: u64) -> Tensor {
        let p = Params::init(&[("t".into(), shape.to_vec())], seed, |_, _| 1.0).unwrap();
        p.get("t").clone()
    }

    #[test]
    fn blocks_cover_the_inner_dimension_within_the_limit() {
        for k in [1, 27, 511, 512, 513, 720, 1536, 2049] {
            let b = k_blocks(k);
            assert_eq!((b[0].0, b[b.len() - 1].1), (0, k));
            assert!(b.windows(2).all(|w| w[0].1 == w[1].0));
            assert!(b.iter().all(|(f, t)| t - f <= GEMM_K_BLOCK), "{k}: {b:?}");
            assert_eq!(b.len(), k.div_ceil(GEMM_K_BLOCK));
        }
    }

    #[test]
    fn blocked_products_equal_the_plain_ones_and_sum_block_by_block() {
        let (a, w) = (tensor(&[7, 1536], 1), tensor(&[5, 1536], 2));
        let plain = a.matmul(&w.t().unwrap()).unwrap();
        let blocked = matmul_t(&a, &w).unwrap();
        let diff = (&plain - &blocked).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < 1e-3, "{diff}");
        // Three products of 512 added in order, nothing else.
        let part = |f: usize| a.narrow(1, f, 512).unwrap().matmul(&w.narrow(1, f, 512).unwrap().t().unwrap()).unwrap();
        let by_hand = ((part(0) + part(512)).unwrap() + part(1024)).unwrap();
        assert_eq!(blocked.flatten_all().unwrap().to_vec1::<f32>().unwrap(), by_hand.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        // Within one block it is the plain product, bit for bit.
        let (a, w) = (tensor(&[4, 384], 3), tensor(&[6, 384], 4));
        assert_eq!(matmul_t(&a, &w).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap(), a.matmul(&w.t().unwrap()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap());
    }

    #[test]
    fn a_convolution_past_the_limit_is_candles_to_rounding_and_sums_its_im2col_in_blocks() {
        use candle_core::Module;
        let conv = |w: &Tensor, b: &Tensor, pad, dil| candle_nn::Conv2d::new(w.clone(), Some(b.clone()), candle_nn::Conv2dConfig { padding: pad, dilation: dil, ..Default::default() });
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // The U-Net's widest stage: 80 channels under a 3x3 kernel, 720 inputs a pixel.
        let (x, w, b) = (tensor(&[2, 80, 12, 10], 5), tensor(&[8, 80, 3, 3], 6), tensor(&[8], 7));
        let ours = conv2d(&x, &w, &b, 1, 1, 1).unwrap();
        let reference = conv(&w, &b, 1, 1).forward(&x).unwrap();
        assert_eq!(ours.dims(), reference.dims());
        let worst = flat(&(&reference - &ours).unwrap().abs().unwrap()).into_iter().fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "{worst}");
        // Its two blocks are 360 im2col rows each: the first four taps with all channels and
        // the fifth tap's channels 0..40, then the rest. Candle's convolution with the other
        // block's weights zeroed gives one block's sum on any CPU (zeros add nothing exactly),
        // so the two, added, must be ours bit for bit.
        let mask = |keep: &dyn Fn(usize, usize) -> bool| {
            let m: Vec<f32> = (0..8 * 80 * 9).map(|i| { let (c, t) = ((i / 9) % 80, i % 9); if keep(t, c) { 1.0 } else { 0.0 } }).collect();
            (&w * Tensor::from_vec(m, (8, 80, 3, 3), &Device::Cpu).unwrap()).unwrap()
        };
        let (w0, w1) = (mask(&|t, c| t < 4 || (t == 4 && c < 40)), mask(&|t, c| t > 4 || (t == 4 && c >= 40)));
        let zero = b.zeros_like().unwrap();
        let part = |w: &Tensor| conv(w, &zero, 1, 1).forward(&x).unwrap();
        let by_blocks = (part(&w0) + part(&w1)).unwrap().broadcast_add(&b.reshape((1, 8, 1, 1)).unwrap()).unwrap();
        assert_eq!(flat(&by_blocks), flat(&ours), "the blocks, added in order");
        // Within the limit: candle-nn's convolution, bit for bit (dilated, as the bottleneck).
        let (x, w) = (tensor(&[1, 20, 8, 8], 8), tensor(&[8, 20, 3, 3], 9));
        assert_eq!(flat(&conv2d(&x, &w, &b, 2, 1, 2).unwrap()), flat(&conv(&w, &b, 2, 2).forward(&x).unwrap()));
        // Past the limit at stride 2: refused, naming the stride.
        let e = conv2d(&tensor(&[1, 80, 8, 8], 10), &w.repeat((1, 4, 1, 1)).unwrap(), &b, 1, 2, 1).err().unwrap();
        assert!(e.to_string().contains("stride 2"), "{e}");
    }
}
