//! `bench --suite perception`: what the keypoint pipeline costs per episode on one CPU core —
//! the first-frame stages (affordance per prompt, dense features, matching, tracker start)
//! and tracking the 19 points on each later frame — against the targets (50 ms and
//! 1 ms). Rendering and physics are outside the clock.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use crate::bench::{Figure, median};
use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::env::observe;
use crate::error::{Error, Result};
use crate::eval::experts::EVAL_SEED_BASE;
use crate::keypoints::{PerceptionSpec, PipelineConfig};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::sim::view::SceneView;
use crate::task::{self, episode};

/// First-frame and tracking figures for one task's unseen split with the `perception`
/// backends and the Lucas–Kanade tracker: `episodes` first frames, `steps` tracked expert
/// steps after each. With `full_frame` the affordance stage looks at the whole image.
pub fn perception_rate(task_path: &Path, perception: &str, full_frame: bool, episodes: usize, steps: usize) -> Result<Vec<Figure>> {
    let t = task::load(task_path)?;
    let scene = SceneConfig::load(&t.config().scene_path())?;
    let robot = Arc::new(Robot::load(&scene.robot_path())?);
    let spec = PerceptionSpec { perception: perception.into(), tracker: "lk".into(), config: PipelineConfig { full_frame, ..Default::default() } };
    let mut pipe = spec.build()?;
    let mut renderer = Renderer::new(Backend::Auto)?;
    // The reference (and the prompts' embeddings, made once per task) is set-up, not per episode.
    let (reference, _) = crate::eval::keypoints::reference(t.as_ref(), &scene, &robot, &mut pipe, &mut renderer)?;
    // One core: candle's matrix and convolution kernels run on rayon's current pool.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().map_err(|e| Error::Runtime(format!("thread pool: {e}")))?;
    let truth = perception == "oracle";
    let n = t.config().objects.get(Split::Unseen).len();
    let (mut first, mut aff, mut feat, mut track) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for e in 0..episodes {
        let (mut world, mut st, mut rng) = episode::reset(t.as_ref(), &scene, &robot, Split::Unseen, e % n, EVAL_SEED_BASE + e as u64)?;
        let mark = renderer.mesh_count();
        let mut view = SceneView::new(&mut renderer, &world);
        let obs = observe(&mut renderer, &mut view, &world, truth)?;
        let start = Instant::now();
        let ff = pool.install(|| pipe.start(&obs, &reference))?;
        first.push(start.elapsed().as_secs_f64() * 1e3);
        aff.push(ff.times.affordance_ms);
        feat.push(ff.times.features_ms);
        for _ in 0..steps {
            let a = t.expert(&world, &mut st, &mut rng);
            world.control_step(&a)?;
            t.after_step(&mut world, &mut st);
            let obs = observe(&mut renderer, &mut view, &world, false)?;
            let start = Instant::now();
            pool.install(|| pipe.step(&obs))?;
            track.push(start.elapsed().as_secs_f64() * 1e3);
        }
        renderer.truncate_meshes(mark);
    }
    let name = format!("{}_{perception}{}", t.config().name, if full_frame { "_fullframe" } else { "" });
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
