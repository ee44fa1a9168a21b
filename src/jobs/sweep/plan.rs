//! A sweep spec made concrete: per task, every arm's test scene, prompts and the model it runs
//! (the control's for test-time arms, its own for train-time ones), and the episode list in
//! the one order every run, shard and merge agrees on.

use std::path::Path;

use serde::Serialize;

use crate::config::SceneConfig;
use crate::config::task::TaskPolicy;
use crate::config::sweep::{Arm, SweepSpec};
use crate::error::{Error, Result};
use crate::eval::protocol::SeedRange;
use crate::jobs::Setup;
use crate::keypoints::{PerceptionSpec, PipelineConfig, normalize_prompt};
use crate::policy::PolicyConfig;
use crate::policy::train::TrainConfig;
use crate::types::Split;

/// What a trained policy is made from; its hash (with the files it reads) names the cache entry.
#[derive(Debug, Clone, Serialize)]
pub struct ModelSpec {
    pub demos: usize,
    pub perception: PerceptionSpec,
    pub policy: PolicyConfig,
    pub train: TrainConfig,
}

pub struct ArmPlan {
    pub name: String,
    pub value: Option<f64>,
    /// Index into `TaskPlan::models`.
    pub model: usize,
    pub scene: SceneConfig,
    /// Prompts the affordance stage is asked at test time instead of the reference's.
    pub prompts: Option<Vec<String>>,
    /// The temporal ensemble's `k` the agent runs with instead of the checkpoint's.
    pub te_decay: Option<f32>,
    /// What the arm changes, for the report.
    pub changes: String,
}

pub struct TaskPlan {
    pub setup: Setup,
    pub models: Vec<ModelSpec>,
    pub arms: Vec<ArmPlan>,
}

pub struct Plan {
    pub spec: SweepSpec,
    pub seeds: SeedRange,
    pub tasks: Vec<TaskPlan>,
}

/// One episode: task, arm, split, episode index (seed `seeds.seed(i)`, instance `i % k`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Job {
    pub task: usize,
    pub arm: usize,
    pub split: usize,
    pub i: usize,
}

/// `--shard i/n`: this process runs the jobs whose index is `i` modulo `n`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Shard, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("'{s}': expected i/n, e.g. 0/4"))?;
        let (index, count): (usize, usize) = (i.trim().parse().map_err(|_| format!("'{i}' is not a shard index"))?, n.trim().parse().map_err(|_| format!("'{n}' is not a shard count"))?);
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: needs 0 <= i < n"));
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    pub fn label(&self) -> String {
        format!("{}-of-{}", self.index, self.count)
    }
}

/// The model an arm trains, from the arm's resolved settings.
fn model_spec(a: &Arm, task: &TaskPolicy) -> ModelSpec {
    let k = a.k.unwrap_or(PolicyConfig::default().k_object);
    let (tc, pc) = (TrainConfig::default(), PolicyConfig::default());
    let (proprio, proprio_held, proprio_open) = task.resolve(a.proprio, a.proprio_held, a.proprio_open);
    let perception = a.perception.clone().unwrap_or_else(|| "oracle".into());
    let (tracker, k_target) = task.targets(&perception, a.tracker.as_deref(), a.k_target);
    let heading_frame = task.heading_frame(&perception, a.heading_frame);
    ModelSpec {
        demos: a.demos.unwrap_or(40),
        perception: PerceptionSpec { perception, tracker, config: PipelineConfig { k_object: k, privileged: a.privileged.unwrap_or(false), privileged_subset: a.privileged_subset, k_target, instance: a.mask_instance.unwrap_or(PipelineConfig::default().instance), ..Default::default() } },
        policy: PolicyConfig { k_object: k, gating: a.gating.unwrap_or(true), layers: a.layers.unwrap_or(pc.layers), history: a.history.unwrap_or(pc.history), chunk: a.chunk.unwrap_or(pc.chunk), dropout: a.dropout.unwrap_or(pc.dropout), since_start: a.since_start.unwrap_or(pc.since_start), clock: a.clock.unwrap_or(pc.clock), confidence: a.confidence.unwrap_or(pc.confidence), depth: a.depth.unwrap_or(pc.depth), xyz: a.xyz.unwrap_or(pc.xyz), heading_frame, gate_zero_init: a.gate_zero_init.unwrap_or(pc.gate_zero_init), proprio, proprio_held, proprio_open, members: task.members(a.members), ..pc },
        train: TrainConfig { epochs: a.epochs.unwrap_or(tc.epochs), dart: a.dart.unwrap_or(tc.dart), demo_tail: a.demo_tail.unwrap_or(tc.demo_tail), gate_penalty: a.gate_penalty.unwrap_or(tc.gate_penalty), dagger: a.dagger.unwrap_or(tc.dagger), dagger_episodes: a.dagger_episodes.unwrap_or(tc.dagger_episodes), loss: a.loss.unwrap_or(tc.loss), seed: a.train_seed.unwrap_or(tc.seed), noise_px: a.noise_px.unwrap_or(tc.noise_px), ema: a.ema.unwrap_or(tc.ema), ..tc },
    }
}

