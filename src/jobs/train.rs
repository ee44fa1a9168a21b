//! `train`: expert demonstrations (live, or recorded files replayed) → keypoint trajectories
//! from the policy's own perception → behaviour cloning → a checkpoint.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use indicatif::ProgressBar;

use crate::config::SceneConfig;
use crate::data::trajectories;
use crate::error::Result;
use crate::keypoints::{PerceptionSpec, Reference};
use crate::policy::checkpoint::{CheckpointMeta, FORMAT, git_commit};
use crate::policy::train::{self, Demo, TrainConfig};
use crate::policy::{Checkpoint, KeypointPolicy, PolicyConfig};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::task::Task;

/// The task's reference keypoints (first frame of seen demo 0) with `perception`.
fn task_reference(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, perception: &PerceptionSpec) -> Result<Reference> {
    let mut renderer = Renderer::new(Backend::Auto)?;
    let mut pipe = perception.build()?;
    Ok(crate::jobs::keypoints::reference(task, scene, robot, &mut pipe, &mut renderer)?.0)
}

/// The task's reference keypoints (first frame of seen demo 0) and `demos` expert
/// demonstrations (seeds 0…) as keypoint trajectories from `perception` on the rendered frames.
pub fn demonstrations(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, perception: &PerceptionSpec, demos: usize, tc: &TrainConfig, bar: &ProgressBar) -> Result<(Reference, Vec<Demo>)> {
    crate::task::hygiene::check_training(task.config(), scene, &crate::keypoints::registry::learned_models(&perception.perception))?;
    let reference = task_reference(task, scene, robot, perception)?;
    let all = trajectories::collect(task, scene, robot, perception, &reference, demos, 0, tc, bar)?;
    if all.is_empty() {
        return Err(crate::Error::Runtime(format!("{}: none of the {demos} expert demonstrations succeeded", task.config().name)));
    }
    Ok((reference, all))
}

/// The reference keypoints and the keypoint trajectories of recorded demonstrations in `dir`
/// (replayed from their seeds and actions, see `trajectories::from_files`).
pub fn recorded_demonstrations(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, perception: &PerceptionSpec, dir: &Path, bar: &ProgressBar) -> Result<(Reference, Vec<Demo>)> {
    crate::task::hygiene::check_training(task.config(), scene, &crate::keypoints::registry::learned_models(&perception.perception))?;
    let reference = task_reference(task, scene, robot, perception)?;
    let all = trajectories::from_files(task, scene, robot, perception, &reference, dir, bar)?;
    if all.is_empty() {
        return Err(crate::Error::Runtime(format!("{}: no successful demonstrations to train on", dir.display())));
    }
    Ok((reference, all))
}

