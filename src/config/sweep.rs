//! `sweeps/<name>.toml`: a sweep is a control arm and the arms that each change one thing
//! from it (THE COLOSSEUM's one-factor-at-a-time design, plus an "all together" arm where a
//! spec lists one). Test-time changes (scene factors, clutter count, prompt) reuse the control's
//! trained policy; train-time changes (demonstrations, K, gating, perception, epochs) train
//! their own. Paths are relative to the spec file.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Check, load_toml, resolve};
use crate::error::{Error, Result};
use crate::types::Split;

/// The variation knobs an arm can switch on, by their `[variation.*]` names.
pub const FACTORS: [&str; 6] = ["background", "table", "lighting", "camera", "clutter", "distractor"];

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub tasks: Vec<PathBuf>,
    #[serde(default = "all_splits")]
    pub splits: Vec<Split>,
    /// Episodes per (task, arm, split).
    pub episodes: usize,
    /// First test seed (default: the policy test range's start); `sweep --seed` overrides it.
    #[serde(default)]
    pub seed: Option<u64>,
    /// The scene whose `[variation.*]` knobs the `factors` and `clutter` arms switch on.
    #[serde(default)]
    pub factors_from: Option<PathBuf>,
    /// What every arm starts from (and the control arm is).
    #[serde(default)]
    pub base: Arm,
    /// The arms; the first is the control the others are compared with.
    pub arms: Vec<Arm>,
    #[serde(skip)]
    pub source: PathBuf,
}

fn all_splits() -> Vec<Split> {
    Split::ALL.to_vec()
}