/// The test scene of an arm: the task's scene with the listed knobs of `from` switched on,
/// and the clutter count pinned.
fn arm_scene(base: &SceneConfig, from: Option<&SceneConfig>, a: &Arm, spec: &Path, field: &str) -> Result<SceneConfig> {
    let mut scene = base.clone();
    let Some(from) = from else { return Ok(scene) };
    let missing = |knob: &str| Error::invalid(spec, field, format!("{} has no [variation.{knob}]", from.source.display()));
    let v = &from.variation;
    for f in a.factors.iter().flatten() {
        match f.as_str() {
            "background" => scene.variation.background = Some(v.background.clone().ok_or_else(|| missing(f))?),
            "table" => scene.variation.table = Some(v.table.clone().ok_or_else(|| missing(f))?),
            "lighting" => scene.variation.lighting = Some(v.lighting.clone().ok_or_else(|| missing(f))?),
            "camera" => scene.variation.camera = Some(v.camera.clone().ok_or_else(|| missing(f))?),
            "clutter" => scene.variation.clutter = Some(v.clutter.clone().ok_or_else(|| missing(f))?),
            "distractor" => scene.variation.distractor = Some(v.distractor.clone().ok_or_else(|| missing(f))?),
            other => return Err(Error::invalid(spec, field, format!("unknown factor '{other}'"))),
        }
    }
    if let Some(n) = a.clutter {
        let mut knob = v.clutter.clone().ok_or_else(|| missing("clutter"))?;
        knob.count = [n, n];
        knob.ghost = a.ghost_clutter.unwrap_or(false);
        knob.late = a.late_clutter.unwrap_or(false);
        scene.variation.clutter = (n > 0).then_some(knob);
    }
    Ok(scene)
}

