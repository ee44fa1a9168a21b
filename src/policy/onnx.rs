//! The policy on onnxruntime (`--policy-runtime onnx`): the graph `scripts/export_onnx.py`
//! writes from a checkpoint, checked at load against the checkpoint's architecture (tokens
//! `[B, N, F]` + global `[B, 1]` → delta `[B, 6 · chunk]`, grip `[B, chunk]`, gate `[B, N]`).

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::onnx::Spec;
use crate::policy::PolicyConfig;

pub struct OnnxPolicy {
    session: ort::session::Session,
    path: PathBuf,
    tokens: usize,
    features: usize,
    global: usize,
}

/// What one forward pass gives: normalised delta, gripper logit, gate weights (per batch row).
pub struct Outputs {
    pub delta: Vec<f32>,
    pub grip: Vec<f32>,
    pub gate: Vec<f32>,
}

impl OnnxPolicy {
    pub fn load(path: &Path, config: &PolicyConfig) -> Result<OnnxPolicy> {
        let (n, f) = (config.tokens(), config.token_dim());
        let inputs = [Spec::new("tokens", &[-1, n as i64, f as i64]), Spec::new("global", &[-1, config.global_dim() as i64])];
        let ch = config.chunk() as i64;
        let outputs = [Spec::new("delta", &[-1, 6 * ch]), Spec::new("grip", &[-1, ch]), Spec::new("gate", &[-1, n as i64])];
        let session = crate::onnx::session(path, &inputs, &outputs)?;
        Ok(OnnxPolicy { session, path: path.to_path_buf(), tokens: n, features: f, global: config.global_dim() })
    }

    pub fn forward(&mut self, tokens: &[f32], global: &[f32], batch: usize) -> Result<Outputs> {
        let (n, f) = (self.tokens, self.features);
        if tokens.len() != batch * n * f || global.len() != batch * self.global {
            return Err(Error::Runtime(format!("{}: policy input of {} token values and {} global for batch {batch} of {n} tokens × {f}", self.path.display(), tokens.len(), global.len())));
        }
        let b = batch as i64;
        let inputs = vec![("tokens", vec![b, n as i64, f as i64], tokens.to_vec()), ("global", vec![b, self.global as i64], global.to_vec())];
        let mut out = crate::onnx::run(&mut self.session, &self.path, inputs, &["delta", "grip", "gate"])?.into_iter();
        let mut next = || out.next().unwrap_or_default();
        Ok(Outputs { delta: next(), grip: next(), gate: next() })
    }
}