/// One arm: its name, the value it stands for on a numeric axis (K, demonstrations; for the
/// curve plots), and what it changes. Unset fields take the base's, then the defaults.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    #[serde(default)]
    pub name: String,
    pub value: Option<f64>,
    /// Variation knobs switched on from `factors_from` (test time).
    pub factors: Option<Vec<String>>,
    /// Exactly this many clutter objects from `factors_from`'s clutter knob (test time).
    pub clutter: Option<usize>,
    /// The `clutter` objects are render-only: fixed, touching nothing, seen by the camera
    /// (test time; a diagnostic, `ClutterKnob::ghost`).
    pub ghost_clutter: Option<bool>,
    /// The render-only clutter comes into view only after the first frame, so the keypoints
    /// are picked without it (test time; a diagnostic, `ClutterKnob::late`).
    pub late_clutter: Option<bool>,
    /// `canonical`, `eval` (one arm per held-out paraphrase in the task file) or `file` (one
    /// per phrase of `sweep --prompts`) (test time; learned affordance only).
    pub prompt: Option<String>,
    /// Expert demonstrations to train on (train time).
    pub demos: Option<usize>,
    /// Object keypoints K (train time).
    pub k: Option<usize>,
    /// Keypoints on each of the task's target prompts (train and test time;
    /// `PipelineConfig::k_target`).
    pub k_target: Option<usize>,
    /// Which instances of each prompt's mask the keypoints come from (train and test time;
    /// `PipelineConfig::instance`).
    pub mask_instance: Option<crate::keypoints::Instance>,
    pub gating: Option<bool>,
    /// Transformer layers over the keypoint tokens (train time; `PolicyConfig::layers`).
    pub layers: Option<usize>,
    /// `--perception` name (train and test time).
    pub perception: Option<String>,
    pub tracker: Option<String>,
    pub epochs: Option<f32>,
    /// Keypoint history steps per token (train time).
    pub history: Option<usize>,
    /// Actions predicted per step, executed as a temporal ensemble (train time).
    pub chunk: Option<usize>,
    /// DART noise (m) on the demonstrations' executed steps (train time).
    pub dart: Option<f32>,
    /// Steps each demonstration goes on after its goal (train time; `TrainConfig::demo_tail`).
    pub demo_tail: Option<usize>,
    /// Weight of the gate's concentration in the training loss (train time;
    /// `TrainConfig::gate_penalty`).
    pub gate_penalty: Option<f32>,
    /// DAgger rounds after the first fit (train time; `TrainConfig::dagger`).
    pub dagger: Option<usize>,
    /// The penalty on the delta errors, `"mse"` or `"l1"` (train time; `TrainConfig::loss`).
    pub loss: Option<crate::policy::native::DeltaLoss>,
    /// Policy episodes per DAgger round (train time; `TrainConfig::dagger_episodes`, 0: as
    /// many as demonstrations).
    pub dagger_episodes: Option<usize>,
    /// Dropout on the policy's head MLP (train time).
    pub dropout: Option<f32>,
    /// The seed of the network's initialisation, batches and noise (train time;
    /// `TrainConfig::seed`): arms that differ only in it measure training's own variance.
    pub train_seed: Option<u64>,
    /// Keypoint noise in training, pixels at 224 × 224 (train time; `TrainConfig::noise_px`).
    pub noise_px: Option<f32>,
    /// The weights' moving-average decay (train time; `TrainConfig::ema`, 0: off).
    pub ema: Option<f32>,
    /// Tokens also carry their displacement since the first frame (train time;
    /// `PolicyConfig::since_start`).
    pub since_start: Option<bool>,
    /// The head also reads the episode's step count (train time; `PolicyConfig::clock`).
    pub clock: Option<bool>,
    /// Tokens carry the tracker's confidence and visibility (train time;
    /// `PolicyConfig::confidence`).
    pub confidence: Option<bool>,
    /// Tokens also carry their keypoints' depth (train time; `PolicyConfig::depth`).
    pub depth: Option<bool>,
    /// Tokens are their keypoints in the base frame (train time; `PolicyConfig::xyz`).
    pub xyz: Option<bool>,
    /// The head's deltas in the gripper's heading frame (train time;
    /// `PolicyConfig::heading_frame`).
    pub heading_frame: Option<bool>,
    /// The gate's weight starts at zero, i.e. uniform token weights (train time;
    /// `PolicyConfig::gate_zero_init`).
    pub gate_zero_init: Option<bool>,
    /// What the head also reads of the TCP pose: `"rotation"`, or `true` for the pose (train
    /// time; `PolicyConfig::proprio`).
    pub proprio: Option<crate::policy::Proprio>,
    /// The proprioception read only while the gripper is closed (train time;
    /// `PolicyConfig::proprio_held`).
    pub proprio_held: Option<bool>,
    /// The proprioception read only while the gripper is open (train time;
    /// `PolicyConfig::proprio_open`).
    pub proprio_open: Option<bool>,
    /// Networks in the policy ensemble (train and test time; `PolicyConfig::members`).
    pub members: Option<usize>,
    /// The temporal ensemble's `k` the agent executes its chunks with (test time: the control's
    /// trained policy runs with it; `PolicyConfig::te_decay`). Out of `plan.json` when unset,
    /// so the fingerprints of sweeps run before it existed still match.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub te_decay: Option<f32>,
    /// The observability diagnostic: the expert's state points join the tokens (train and
    /// test time; `PipelineConfig::privileged`).
    pub privileged: Option<bool>,
    /// With `privileged`, only the object's pose (`"object"`) or only the other state points
    /// (`"others"`; `PipelineConfig::privileged_subset`).
    pub privileged_subset: Option<crate::keypoints::PrivilegedSubset>,
}