fn describe(a: &Arm, control: &Arm, task: &TaskPolicy) -> String {
    let mut out = Vec::new();
    let factors = a.factors.clone().unwrap_or_default();
    if factors != control.factors.clone().unwrap_or_default() {
        out.push(if factors.is_empty() { "no scene factor".to_string() } else { format!("scene factors: {}", factors.join(" + ")) });
    }
    if a.clutter != control.clutter {
        out.push(format!("{} clutter objects", a.clutter.unwrap_or(0)));
    }
    if a.late_clutter.unwrap_or(false) != control.late_clutter.unwrap_or(false) {
        out.push(if a.late_clutter.unwrap_or(false) { "clutter hidden from the first frame".into() } else { "clutter in the first frame".into() });
    }
    if a.ghost_clutter.unwrap_or(false) != control.ghost_clutter.unwrap_or(false) {
        out.push(if a.ghost_clutter.unwrap_or(false) { "render-only clutter".into() } else { "physical clutter".into() });
    }
    let (m, c) = (model_spec(a, task), model_spec(control, task));
    if m.demos != c.demos {
        out.push(format!("{} demonstrations", m.demos));
    }
    if m.policy.k_object != c.policy.k_object {
        out.push(format!("K = {}", m.policy.k_object));
    }
    if m.policy.gating != c.policy.gating {
        out.push(if m.policy.gating { "softmax gate".into() } else { "uniform weights (no gate)".into() });
    }
    if m.perception.perception != c.perception.perception || m.perception.tracker != c.perception.tracker {
        out.push(format!("perception {} / tracker {}", m.perception.perception, m.perception.tracker));
    }
    if m.train.epochs != c.train.epochs {
        out.push(format!("{} epochs", m.train.epochs));
    }
    if m.policy.history != c.policy.history {
        out.push(format!("history {}", m.policy.history));
    }
    if m.policy.chunk != c.policy.chunk {
        out.push(format!("chunk {} (temporal ensemble)", m.policy.chunk));
    }
    if m.policy.dropout != c.policy.dropout {
        out.push(format!("head dropout {}", m.policy.dropout));
    }
    if m.policy.since_start != c.policy.since_start {
        out.push(if m.policy.since_start { "tokens carry their displacement since the first frame".into() } else { "tokens without the first frame".into() });
    }
    if m.policy.clock != c.policy.clock {
        out.push(if m.policy.clock { "the head reads the episode's clock".into() } else { "no clock".into() });
    }
    if m.policy.confidence != c.policy.confidence {
        out.push(if m.policy.confidence { "tokens carry the tracker's confidence and visibility".into() } else { "tokens without confidence or visibility".into() });
    }
    if m.policy.gate_zero_init != c.policy.gate_zero_init {
        out.push(if m.policy.gate_zero_init { "the gate starts uniform (zero weight)".into() } else { "the gate starts random".into() });
    }
    if m.policy.depth != c.policy.depth {
        out.push(if m.policy.depth { "tokens carry their keypoints' depth".into() } else { "2D tokens".into() });
    }
    if m.policy.heading_frame != c.policy.heading_frame {
        out.push(if m.policy.heading_frame { "deltas in the gripper's heading frame".into() } else { "deltas in the base frame".into() });
    }
    if m.policy.xyz != c.policy.xyz {
        out.push(if m.policy.xyz { "tokens in the base frame".into() } else { "tokens in the image".into() });
    }
    if m.policy.proprio != c.policy.proprio {
        out.push(match m.policy.proprio {
            crate::policy::Proprio::Off => "no proprioception".into(),
            crate::policy::Proprio::Rotation => "the head reads the TCP rotation".into(),
            crate::policy::Proprio::Pose => "the head reads the TCP pose".into(),
        });
    }
    if m.policy.members != c.policy.members {
        out.push(format!("an ensemble of {} networks", m.policy.members));
    }
    if a.te_decay != control.te_decay {
        out.push(format!("temporal ensemble k = {}", a.te_decay.unwrap_or(m.policy.te_decay)));
    }
    if m.policy.proprio_held != c.policy.proprio_held {
        out.push(if m.policy.proprio_held { "proprioception only while the gripper is closed".into() } else { "proprioception in every phase".into() });
    }
    if m.policy.proprio_open != c.policy.proprio_open {
        out.push(if m.policy.proprio_open { "proprioception only while the gripper is open".into() } else { "proprioception after the grasp too".into() });
    }
    if m.perception.config.privileged != c.perception.config.privileged {
        out.push(if m.perception.config.privileged { "privileged state tokens".into() } else { "keypoints only".into() });
    }
    if m.perception.config.privileged_subset != c.perception.config.privileged_subset {
        out.push(match m.perception.config.privileged_subset {
            Some(crate::keypoints::PrivilegedSubset::Object) => "only the object's privileged pose".into(),
            Some(crate::keypoints::PrivilegedSubset::Others) => "only the privileged points beyond the object's pose".into(),
            None => "all privileged state points".into(),
        });
    }
    if m.train.dart != c.train.dart {
        out.push(format!("DART noise {} mm", m.train.dart * 1e3));
    }
    if m.train.demo_tail != c.train.demo_tail {
        out.push(format!("demonstrations {} steps past the goal", m.train.demo_tail));
    }
    if m.policy.layers != c.policy.layers {
        out.push(format!("{} transformer layers", m.policy.layers));
    }
    if m.perception.config.instance != c.perception.config.instance {
        out.push(format!("mask instances: {}", m.perception.config.instance.name()));
    }
    if m.perception.config.k_target != c.perception.config.k_target {
        out.push(format!("{} keypoints per target prompt", m.perception.config.k_target));
    }
    if m.train.gate_penalty != c.train.gate_penalty {
        out.push(format!("gate penalty {}", m.train.gate_penalty));
    }
    if m.train.seed != c.train.seed {
        out.push(format!("training seed {}", m.train.seed));
    }
    if m.train.ema != c.train.ema {
        out.push(format!("weights averaged (decay {})", m.train.ema));
    }
    if m.train.noise_px != c.train.noise_px {
        out.push(format!("{} px of training keypoint noise", m.train.noise_px));
    }
    if m.train.loss != c.train.loss {
        out.push(format!("{} loss on the deltas", if m.train.loss.is_mse() { "squared" } else { "L1" }));
    }
    if (m.train.dagger, m.train.dagger_episodes) != (c.train.dagger, c.train.dagger_episodes) {
        let per = if m.train.dagger_episodes > 0 { format!("{} policy episodes", m.train.dagger_episodes) } else { "as many policy episodes as demonstrations".into() };
        out.push(format!("{} DAgger rounds of {per}", m.train.dagger));
    }
    if out.is_empty() { "the control".into() } else { out.join(", ") }
}

