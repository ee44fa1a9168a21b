//! ONNX perception backends (`--perception onnx`, `onnx-affordance`, `onnx-features`): any
//! model that meets the stage's contract runs in the pipeline, ours (exported by
//! `scripts/export_onnx.py --perception models`) or a researcher's own.
//!
//! - affordance: `rgb` `[1, 3, H, W]` float32 in [0, 1] and `text` `[1, 384]` (the prompt's
//!   MiniLM embedding, unit norm, of the template sentence) → `heatmap` `[1, 1, H', W']` in
//!   [0, 1];
//! - features: `rgb` `[1, 3, H, W]` → `features` `[1, C, H', W']`, any C and stride.
//!
//! Spatial sizes are free (the pipeline feeds the task's region, cropped to a multiple of 8
//! pixels); outputs smaller than the input are upsampled bilinearly by the pipeline, larger
//! ones refused. Each prompt runs as its own batch of one.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use crate::error::{Error, Result};
use crate::keypoints::learned::{TEXT_DIM, on_region};
use crate::keypoints::text::{PromptEmbeddings, TextEncoder};
use crate::keypoints::{Affordance, DenseFeatures, FeatureMap, Heatmap, Roi};
use crate::onnx::Spec;
use crate::types::Observation;

/// Where `--perception onnx` reads the affordance model.
pub const AFFORDANCE_ONNX: &str = "models/affordance.onnx";
/// Where `--perception onnx` reads the features model.
pub const FEATURES_ONNX: &str = "models/descriptors.onnx";

fn rgb_input(w: u32, h: u32, rgb: &[u8]) -> (Vec<i64>, Vec<f32>) {
    let n = (w * h) as usize;
    let mut x = vec![0.0f32; 3 * n];
    for (i, px) in rgb.chunks_exact(3).enumerate().take(n) {
        for c in 0..3 {
            x[c * n + i] = px[c] as f32 / 255.0;
        }
    }
    (vec![1, 3, h as i64, w as i64], x)
}

/// A `[C, h', w']` map brought to `[C, h, w]` (bilinear, half-pixel centres); the same size is
/// passed through untouched.
fn to_size(path: &Path, data: Vec<f32>, c: usize, (oh, ow): (usize, usize), (h, w): (usize, usize)) -> Result<Vec<f32>> {
    if (oh, ow) == (h, w) {
        return Ok(data);
    }
    if oh > h || ow > w || oh == 0 || ow == 0 {
        return Err(Error::Runtime(format!("{}: output of {ow}x{oh} for an input of {w}x{h} (it must not be larger)", path.display())));
    }
    let t = Tensor::from_vec(data, (1, c, oh, ow), &Device::Cpu).and_then(|t| t.upsample_bilinear2d(h, w, false)).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1::<f32>());
    t.map_err(|e| Error::Runtime(format!("{}: upsampling the output: {e}", path.display())))
}

