//! Demonstrations → keypoint trajectories → policy → closed-loop episodes, for one task
//! (`train_policy`, `evaluate_policy`) and for the benchmark suites (`quick`, `paper`).

use std::path::{Path, PathBuf};
use std::time::Instant;
use std::sync::Arc;

use indicatif::ProgressBar;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::data::trajectories;
use crate::error::Result;
use crate::eval::closed_loop::{self, EpisodeRecord, StepTimes};
use crate::eval::report::{self, Table};
use crate::keypoints::{PerceptionSpec, Reference};
use crate::policy::checkpoint::{CheckpointMeta, FORMAT, git_commit};
use crate::policy::train::{self, Demo, TrainConfig};
use crate::policy::{Agent, Checkpoint, KeypointAgent, KeypointPolicy, PolicyConfig};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::task::Task;

/// The task's reference keypoints (first frame of seen demo 0) with `perception`.
fn task_reference(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, perception: &PerceptionSpec) -> Result<Reference> {
    let mut renderer = Renderer::new(Backend::Auto)?;
    let mut pipe = perception.build()?;
    Ok(crate::eval::keypoints::reference(task.as_ref(), scene, robot, &mut pipe, &mut renderer)?.0)
}

/// The task's reference keypoints (first frame of seen demo 0) and `demos` expert
/// demonstrations (seeds 0…) as keypoint trajectories from `perception` on the rendered frames.
pub fn demonstrations(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, perception: &PerceptionSpec, demos: usize, bar: &ProgressBar) -> Result<(Reference, Vec<Demo>)> {
    let reference = task_reference(task, scene, robot, perception)?;
    let all = trajectories::collect(task, scene, robot, perception, &reference, demos, 0, bar)?;
    if all.is_empty() {
        return Err(crate::Error::Runtime(format!("{}: none of the {demos} expert demonstrations succeeded", task.config().name)));
    }
    Ok((reference, all))
}

/// The reference keypoints and the keypoint trajectories of recorded demonstrations in `dir`
/// (replayed from their seeds and actions, see `trajectories::from_files`).
pub fn recorded_demonstrations(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, perception: &PerceptionSpec, dir: &Path, bar: &ProgressBar) -> Result<(Reference, Vec<Demo>)> {
    let reference = task_reference(task, scene, robot, perception)?;
    let all = trajectories::from_files(task, scene, robot, perception, &reference, dir, bar)?;
    if all.is_empty() {
        return Err(crate::Error::Runtime(format!("{}: no successful demonstrations to train on", dir.display())));
    }
    Ok((reference, all))
}

/// Trains a policy on keypoint demonstrations. `progress(step, loss)` reports training.
pub fn fit(task: &dyn Task, reference: &Reference, demos: &[Demo], perception: &PerceptionSpec, policy: PolicyConfig, tc: &TrainConfig, progress: &dyn Fn(usize, f32)) -> Result<Checkpoint> {
    let policy = PolicyConfig { k_object: reference.anchors.len(), ..policy };
    let (tr, val) = train::split_demos(demos, tc.val_fraction);
    let normalizer = train::fit_normalizer(&policy, tr)?;
    let model = KeypointPolicy::init(policy.clone(), tc.seed)?;
    let summary = train::train(&model, &normalizer, tr, val, tc, progress)?;
    let meta = CheckpointMeta {
        format: FORMAT,
        task: task.config().name.clone(),
        policy,
        normalizer,
        reference: reference.clone(),
        perception: perception.clone(),
        train: tc.clone(),
        summary,
        git_commit: git_commit(),
    };
    Ok(Checkpoint { meta, policy: model })
}

/// `demonstrations` then `fit`.
#[allow(clippy::too_many_arguments)]
pub fn train_policy(
    task: &Arc<dyn Task>,
    scene: &SceneConfig,
    robot: &Arc<Robot>,
    perception: &PerceptionSpec,
    policy: PolicyConfig,
    tc: &TrainConfig,
    demos: usize,
    demo_bar: &ProgressBar,
    progress: &dyn Fn(usize, f32),
) -> Result<Checkpoint> {
    let (reference, all) = demonstrations(task, scene, robot, perception, demos, demo_bar)?;
    fit(task.as_ref(), &reference, &all, perception, policy, tc, progress)
}

/// Closed-loop episodes of a checkpoint: `n` per split.
pub fn evaluate_policy(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, ckpt: &Arc<Checkpoint>, variant: &str, splits: &[Split], n: usize, bar: &ProgressBar) -> Result<Vec<(EpisodeRecord, StepTimes)>> {
    let make = || -> Result<Box<dyn Agent>> { Ok(Box::new(KeypointAgent::new(ckpt.clone())?)) };
    closed_loop::evaluate(task, scene, robot, &make, variant, splits, n, bar)
}