impl Plan {
    /// Resolves every arm for every task. `prompt_file` feeds the `prompt = "file"` arms.
    pub fn new(spec: SweepSpec, seed: Option<u64>, prompt_file: &[(String, Vec<String>)]) -> Result<Plan> {
        let start = seed.or(spec.seed).unwrap_or(crate::eval::protocol::TEST_POLICY.start);
        let seeds = crate::eval::protocol::range_at(start, spec.episodes)?;
        let from = spec.factors_from.as_deref().map(SceneConfig::load).transpose()?;
        let arms = spec.resolved_arms();
        if arms.iter().any(|a| a.prompt_mode() == "file") && prompt_file.is_empty() {
            return Err(Error::invalid(&spec.source, "arms", "an arm has prompt = \"file\": give the phrases with --prompts FILE"));
        }
        let mut tasks = Vec::new();
        for path in &spec.tasks {
            let setup = Setup::load(path, None)?;
            let cfg = setup.task.config().clone();
            let mut models: Vec<ModelSpec> = Vec::new();
            let mut plans = Vec::new();
            for (ai, a) in arms.iter().enumerate() {
                let field = format!("arms[{ai}]");
                let m = model_spec(a, &cfg.policy);
                let model = match models.iter().position(|x| serde_json::to_string(x).ok() == serde_json::to_string(&m).ok()) {
                    Some(i) => i,
                    None => {
                        models.push(m);
                        models.len() - 1
                    }
                };
                if let Some(k) = a.te_decay {
                    let exec = PolicyConfig { te_decay: k, ..models[model].policy.clone() };
                    if let Some(why) = exec.te_decay_problem() {
                        return Err(Error::invalid(&spec.source, format!("{field}.te_decay"), why));
                    }
                }
                let scene = arm_scene(&setup.scene, from.as_ref(), a, &spec.source, &field)?;
                let changes = describe(a, &arms[0], &cfg.policy);
                let canonical = cfg.prompts.canonical.clone();
                // Which canonical prompt each phrase stands in for: a paraphrase in the task
                // file names the tool-use (last) prompt; a file phrase names its label.
                let phrases: Vec<(usize, String)> = match a.prompt_mode() {
                    "eval" => cfg.prompts.eval.iter().map(|p| (canonical.len() - 1, p.clone())).collect(),
                    "file" => prompt_file
                        .iter()
                        .filter_map(|(label, ps)| canonical.iter().position(|c| normalize_prompt(c) == normalize_prompt(label)).map(|j| (j, ps)))
                        .flat_map(|(j, ps)| ps.iter().map(move |p| (j, p.clone())))
                        .collect(),
                    _ => Vec::new(),
                };
                if a.prompt_mode() == "canonical" {
                    plans.push(ArmPlan { name: a.name.clone(), value: a.value, model, scene, prompts: None, te_decay: a.te_decay, changes });
                    continue;
                }
                for (n, (j, phrase)) in phrases.into_iter().enumerate() {
                    let mut prompts = canonical.clone();
                    let label = std::mem::replace(&mut prompts[j], phrase.clone());
                    plans.push(ArmPlan { name: format!("{} {}", a.name, n + 1), value: a.value, model, scene: scene.clone(), prompts: Some(prompts), te_decay: a.te_decay, changes: format!("prompt \"{phrase}\" for '{label}'") });
                }
            }
            for split in &spec.splits {
                if cfg.objects.get(*split).is_empty() {
                    return Err(Error::invalid(&cfg.source, format!("objects.{}", split.name()), "has no instances to evaluate on"));
                }
            }
            tasks.push(TaskPlan { setup, models, arms: plans });
        }
        Ok(Plan { spec, seeds, tasks })
    }