impl Arm {
    /// `self`'s fields where set, else `base`'s.
    pub fn over(&self, base: &Arm) -> Arm {
        Arm {
            name: self.name.clone(),
            value: self.value.or(base.value),
            factors: self.factors.clone().or_else(|| base.factors.clone()),
            clutter: self.clutter.or(base.clutter),
            ghost_clutter: self.ghost_clutter.or(base.ghost_clutter),
            late_clutter: self.late_clutter.or(base.late_clutter),
            prompt: self.prompt.clone().or_else(|| base.prompt.clone()),
            demos: self.demos.or(base.demos),
            k: self.k.or(base.k),
            k_target: self.k_target.or(base.k_target),
            mask_instance: self.mask_instance.or(base.mask_instance),
            gating: self.gating.or(base.gating),
            layers: self.layers.or(base.layers),
            perception: self.perception.clone().or_else(|| base.perception.clone()),
            tracker: self.tracker.clone().or_else(|| base.tracker.clone()),
            epochs: self.epochs.or(base.epochs),
            history: self.history.or(base.history),
            chunk: self.chunk.or(base.chunk),
            dart: self.dart.or(base.dart),
            demo_tail: self.demo_tail.or(base.demo_tail),
            gate_penalty: self.gate_penalty.or(base.gate_penalty),
            loss: self.loss.or(base.loss),
            dagger: self.dagger.or(base.dagger),
            dagger_episodes: self.dagger_episodes.or(base.dagger_episodes),
            dropout: self.dropout.or(base.dropout),
            train_seed: self.train_seed.or(base.train_seed),
            noise_px: self.noise_px.or(base.noise_px),
            ema: self.ema.or(base.ema),
            since_start: self.since_start.or(base.since_start),
            clock: self.clock.or(base.clock),
            confidence: self.confidence.or(base.confidence),
            depth: self.depth.or(base.depth),
            xyz: self.xyz.or(base.xyz),
            heading_frame: self.heading_frame.or(base.heading_frame),
            gate_zero_init: self.gate_zero_init.or(base.gate_zero_init),
            proprio: self.proprio.or(base.proprio),
            proprio_held: self.proprio_held.or(base.proprio_held),
            proprio_open: self.proprio_open.or(base.proprio_open),
            members: self.members.or(base.members),
            te_decay: self.te_decay.or(base.te_decay),
            privileged: self.privileged.or(base.privileged),
            privileged_subset: self.privileged_subset.or(base.privileged_subset),
        }
    }

    pub fn prompt_mode(&self) -> &str {
        self.prompt.as_deref().unwrap_or("canonical")
    }
}

impl SweepSpec {
    pub fn load(path: &Path) -> Result<SweepSpec> {
        let mut s: SweepSpec = load_toml(path)?;
        s.source = path.to_path_buf();
        s.tasks = s.tasks.iter().map(|t| resolve(path, t)).collect();
        s.factors_from = s.factors_from.as_ref().map(|f| resolve(path, f));
        s.validate()?;
        Ok(s)
    }

    /// Every arm with the base under it.
    pub fn resolved_arms(&self) -> Vec<Arm> {
        self.arms.iter().map(|a| a.over(&self.base)).collect()
    }

