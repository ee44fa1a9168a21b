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
        .collect::<Vec<Result<_>>>()
        .into_iter()
        .collect::<Result<_>>()?;
    Ok(out.into_iter().flatten().collect())
}

/// Keypoint trajectories of recorded demonstrations (`afford2act demos` files in `dir`): each
/// episode is reset from its seed and its recorded actions are replayed while the pipeline
/// runs on the re-rendered frames. The simulator is deterministic, so the replay must end
/// where the recording did; a file from another version of the scene is an error naming it.
pub fn from_files(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, spec: &PerceptionSpec, reference: &Reference, dir: &std::path::Path, bar: &ProgressBar) -> Result<Vec<Demo>> {
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::Runtime(format!("{}: no demonstration files (episode_*.safetensors)", dir.display())));
    }
    bar.set_length(files.len() as u64);
    let out: Vec<Option<Demo>> = files
        .par_iter()
        .map_init(
            || Renderer::new(Backend::Auto).and_then(|r| Ok((r, spec.build()?))),
            |worker, path| {
                let (renderer, pipe) = worker.as_mut().map_err(|e| Error::Runtime(format!("demo worker: {e}")))?;
                let ep = crate::data::read_episode(path)?;
                let d = replay(task, scene, robot, pipe, reference, &ep, path, renderer);
                bar.inc(1);
                d
            },
        )
        .collect::<Vec<Result<_>>>()
        .into_iter()
        // The first failure in file order, whatever thread hit it first.
        .collect::<Result<_>>()?;
    Ok(out.into_iter().flatten().collect())
}

#[allow(clippy::too_many_arguments)]
fn replay(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut crate::keypoints::Pipeline, reference: &Reference, ep: &crate::data::Episode, path: &std::path::Path, renderer: &mut Renderer) -> Result<Option<Demo>> {
    let m = &ep.meta;
    if m.task != task.config().name {
        return Err(Error::invalid(path, "task", format!("is '{}', training '{}'", m.task, task.config().name)));
    }
    if !m.success {
        return Ok(None);
    }
    let index = task.config().objects.get(m.split).iter().position(|i| crate::sim::objects::families::build(&i.family, i.seed).is_some_and(|s| s.name == m.instance));
    let index = index.ok_or_else(|| Error::invalid(path, "instance", format!("'{}' is not a {} instance of this task file", m.instance, m.split.name())))?;
    let (_, actions) = &ep.arrays["action"];
    let (_, tcp) = &ep.arrays["tcp"];
    let mut env = SimEnv::new(task.clone(), scene, robot, m.split, index, m.seed, renderer)?;
    let (mut frames, mut acts) = (Vec::new(), Vec::new());
    for t in 0..m.steps {
        let first = t == 0;
        let obs = env.observe(first || pipe.tracking_needs_truth())?;
        let kp = if first { pipe.start(&obs, reference)?.keypoints } else { pipe.step(&obs)?.0 };
        frames.push(KeypointFrame::new(&kp, obs.frame.width, obs.frame.height, obs.gripper));
        let a: [f32; 7] = std::array::from_fn(|k| actions[7 * t + k]);
        acts.push(a);
        env.step(&crate::env::Action { ee_delta: std::array::from_fn(|k| a[k]), gripper: a[6] })?;
    }
    let end = env.world.tcp_pose().translation.vector;
    let rec = &tcp[7 * (m.steps - 1)..7 * (m.steps - 1) + 3];
    let drift = ((end.x - rec[0] as f64).powi(2) + (end.y - rec[1] as f64).powi(2) + (end.z - rec[2] as f64).powi(2)).sqrt();
    if drift > 1e-4 {
        return Err(Error::invalid(path, "tcp", format!("the replay ends {:.1} mm from the recording: recorded with another scene, task or version", drift * 1e3)));
    }
    Ok(Some(Demo { seed: m.seed, instance: m.instance.clone(), frames, actions: acts }))
}
