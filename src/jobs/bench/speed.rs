//! Speed figures of the simulator, the renderer, the tasks' experts and the policy.

use std::path::Path;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::SceneConfig;
use crate::config::scene::{ObjectConfig, ShapeConfig};
use crate::error::{Error, Result};
use crate::jobs::bench::{Figure, median};
use crate::math::apply_delta;
use crate::render::{Backend, Buffers, Renderer};
use crate::sim::view::SceneView;
use crate::sim::{IkParams, Robot, World};

/// Adds `n` objects of mixed shapes on a grid in front of the robot.
fn add_clutter(world: &mut World, n: usize, surface_z: f64) -> Result<()> {
    for i in 0..n {
        let (row, col) = ((i / 5) as f64, (i % 5) as f64);
        let shape = match i % 3 {
            0 => ShapeConfig::Box { size: [0.04, 0.04, 0.04] },
            1 => ShapeConfig::Cylinder { radius: 0.02, height: 0.06 },
            _ => ShapeConfig::Sphere { radius: 0.02 },
        };
        world.add_object(
            &ObjectConfig {
                name: format!("clutter_{i}"),
                shape,
                xy: [-0.15 - 0.07 * row, -0.16 + 0.08 * col],
                yaw: 0.3 * i as f64,
                mass: 0.1,
                friction: 0.7,
                color: [0.5, 0.5, 0.5],
            },
            surface_z,
        )?;
    }
    Ok(())
}

/// Physics steps per second with the arm moving through the clutter and the gripper cycling.
pub fn physics_rate(scene: &SceneConfig, objects: usize, steps: usize, repeats: usize) -> Result<Figure> {
    let mut rates = Vec::new();
    for _ in 0..repeats {
        let mut w = World::from_scene(scene)?;
        add_clutter(&mut w, objects, scene.table.top_z)?;
        let home = w.robot().home().to_vec();
        let start = Instant::now();
        for s in 0..steps {
            if s % 24 == 0 {
                let t = w.time();
                let q: Vec<f64> = home.iter().enumerate().map(|(k, h)| h + 0.4 * (t * (0.5 + 0.1 * k as f64)).sin()).collect();
                w.set_joint_targets(&q)?;
                w.set_gripper(if (s / 240) % 2 == 0 { 1.0 } else { 0.0 })?;
            }
            w.step();
        }
        rates.push(steps as f64 / start.elapsed().as_secs_f64());
    }
    Ok(Figure::new(
        "physics_steps_per_s",
        median(rates),
        "steps/s",
        Some(2000.0),
        format!("arm + gripper + {objects} dynamic objects + {} scene object(s), {steps} steps at 240 Hz, one core, median of {repeats}", scene.objects.len()),
    ))
}

/// IK solves per second for the closed-loop case: a target a control step away from the
/// current joints (≤ 2.5 cm, ≤ 0.1 rad), seeded at the current joints.
pub fn ik_rate(robot: &Robot, solves: usize, repeats: usize) -> Result<Figure> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let cases: Vec<_> = (0..solves)
        .map(|_| {
            let q: Vec<f64> = robot.home().iter().map(|h| h + rng.random_range(-0.6..0.6)).collect();
            let dp = nalgebra::Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * 0.014;
            let dr = nalgebra::Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * 0.05;
            let target = apply_delta(&robot.tcp(&q), dp, dr);
            (q, target)
        })
        .collect();
    let params = IkParams::default();
    let mut rates = Vec::new();
    let mut converged = 0;
    for _ in 0..repeats {
        converged = 0;
        let start = Instant::now();
        for (q, target) in &cases {
            let sol = robot.chain.ik(target, q, &params)?;
            converged += sol.converged as usize;
        }
        rates.push(solves as f64 / start.elapsed().as_secs_f64());
    }
    Ok(Figure::new(
        "ik_solves_per_s",
        median(rates),
        "solves/s",
        Some(50_000.0),
        format!("{solves} solves to 1e-5 m / 1e-4 rad, {converged} converged, one core, median of {repeats}"),
    ))
}

