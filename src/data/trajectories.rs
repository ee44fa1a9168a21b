//! Keypoint trajectories of demonstrations: the scripted expert (or a recorded episode's
//! actions) acts in the simulator while the keypoint pipeline (the policy's own backend,
//! never ground truth unless that backend is the oracle) runs on the rendered frames.
//! Parallel over demonstrations and deterministic: each one depends on its seed alone, and
//! the list is in seed order.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use indicatif::ProgressBar;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::keypoints::{PerceptionSpec, Pipeline, Reference};
use crate::policy::Checkpoint;
use crate::policy::agent::KeypointAgent;
use crate::policy::features::KeypointFrame;
use crate::policy::train::{Demo, TrainConfig};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::task::{SimEnv, Task};
use crate::types::{Action, Agent, Decision, Needs, Observation, Privileged, RolloutOptions, rollout};

/// Where the labelled actions come from.
enum Source<'a> {
    /// The task's scripted expert, live.
    Expert,
    /// A recorded episode's actions ([T, 7]).
    Recorded(&'a [f32]),
}

/// Where the frames' keypoints come from.
enum Eyes<'a> {
    /// The labeller's own pipeline, matching `Reference` on the first frame.
    Own(&'a mut Pipeline, &'a Reference),
    /// DAgger: the driving policy's own keypoints (one perception pass a step); its actions
    /// are the executed ones, the label stays the expert's.
    Driver(&'a mut KeypointAgent),
}

/// An agent that runs the pipeline on every frame and acts as its source does: the keypoint
/// trajectory and the actions are the demonstration.
struct Labeller<'a> {
    eyes: Eyes<'a>,
    source: Source<'a>,
    frames: Vec<KeypointFrame>,
    actions: Vec<[f32; 7]>,
    /// DART: noise on the executed translation (the label stays the expert's action).
    dart: Option<(Normal<f32>, ChaCha8Rng)>,
}

impl Agent for Labeller<'_> {
    fn needs(&self) -> Needs {
        let pipe = match &self.eyes {
            Eyes::Own(p, _) => &**p,
            Eyes::Driver(d) => &d.pipeline,
        };
        // Depth with every frame whatever the policy to come reads: the keypoint trajectory is
        // the same either way (the colour image is), and a `depth` policy can train on it.
        Needs {
            frames: true,
            truth_first: true,
            truth_tracking: pipe.tracking_needs_truth(),
            tracking_depth_only: pipe.tracking_reads_depth_only(),
            privileged: matches!(self.source, Source::Expert),
            depth: true,
        }
    }

    fn reset(&mut self) {
        self.frames.clear();
        self.actions.clear();
        if let Eyes::Driver(d) = &mut self.eyes {
            d.reset();
        }
    }

    fn act(&mut self, obs: &Observation, privileged: Option<&mut dyn Privileged>) -> Result<Decision> {
        let (kp, driven) = match &mut self.eyes {
            Eyes::Driver(d) => {
                let a = d.act(obs, None)?.action;
                (d.keypoints().cloned().ok_or_else(|| Error::Runtime("the driving policy gave no keypoints".into()))?, Some(a))
            }
            Eyes::Own(pipe, reference) if self.frames.is_empty() => (pipe.start(obs, reference)?.keypoints, None),
            Eyes::Own(pipe, _) => (pipe.step(obs)?.0, None),
        };
        self.frames.push(KeypointFrame::observed(&kp, obs));
        let action = match self.source {
            Source::Expert => privileged.ok_or_else(|| Error::Runtime("demonstrations need the simulator's expert".into()))?.expert_action()?,
            Source::Recorded(a) => {
                let t = self.actions.len();
                let row = a.get(7 * t..7 * t + 7).ok_or_else(|| Error::Runtime(format!("recorded episode has no action for step {t}")))?;
                Action::from_array(std::array::from_fn(|k| row[k]))
            }
        };
        self.actions.push(action.to_array());
        if let Some(a) = driven {
            return Ok(Decision::new(a));
        }
        let mut executed = action;
        if let Some((noise, rng)) = &mut self.dart {
            for v in &mut executed.ee_delta[..3] {
                *v += noise.sample(rng);
            }
        }
        Ok(Decision::new(executed))
    }
}