/// A benchmark suite: which tasks, how many demonstrations, how long to train, how many
/// episodes per split, and whether to run the gating ablation.
#[derive(Debug, Clone)]
pub struct Suite {
    pub name: String,
    pub tasks: Vec<PathBuf>,
    pub demos: usize,
    pub train: TrainConfig,
    pub policy: PolicyConfig,
    pub episodes: usize,
    pub splits: Vec<Split>,
    pub ablation: bool,
    pub perception: PerceptionSpec,
}

impl Suite {
    /// Two quick tasks, a few demonstrations, short training, a few episodes per split: the
    /// README's first command and the CI regression gate.
    pub fn quick() -> Self {
        Suite {
            name: "quick".into(),
            tasks: vec!["tasks/lift.toml".into(), "tasks/kick.toml".into()],
            demos: 16,
            train: TrainConfig { steps: 300, ..TrainConfig::default() },
            policy: PolicyConfig::default(),
            episodes: 6,
            splits: Split::ALL.to_vec(),
            ablation: false,
            perception: PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: Default::default() },
        }
    }

    /// The paper's protocol: all six tasks, 40 demonstrations, 20 episodes per split, the
    /// gating ablation.
    pub fn paper() -> Self {
        Suite {
            name: "paper".into(),
            tasks: crate::task::TASKS.iter().map(|t| PathBuf::from(format!("tasks/{t}.toml"))).collect(),
            demos: 40,
            train: TrainConfig::default(),
            episodes: 20,
            ablation: true,
            ..Suite::quick()
        }
    }

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "quick" => Some(Suite::quick()),
            "paper" => Some(Suite::paper()),
            _ => None,
        }
    }
}

/// Progress reporting for a suite run: a bar per phase.
pub trait SuiteProgress {
    fn phase(&self, what: &str, len: u64) -> ProgressBar;
}

/// Runs a suite: per task, demonstrations, training (and the no-gating ablation), closed-loop
/// evaluation; checkpoints under `<out>/models/`, episode records appended to
/// `<out>/episodes.jsonl` as each task finishes, then the tables and plots.
pub fn run_suite(suite: &Suite, scene: Option<&Path>, out: &Path, progress: &dyn SuiteProgress) -> Result<Table> {
    let start = Instant::now();
    report::write_records(out, &[])?;
    let mut records = Vec::new();
    let mut notes = Vec::new();
    for path in &suite.tasks {
        let task = crate::task::load(path)?;
        let scene = SceneConfig::load(&scene.map(Path::to_path_buf).unwrap_or_else(|| task.config().scene_path()))?;
        let robot = Arc::new(Robot::load(&scene.robot_path())?);
        let name = task.config().name.clone();
        let bar = progress.phase(&format!("{name}: demonstrations"), suite.demos as u64);
        let (reference, demos) = demonstrations(&task, &scene, &robot, &suite.perception, suite.demos, &bar)?;
        bar.finish_and_clear();
        let variants: &[(&str, bool)] = if suite.ablation { &[("gated", true), ("no-gating", false)] } else { &[("gated", true)] };
        for &(variant, gating) in variants {
            let bar = progress.phase(&format!("{name}: training {variant}"), suite.train.steps as u64);
            let ckpt = fit(task.as_ref(), &reference, &demos, &suite.perception, PolicyConfig { gating, ..suite.policy.clone() }, &suite.train, &|s, l| {
                bar.set_position(s as u64 + 1);
                bar.set_message(format!("{name}: training {variant} (loss {l:.3})"));
            })?;
            bar.finish_and_clear();
            ckpt.save(&out.join("models").join(format!("{name}_{variant}")))?;
            let s = &ckpt.meta.summary;
            notes.push(format!(
                "{name} / {variant}: {} of {} demonstrations succeeded and were used ({} train, {} validation), K = {} + {}, {} parameters, {} steps in {:.1} s, final loss {:.3}{}",
                demos.len(), suite.demos, s.train_demos, s.val_demos, ckpt.meta.policy.k_object, ckpt.meta.policy.n_ee, s.parameters, suite.train.steps, s.seconds,
                s.losses.last().map_or(f32::NAN, |l| l.1),
                s.val_losses.last().map_or(String::new(), |v| format!(" (validation {:.3})", v.1)),
            ));
            let ckpt = Arc::new(ckpt);
            let bar = progress.phase(&format!("{name}: evaluating {variant}"), (suite.episodes * suite.splits.len()) as u64);
            let res = evaluate_policy(&task, &scene, &robot, &ckpt, variant, &suite.splits, suite.episodes, &bar)?;
            bar.finish_and_clear();
            report::append_records(out, &res)?;
            records.extend(res.into_iter().map(|r| r.0));
        }
    }
    let m = crate::bench::machine();
    let table = Table {
        suite: suite.name.clone(),
        machine: format!("{} ({} cores, {})", m.cpu, m.cores, m.profile),
        perception: format!("affordance and features `{}`, tracker `{}` (oracle = ground truth, an upper bound)", suite.perception.perception, suite.perception.tracker),
        wall_seconds: start.elapsed().as_secs_f64(),
        notes,
        rows: report::rows(&records),
    };
    report::write(out, &table)?;
    Ok(table)
}