/// Render + readback at the scene camera's resolution for the default scene with 20 extra
/// objects: RGB alone and all buffers, with the time split into encode / GPU / readback.
pub fn render_rate(scene: &SceneConfig, backend: Backend, frames: usize) -> Result<Vec<Figure>> {
    let mut world = World::from_scene(scene)?;
    add_clutter(&mut world, 20, scene.table.top_z)?;
    world.step_for(0.2);
    let mut renderer = Renderer::new(backend)?;
    let view = SceneView::new(&mut renderer, &world);
    let rs = view.render_scene(&world);
    let tris = renderer.triangles(&rs);
    let cam = scene.camera.camera();
    let adapter = renderer.adapter();
    let mut out = Vec::new();
    // The two targets' modes, then the reduced ones that policies' later frames use.
    let modes = [(Buffers::Rgb, "render_rgb_fps", Some(300.0)), (Buffers::All, "render_all_buffers_fps", Some(150.0)), (Buffers::RgbDepth, "render_rgb_depth_fps", None), (Buffers::Depth, "render_depth_fps", None)];
    for (buffers, name, target) in modes {
        for _ in 0..5 {
            renderer.render_buffers(&rs, &cam, buffers)?;
        }
        // Median of 5 runs: this 2-core machine's timings swing by tens of percent.
        let mut runs = Vec::new();
        for _ in 0..5 {
            let mut split = [0.0; 3];
            let start = Instant::now();
            for _ in 0..frames {
                renderer.render_buffers(&rs, &cam, buffers)?;
                let t = renderer.last_timings;
                split[0] += t.encode;
                split[1] += t.gpu;
                split[2] += t.readback;
            }
            runs.push((start.elapsed().as_secs_f64() / frames as f64, split.map(|x| 1e3 * x / frames as f64)));
        }
        runs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (per, ms) = runs[runs.len() / 2];
        out.push(Figure::new(
            &format!("{name}_{backend:?}").to_lowercase(),
            1.0 / per,
            "frames/s",
            target,
            format!(
                "{:.2} ms/frame at {}x{}, {} draws, {} triangles; encode {:.2} ms, GPU {:.2} ms, readback {:.2} ms; median of 5 x {frames} frames; {adapter}",
                per * 1e3, cam.intrinsics.width, cam.intrinsics.height, rs.items.len(), tris, ms[0], ms[1], ms[2]
            ),
        ));
    }
    Ok(out)
}

/// Expert episodes per second for a task, one core: physics only, and with the camera
/// rendered (RGB) after every control step, as a policy would see it.
pub fn task_rate(task_path: &Path, episodes: usize, backend: Backend) -> Result<Vec<Figure>> {
    use crate::config::task::Split;
    use crate::task::ExpertAgent;
    use crate::types::{Needs, RolloutOptions, rollout};
    let s = crate::jobs::Setup::load(task_path, None)?;
    let name = s.name().to_string();
    let k = s.task.config().objects.get(Split::Seen).len().max(1);
    let run = |renderer: Option<&mut Renderer>, needs: Needs| -> Result<(f64, usize)> {
        let start = Instant::now();
        let mut env = s.env(renderer);
        let mut steps = 0;
        for i in 0..episodes {
            steps += rollout(&mut env, &mut ExpertAgent::observing(needs), &RolloutOptions::new(Split::Seen, i % k, i as u64), &mut ())?.record.steps;
        }
        Ok((start.elapsed().as_secs_f64(), steps))
    };
    let (plain, steps) = run(None, Needs::default())?;
    let mut renderer = Renderer::new(backend)?;
    let (rendered, rsteps) = run(Some(&mut renderer), Needs { frames: true, ..Needs::default() })?;
    Ok(vec![
        Figure::new(&format!("{name}_expert_episodes_per_s"), episodes as f64 / plain, "episodes/s", None, format!("{episodes} seen episodes, {steps} control steps, physics only, one core")),
        Figure::new(
            &format!("{name}_expert_episodes_per_s_rendered"),
            episodes as f64 / rendered,
            "episodes/s",
            None,
            format!("{episodes} seen episodes, {rsteps} control steps, RGB render every step ({}), one core", renderer.adapter()),
        ),
    ])
}