/// Runs the expert on seen instance `index` with `seed`, the pipeline on every frame; `None`
/// when the expert failed (failed demonstrations are not imitated). `dart` > 0 perturbs the
/// executed steps (seeded from the episode's seed).
#[allow(clippy::too_many_arguments)]
fn demo(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut Pipeline, reference: &Reference, index: usize, seed: u64, tc: &TrainConfig, renderer: &mut Renderer) -> Result<Option<Demo>> {
    let dart = tc.dart;
    let mut env = SimEnv::new(task.clone(), scene, robot.clone(), Some(renderer));
    let noise = if dart > 0.0 {
        let n = Normal::new(0.0f32, dart).map_err(|e| Error::Runtime(format!("DART noise {dart}: {e}")))?;
        Some((n, ChaCha8Rng::seed_from_u64(seed ^ 0xDA27_0000_0000_0000)))
    } else {
        None
    };
    let mut agent = Labeller { eyes: Eyes::Own(pipe, reference), source: Source::Expert, frames: Vec::new(), actions: Vec::new(), dart: noise };
    let opts = RolloutOptions { tail: tc.demo_tail, ..RolloutOptions::new(Split::Seen, index, seed) };
    let r = rollout(&mut env, &mut agent, &opts, &mut ())?;
    Ok(r.record.success.then_some(Demo { seed, instance: r.record.instance, frames: agent.frames, actions: agent.actions }))
}

/// `n` demonstrations on seeds `seed0..seed0 + n` (seen instances in turn), recorded as `tc`
/// asks (its DART noise and tail); returns the successful ones in seed order.
#[allow(clippy::too_many_arguments)]
pub fn collect(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, spec: &PerceptionSpec, reference: &Reference, n: usize, seed0: u64, tc: &TrainConfig, bar: &ProgressBar) -> Result<Vec<Demo>> {
    let dart = tc.dart;
    if !(dart.is_finite() && dart >= 0.0) {
        return Err(Error::Runtime(format!("DART noise must be a finite standard deviation ≥ 0 m, got {dart}")));
    }
    let n_seen = task.config().objects.seen.len();
    if n_seen == 0 {
        return Err(Error::invalid(&task.config().source, "objects.seen", "needs an instance to demonstrate on"));
    }
    let init = || Renderer::new(Backend::Auto).and_then(|r| Ok((r, spec.build()?)));
    let out = crate::par::map_ordered((0..n).collect(), init, |(renderer, pipe), i| demo(task, scene, robot, pipe, reference, i % n_seen, seed0 + i as u64, tc, renderer), bar)?;
    Ok(out.into_iter().flatten().collect())
}

/// DAgger's data: `n` episodes on seeds `seed0..seed0 + n` (seen instances in turn) driven by
/// the policy in `checkpoint` (its keypoints, from its own perception, are the frames), every visited state labelled with the scripted expert's action
/// there (the expert is stepped alongside, reading the simulator, so its label is its
/// correction from where the policy took the scene). Every episode is kept, failed or not:
/// the states a failing policy reaches are what the demonstrations lack.
#[allow(clippy::too_many_arguments)]
pub fn collect_on_policy(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, checkpoint: &Arc<Checkpoint>, n: usize, seed0: u64, bar: &ProgressBar) -> Result<Vec<Demo>> {
    let n_seen = task.config().objects.seen.len();
    if n_seen == 0 {
        return Err(Error::invalid(&task.config().source, "objects.seen", "needs an instance to demonstrate on"));
    }
    let init = || Renderer::new(Backend::Auto).and_then(|r| Ok((r, KeypointAgent::new(checkpoint.clone())?)));
    crate::par::map_ordered(
        (0..n).collect(),
        init,
        |(renderer, driver), i| {
            let (index, seed) = (i % n_seen, seed0 + i as u64);
            let mut env = SimEnv::new(task.clone(), scene, robot.clone(), Some(renderer));
            let mut agent = Labeller { eyes: Eyes::Driver(driver), source: Source::Expert, frames: Vec::new(), actions: Vec::new(), dart: None };
            let r = rollout(&mut env, &mut agent, &RolloutOptions::new(Split::Seen, index, seed), &mut ())?;
            Ok(Demo { seed, instance: r.record.instance, frames: agent.frames, actions: agent.actions })
        },
        bar,
    )
}

