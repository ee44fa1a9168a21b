//! `bench --suite perception`: what the keypoint pipeline costs per episode on one CPU core —
//! the first-frame stages (affordance per prompt, dense features, matching, tracker start)
//! and tracking the 19 points on each later frame — against the targets (50 ms and
//! 1 ms). Rendering and physics are outside the clock.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use crate::bench::{self, Figure, median};
use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::env::observe;
use crate::error::{Error, Result};
use crate::eval::experts::EVAL_SEED_BASE;
use crate::eval::suite::SuiteProgress;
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

/// The speed suites of `bench` (every suite but the closed-loop `quick` and `paper`).
pub const SPEED_SUITES: [&str; 6] = ["sim", "render", "tasks", "policy", "perception", "rtde"];

/// Runs speed suite `suite` (one of `SPEED_SUITES`) on `scene`; `short` takes fewer
/// iterations (CI smoke runs; noisier figures).
pub fn speed_suite(suite: &str, scene: &SceneConfig, short: bool, progress: &dyn SuiteProgress) -> Result<Vec<Figure>> {
    let tasks = || task::TASKS.iter().map(|name| std::path::PathBuf::from(format!("tasks/{name}.toml")));
    Ok(match suite {
        "render" => {
            let frames = if short { 20 } else { 200 };
            let mut figures = Vec::new();
            for b in [Backend::Gl, Backend::Vulkan] {
                match bench::render_rate(scene, b, frames) {
                    Ok(f) => figures.extend(f),
                    Err(e) => eprintln!("render bench on {b:?} skipped: {e}"),
                }
            }
            if figures.is_empty() {
                return Err(Error::Runtime("render bench: no backend could render".into()));
            }
            figures
        }
        "rtde" => {
            let robot = Robot::load(&scene.robot_path())?;
            crate::real::latency::rtde_latency(&robot, if short { 2.0 } else { 10.0 })?
        }
        "policy" => bench::policy_rate(Path::new("tasks/lift.toml"), if short { 10 } else { 40 })?,
        "perception" => {
            let (n, steps) = if short { (3, 5) } else { (10, 20) };
            let bar = progress.phase("tasks", 2 * task::TASKS.len() as u64);
            let mut figures = Vec::new();
            for path in tasks() {
                figures.extend(perception_rate(&path, "learned", false, n, steps)?);
                bar.inc(1);
                // The whole-frame figure, for how much the workspace saves.
                figures.extend(perception_rate(&path, "learned", true, n.min(3), 0)?.into_iter().take(1));
                bar.inc(1);
            }
            bar.finish_and_clear();
            figures
        }
        "tasks" => {
            let n = if short { 2 } else { 10 };
            let mut figures = Vec::new();
            for path in tasks() {
                figures.extend(bench::task_rate(&path, n, Backend::Auto)?);
            }
            figures
        }
        "sim" => {
            let robot = Robot::load(&scene.robot_path())?;
            let (steps, solves, repeats) = if short { (500, 5_000, 1) } else { (4_000, 50_000, 5) };
            let bar = progress.phase("physics, ik", 2);
            let physics = bench::physics_rate(scene, 20, steps, repeats)?;
            bar.inc(1);
            let ik = bench::ik_rate(&robot, solves, repeats)?;
            bar.finish_and_clear();
            vec![physics, ik]
        }
        other => return Err(Error::Runtime(format!("unknown bench suite '{other}' (available: quick, paper, {})", SPEED_SUITES.join(", ")))),
    })
}