    /// Every episode, in the canonical order (task, arm, split, index).
    /// Drops every arm one of whose test-time phrases `refused` turns down (the learned
    /// affordance's grounding refuses an ambiguous phrase, and a robot that refuses its
    /// instruction does not act: the arm has nothing to measure). One line per dropped arm.
    pub fn drop_refused(&mut self, refused: &mut dyn FnMut(&ModelSpec, &str) -> Result<Option<String>>) -> Result<Vec<String>> {
        let mut out = Vec::new();
        for tp in &mut self.tasks {
            let canonical = tp.setup.task.config().prompts.canonical.clone();
            let mut keep = Vec::new();
            for arm in std::mem::take(&mut tp.arms) {
                let mut why = None;
                for p in arm.prompts.iter().flatten().filter(|p| !canonical.contains(p)) {
                    if let Some(w) = refused(&tp.models[arm.model], p)? {
                        why = Some(w);
                        break;
                    }
                }
                match why {
                    Some(w) => out.push(format!("{} / {}: {w}", tp.setup.task.config().name, arm.name)),
                    None => keep.push(arm),
                }
            }
            tp.arms = keep;
        }
        Ok(out)
    }

    pub fn jobs(&self) -> Vec<Job> {
        let mut out = Vec::new();
        for (t, tp) in self.tasks.iter().enumerate() {
            for a in 0..tp.arms.len() {
                for s in 0..self.spec.splits.len() {
                    out.extend((0..self.spec.episodes).map(|i| Job { task: t, arm: a, split: s, i }));
                }
            }
        }
        out
    }

    /// This shard's share of `jobs()`: every `count`-th, from `index`.
    pub fn shard_jobs(&self, shard: Shard) -> Vec<Job> {
        self.jobs().into_iter().enumerate().filter(|(n, _)| n % shard.count == shard.index).map(|(_, j)| j).collect()
    }

    pub fn split(&self, j: &Job) -> Split {
        self.spec.splits[j.split]
    }

