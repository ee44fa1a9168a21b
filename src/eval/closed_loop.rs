//! Closed-loop evaluation: an agent acts in the simulator from the camera and robot state
//! alone, the task's rubric scores it. Episodes run in parallel, each from its own seed, and
//! come back in (split, seed) order, so the table is the same at any thread count.
//!
//! An episode record holds only what the seed determines (byte-for-byte reproducible); the
//! step-time breakdown, which the machine determines, is kept beside it.

use std::sync::Arc;
use std::time::Instant;

use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::env::{Env, Observation, SimEnv};
use crate::error::{Error, Result};
use crate::policy::{Agent, AgentStep};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::task::Task;

/// Policy evaluation seeds: disjoint from demonstrations (0, 1, …) and from the experts' own
/// evaluation seeds.
pub const POLICY_SEED_BASE: u64 = 200_000;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub task: String,
    /// Which policy (e.g. `gated`, `no-gating`).
    pub variant: String,
    pub split: Split,
    pub instance: String,
    pub seed: u64,
    pub success: bool,
    pub subgoal_names: Vec<String>,
    pub subgoals: Vec<bool>,
    pub first_step: Vec<Option<usize>>,
    pub steps: usize,
    /// Why the episode stopped early (e.g. a NaN action), if it did.
    pub error: Option<String>,
    pub k_eff_mean: f32,
    /// Per step: K_eff and the gate weights (rounded to 1e-4).
    pub k_eff: Vec<f32>,
    pub gates: Vec<Vec<f32>>,
}

/// Mean milliseconds per control step spent in each part of the loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepTimes {
    pub task: String,
    pub variant: String,
    pub split: Split,
    pub seed: u64,
    pub render_ms: f64,
    pub perception_ms: f64,
    pub policy_ms: f64,
    pub physics_ms: f64,
    pub first_frame_ms: f64,
}

fn round4(v: f32) -> f32 {
    (v * 1e4).round() / 1e4
}

/// What a recorder sees each step (for rerun recordings).
pub struct StepView<'a> {
    pub step: usize,
    pub obs: &'a Observation,
    pub agent: &'a AgentStep,
    pub tcp: [f64; 3],
}

/// One episode of `agent` on instance `index` of `split`; a NaN or infinite action ends it as
/// a failure with the reason recorded (the sub-goals reached so far are kept).
#[allow(clippy::too_many_arguments)]
pub fn episode(
    task: &Arc<dyn Task>,
    scene: &SceneConfig,
    robot: &Arc<Robot>,
    agent: &mut dyn Agent,
    variant: &str,
    split: Split,
    index: usize,
    seed: u64,
    renderer: &mut Renderer,
    mut recorder: Option<&mut dyn FnMut(&StepView) -> Result<()>>,
) -> Result<(EpisodeRecord, StepTimes)> {
    let mut env = SimEnv::new(task.clone(), scene, robot, split, index, seed, renderer)?;
    agent.reset();
    let (mut k_eff, mut gates, mut error) = (Vec::new(), Vec::new(), None);
    let mut times = StepTimes { task: task.config().name.clone(), variant: variant.into(), split, seed, render_ms: 0.0, perception_ms: 0.0, policy_ms: 0.0, physics_ms: 0.0, first_frame_ms: 0.0 };
    while !env.done() {
        let t = Instant::now();
        let obs = env.observe(agent.needs_truth())?;
        times.render_ms += t.elapsed().as_secs_f64() * 1e3;
        let step = agent.act(&obs)?;
        if env.steps == 0 {
            times.first_frame_ms = step.perception_ms;
        } else {
            times.perception_ms += step.perception_ms;
        }
        times.policy_ms += step.policy_ms;
        k_eff.push(round4(step.k_eff()));
        gates.push(step.gate.iter().map(|&g| round4(g)).collect());
        if let Some(rec) = recorder.as_mut() {
            let p = env.world.tcp_pose().translation.vector;
            rec(&StepView { step: env.steps, obs: &obs, agent: &step, tcp: [p.x, p.y, p.z] })?;
        }
        if let Err(e) = step.action.validate() {
            error = Some(format!("step {}: {e}", env.steps));
            break;
        }
        let t = Instant::now();
        env.step(&step.action)?;
        times.physics_ms += t.elapsed().as_secs_f64() * 1e3;
    }
    let n = env.steps.max(1) as f64;
    times.render_ms /= n;
    times.policy_ms /= n;
    times.physics_ms /= n;
    times.perception_ms /= (env.steps.max(2) - 1) as f64;
    let record = EpisodeRecord {
        task: task.config().name.clone(),
        variant: variant.into(),
        split,
        instance: env.world.object_spec(env.state.main).name.clone(),
        seed,
        success: env.rubric.complete() && error.is_none(),
        subgoal_names: task.subgoals().iter().map(|s| s.to_string()).collect(),
        subgoals: env.rubric.reached(),
        first_step: env.rubric.first_step.clone(),
        steps: env.steps,
        error,
        k_eff_mean: round4(if k_eff.is_empty() { 0.0 } else { k_eff.iter().sum::<f32>() / k_eff.len() as f32 }),
        k_eff,
        gates,
    };
    Ok((record, times))
}

/// `n` episodes per split on seeds `POLICY_SEED_BASE + i` (instances in turn), with one
/// renderer and agent per worker thread (`make_agent` builds them).
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    task: &Arc<dyn Task>,
    scene: &SceneConfig,
    robot: &Arc<Robot>,
    make_agent: &(dyn Fn() -> Result<Box<dyn Agent>> + Sync),
    variant: &str,
    splits: &[Split],
    n: usize,
    bar: &ProgressBar,
) -> Result<Vec<(EpisodeRecord, StepTimes)>> {
    let jobs: Vec<(Split, usize)> = splits.iter().flat_map(|&s| (0..n).map(move |i| (s, i))).collect();
    for &s in splits {
        if task.config().objects.get(s).is_empty() {
            return Err(Error::invalid(&task.config().source, format!("objects.{}", s.name()), "has no instances to evaluate on"));
        }
    }
    jobs.into_par_iter()
        .map_init(
            || Renderer::new(Backend::Auto).and_then(|r| Ok((r, make_agent()?))),
            |worker, (split, i)| {
                let (renderer, agent) = worker.as_mut().map_err(|e| Error::Runtime(format!("evaluation worker: {e}")))?;
                let k = task.config().objects.get(split).len();
                let r = episode(task, scene, robot, agent.as_mut(), variant, split, i % k, POLICY_SEED_BASE + i as u64, renderer, None);
                bar.inc(1);
                r
            },
        )
        .collect::<Vec<Result<_>>>()
        .into_iter()
        // The first failure in job order, whatever thread hit it first.
        .collect()
}