    fn validate(&self) -> Result<()> {
        let p = &self.source;
        let c = Check { path: p };
        if self.name.trim().is_empty() || self.name.contains(['/', '\\']) {
            return Err(Error::invalid(p, "name", "must be a non-empty file-name-safe word"));
        }
        if self.tasks.is_empty() {
            return Err(Error::invalid(p, "tasks", "must list at least one task file"));
        }
        for (i, t) in self.tasks.iter().enumerate() {
            if !t.is_file() {
                return Err(Error::invalid(p, format!("tasks[{i}]"), format!("{} is not a file", t.display())));
            }
        }
        if self.splits.is_empty() {
            return Err(Error::invalid(p, "splits", "must name at least one split"));
        }
        if self.episodes == 0 || self.episodes > 10_000 {
            return Err(Error::invalid(p, "episodes", format!("must be in 1..=10000, got {}", self.episodes)));
        }
        if let Some(f) = &self.factors_from
            && !f.is_file()
        {
            return Err(Error::invalid(p, "factors_from", format!("{} is not a file", f.display())));
        }
        if self.arms.is_empty() {
            return Err(Error::invalid(p, "arms", "needs at least the control arm"));
        }
        if !self.base.name.is_empty() {
            return Err(Error::invalid(p, "base.name", "the base has no name (the first arm is the control)"));
        }
        for (i, raw) in self.arms.iter().enumerate() {
            let field = |f: &str| format!("arms[{i}].{f}");
            let name = raw.name.trim();
            if name.is_empty() || name.contains(['\n', ',', '/']) {
                return Err(Error::invalid(p, field("name"), "must be a non-empty name without ',', '/' or newlines"));
            }
            if self.arms[..i].iter().any(|o| o.name.trim() == name) {
                return Err(Error::invalid(p, field("name"), format!("'{name}' names two arms")));
            }
            let a = raw.over(&self.base);
            for f in a.factors.iter().flatten() {
                if !FACTORS.contains(&f.as_str()) {
                    return Err(Error::invalid(p, field("factors"), format!("unknown factor '{f}' (expected one of {})", FACTORS.join(", "))));
                }
            }
            if (a.factors.as_ref().is_some_and(|f| !f.is_empty()) || a.clutter.is_some()) && self.factors_from.is_none() {
                return Err(Error::invalid(p, field("factors"), "switching on scene factors or clutter needs `factors_from` (a scene with [variation.*] knobs)"));
            }
            if let Some(n) = a.clutter {
                c.range(&field("clutter"), n as f64, 0.0, 30.0)?;
                if a.factors.iter().flatten().any(|f| f == "clutter") {
                    return Err(Error::invalid(p, field("clutter"), "sets the clutter count and also switches on the `clutter` factor; use one"));
                }
            }
            if a.ghost_clutter == Some(true) && a.clutter.is_none_or(|n| n == 0) {
                return Err(Error::invalid(p, field("ghost_clutter"), "makes the arm's clutter render-only and the arm has none: set `clutter = N` (N > 0)"));
            }
            if a.late_clutter == Some(true) && a.ghost_clutter != Some(true) {
                return Err(Error::invalid(p, field("late_clutter"), "hides clutter from the first frame only when it is render-only: set `ghost_clutter = true`"));
            }
            let mode = a.prompt_mode();
            if !["canonical", "eval", "file"].contains(&mode) {
                return Err(Error::invalid(p, field("prompt"), format!("'{mode}' is not canonical, eval or file")));
            }
            if mode != "canonical" && a.perception.as_deref().unwrap_or("oracle") == "oracle" {
                return Err(Error::invalid(p, field("prompt"), "a paraphrase needs a learned affordance stage (`perception = \"learned\"`): the oracle cannot read a phrase"));
            }
            if let Some(d) = a.demos {
                c.range(&field("demos"), d as f64, 2.0, 10_000.0)?;
            }
            if let Some(k) = a.k {
                c.range(&field("k"), k as f64, 1.0, 64.0)?;
            }
            if let Some(l) = a.layers {
                c.range(&field("layers"), l as f64, 1.0, 8.0)?;
            }
            if let Some(k) = a.k_target {
                c.range(&field("k_target"), k as f64, 0.0, 32.0)?;
            }
            if let Some(e) = a.epochs {
                c.positive(&field("epochs"), e as f64)?;
            }
            if let Some(h) = a.history {
                c.range(&field("history"), h as f64, 1.0, 64.0)?;
            }
            if let Some(ch) = a.chunk {
                c.range(&field("chunk"), ch as f64, 1.0, 200.0)?;
            }
            if let Some(n) = a.dart {
                c.range(&field("dart"), n as f64, 0.0, 0.05)?;
            }
            if let Some(n) = a.demo_tail {
                c.range(&field("demo_tail"), n as f64, 0.0, 1000.0)?;
            }
            if let Some(w) = a.gate_penalty {
                c.range(&field("gate_penalty"), w as f64, 0.0, 100.0)?;
            }
            if let Some(r) = a.dagger {
                c.range(&field("dagger"), r as f64, 0.0, 9.0)?;
            }
            if let Some(n) = a.dagger_episodes {
                c.range(&field("dagger_episodes"), n as f64, 0.0, 10_000.0)?;
            }
            if let Some(p) = a.dropout {
                c.range(&field("dropout"), p as f64, 0.0, 0.9)?;
            }
            if let Some(d) = a.ema {
                c.range(&field("ema"), d as f64, 0.0, 0.99999)?;
            }
            if let Some(n) = a.noise_px {
                c.range(&field("noise_px"), n as f64, 0.0, 20.0)?;
            }
            if let Some(v) = a.value {
                c.finite(&field("value"), &[v])?;
            }
        }
        if self.arms[0].over(&self.base).prompt_mode() != "canonical" {
            return Err(Error::invalid(p, "arms[0].prompt", "the control arm runs the canonical prompts"));
        }
        Ok(())
    }
}