/// Keypoint trajectories of recorded demonstrations (`afford2act demos` files in `dir`): each
/// episode is reset from its seed and its recorded actions are replayed while the pipeline
/// runs on the re-rendered frames. The simulator is deterministic, so the replay must end
/// where the recording did; a file from another version of the scene is an error naming it.
pub fn from_files(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, spec: &PerceptionSpec, reference: &Reference, dir: &Path, bar: &ProgressBar) -> Result<Vec<Demo>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::Runtime(format!("{}: no demonstration files (episode_*.safetensors)", dir.display())));
    }
    bar.set_length(files.len() as u64);
    let init = || Renderer::new(Backend::Auto).and_then(|r| Ok((r, spec.build()?)));
    let out = crate::par::map_ordered(
        files,
        init,
        |(renderer, pipe), path| {
            let ep = crate::data::read_episode(&path)?;
            replay(task, scene, robot, pipe, reference, &ep, &path, renderer)
        },
        bar,
    )?;
    Ok(out.into_iter().flatten().collect())
}

#[allow(clippy::too_many_arguments)]
fn replay(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut Pipeline, reference: &Reference, ep: &crate::data::Episode, path: &Path, renderer: &mut Renderer) -> Result<Option<Demo>> {
    let m = &ep.meta;
    if m.task != task.config().name {
        return Err(Error::invalid(path, "task", format!("is '{}', training '{}'", m.task, task.config().name)));
    }
    if !m.success {
        return Ok(None);
    }
    let index = task.config().objects.get(m.split).iter().position(|i| crate::sim::objects::families::build(&i.family, i.seed).is_some_and(|s| s.name == m.instance));
    let index = index.ok_or_else(|| Error::invalid(path, "instance", format!("'{}' is not a {} instance of this task file", m.instance, m.split.name())))?;
    if m.steps == 0 {
        return Err(Error::invalid(path, "steps", "the episode has no steps"));
    }
    let (_, actions) = &ep.arrays["action"];
    let (_, tcp) = &ep.arrays["tcp"];
    let mut env = SimEnv::new(task.clone(), scene, robot.clone(), Some(renderer));
    let mut agent = Labeller { eyes: Eyes::Own(pipe, reference), source: Source::Recorded(actions), frames: Vec::new(), actions: Vec::new(), dart: None };
    // Exactly the recorded steps: the recording ended where its episode did.
    let opts = RolloutOptions { max_steps: Some(m.steps), past_termination: true, ..RolloutOptions::new(m.split, index, m.seed) };
    rollout(&mut env, &mut agent, &opts, &mut ())?;
    let end = env.world().tcp_pose().translation.vector;
    let rec = &tcp[7 * (m.steps - 1)..7 * (m.steps - 1) + 3];
    let drift = ((end.x - rec[0] as f64).powi(2) + (end.y - rec[1] as f64).powi(2) + (end.z - rec[2] as f64).powi(2)).sqrt();
    if drift > 1e-4 {
        return Err(Error::invalid(path, "tcp", format!("the replay ends {:.1} mm from the recording: recorded with another scene, task or version", drift * 1e3)));
    }
    Ok(Some(Demo { seed: m.seed, instance: m.instance.clone(), frames: agent.frames, actions: agent.actions }))
}