/// Trains a policy on keypoint demonstrations. `progress(step, steps, loss)` reports training.
pub fn fit(task: &dyn Task, reference: &Reference, demos: &[Demo], perception: &PerceptionSpec, policy: PolicyConfig, tc: &TrainConfig, progress: &(dyn Fn(usize, usize, f32) + Sync)) -> Result<Checkpoint> {
    // The privileged diagnostic's state points are object tokens too (as many per frame as
    // the task's `expert_reads` gives).
    let extra = match (perception.config.privileged, demos.first().and_then(|d| d.frames.first())) {
        (true, Some(f)) => f.points.len().saturating_sub(reference.anchors.len() + policy.n_ee),
        _ => 0,
    };
    let policy = PolicyConfig { k_object: reference.anchors.len() + extra, ..policy };
    let (tr, val) = train::split_demos(demos, tc.val_fraction);
    let normalizer = train::fit_normalizer(&policy, tr)?;
    let mut model = KeypointPolicy::init(policy.clone(), tc.seed)?;
    let summary = train::train(&mut model, &normalizer, tr, val, tc, progress)?;
    let meta = CheckpointMeta {
        format: FORMAT,
        agent: "keypoint".into(),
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

/// Seeds of DAgger round `round` (1, 2, …): `[10000 · round, 10000 · round + n)`, inside the
/// training range and clear of the demonstrations' seeds (0…) and of every other round's.
pub fn dagger_seed0(round: usize, n: usize) -> Result<u64> {
    let seed0 = 10_000 * round as u64;
    if round == 0 || n > 10_000 || seed0 + n as u64 > crate::eval::protocol::TRAIN_DEMOS.end {
        return Err(crate::Error::Runtime(format!("DAgger round {round} with {n} episodes: rounds are 1 to 9, at most 10000 episodes each (the training seeds)")));
    }
    Ok(seed0)
}

/// `fit`, then `tc.dagger` DAgger rounds: the current policy drives `tc.dagger_episodes`
/// training-seed episodes (as many as `demos` when 0), the expert labels every visited state,
/// and the policy is refit from scratch on all of it. The last round's policy is returned; its
/// validation loss is measured on the same held-out expert demonstrations as the first fit's,
/// since the policy's own episodes go first in the training set and the demonstrations' split
/// takes its validation demos from the end.
#[allow(clippy::too_many_arguments)]
pub fn learn(
    task: &Arc<dyn Task>,
    scene: &SceneConfig,
    robot: &Arc<Robot>,
    reference: &Reference,
    demos: &[Demo],
    perception: &PerceptionSpec,
    policy: PolicyConfig,
    tc: &TrainConfig,
    progress: &dyn crate::jobs::Progress,
) -> Result<Checkpoint> {
    let name = task.config().name.clone();
    let fit_shown = |data: &[Demo], round: usize| {
        let what = if round == 0 { format!("{name}: training") } else { format!("{name}: training, DAgger round {round}") };
        let bar = progress.phase(&what, 1);
        // The phase's own name (a suite tags it with the training seed) heads the loss.
        let what = bar.message();
        let ckpt = fit(task.as_ref(), reference, data, perception, policy.clone(), tc, &|s, steps, l| {
            bar.set_length(steps as u64);
            bar.set_position(s as u64 + 1);
            bar.set_message(format!("{what} (loss {l:.3})"));
        });
        bar.finish_and_clear();
        ckpt
    };
    let n = if tc.dagger_episodes > 0 { tc.dagger_episodes } else { demos.len() };
    if tc.dagger > 0 {
        // Refused before any training: the last round's seeds must fit the training range.
        dagger_seed0(tc.dagger, n)?;
    }
    let mut ckpt = fit_shown(demos, 0)?;
    let mut gathered: Vec<Demo> = Vec::new();
    for round in 1..=tc.dagger {
        let seed0 = dagger_seed0(round, n)?;
        let bar = progress.phase(&format!("{name}: DAgger round {round}, {n} policy episodes"), n as u64);
        let driver = Arc::new(ckpt);
        gathered.extend(trajectories::collect_on_policy(task, scene, robot, &driver, n, seed0, &bar)?);
        bar.finish_and_clear();
        let all: Vec<Demo> = gathered.iter().chain(demos).cloned().collect();
        ckpt = fit_shown(&all, round)?;
        ckpt.meta.summary.policy_episodes = gathered.len();
    }
    Ok(ckpt)
}

/// Writes the checkpoint and its loss curves beside it (`<stem>.losses.svg`).
pub fn save(ckpt: &Checkpoint, path: &Path) -> Result<()> {
    ckpt.save(path)?;
    crate::eval::plots::losses(&path.with_extension("losses.svg"), &format!("{}: policy training", ckpt.meta.task), &ckpt.meta.summary)
}

/// `demonstrations` then `learn` (quietly).
#[allow(clippy::too_many_arguments)]
pub fn train_policy(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, perception: &PerceptionSpec, policy: PolicyConfig, tc: &TrainConfig, demos: usize, demo_bar: &ProgressBar) -> Result<Checkpoint> {
    let (reference, all) = demonstrations(task, scene, robot, perception, demos, tc, demo_bar)?;
    learn(task, scene, robot, &reference, &all, perception, policy, tc, &crate::jobs::Quiet)
}

pub struct TrainArgs {
    pub task: PathBuf,
    pub scene: Option<PathBuf>,
    pub demos: usize,
    pub demos_dir: Option<PathBuf>,
    /// The `--perception` name, and the pipeline settings but for `k_target`.
    pub perception: String,
    pub pipeline: crate::keypoints::PipelineConfig,
    /// The explicit `--tracker` and `--k-target`, where given; the task file's `[policy]`
    /// table decides the rest (`TaskPolicy::targets`).
    pub targets: (Option<String>, Option<usize>),
    /// `policy`'s proprioception is replaced by the task file's `[policy]` table resolved
    /// against these explicit choices (`TaskPolicy::resolve`).
    pub policy: PolicyConfig,
    /// The explicit `--proprio`, `--proprio-held` and `--proprio-open`, where given.
    pub proprio: (Option<crate::policy::Proprio>, Option<bool>, Option<bool>),
    /// The explicit `--members`, where given; else the task file's (`TaskPolicy::members`).
    pub members: Option<usize>,
    pub train: TrainConfig,
    pub out: PathBuf,
}

/// `train`: demonstrations, then `fit`, then the checkpoint at `out`.
pub fn run(a: &TrainArgs) -> Result<()> {
    let s = crate::jobs::Setup::load(&a.task, a.scene.as_deref())?;
    let (tracker, k_target) = s.task.config().policy.targets(&a.perception, a.targets.0.as_deref(), a.targets.1);
    let perception = PerceptionSpec { perception: a.perception.clone(), tracker, config: crate::keypoints::PipelineConfig { k_target, ..a.pipeline } };
    let dbar = crate::jobs::bar(a.demos as u64, "demonstrations");
    let (reference, data) = match &a.demos_dir {
        Some(dir) => recorded_demonstrations(&s.task, &s.scene, &s.robot, &perception, dir, &dbar)?,
        None => demonstrations(&s.task, &s.scene, &s.robot, &perception, a.demos, &a.train, &dbar)?,
    };
    dbar.finish_and_clear();
    let (proprio, proprio_held, proprio_open) = s.task.config().policy.resolve(a.proprio.0, a.proprio.1, a.proprio.2);
    let table = &s.task.config().policy;
    let policy = PolicyConfig { proprio, proprio_held, proprio_open, members: table.members(a.members), heading_frame: table.heading_frame(&a.perception, a.policy.heading_frame.then_some(true)), ..a.policy.clone() };
    let ckpt = learn(&s.task, &s.scene, &s.robot, &reference, &data, &perception, policy, &a.train, &crate::jobs::Bars)?;
    save(&ckpt, &a.out)?;
    let m = &ckpt.meta.summary;
    println!(
        "{}: {} train + {} validation demos{}, {} samples, {} parameters, {} steps in {:.1} s (kept step {}); loss {:.4} -> {:.4}{}; written to {}",
        s.name(),
        m.train_demos,
        m.val_demos,
        if m.policy_episodes > 0 { format!(" ({} of them policy episodes from {} DAgger rounds)", m.policy_episodes, a.train.dagger) } else { String::new() },
        m.samples,
        m.parameters,
        m.steps,
        m.seconds,
        m.selected_step,
        m.losses.first().map_or(f32::NAN, |l| l.1),
        m.losses.last().map_or(f32::NAN, |l| l.1),
        m.val_losses.last().map_or(String::new(), |v| format!(", validation {:.4}", v.1)),
        a.out.with_extension("safetensors").display()
    );
    Ok(())
}
