//! `bench --suite perception`: what the keypoint pipeline costs per episode on one CPU core,
//! with the learned nets on candle and on onnxruntime —
//! the first-frame stages (affordance per prompt, dense features, matching, tracker start)
//! and tracking the 19 points on each later frame — against the targets (50 ms and
//! 1 ms). Rendering and physics are outside the clock.

use std::path::Path;
use std::time::Instant;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::eval::protocol::EXPERT_DEVELOPMENT;
use crate::jobs::Progress;
use crate::jobs::bench::{Figure, median};
use crate::keypoints::{PerceptionSpec, Pipeline, PipelineConfig, Reference};
use crate::render::{Backend, Renderer};
use crate::task::{ExpertAgent, SimEnv};
use crate::types::{Decision, Hooks, Needs, RolloutOptions, Step, rollout};

/// Times the pipeline on an expert episode's frames, on a one-thread pool.
struct Timing<'a> {
    pipe: &'a mut Pipeline,
    reference: &'a Reference,
    pool: &'a rayon::ThreadPool,
    first: Vec<f64>,
    aff: Vec<f64>,
    feat: Vec<f64>,
    track: Vec<f64>,
}

impl<A: ?Sized> Hooks<SimEnv<'_>, A> for Timing<'_> {
    fn reset(&mut self, _: &SimEnv<'_>, step: &Step) -> Result<()> {
        let start = Instant::now();
        let ff = self.pool.install(|| self.pipe.start(&step.observation, self.reference))?;
        self.first.push(start.elapsed().as_secs_f64() * 1e3);
        self.aff.push(ff.times.affordance_ms);
        self.feat.push(ff.times.features_ms);
        Ok(())
    }

    fn stepped(&mut self, _: &SimEnv<'_>, step: &Step, _: &Decision) -> Result<()> {
        let start = Instant::now();
        self.pool.install(|| self.pipe.step(&step.observation))?;
        self.track.push(start.elapsed().as_secs_f64() * 1e3);
        Ok(())
    }
}

/// First-frame and tracking figures for one task's unseen split with the `perception`
/// backends and the Lucas–Kanade tracker: `episodes` first frames, `steps` tracked expert
/// steps after each. With `full_frame` the affordance stage looks at the whole image.
pub fn perception_rate(task_path: &Path, perception: &str, full_frame: bool, episodes: usize, steps: usize) -> Result<Vec<Figure>> {
    let s = crate::jobs::Setup::load(task_path, None)?;
    let t = &s.task;
    let spec = PerceptionSpec { perception: perception.into(), tracker: "lk".into(), config: PipelineConfig { full_frame, ..Default::default() } };
    let mut pipe = spec.build()?;
    let mut renderer = Renderer::new(Backend::Auto)?;
    // The reference (and the prompts' embeddings, made once per task) is set-up, not per episode.
    let (reference, _) = crate::jobs::keypoints::reference(t, &s.scene, &s.robot, &mut pipe, &mut renderer)?;
    // One core: candle's matrix and convolution kernels run on rayon's current pool.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().map_err(|e| Error::Runtime(format!("thread pool: {e}")))?;
    let truth = perception == "oracle";
    let n = t.config().objects.get(Split::Unseen).len().max(1);
    let mut timing = Timing { pipe: &mut pipe, reference: &reference, pool: &pool, first: Vec::new(), aff: Vec::new(), feat: Vec::new(), track: Vec::new() };
    let needs = Needs { frames: true, truth_first: truth, ..Needs::default() };
    {
        let mut env = s.env(Some(&mut renderer));
        for e in 0..episodes {
            let opts = RolloutOptions { max_steps: Some(steps), past_termination: true, ..RolloutOptions::new(Split::Unseen, e % n, EXPERT_DEVELOPMENT.seed(e)) };
            rollout(&mut env, &mut ExpertAgent::observing(needs), &opts, &mut timing)?;
        }
    }
    let Timing { first, aff, feat, track, .. } = timing;
    let name = format!("{}_{perception}{}", s.name(), if full_frame { "_fullframe" } else { "" });
    let looked = if full_frame { "the whole frame" } else { "the task's workspace" };
    Ok(vec![
        Figure::at_most(
            &format!("{name}_first_frame_ms"),
            median(first),
            "ms",
            Some(50.0),
            format!(
                "median of {episodes} unseen first frames, {} ({} prompts in {looked}: affordance {:.1} ms, features {:.1} ms), one core",
                pipe.label(),
                reference.prompts.len(),
                median(aff),
                median(feat)
            ),
        ),
        Figure::at_most(&format!("{name}_tracking_ms_per_step"), median(track), "ms", Some(1.0), format!("median over {} expert steps, {} points, one core", episodes * steps, reference.anchors.len() + 4)),
    ])
}

/// `bench --suite perception`: every task with the learned nets on candle and the same nets on
/// onnxruntime (`onnx`, side by side in one run), in its workspace and (the first frame only)
/// in the whole frame, for how much the workspace saves.
pub fn suite(_: &SceneConfig, short: bool, progress: &dyn Progress) -> Result<Vec<Figure>> {
    let (n, steps) = if short { (3, 5) } else { (10, 20) };
    let paths = crate::task::shipped_paths();
    let bar = progress.phase("tasks", 4 * paths.len() as u64);
    let mut figures = Vec::new();
    for path in paths {
        for backend in ["learned", "onnx"] {
            figures.extend(perception_rate(&path, backend, false, n, steps)?);
            bar.inc(1);
            figures.extend(perception_rate(&path, backend, true, n.min(3), 0)?.into_iter().take(1));
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    Ok(figures)
}