/// `--prompts file.toml`: affordance label → phrases, e.g. `hold = ["take it by the handle"]`.
pub fn load_prompt_file(path: &Path) -> Result<Vec<(String, Vec<String>)>> {
    let table: std::collections::BTreeMap<String, Vec<String>> = load_toml(path)?;
    for (label, phrases) in &table {
        if phrases.is_empty() || phrases.iter().any(|p| p.trim().is_empty()) {
            return Err(Error::invalid(path, label, "needs a list of non-empty phrases"));
        }
    }
    Ok(table.into_iter().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(body: &str) -> Result<SweepSpec> {
        let scratch = crate::testing::scratch();
        let dir = scratch.path().to_path_buf();
        let p = dir.join("s.toml");
        let task = std::fs::canonicalize("tasks/lift.toml").unwrap();
        std::fs::write(&p, format!("name = \"t\"\ntasks = [\"{}\"]\nepisodes = 2\n{body}", task.display())).unwrap();
        SweepSpec::load(&p)
    }

    #[test]
    fn arms_take_the_base_and_bad_fields_are_named() {
        let s = spec("[base]\nk = 10\ndemos = 20\n[[arms]]\nname = \"control\"\n[[arms]]\nname = \"k5\"\nk = 5\nvalue = 5\n").unwrap();
        let arms = s.resolved_arms();
        assert_eq!((arms[0].k, arms[0].demos, arms[1].k, arms[1].demos), (Some(10), Some(20), Some(5), Some(20)));
        assert_eq!(s.splits, Split::ALL.to_vec());
        let err = |body: &str| spec(body).unwrap_err().to_string();
        assert!(err("[[arms]]\nname = \"a\"\n[[arms]]\nname = \"a\"\n").contains("arms[1].name: 'a' names two arms"));
        assert!(err("[[arms]]\nname = \"a\"\nfactors = [\"fog\"]\n").contains("arms[0].factors: unknown factor 'fog'"));
        assert!(err("[[arms]]\nname = \"a\"\nfactors = [\"camera\"]\n").contains("needs `factors_from`"));
        assert!(err("[[arms]]\nname = \"a\"\n[[arms]]\nname = \"p\"\nprompt = \"eval\"\n").contains("arms[1].prompt: a paraphrase needs a learned affordance"));
        assert!(err("[[arms]]\nname = \"a\"\nk = 0\n").contains("arms[0].k"));
        assert!(err("[[arms]]\nname = \"a\"\n[[arms]]\nname = \"c\"\nchunk = 0\n").contains("arms[1].chunk"));
        assert!(err("[[arms]]\nname = \"a\"\ndart = -0.001\n").contains("arms[0].dart"));
        assert!(err("[[arms]]\nname = \"a\"\ngate_penalty = -1\n").contains("arms[0].gate_penalty"));
        assert!(err("[[arms]]\nname = \"a\"\ndemo_tail = 5000\n").contains("arms[0].demo_tail"));
        assert!(err("[[arms]]\nname = \"a\"\ndagger = 10\n").contains("arms[0].dagger"));
        assert!(err("[[arms]]\nname = \"a\"\nk_target = 40\n").contains("arms[0].k_target"));
        assert!(err("[[arms]]\nname = \"a\"\nlayers = 0\n").contains("arms[0].layers"));
        assert!(err("[[arms]]\nname = \"a\"\nhistory = 100\n").contains("arms[0].history"));
        assert!(err("[[arms]]\nname = \"a\"\nghost_clutter = true\n").contains("arms[0].ghost_clutter"));
        assert!(err("[[arms]]\nname = \"a\"\nlate_clutter = true\n").contains("arms[0].late_clutter"));
        assert!(err("[[arms]]\nname = \"a\"\nfoo = 1\n").contains("unknown field `foo`"));
        assert!(err("arms = []\n").contains("arms: needs at least the control arm"));
    }
}
