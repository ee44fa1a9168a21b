//! A policy checkpoint: `<stem>.safetensors` (weights) and `<stem>.json` (everything needed to
//! run it again: architecture, normalisation, the task's reference anchors and descriptors,
//! the perception backend, how it was trained, and the git commit).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, read_text};
use crate::keypoints::{PerceptionSpec, Reference};
use crate::nn::Params;
use crate::policy::features::Normalizer;
use crate::policy::train::{TrainConfig, TrainSummary};
use crate::policy::{KeypointPolicy, PolicyConfig};

pub const FORMAT: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub format: u32,
    /// Which agent runs this checkpoint (`policy::AGENTS`); files from before the field are
    /// keypoint policies.
    #[serde(default = "keypoint_agent")]
    pub agent: String,
    pub task: String,
    pub policy: PolicyConfig,
    pub normalizer: Normalizer,
    pub reference: Reference,
    pub perception: PerceptionSpec,
    pub train: TrainConfig,
    pub summary: TrainSummary,
    pub git_commit: String,
}

fn keypoint_agent() -> String {
    "keypoint".into()
}

pub struct Checkpoint {
    pub meta: CheckpointMeta,
    pub policy: KeypointPolicy,
}

/// The commit the binary runs from, if it runs inside a git checkout.
pub fn git_commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

fn paths(path: &Path) -> (PathBuf, PathBuf) {
    (path.with_extension("safetensors"), path.with_extension("json"))
}

impl Checkpoint {
    /// Writes `<path>.safetensors` and `<path>.json` (any extension of `path` is replaced).
    pub fn save(&self, path: &Path) -> Result<()> {
        let (st, js) = paths(path);
        self.policy.params.save(&st)?;
        let text = serde_json::to_string_pretty(&self.meta).map_err(|e| Error::Runtime(e.to_string()))?;
        std::fs::write(&js, text + "\n").map_err(|e| Error::io(&js, e))
    }

    /// Loads and cross-checks a checkpoint: the JSON's format, the reference's keypoint count
    /// against the architecture's K, the normaliser's sizes, then every weight tensor.
    pub fn load(path: &Path) -> Result<Self> {
        let (st, js) = paths(path);
        let meta: CheckpointMeta = serde_json::from_str(&read_text(&js)?).map_err(|e| Error::Parse { path: js.clone(), message: e.to_string() })?;
        if meta.format != FORMAT {
            return Err(Error::invalid(&js, "format", format!("version {} is not supported (expected {FORMAT})", meta.format)));
        }
        let c = &meta.policy;
        if c.heads == 0 || c.d_model % c.heads != 0 || c.layers > 8 || c.tokens() == 0 {
            return Err(Error::invalid(&js, "policy", format!("d_model {} must be a positive multiple of heads {}", c.d_model, c.heads)));
        }
        // The observability diagnostic's privileged state points are object tokens after the
        // anchors; otherwise the object tokens are the anchors.
        let anchors = meta.reference.anchors.len();
        let privileged = meta.perception.config.privileged;
        if (privileged && anchors >= c.k_object) || (!privileged && anchors != c.k_object) {
            let want = if privileged { "more than" } else { "as many as" };
            return Err(Error::invalid(&js, "policy.k_object", format!("is {}, but the reference holds {anchors} anchors (it needs {want} them)", c.k_object)));
        }
        let pc = &meta.perception.config;
        if pc.anchors(meta.reference.targets.len()) != anchors {
            let targets = meta.reference.targets.len();
            return Err(Error::invalid(&js, "perception.config.k_object", format!("is {} (and {} on each of {targets} target prompts), the reference holds {anchors} anchors", pc.k_object, pc.k_target)));
        }
        let f = c.token_dim();
        if meta.normalizer.feature_mean.len() != f || meta.normalizer.feature_std.len() != f {
            return Err(Error::invalid(&js, "normalizer.feature_mean", format!("has {} entries, the tokens have {f} features", meta.normalizer.feature_mean.len())));
        }
        if !PolicyConfig::MEMBERS.contains(&c.members) {
            return Err(Error::invalid(&js, "policy.members", format!("is {}, an ensemble holds {} to {} networks", c.members, PolicyConfig::MEMBERS.start(), PolicyConfig::MEMBERS.end())));
        }
        if let Some(why) = c.te_decay_problem() {
            return Err(Error::invalid(&js, "policy.te_decay", why));
        }
        if let Some((field, why)) = c.proprio_problem() {
            return Err(Error::invalid(&js, field, why));
        }
        let g = c.global_dim() - 1;
        if meta.normalizer.proprio_mean.len() != g || meta.normalizer.proprio_std.len() != g {
            return Err(Error::invalid(&js, "normalizer.proprio_mean", format!("has {} entries, the head reads {g} inputs after the gripper (proprioception, then the clock)", meta.normalizer.proprio_mean.len())));
        }
        let params = Params::load(&st, &c.all_shapes())?;
        Ok(Checkpoint { policy: KeypointPolicy { config: c.clone(), params }, meta })
    }
}