/// The output `name`'s data (its spatial size follows from the element count, `spatial`).
fn run(session: &mut ort::session::Session, path: &Path, inputs: Vec<(&'static str, Vec<i64>, Vec<f32>)>, name: &str) -> Result<Vec<f32>> {
    Ok(crate::onnx::run(session, path, inputs, &[name])?.remove(0))
}

pub struct OnnxAffordance {
    session: ort::session::Session,
    path: PathBuf,
    text: PromptEmbeddings,
}

impl OnnxAffordance {
    pub fn load(path: &Path, text: TextEncoder) -> Result<Self> {
        let session = crate::onnx::session(path, &[Spec::new("rgb", &[1, 3, -1, -1]), Spec::new("text", &[1, TEXT_DIM as i64])], &[Spec::new("heatmap", &[1, 1, -1, -1])])?;
        // An export of our net lies beside its record (models/affordance.{onnx,json}), whose
        // phrases ground the prompts as for the native net; a foreign model has none.
        let text = PromptEmbeddings::new(text).with_vocabulary(crate::keypoints::grounding::Vocabulary::beside(path)?);
        Ok(OnnxAffordance { session, path: path.to_path_buf(), text })
    }

    /// The heatmap of one crop and one embedding, at the crop's size.
    fn heatmap(&mut self, w: u32, h: u32, rgb: &[u8], text: &[f32]) -> Result<Vec<f32>> {
        let (shape, x) = rgb_input(w, h, rgb);
        let data = run(&mut self.session, &self.path, vec![("rgb", shape, x), ("text", vec![1, TEXT_DIM as i64], text.to_vec())], "heatmap")?;
        if let Some(v) = data.iter().find(|v| !(0.0..=1.0).contains(*v)) {
            return Err(Error::invalid(&self.path, "output 'heatmap'", format!("holds {v}, outside [0, 1] (a logit map? end the graph with a Sigmoid)")));
        }
        let (oh, ow) = spatial(&self.path, data.len(), 1, w as usize, h as usize)?;
        to_size(&self.path, data, 1, (oh, ow), (h as usize, w as usize))
    }
}

/// The output's spatial size from its element count: the input's, or that divided by an
/// integer stride.
fn spatial(path: &Path, len: usize, c: usize, w: usize, h: usize) -> Result<(usize, usize)> {
    for s in 1..=32 {
        let (ow, oh) = (w.div_ceil(s), h.div_ceil(s));
        if c * ow * oh == len {
            return Ok((oh, ow));
        }
    }
    Err(Error::Runtime(format!("{}: an output of {len} values fits no stride of a {w}x{h} input with {c} channels", path.display())))
}

impl Affordance for OnnxAffordance {
    fn predict(&mut self, obs: &Observation, prompt: &str, roi: Roi) -> Result<Heatmap> {
        Ok(self.predict_all(obs, &[prompt.to_string()], roi)?.remove(0))
    }

    fn predict_all(&mut self, obs: &Observation, prompts: &[String], roi: Roi) -> Result<Vec<Heatmap>> {
        let texts = prompts.iter().map(|p| self.text.get(p)).collect::<Result<Vec<_>>>()?;
        let f = &obs.frame;
        let n = (f.width * f.height) as usize;
        let k = texts.len();
        let maps = on_region(f.width, f.height, &f.rgb, roi, k, 0.0, |w, h, rgb| {
            let per: Vec<Vec<f32>> = texts.iter().map(|t| self.heatmap(w, h, rgb, t)).collect::<Result<_>>()?;
            let m = (w * h) as usize;
            Ok((0..m).flat_map(|i| per.iter().map(move |p| p[i])).collect())
        })?;
        (0..k).map(|j| Heatmap::new(f.width, f.height, (0..n).map(|i| maps[i * k + j]).collect())).collect()
    }

    fn name(&self) -> &'static str {
        "onnx"
    }

    fn labels(&self) -> Option<Vec<String>> {
        self.text.labels()
    }
}

pub struct OnnxFeatures {
    session: ort::session::Session,
    path: PathBuf,
    channels: usize,
}

impl OnnxFeatures {
    pub fn load(path: &Path) -> Result<Self> {
        let session = crate::onnx::session(path, &[Spec::new("rgb", &[1, 3, -1, -1])], &[Spec::new("features", &[1, -1, -1, -1])])?;
        let channels = session.outputs().iter().find(|o| o.name() == "features").and_then(|o| o.dtype().tensor_shape().and_then(|s| s.get(1).copied())).unwrap_or(-1);
        if !(1..=4096).contains(&channels) {
            return Err(Error::invalid(path, "output 'features'", format!("needs a fixed channel count (dimension 1), got {channels}")));
        }
        Ok(OnnxFeatures { session, path: path.to_path_buf(), channels: channels as usize })
    }

    pub fn channels(&self) -> usize {
        self.channels
    }

    /// `[H, W, C]` descriptors of a crop at its size.
    fn descriptors(&mut self, w: u32, h: u32, rgb: &[u8]) -> Result<Vec<f32>> {
        let (shape, x) = rgb_input(w, h, rgb);
        let c = self.channels;
        let data = run(&mut self.session, &self.path, vec![("rgb", shape, x)], "features")?;
        let (oh, ow) = spatial(&self.path, data.len(), c, w as usize, h as usize)?;
        let chw = to_size(&self.path, data, c, (oh, ow), (h as usize, w as usize))?;
        let (m, chw) = ((w * h) as usize, &chw);
        Ok((0..m).flat_map(|i| (0..c).map(move |j| chw[j * m + i])).collect())
    }
}

impl DenseFeatures for OnnxFeatures {
    fn compute(&mut self, obs: &Observation, roi: Roi) -> Result<FeatureMap> {
        let f = &obs.frame;
        let c = self.channels;
        let data = on_region(f.width, f.height, &f.rgb, roi, c, 0.0, |w, h, rgb| self.descriptors(w, h, rgb))?;
        FeatureMap::new(f.width, f.height, c, data)
    }

    fn name(&self) -> &'static str {
        "onnx"
    }
}
