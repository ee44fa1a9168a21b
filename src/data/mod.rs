//! Demonstration episodes on disk: one safetensors file of per-step arrays plus a JSON file of
//! metadata per episode. Frames are not stored: the simulator is deterministic, so an
//! episode's frames are re-rendered from its seed.
//!
//! Arrays (T = steps): `action` [T, 7] (ee_delta then gripper), `q` [T, dof], `tcp` [T, 7]
//! (position, quaternion x y z w), `gripper` [T], `opening` [T], `objects` [T, N, 7],
//! `subgoals` [T, S] (u8, latched).

pub mod trajectories;

use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::task::StepRecord;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    pub format: u32,
    pub task: String,
    pub task_file: String,
    pub split: Split,
    pub instance: String,
    pub seed: u64,
    pub steps: usize,
    pub control_hz: f64,
    pub success: bool,
    pub subgoal_names: Vec<String>,
    pub first_step: Vec<Option<usize>>,
    pub object_names: Vec<String>,
}

pub const FORMAT: u32 = 1;

fn f32_bytes(v: impl IntoIterator<Item = f64>) -> Vec<u8> {
    v.into_iter().flat_map(|x| (x as f32).to_le_bytes()).collect()
}

/// Writes `<dir>/episode_<seed>.safetensors` (the steps) and `.json` (`meta`); returns the
/// safetensors path.
pub fn write_episode(dir: &Path, steps: &[StepRecord], meta: &EpisodeMeta) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let t = steps.len();
    if t == 0 {
        return Err(Error::Runtime(format!("episode seed {} has no recorded steps", meta.seed)));
    }
    let dof = steps[0].q.len();
    let n_obj = steps[0].objects.len();
    let n_sub = meta.subgoal_names.len();
    let action = f32_bytes(steps.iter().flat_map(|s| s.action.ee_delta.iter().map(|&x| x as f64).chain([s.action.gripper as f64])));
    let q = f32_bytes(steps.iter().flat_map(|s| s.q.iter().copied()));
    let tcp = f32_bytes(steps.iter().flat_map(|s| s.tcp));
    let gripper = f32_bytes(steps.iter().map(|s| s.gripper));
    let opening = f32_bytes(steps.iter().map(|s| s.opening));
    let objects = f32_bytes(steps.iter().flat_map(|s| s.objects.iter().flatten().copied()));
    let subgoals: Vec<u8> = steps.iter().flat_map(|s| s.subgoals.iter().map(|&b| b as u8)).collect();
    fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> Result<TensorView<'_>> {
        TensorView::new(dtype, shape, data).map_err(|e| Error::Runtime(format!("safetensors: {e}")))
    }
    let tensors = vec![
        ("action", view(Dtype::F32, vec![t, 7], &action)?),
        ("gripper", view(Dtype::F32, vec![t], &gripper)?),
        ("objects", view(Dtype::F32, vec![t, n_obj, 7], &objects)?),
        ("opening", view(Dtype::F32, vec![t], &opening)?),
        ("q", view(Dtype::F32, vec![t, dof], &q)?),
        ("subgoals", view(Dtype::U8, vec![t, n_sub], &subgoals)?),
        ("tcp", view(Dtype::F32, vec![t, 7], &tcp)?),
    ];
    let bytes = safetensors::serialize(tensors, None).map_err(|e| Error::Runtime(format!("safetensors: {e}")))?;
    let stem = dir.join(format!("episode_{:06}", meta.seed));
    let st = stem.with_extension("safetensors");
    std::fs::write(&st, bytes).map_err(|e| Error::io(&st, e))?;
    let js = stem.with_extension("json");
    let text = serde_json::to_string_pretty(meta).map_err(|e| Error::Runtime(e.to_string()))?;
    std::fs::write(&js, text + "\n").map_err(|e| Error::io(&js, e))?;
    Ok(st)
}

/// A loaded episode: metadata and the arrays as f32 (subgoals as 0/1).
#[derive(Debug, Clone)]
pub struct Episode {
    pub meta: EpisodeMeta,
    pub arrays: std::collections::BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

/// Reads an episode written by `write_episode`; a corrupt or truncated file is an error
/// naming it and the array.
pub fn read_episode(safetensors_path: &Path) -> Result<Episode> {
    let js = safetensors_path.with_extension("json");
    let meta: EpisodeMeta = serde_json::from_str(&crate::error::read_text(&js)?).map_err(|e| Error::Parse { path: js.clone(), message: e.to_string() })?;
    if meta.format != FORMAT {
        return Err(Error::invalid(&js, "format", format!("version {} is not supported (expected {FORMAT})", meta.format)));
    }
    let bytes = std::fs::read(safetensors_path).map_err(|e| Error::io(safetensors_path, e))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| Error::Parse { path: safetensors_path.to_path_buf(), message: format!("not a valid safetensors file: {e}") })?;
    let mut arrays = std::collections::BTreeMap::new();
    for name in ["action", "gripper", "objects", "opening", "q", "subgoals", "tcp"] {
        let t = st.tensor(name).map_err(|e| Error::invalid(safetensors_path, name, format!("missing array: {e}")))?;
        let data: Vec<f32> = match t.dtype() {
            Dtype::F32 => t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            Dtype::U8 => t.data().iter().map(|&b| b as f32).collect(),
            other => return Err(Error::invalid(safetensors_path, name, format!("unexpected dtype {other:?}"))),
        };
        if t.shape().first() != Some(&meta.steps) {
            return Err(Error::invalid(safetensors_path, name, format!("has {:?} rows, metadata says {} steps", t.shape().first(), meta.steps)));
        }
        arrays.insert(name.to_string(), (t.shape().to_vec(), data));
    }
    Ok(Episode { meta, arrays })
}
