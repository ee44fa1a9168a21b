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
    let y = x.reshape((rows, *last))?.matmul(&w.t()?)?.broadcast_add(b)?;
    let mut out = lead.to_vec();
    out.push(w.dim(0)?);
    y.reshape(out)
}

/// Cosine decay from `lr` at step 0 to `lr · floor` at the last step.
pub fn cosine_lr(lr: f64, step: usize, steps: usize, floor: f64) -> f64 {
    lr * (floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * step as f64 / steps.max(1) as f64).cos()))
}
