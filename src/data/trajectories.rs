//! Keypoint trajectories of demonstrations: the scripted expert acts in the simulator while
//! the keypoint pipeline (the policy's own backend, never ground truth unless that backend is
//! the oracle) runs on the rendered frames. Parallel over demonstrations and deterministic:
//! each one depends on its seed alone, and the list is in seed order.

use std::sync::Arc;

use indicatif::ProgressBar;
use rayon::prelude::*;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::env::{Env, SimEnv};
use crate::error::{Error, Result};
use crate::keypoints::{PerceptionSpec, Reference};
use crate::policy::features::KeypointFrame;
use crate::policy::train::Demo;
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::task::Task;

/// Runs the expert on seen instance `index` with `seed`, the pipeline on every frame; `None`
/// when the expert failed (failed demonstrations are not imitated).
pub fn demo(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut crate::keypoints::Pipeline, reference: &Reference, index: usize, seed: u64, renderer: &mut Renderer) -> Result<Option<Demo>> {
    let mut env = SimEnv::new(task.clone(), scene, robot, Split::Seen, index, seed, renderer)?;
    let (mut frames, mut actions) = (Vec::new(), Vec::new());
    while !env.done() {
        let first = frames.is_empty();
        let obs = env.observe(first || pipe.tracking_needs_truth())?;
        let kp = if first { pipe.start(&obs, reference)?.keypoints } else { pipe.step(&obs)?.0 };
        frames.push(KeypointFrame::new(&kp, obs.frame.width, obs.frame.height, obs.gripper));
        let a = env.expert_action();
        actions.push([a.ee_delta[0], a.ee_delta[1], a.ee_delta[2], a.ee_delta[3], a.ee_delta[4], a.ee_delta[5], a.gripper]);
        env.step(&a)?;
    }
    let instance = env.world.object_spec(env.state.main).name.clone();
    Ok(env.rubric.complete().then_some(Demo { seed, instance, frames, actions }))
}

/// `n` demonstrations on seeds `seed0..seed0 + n` (seen instances in turn); returns the
/// successful ones in seed order.
pub fn collect(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, spec: &PerceptionSpec, reference: &Reference, n: usize, seed0: u64, bar: &ProgressBar) -> Result<Vec<Demo>> {
    let n_seen = task.config().objects.seen.len();
    if n_seen == 0 {
        return Err(Error::invalid(&task.config().source, "objects.seen", "needs an instance to demonstrate on"));
    }
    let out: Vec<Option<Demo>> = (0..n)
        .into_par_iter()
        .map_init(
            || Renderer::new(Backend::Auto).and_then(|r| Ok((r, spec.build()?))),
            |worker, i| {
                let (renderer, pipe) = worker.as_mut().map_err(|e| Error::Runtime(format!("demo worker: {e}")))?;
                let d = demo(task, scene, robot, pipe, reference, i % n_seen, seed0 + i as u64, renderer);
                bar.inc(1);
                d
            },
        )
        .collect::<Result<_>>()?;
    Ok(out.into_iter().flatten().collect())
}