    /// The identity an episode record carries for `j`: (task, variant, split, seed).
    pub fn key(&self, j: &Job) -> (String, String, Split, u64) {
        let tp = &self.tasks[j.task];
        (tp.setup.name().to_string(), tp.arms[j.arm].name.clone(), self.split(j), self.seeds.seed(j.i))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_split_the_episodes_once_each_and_bad_shards_are_refused() {
        let scratch = crate::testing::scratch();
        let dir = scratch.path().to_path_buf();
        let p = dir.join("s.toml");
        let root = std::env::current_dir().unwrap();
        std::fs::write(&p, format!("name = \"s\"\ntasks = [\"{0}/tasks/lift.toml\", \"{0}/tasks/kick.toml\"]\nepisodes = 5\n[[arms]]\nname = \"a\"\n[[arms]]\nname = \"b\"\ngating = false\n", root.display())).unwrap();
        let plan = Plan::new(SweepSpec::load(&p).unwrap(), Some(250_000), &[]).unwrap();
        let all = plan.jobs();
        assert_eq!(all.len(), 2 * 2 * 3 * 5);
        assert_eq!(plan.tasks[0].models.len(), 2, "the no-gating arm trains its own policy");
        let mut joined: Vec<Job> = (0..4).flat_map(|i| plan.shard_jobs(Shard { index: i, count: 4 })).collect();
        joined.sort();
        let mut sorted = all.clone();
        sorted.sort();
        assert_eq!(joined, sorted);
        assert_eq!(plan.key(&all[0]), ("lift".to_string(), "a".to_string(), Split::Seen, 250_000));
        for bad in ["3/3", "1", "a/2", "0/0"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
        assert_eq!("2/5".parse::<Shard>(), Ok(Shard { index: 2, count: 5 }));
        assert!(Plan::new(SweepSpec::load(&p).unwrap(), Some(10), &[]).is_err(), "training seeds are refused");
    }

    #[test]
    fn arms_whose_phrase_is_refused_are_dropped_and_named() {
        let scratch = crate::testing::scratch();
        let dir = scratch.path().to_path_buf();
        let p = dir.join("s.toml");
        let root = std::env::current_dir().unwrap();
        std::fs::write(&p, format!("name = \"s\"\ntasks = [\"{0}/tasks/kick.toml\"]\nepisodes = 2\n[base]\nperception = \"learned\"\n[[arms]]\nname = \"canonical\"\n[[arms]]\nname = \"eval\"\nprompt = \"eval\"\n", root.display())).unwrap();
        let mut plan = Plan::new(SweepSpec::load(&p).unwrap(), None, &[]).unwrap();
        let names = |p: &Plan| p.tasks[0].arms.iter().map(|a| a.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&plan), ["canonical", "eval 1", "eval 2"], "kick's two eval paraphrases");
        let mut asked = Vec::new();
        let dropped = plan
            .drop_refused(&mut |m, phrase| {
                asked.push(phrase.to_string());
                assert_eq!(m.perception.perception, "learned");
                Ok((phrase == "nudge").then(|| "ambiguous".to_string()))
            })
            .unwrap();
        assert_eq!(asked, ["hit_the_ball", "nudge"], "only the phrases that replace a canonical prompt");
        assert_eq!(dropped, ["kick / eval 2: ambiguous"]);
        assert_eq!(names(&plan), ["canonical", "eval 1"]);
        assert_eq!(plan.jobs().len(), 2 * 3 * 2);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn method_arms_train_their_own_policy_and_leave_the_controls_cache_key_alone() {
        // The shipped specs pin the single-step head: a chunk of 1, no DART and no privileged
        // tokens are left out, so the caches filled before they existed still answer for the
        // control.
        let none = TaskPolicy::default();
        let c = model_spec(&Arm { chunk: Some(1), ..Arm::default() }, &none);
        let json = serde_json::to_string(&c).unwrap();
        assert!(!json.contains("chunk") && !json.contains("dart") && !json.contains("privileged"), "{json}");
        assert!(serde_json::to_string(&model_spec(&Arm::default(), &none)).unwrap().contains("\"chunk\":10"), "the default policy's chunk");
        assert!(serde_json::to_value(&c.policy).unwrap().get("dropout").is_none(), "{json}");
        let m = model_spec(&Arm { chunk: Some(10), history: Some(10), dart: Some(0.003), ..Arm::default() }, &none);
        assert_eq!((m.policy.chunk, m.policy.history, m.train.dart), (10, 10, 0.003));
        assert_eq!(describe(&Arm { chunk: Some(10), ..Arm::default() }, &Arm { chunk: Some(1), ..Arm::default() }, &none), "chunk 10 (temporal ensemble)");
        assert_eq!(describe(&Arm { privileged: Some(true), ..Arm::default() }, &Arm::default(), &none), "privileged state tokens");
        let knife = Arm { privileged: Some(true), privileged_subset: Some(crate::keypoints::PrivilegedSubset::Object), ..Arm::default() };
        assert_eq!(describe(&knife, &Arm { privileged: Some(true), ..Arm::default() }, &none), "only the object's privileged pose");
        let spec = serde_json::to_string(&model_spec(&knife, &none)).unwrap();
        assert!(spec.contains("\"privileged_subset\":\"object\""), "{spec}");
        assert_eq!(describe(&Arm { dart: Some(0.003), ..Arm::default() }, &Arm::default(), &none), "DART noise 3 mm");
        // A training seed or keypoint noise trains its own policy; unset, the default's key.
        let seeded = model_spec(&Arm { train_seed: Some(2), noise_px: Some(0.5), ..Arm::default() }, &none);
        assert_eq!((seeded.train.seed, seeded.train.noise_px), (2, 0.5));
        let key = |a: &Arm| serde_json::to_string(&model_spec(a, &none)).unwrap();
        assert_eq!(key(&Arm { train_seed: Some(0), noise_px: Some(1.0), ..Arm::default() }), key(&Arm::default()));
        assert_eq!(describe(&Arm { train_seed: Some(2), noise_px: Some(0.5), ..Arm::default() }, &Arm::default(), &none), "training seed 2, 0.5 px of training keypoint noise");
        assert!(serde_json::to_value(&c.train).unwrap().get("ema").is_none(), "{json}");
        assert_eq!(model_spec(&Arm { ema: Some(0.999), ..Arm::default() }, &none).train.ema, 0.999);
        assert_eq!(describe(&Arm { ema: Some(0.999), ..Arm::default() }, &Arm::default(), &none), "weights averaged (decay 0.999)");
        // The gate penalty trains its own policy; off, it stays out of the key.
        assert!(serde_json::to_value(&c.train).unwrap().get("gate_penalty").is_none(), "{json}");
        assert_eq!(model_spec(&Arm { gate_penalty: Some(0.1), ..Arm::default() }, &none).train.gate_penalty, 0.1);
        assert_eq!(describe(&Arm { gate_penalty: Some(0.1), ..Arm::default() }, &Arm::default(), &none), "gate penalty 0.1");
        // The L1 delta loss trains its own policy; the default MSE stays out of the key.
        assert!(serde_json::to_value(&c.train).unwrap().get("loss").is_none(), "{json}");
        let l1 = Arm { loss: Some(crate::policy::native::DeltaLoss::L1), ..Arm::default() };
        assert!(serde_json::to_string(&model_spec(&l1, &none)).unwrap().contains("\"loss\":\"l1\""));
        assert_eq!(describe(&l1, &Arm::default(), &none), "L1 loss on the deltas");
        // The gate's zero start is the default; an arm pinning the random start leaves it out
        // of the key (as the specs made before stop 37 do).
        assert!(model_spec(&Arm::default(), &none).policy.gate_zero_init);
        let random = model_spec(&Arm { gate_zero_init: Some(false), ..Arm::default() }, &none);
        assert!(serde_json::to_value(&random.policy).unwrap().get("gate_zero_init").is_none());
        assert_eq!(describe(&Arm { gate_zero_init: Some(true), ..Arm::default() }, &Arm { gate_zero_init: Some(false), ..Arm::default() }, &none), "the gate starts uniform (zero weight)");
        assert!(serde_json::to_value(&c.train).unwrap().get("dagger").is_none(), "{json}");
        let d = Arm { dagger: Some(2), dagger_episodes: Some(20), ..Arm::default() };
        assert_eq!((model_spec(&d, &none).train.dagger, model_spec(&d, &none).train.dagger_episodes), (2, 20));
        assert_eq!(describe(&d, &Arm::default(), &none), "2 DAgger rounds of 20 policy episodes");
        // Target keypoints change the perception (train and test time); off, not in the key.
        assert!(serde_json::to_value(&c.perception).unwrap()["config"].get("k_target").is_none(), "{json}");
        assert_eq!(model_spec(&Arm { k_target: Some(4), ..Arm::default() }, &none).perception.config.k_target, 4);
        assert_eq!(describe(&Arm { k_target: Some(4), ..Arm::default() }, &Arm::default(), &none), "4 keypoints per target prompt");
        assert_eq!(model_spec(&Arm { layers: Some(2), ..Arm::default() }, &none).policy.layers, 2);
        assert_eq!(model_spec(&Arm::default(), &none).policy.layers, PolicyConfig::default().layers);
        assert_eq!(describe(&Arm { layers: Some(2), ..Arm::default() }, &Arm::default(), &none), "2 transformer layers");
        let blind = model_spec(&Arm { confidence: Some(false), ..Arm::default() }, &none);
        assert!(!blind.policy.confidence && model_spec(&Arm::default(), &none).policy.confidence);
        assert_eq!(describe(&Arm { confidence: Some(false), ..Arm::default() }, &Arm::default(), &none), "tokens without confidence or visibility");
        // A single network and proprioception in every phase are left out of the key too.
        let key = serde_json::to_value(&model_spec(&Arm { members: Some(1), proprio_held: Some(false), ..Arm::default() }, &none).policy).unwrap();
        assert!(key.get("members").is_none() && key.get("proprio_held").is_none(), "{key}");
        let e = model_spec(&Arm { members: Some(3), proprio: Some(crate::policy::Proprio::Pose), proprio_held: Some(true), ..Arm::default() }, &none);
        assert_eq!((e.policy.members, e.policy.proprio_held), (3, true));
        assert_eq!(describe(&Arm { members: Some(3), ..Arm::default() }, &Arm::default(), &none), "an ensemble of 3 networks");
        let pose = Some(crate::policy::Proprio::Pose);
        assert_eq!(describe(&Arm { proprio: pose, proprio_held: Some(true), ..Arm::default() }, &Arm { proprio: pose, ..Arm::default() }, &none), "proprioception only while the gripper is closed");
        // Its mirror, named the same way, and left out of the key when off.
        let open = model_spec(&Arm { proprio: pose, proprio_open: Some(true), ..Arm::default() }, &none);
        assert!(open.policy.proprio_open && !open.policy.proprio_held);
        assert_eq!(describe(&Arm { proprio: pose, proprio_open: Some(true), ..Arm::default() }, &Arm { proprio: pose, ..Arm::default() }, &none), "proprioception only while the gripper is open");
        assert!(serde_json::to_value(&model_spec(&Arm { proprio: pose, proprio_open: Some(false), ..Arm::default() }, &none).policy).unwrap().get("proprio_open").is_none());
    }

    #[test]
    fn a_tasks_policy_table_sets_the_proprioception_an_arm_does_not() {
        use crate::policy::Proprio;
        let pour = TaskPolicy { proprio: Some(Proprio::Pose), proprio_held: Some(true), ..TaskPolicy::default() };
        let p = |a: Arm| {
            let m = model_spec(&a, &pour);
            (m.policy.proprio, m.policy.proprio_held)
        };
        assert_eq!(p(Arm::default()), (Proprio::Pose, true));
        // A pinned `proprio = false` (the shipped specs' base) is no proprioception, held or not.
        assert_eq!(p(Arm { proprio: Some(Proprio::Off), ..Arm::default() }), (Proprio::Off, false));
        // An explicit proprio replaces the task's table whole: its held flag is the arm's.
        assert_eq!(p(Arm { proprio: Some(Proprio::Rotation), ..Arm::default() }), (Proprio::Rotation, false));
        assert_eq!(p(Arm { proprio: Some(Proprio::Rotation), proprio_held: Some(true), ..Arm::default() }), (Proprio::Rotation, true));
        assert_eq!(p(Arm { proprio_held: Some(false), ..Arm::default() }), (Proprio::Pose, false));
        // An arm that holds back proprioception it does not read keeps the flag, for the
        // trainer to refuse by name.
        assert_eq!(model_spec(&Arm { proprio_held: Some(true), ..Arm::default() }, &TaskPolicy::default()).policy.proprio_held, true);
        // And the control's key stays what it was without a table.
        assert_eq!(serde_json::to_string(&model_spec(&Arm { proprio: Some(Proprio::Off), ..Arm::default() }, &pour)).unwrap(), serde_json::to_string(&model_spec(&Arm::default(), &TaskPolicy::default())).unwrap());
        // The ensemble's size the same way: the table's unless the arm names one, and the
        // shipped specs' `members = 1` pin keeps the key they had.
        let sweep = TaskPolicy { members: Some(3), ..TaskPolicy::default() };
        assert_eq!(model_spec(&Arm::default(), &sweep).policy.members, 3);
        assert_eq!(model_spec(&Arm { members: Some(2), ..Arm::default() }, &sweep).policy.members, 2);
        assert_eq!(serde_json::to_string(&model_spec(&Arm { members: Some(1), ..Arm::default() }, &sweep)).unwrap(), serde_json::to_string(&model_spec(&Arm::default(), &TaskPolicy::default())).unwrap());
        // The action frame likewise; a `heading_frame = false` pin keeps the base frame's policy
        // (and so its key: the field is left out of the file when off).
        let cut = TaskPolicy { heading_frame: Some(true), ..TaskPolicy::default() };
        assert!(model_spec(&Arm::default(), &cut).policy.heading_frame);
        assert!(!model_spec(&Arm { perception: Some("learned".into()), ..Arm::default() }, &cut).policy.heading_frame);
        assert!(model_spec(&Arm { heading_frame: Some(true), ..Arm::default() }, &TaskPolicy::default()).policy.heading_frame);
        assert_eq!(model_spec(&Arm { heading_frame: Some(false), ..Arm::default() }, &cut).policy, model_spec(&Arm::default(), &TaskPolicy::default()).policy);
        assert_eq!(describe(&Arm { heading_frame: Some(true), ..Arm::default() }, &Arm::default(), &TaskPolicy::default()), "deltas in the gripper's heading frame");
    }

    #[test]
    fn a_tasks_target_keypoints_reach_the_oracle_arms_only() {
        let cut = TaskPolicy { k_target: Some(4), tracker: Some("lk-depth".into()), ..TaskPolicy::default() };
        let t = |a: Arm| {
            let m = model_spec(&a, &cut);
            (m.perception.tracker, m.perception.config.k_target)
        };
        assert_eq!(t(Arm::default()), ("lk-depth".to_string(), 4));
        assert_eq!(t(Arm { perception: Some("learned".into()), ..Arm::default() }), ("lk".to_string(), 0));
        // An arm pinning the paper's prompts (the shipped control) is the control it was.
        assert_eq!(t(Arm { k_target: Some(0), tracker: Some("lk".into()), ..Arm::default() }), ("lk".to_string(), 0));
        let pinned = Arm { k_target: Some(0), ..Arm::default() };
        assert_eq!(serde_json::to_string(&model_spec(&pinned, &cut)).unwrap(), serde_json::to_string(&model_spec(&Arm::default(), &TaskPolicy::default())).unwrap());
    }
}