/// Policy figures: demonstration collection, training one policy from `demos` demos with the
/// default settings (target ≤ 60 s on 2 cores), and one policy step (B = 1).
pub fn policy_rate(task_path: &Path, demos: usize) -> Result<Vec<Figure>> {
    use crate::jobs::train as suite;
    use crate::policy::{PolicyConfig, train::TrainConfig};
    let t = crate::task::load(task_path)?;
    let scene = SceneConfig::load(&t.config().scene_path())?;
    let robot = std::sync::Arc::new(Robot::load(&scene.robot_path())?);
    let name = t.config().name.clone();
    let spec = crate::keypoints::PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: Default::default() };
    let tc = TrainConfig::default();
    let start = Instant::now();
    let (reference, data) = suite::demonstrations(&t, &scene, &robot, &spec, demos, &tc, &indicatif::ProgressBar::hidden())?;
    let collect = start.elapsed().as_secs_f64();
    let steps: usize = data.iter().map(|d| d.frames.len()).sum();
    let start = Instant::now();
    let ckpt = suite::fit(t.as_ref(), &reference, &data, &spec, PolicyConfig::default(), &tc, &|_, _, _| {})?;
    let train = start.elapsed().as_secs_f64();
    let c = &ckpt.policy.config;
    // The agent's forward pass: the native engine at batch 1.
    let net = crate::policy::native::NativePolicy::from_params(c, &ckpt.policy.params)?;
    let x = vec![0.0f32; c.tokens() * c.token_dim()];
    let n = 300;
    let start = Instant::now();
    for _ in 0..n {
        net.forward(&x, &[0.0], 1)?;
    }
    let step_ms = start.elapsed().as_secs_f64() * 1e3 / n as f64;
    let cores = crate::eval::provenance::machine().cores;
    let onnx = onnx_step_ms(&ckpt, &x, n);
    let mut figures = vec![
        Figure::at_most(&format!("{name}_demo_collection_s"), collect, "s", None, format!("{demos} expert demos ({} succeeded, {steps} steps) rendered with the oracle+LK pipeline on every frame, {cores} cores", data.len())),
        Figure::at_most(
            &format!("{name}_policy_training_s"),
            train,
            "s",
            Some(60.0),
            format!("{} AdamW steps ({} epochs) at batch {}, {} parameters, {} train demos, {cores} cores", ckpt.meta.summary.steps, tc.epochs, tc.batch, ckpt.meta.summary.parameters, ckpt.meta.summary.train_demos),
        ),
        Figure::at_most(&format!("{name}_policy_step_ms"), step_ms, "ms", None, format!("one forward pass at batch 1 (K = {} + {}) on the native engine, as the agent runs it, mean of {n} calls", c.k_object, c.n_ee)),
    ];
    match onnx {
        Ok(ms) => figures.push(Figure::at_most(&format!("{name}_policy_step_onnx_ms"), ms, "ms", Some(0.1), format!("the same forward pass on onnxruntime (one intra-op thread; graph from scripts/export_onnx.py, inputs copied in and outputs out), mean of {n} calls"))),
        Err(e) => eprintln!("policy bench: the onnxruntime figure is skipped: {e}"),
    }
    Ok(figures)
}

/// The batch-1 forward pass of `ckpt` on onnxruntime: saved, exported with
/// `scripts/export_onnx.py`, loaded, warmed up, then timed over `n` calls.
fn onnx_step_ms(ckpt: &crate::policy::Checkpoint, x: &[f32], n: usize) -> Result<f64> {
    let scratch = tempfile::Builder::new().prefix("afford2act-bench-onnx-").tempdir().map_err(|e| Error::io(&std::env::temp_dir(), e))?;
    let stem = scratch.path().join("policy");
    ckpt.save(&stem)?;
    let onnx = stem.with_extension("onnx");
    let st = std::process::Command::new("python3").args(["scripts/export_onnx.py", "--checkpoint"]).arg(&stem).arg("--out").arg(&onnx).output().map_err(|e| Error::Runtime(format!("python3: {e}")))?;
    if !st.status.success() {
        return Err(Error::Runtime(format!("scripts/export_onnx.py: {}", String::from_utf8_lossy(&st.stderr).trim())));
    }
    let mut net = crate::policy::onnx::OnnxPolicy::load(&onnx, &ckpt.policy.config)?;
    for _ in 0..20 {
        net.forward(x, &[0.0], 1)?;
    }
    let start = Instant::now();
    for _ in 0..n {
        net.forward(x, &[0.0], 1)?;
    }
    Ok(start.elapsed().as_secs_f64() * 1e3 / n as f64)
}
