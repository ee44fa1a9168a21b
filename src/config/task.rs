//! `tasks/<name>.toml`: prompts, object instances per split, initial-pose ranges, horizon,
//! rubric thresholds and expert settings.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Check, load_toml, resolve};
use crate::error::{Error, Result};

pub use crate::types::{Novelty, Split};
use crate::types::normalize_prompt;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prompts {
    /// The task's affordance prompts (one per functional region; sweep and stir have two).
    pub canonical: Vec<String>,
    /// Paraphrases used in training.
    pub train: Vec<String>,
    /// Held-out paraphrases for the prompt-robustness sweep (disjoint from `train`).
    pub eval: Vec<String>,
    /// Target prompts: what the tool acts on (cut's food, pour's bowl, the goal zones), whose
    /// keypoints join the object tokens when the pipeline asks for them
    /// (`PipelineConfig::k_target`), an extension of the paper's per-task prompts. Each names a
    /// part label that no canonical prompt or paraphrase of the task uses. Left out of the
    /// file when empty.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub targets: Vec<String>,
}

impl Prompts {
    /// The affordance a paraphrase stands for in this task, normalised: the canonical prompt it
    /// is, else the task's last canonical prompt (its object's own; `hold` comes first where a
    /// task has two). The perception training set and the prompt study label by this one rule.
    pub fn label_of(&self, p: &str) -> String {
        let n = normalize_prompt(p);
        self.canonical.iter().map(|c| normalize_prompt(c)).find(|c| *c == n).or_else(|| self.canonical.last().map(|c| normalize_prompt(c))).unwrap_or(n)
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Instance {
    pub family: String,
    pub seed: u64,
    /// Novel instances only: what they are new to (`"policy"` or `"never_seen"`, required
    /// there; `task::hygiene` checks the claim against every training set).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub novelty: Option<Novelty>,
}

impl Instance {
    /// The same object (family and shape seed), whatever the labels.
    pub fn same(&self, other: &Instance) -> bool {
        self.family == other.family && self.seed == other.seed
    }

    pub fn name(&self) -> String {
        format!("{}#{}", self.family, self.seed)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    pub seen: Vec<Instance>,
    pub unseen: Vec<Instance>,
    pub novel: Vec<Instance>,
}

impl Splits {
    pub fn get(&self, split: Split) -> &[Instance] {
        match split {
            Split::Seen => &self.seen,
            Split::Unseen => &self.unseen,
            Split::Novel => &self.novel,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitRanges {
    /// The main object's position is drawn uniformly from this box on the table (m).
    pub xy_min: [f64; 2],
    pub xy_max: [f64; 2],
    /// Heading offset range (rad) around the task's nominal heading.
    pub yaw: [f64; 2],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpertConfig {
    /// Fraction of the robot's TCP speed limit, drawn per episode from this range.
    pub speed: [f64; 2],
    /// Std-dev of Gaussian noise added to each translation command (m).
    pub noise: f64,
    /// Approach height above grasp/contact points, drawn per episode (m).
    pub approach_height: [f64; 2],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    pub name: String,
    pub description: String,
    /// Scene file, relative to this file.
    pub scene: PathBuf,
    /// Episode length in control steps.
    pub horizon: usize,
    pub prompts: Prompts,
    pub objects: Splits,
    /// Auxiliary objects every episode has (e.g. the goal zone), by family and seed.
    #[serde(default)]
    pub props: BTreeMap<String, Instance>,
    pub init: InitRanges,
    /// Sub-goal thresholds; the task module names the keys it needs.
    pub rubric: BTreeMap<String, f64>,
    /// Task geometry (e.g. where the goal zone goes); keys named by the task module.
    #[serde(default)]
    pub params: BTreeMap<String, f64>,
    pub expert: ExpertConfig,
    /// The policy inputs this task's method configuration sets (a documented extension of the
    /// paper's per-task prompts, each chosen on validation seeds); absent, the defaults.
    #[serde(default)]
    pub policy: TaskPolicy,
    #[serde(skip)]
    pub source: PathBuf,
}

/// A task's `[policy]` table: the proprioception its policy reads (`PolicyConfig::proprio`
/// and `proprio_held`), the keypoints on its target prompts with their tracker, and the
/// networks its policy ensemble averages (`PolicyConfig::members`). A `train --proprio` or a
/// sweep arm's (or base's) `proprio` replaces both proprioception fields, an explicit
/// `--tracker` or `--k-target` both target fields, and `--members` (an arm's `members`)
/// the ensemble's size, so an explicit choice is never mixed with the task's.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskPolicy {
    #[serde(default)]
    pub proprio: Option<crate::policy::Proprio>,
    #[serde(default)]
    pub proprio_held: Option<bool>,
    /// The proprioception read only while the gripper is open (`PolicyConfig::proprio_open`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub proprio_open: Option<bool>,
    /// Keypoints on each target prompt (`PipelineConfig::k_target`). They are applied only
    /// where the perception's affordance stage lights target prompts (the oracle); the learned
    /// net has no target labels, so its policies keep the paper's prompts and `lk`.
    #[serde(default)]
    pub k_target: Option<usize>,
    /// The point tracker (a `--tracker` name) of the policies that take `k_target`.
    #[serde(default)]
    pub tracker: Option<String>,
    /// Networks in this task's policy ensemble (1 to 32; 1, the paper's single network, when
    /// left out). Each member trains on the same demonstrations from its own seed, and the
    /// agent averages their predictions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub members: Option<usize>,
    /// The head's deltas in the gripper's heading frame (`PolicyConfig::heading_frame`; the
    /// base frame, the paper's, when left out). It goes with the table's target keypoints: it
    /// applies where they do (the perceptions that light target prompts), because cut's
    /// validation measured the two together and the heading frame alone gained nothing there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_frame: Option<bool>,
}

impl TaskPolicy {
    /// The proprioception a policy of this task reads, given an explicit `proprio` and held
    /// and open flags where they were asked for. The table's own flags lapse with its
    /// proprioception (a sweep's `proprio = false` pin); an explicit flag is kept as asked, so
    /// held or open proprioception without any is refused when training starts, not dropped
    /// in silence.
    pub fn resolve(&self, proprio: Option<crate::policy::Proprio>, held: Option<bool>, open: Option<bool>) -> (crate::policy::Proprio, bool, bool) {
        let p = proprio.or(self.proprio).unwrap_or_default();
        let table = |flag: Option<bool>| proprio.is_none() && flag == Some(true) && !p.is_off();
        (p, held.unwrap_or_else(|| table(self.proprio_held)), open.unwrap_or_else(|| table(self.proprio_open)))
    }

    /// The tracker and target keypoints of a policy on `perception`, given an explicit
    /// tracker and `k_target` where they were asked for: either one replaces the table's pair
    /// (the other then takes its default, `lk` or 0); without either, the table's pair where
    /// `perception` lights target prompts, else the defaults.
    pub fn targets(&self, perception: &str, tracker: Option<&str>, k_target: Option<usize>) -> (String, usize) {
        if tracker.is_some() || k_target.is_some() {
            return (tracker.unwrap_or(DEFAULT_TRACKER).to_string(), k_target.unwrap_or(0));
        }
        if !crate::keypoints::registry::lights_targets(perception) {
            return (DEFAULT_TRACKER.to_string(), 0);
        }
        (self.tracker.clone().unwrap_or_else(|| DEFAULT_TRACKER.to_string()), self.k_target.unwrap_or(0))
    }

    /// The networks in a policy of this task: `explicit` where it was asked for, else this
    /// table's, else one.
    pub fn members(&self, explicit: Option<usize>) -> usize {
        explicit.or(self.members).unwrap_or(1)
    }

    /// Whether a policy of this task on `perception` acts in the heading frame: `explicit`
    /// where it was asked for, else this table's where `perception` lights target prompts,
    /// else not.
    pub fn heading_frame(&self, perception: &str, explicit: Option<bool>) -> bool {
        explicit.unwrap_or_else(|| self.heading_frame == Some(true) && crate::keypoints::registry::lights_targets(perception))
    }

    /// `spec` with this table's tracker and target keypoints (no explicit choice made).
    pub fn perception(&self, spec: &crate::keypoints::PerceptionSpec) -> crate::keypoints::PerceptionSpec {
        let (tracker, k_target) = self.targets(&spec.perception, None, None);
        crate::keypoints::PerceptionSpec { tracker, config: crate::keypoints::PipelineConfig { k_target, ..spec.config.clone() }, ..spec.clone() }
    }
}

/// The tracker a policy runs unless a task or a choice names another.
pub const DEFAULT_TRACKER: &str = "lk";

impl TaskConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let mut cfg: TaskConfig = load_toml(path)?;
        cfg.source = path.to_path_buf();
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn scene_path(&self) -> PathBuf {
        resolve(&self.source, &self.scene)
    }

    /// Checks that exactly these rubric and param keys are present (called by the task module).
    pub fn require_keys(&self, rubric: &[&str], params: &[&str]) -> Result<()> {
        for (table, have, want) in [("rubric", &self.rubric, rubric), ("params", &self.params, params)] {
            for k in want {
                if !have.contains_key(*k) {
                    return Err(Error::invalid(&self.source, format!("{table}.{k}"), format!("missing (task '{}' needs {want:?})", self.name)));
                }
            }
            if let Some(k) = have.keys().find(|k| !want.contains(&k.as_str())) {
                return Err(Error::invalid(&self.source, format!("{table}.{k}"), format!("unknown key for task '{}' (expected {want:?})", self.name)));
            }
        }
        Ok(())
    }

    pub fn rubric(&self, key: &str) -> f64 {
        self.rubric[key]
    }

    pub fn param(&self, key: &str) -> f64 {
        self.params[key]
    }

    fn validate(&self) -> Result<()> {
        let p = &self.source;
        let c = Check { path: p };
        if self.policy.proprio_held == Some(true) && self.policy.proprio.is_none_or(|v| v.is_off()) {
            return Err(Error::invalid(p, "policy.proprio_held", "is true, and policy.proprio names no proprioception to hold back (set it to \"rotation\" or true)"));
        }
        if self.policy.proprio_open == Some(true) && (self.policy.proprio.is_none_or(|v| v.is_off()) || self.policy.proprio_held == Some(true)) {
            return Err(Error::invalid(p, "policy.proprio_open", "is true, and policy.proprio names no proprioception or policy.proprio_held is true too (the TCP would be read in no phase)"));
        }
        if let Some(t) = &self.policy.tracker {
            if let Err(known) = crate::keypoints::registry::check_tracker(t) {
                return Err(Error::invalid(p, "policy.tracker", format!("unknown tracker '{t}' (known: {known})")));
            }
        }
        if let Some(k) = self.policy.k_target {
            if k > 32 {
                return Err(Error::invalid(p, "policy.k_target", format!("is {k}; at most 32 keypoints per target prompt")));
            }
            if k > 0 && self.prompts.targets.is_empty() {
                return Err(Error::invalid(p, "policy.k_target", format!("is {k}, and prompts.targets names no target prompt to put them on")));
            }
        }
        if let Some(m) = self.policy.members {
            let range = crate::policy::PolicyConfig::MEMBERS;
            if !range.contains(&m) {
                return Err(Error::invalid(p, "policy.members", format!("is {m}; an ensemble holds {} to {} networks", range.start(), range.end())));
            }
        }
        if self.horizon == 0 || self.horizon > 10_000 {
            return Err(Error::invalid(p, "horizon", "must be in 1..=10000 control steps"));
        }
        if self.prompts.canonical.is_empty() {
            return Err(Error::invalid(p, "prompts.canonical", "needs at least one prompt"));
        }
        if let Some(x) = self.prompts.eval.iter().find(|x| self.prompts.train.contains(x)) {
            return Err(Error::invalid(p, "prompts.eval", format!("'{x}' is also in prompts.train; keep them apart")));
        }
        let phrases: Vec<String> = self.prompts.canonical.iter().chain(&self.prompts.train).chain(&self.prompts.eval).map(|x| normalize_prompt(x)).collect();
        for (i, t) in self.prompts.targets.iter().enumerate() {
            let n = normalize_prompt(t);
            if n.is_empty() {
                return Err(Error::invalid(p, format!("prompts.targets[{i}]"), "is empty"));
            }
            if phrases.contains(&n) || self.prompts.targets[..i].iter().any(|u| normalize_prompt(u) == n) {
                return Err(Error::invalid(p, format!("prompts.targets[{i}]"), format!("'{t}' is already one of the task's prompts; a target names a part no other prompt does")));
            }
        }
        for split in Split::ALL {
            let list = self.objects.get(split);
            let min = if split == Split::Novel { 2 } else { 3 };
            if list.len() < min {
                return Err(Error::invalid(p, format!("objects.{}", split.name()), format!("needs at least {min} instances, got {}", list.len())));
            }
            for (i, inst) in list.iter().enumerate() {
                if !super::FAMILIES.contains(&inst.family.as_str()) {
                    return Err(Error::invalid(
                        p,
                        format!("objects.{}[{i}].family", split.name()),
                        format!("unknown object family '{}' (known: {})", inst.family, super::FAMILIES.join(", ")),
                    ));
                }
                match (split, inst.novelty) {
                    (Split::Novel, None) => {
                        return Err(Error::invalid(p, format!("objects.novel[{i}].novelty"), "missing: say what the instance is new to, \"policy\" (this task's demonstrations) or \"never_seen\" (every training set, perception included)"));
                    }
                    (Split::Seen | Split::Unseen, Some(_)) => {
                        return Err(Error::invalid(p, format!("objects.{}[{i}].novelty", split.name()), "only novel instances carry a novelty"));
                    }
                    _ => {}
                }
            }
        }
        let all: Vec<&Instance> = Split::ALL.iter().flat_map(|s| self.objects.get(*s)).collect();
        for (i, a) in all.iter().enumerate() {
            if all[..i].iter().any(|b| b.same(a)) {
                return Err(Error::invalid(p, "objects", format!("instance {}#{} appears in more than one split", a.family, a.seed)));
            }
        }
        for (k, inst) in &self.props {
            if !super::FAMILIES.contains(&inst.family.as_str()) {
                return Err(Error::invalid(p, format!("props.{k}.family"), format!("unknown object family '{}'", inst.family)));
            }
        }
        c.finite("init.xy_min", &self.init.xy_min)?;
        c.finite("init.xy_max", &self.init.xy_max)?;
        if (0..2).any(|i| self.init.xy_min[i] > self.init.xy_max[i]) {
            return Err(Error::invalid(p, "init.xy_min", "must not exceed init.xy_max"));
        }
        if !(self.init.yaw[0] <= self.init.yaw[1]) {
            return Err(Error::invalid(p, "init.yaw", "needs [low, high] with low <= high"));
        }
        for (k, v) in &self.rubric {
            if !(v.is_finite() && *v >= 0.0) {
                return Err(Error::invalid(p, format!("rubric.{k}"), format!("thresholds must be finite and >= 0, got {v}")));
            }
        }
        c.finite("params", &self.params.values().copied().collect::<Vec<_>>())?;
        let e = &self.expert;
        if !(0.05..=1.0).contains(&e.speed[0]) || !(e.speed[0]..=1.0).contains(&e.speed[1]) {
            return Err(Error::invalid(p, "expert.speed", "needs [low, high] within (0.05, 1]"));
        }
        c.range("expert.noise", e.noise, 0.0, 0.02)?;
        if !(e.approach_height[0] > 0.0 && e.approach_height[0] <= e.approach_height[1]) {
            return Err(Error::invalid(p, "expert.approach_height", "needs [low, high] with 0 < low <= high"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prompts(canonical: &[&str]) -> Prompts {
        let v = |s: &[&str]| s.iter().map(|x| x.to_string()).collect();
        Prompts { canonical: v(canonical), train: v(&["scrub with"]), eval: Vec::new(), targets: Vec::new() }
    }

    #[test]
    fn a_tasks_target_keypoints_apply_on_the_oracle_unless_a_choice_replaces_both() {
        let t = TaskPolicy { k_target: Some(4), tracker: Some("lk-depth".into()), ..TaskPolicy::default() };
        let s = |x: &str| x.to_string();
        assert_eq!(t.targets("oracle", None, None), (s("lk-depth"), 4));
        // The learned net lights no target prompt: the paper's prompts and the default tracker.
        assert_eq!(t.targets("learned", None, None), (s("lk"), 0));
        assert_eq!(t.targets("learned-affordance", None, None), (s("lk"), 0));
        assert_eq!(t.targets("learned-features", None, None), (s("lk-depth"), 4));
        // Either explicit choice replaces the pair.
        assert_eq!(t.targets("oracle", Some("oracle"), None), (s("oracle"), 0));
        assert_eq!(t.targets("oracle", None, Some(2)), (s("lk"), 2));
        assert_eq!(TaskPolicy::default().targets("oracle", None, None), (s("lk"), 0));
        let spec = crate::keypoints::PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: Default::default() };
        let got = t.perception(&spec);
        assert_eq!((got.tracker.as_str(), got.config.k_target, got.config.k_object), ("lk-depth", 4, spec.config.k_object));
    }

    #[test]
    fn a_paraphrase_is_labelled_by_its_canonical_prompt_else_the_tasks_last() {
        let p = prompts(&["hold", "sweep"]);
        assert_eq!(p.label_of("Hold "), "hold");
        assert_eq!(p.label_of("sweep"), "sweep");
        assert_eq!(p.label_of("brush with"), "sweep");
        assert_eq!(prompts(&["Cut With"]).label_of("slice"), "cut_with");
    }
}
