//! The `afford2act` command line: each subcommand is a thin call into the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use afford2act::config::SceneConfig;
use afford2act::render::{Backend, Renderer};
use afford2act::sim::view::SceneView;
use afford2act::sim::{Robot, RobotModel, World, variation};
use afford2act::config::task::Split;
use afford2act::task::{self, episode};
use afford2act::eval::experts;
use afford2act::eval::keypoints as kpeval;
use afford2act::keypoints;
use afford2act::{bench, data, demo};
use rayon::prelude::*;
use std::sync::Arc;

#[derive(Parser)]
#[command(name = "afford2act", version, about = "Affordance-guided keypoint policies: simulation benchmark and evaluation suite")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Load a robot file (and its URDFs), or a bare URDF, validate it and print the model.
    Robot {
        #[arg(long, default_value = "robots/ur3e.toml")]
        robot: PathBuf,
    },
    /// Simulate a scripted pick-and-hold of every object in a scene and report the outcome.
    Demo {
        #[arg(long, default_value = "scenes/default.toml")]
        scene: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write the camera view before and while holding each object here.
        #[arg(long, default_value = "out/demo")]
        frames: PathBuf,
        /// Simulate only, render nothing.
        #[arg(long)]
        no_render: bool,
    },
    /// Render the scene's camera view to a PNG (and, with --buffers, depth/instance/part/surface).
    Render {
        /// Scene file (default: the task's scene with --task, else scenes/default.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value = "frame.png")]
        out: PathBuf,
        #[arg(long)]
        buffers: bool,
        #[arg(long, value_enum, default_value_t = Backend::Auto)]
        backend: Backend,
        /// Simulate this many seconds (objects settle, arm at home) before rendering.
        #[arg(long, default_value_t = 0.5)]
        settle: f64,
        /// Render a task's reset instead of the scene's own objects (uses the task's scene).
        #[arg(long)]
        task: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = Split::Seen)]
        split: Split,
        /// Instance index within the split (default: seed modulo the split's size).
        #[arg(long)]
        instance: Option<usize>,
        /// With --task: let the scripted expert act this many control steps first.
        #[arg(long, default_value_t = 0)]
        expert_steps: usize,
    },
    /// Record scripted-expert demonstrations: one safetensors + JSON file per episode.
    Demos {
        #[arg(long)]
        task: PathBuf,
        /// Scene file overriding the task's (e.g. scenes/all_factors.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = Split::Seen)]
        split: Split,
        #[arg(long, default_value_t = 40)]
        n: usize,
        #[arg(long)]
        out: PathBuf,
        /// Episode i uses seed `seed + i` and instance i modulo the split's size.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Keep failed expert episodes too (marked `success: false`).
        #[arg(long)]
        keep_failures: bool,
    },
    /// Scripted-expert success per split over N seeds; writes results/experts/<task>.{json,md}.
    Experts {
        #[arg(long)]
        task: PathBuf,
        /// Scene file overriding the task's (e.g. scenes/all_factors.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long, default_value_t = 40)]
        n: usize,
        #[arg(long, default_value = "results/experts")]
        out: PathBuf,
    },
    /// The keypoint pipeline on a task: draws one reset's keypoints to --out, or with --eval
    /// measures masks, correspondence, tracking and timings → results/keypoints/.
    Keypoints {
        #[arg(long)]
        task: PathBuf,
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = Split::Unseen)]
        split: Split,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Instance index within the split (default: seed modulo the split's size).
        #[arg(long)]
        instance: Option<usize>,
        #[arg(long, default_value = "kp.png")]
        out: PathBuf,
        /// Perception backend for the affordance and the features: `oracle` (ground truth),
        /// `learned` (the nets in models/), or `learned-affordance` / `learned-features` (one
        /// learned stage, the other the oracle's).
        #[arg(long, default_value = "oracle")]
        perception: String,
        /// Point tracker: `lk` (pyramidal Lucas–Kanade with the in-hand prior), `lk-nohand`
        /// (without it) or `oracle` (exact).
        #[arg(long, default_value = "lk")]
        tracker: String,
        /// Keypoint-selection strategy: the paper's method or one of its E1 baselines.
        #[arg(long, value_enum, default_value_t = keypoints::Strategy::Afford2act)]
        strategy: keypoints::Strategy,
        /// Object keypoints (the paper: 15; 4 end-effector points are added).
        #[arg(long, default_value_t = 15)]
        k: usize,
        /// Mask quantile q.
        #[arg(long, default_value_t = 0.9)]
        quantile: f32,
        /// Box-blur radius before thresholding (0, the default: none; thin parts such as
        /// blades do not survive a blur at this resolution).
        #[arg(long, default_value_t = 0)]
        smooth: usize,
        /// Look for the affordance in the whole frame, not in the task's workspace.
        #[arg(long)]
        full_frame: bool,
        #[arg(long)]
        eval: bool,
        #[arg(long, default_value_t = 5)]
        episodes: usize,
        /// Control steps per evaluation episode.
        #[arg(long, default_value_t = 150)]
        steps: usize,
        #[arg(long, default_value = "results/keypoints")]
        results: PathBuf,
    },
    /// Embeds every task prompt with the MiniLM text encoder and measures whether paraphrases
    /// land nearest their own affordance, raw and in the template sentence.
    Prompts {
        /// Task files (default: every tasks/*.toml).
        #[arg(long)]
        task: Vec<PathBuf>,
        #[arg(long, default_value = "results/keypoints")]
        out: PathBuf,
    },
    /// Trains the learned affordance and descriptor nets on renders of seen instances
    /// (randomised scenes with clutter) and writes models/{affordance,descriptors}.{safetensors,json}.
    /// The defaults are the shipped affordance net's settings (the shipped descriptor net was
    /// trained with --per-task 80; its JSON record says so).
    TrainPerception {
        #[arg(long, default_value = "scenes/all_factors.toml")]
        scene: PathBuf,
        /// Renders per task.
        #[arg(long, default_value_t = 100)]
        per_task: usize,
        /// Affordance-net training steps.
        #[arg(long, default_value_t = 4000)]
        steps: usize,
        #[arg(long, default_value_t = 12)]
        batch: usize,
        /// Side of the training crops in pixels (a multiple of 8).
        #[arg(long, default_value_t = 64)]
        crop: usize,
        #[arg(long, default_value_t = 3e-3)]
        lr: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value = "models")]
        out: PathBuf,
        /// Which models to train.
        #[arg(long, value_enum, default_value = "both")]
        models: afford2act::eval::perception::Models,
        /// Training steps of the descriptor net.
        #[arg(long, default_value_t = 1200)]
        descriptor_steps: usize,
        /// Fine-tune the affordance net from these weights (e.g. models/affordance.safetensors)
        /// instead of a fresh seeded initialisation; `--lr` is then usually lower.
        #[arg(long)]
        affordance_init: Option<PathBuf>,
        /// Fine-tune the descriptor net from these weights.
        #[arg(long)]
        descriptor_init: Option<PathBuf>,
        /// Descriptor-net learning rate.
        #[arg(long, default_value_t = 3e-3)]
        descriptor_lr: f64,
    },
    /// Behaviour cloning: expert demonstrations → keypoint trajectories (the chosen perception
    /// backend on the rendered frames) → a gated keypoint policy, saved as <out>.{safetensors,json}.
    Train {
        #[arg(long)]
        task: PathBuf,
        #[arg(long)]
        scene: Option<PathBuf>,
        /// Expert demonstrations to collect (seeds 0…), unless --demos-dir is given.
        #[arg(long, default_value_t = 40)]
        demos: usize,
        /// Train on recorded demonstrations (`afford2act demos --out DIR`) instead, replayed
        /// from their seeds and actions.
        #[arg(long)]
        demos_dir: Option<PathBuf>,
        #[arg(long, default_value_t = 600)]
        steps: usize,
        #[arg(long, default_value_t = 128)]
        batch: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Object keypoints K (4 end-effector points are added).
        #[arg(long, default_value_t = 15)]
        k: usize,
        /// Ablation: uniform token weights instead of the softmax gate.
        #[arg(long)]
        no_gating: bool,
        /// Keypoint frames per token (1 = current only).
        #[arg(long, default_value_t = 2)]
        history: usize,
        #[arg(long, default_value = "oracle")]
        perception: String,
        #[arg(long, default_value = "lk")]
        tracker: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Closed-loop evaluation of a trained policy: success and rubric sub-goals per split.
    Eval {
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long)]
        task: PathBuf,
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        #[arg(long, value_delimiter = ',', default_value = "seen,unseen,novel")]
        splits: Vec<Split>,
        #[arg(long, default_value = "results/eval")]
        out: PathBuf,
        /// Also write a rerun recording of the first episode of the first split (open it with
        /// `rerun <file>`, viewer 0.36).
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// An emulated UR3e controller: RTDE on --port, the afford2act control program on
    /// --secondary-port, the robot at its home pose (kinematics from --robot).
    RtdeSim {
        #[arg(long, default_value = "robots/ur3e.toml")]
        robot: PathBuf,
        #[arg(long, default_value = "127.0.0.1")]
        host: String,
        #[arg(long, default_value_t = 30004)]
        port: u16,
        #[arg(long, default_value_t = 30002)]
        secondary_port: u16,
        #[arg(long, default_value_t = 63352)]
        gripper_port: u16,
        /// Put this task's simulated scene behind the emulator (lockstep: one control period
        /// per agent step); without it the arm is kinematic and follows the servo targets in
        /// real time.
        #[arg(long)]
        task: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "seen")]
        split: Split,
        #[arg(long, default_value_t = 0)]
        instance: usize,
        #[arg(long, default_value_t = 200000)]
        seed: u64,
        /// Stop after this many seconds (default: run until killed).
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Writes a scene camera's calibration file (the format `deploy --calibration` reads; a
    /// template for a real camera's).
    Calibration {
        #[arg(long, default_value = "scenes/default.toml")]
        scene: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Runs a trained policy on a UR3e over RTDE (or on the emulated one with `--camera sim`):
    /// the same agent as `eval`, every command through the safety layer and the watchdog.
    Deploy {
        #[arg(long)]
        checkpoint: PathBuf,
        /// The robot controller's address.
        #[arg(long, default_value = "127.0.0.1")]
        robot: String,
        /// `sim`: start the emulated robot with the task's scene on --robot (loopback) and use
        /// its renderer; `replay:<dir>`: the PNG frames of a directory; `v4l2:<device>`: a
        /// live V4L2/UVC camera.
        #[arg(long, default_value = "sim")]
        camera: String,
        /// Camera calibration (intrinsics, camera pose in the base); needed for real cameras.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Connect, read, run the policy and print the commands; send no motion.
        #[arg(long)]
        dry_run: bool,
        /// Task file (default tasks/<the checkpoint's task>.toml).
        #[arg(long)]
        task: Option<PathBuf>,
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "seen")]
        split: Split,
        #[arg(long)]
        instance: Option<usize>,
        /// Episode seed of the emulated scene (eval's first episode uses 200000).
        #[arg(long, default_value_t = 200000)]
        seed: u64,
        /// Step limit (default: the task's horizon).
        #[arg(long)]
        steps: Option<usize>,
        #[arg(long, default_value_t = 30004)]
        rtde_port: u16,
        #[arg(long, default_value_t = 30002)]
        secondary_port: u16,
        #[arg(long, default_value_t = 63352)]
        gripper_port: u16,
        /// Without the gripper socket (arm only).
        #[arg(long)]
        no_gripper: bool,
        /// Run as fast as the controller echoes steps instead of at the control rate (emulator only).
        #[arg(long)]
        no_pace: bool,
        #[arg(long, default_value = "results/deploy")]
        out: PathBuf,
    },
    /// Benchmarks. `quick` and `paper`: the closed-loop policy benchmark (demonstrations,
    /// training, evaluation; tables and plots in <out>, default results/<suite>). `sim`,
    /// `render`, `tasks`, `policy`, `perception` (the learned keypoint pipeline's first frame
    /// and tracking, one core), `rtde`: speed figures in <out>/<suite>.{json,md} (default
    /// results/bench).
    Bench {
        #[arg(long, default_value = "quick")]
        suite: String,
        /// Scene for the speed suites (default scenes/default.toml); for quick/paper it
        /// replaces every task's own scene.
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long)]
        out: Option<PathBuf>,
        /// Compare the table with a reference table.json and fail if a success rate falls
        /// below the reference's 95 % interval (the CI regression gate).
        #[arg(long)]
        check: Option<PathBuf>,
        /// Fewer iterations (for CI smoke runs; the figures are noisier). Suites: sim, render, tasks.
        #[arg(long)]
        short: bool,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn progress(n: u64, what: &str) -> ProgressBar {
    let style = ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} {elapsed_precise}").expect("valid template");
    ProgressBar::new(n).with_style(style).with_message(what.to_string())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Robot { robot } if robot.extension().is_some_and(|e| e == "urdf") => {
            let m = RobotModel::load(&robot)?;
            println!("URDF {} ({}): {} links, {} joints, root '{}'", m.name, robot.display(), m.links.len(), m.joints.len(), m.links[m.root].name);
            for j in &m.joints {
                println!("  {:<22} {:?} {} -> {}", j.name, j.kind, m.links[j.parent].name, m.links[j.child].name);
            }
        }
        Command::Robot { robot } => {
            let r = Robot::load(&robot)?;
            println!("robot {} ({} dof) from {}", r.config.name, r.dof(), r.arm.path.display());
            for k in 0..r.dof() {
                println!(
                    "  {:<20} [{:>8.4}, {:>8.4}] rad  v<={:.3} rad/s  effort {:.0} N m",
                    r.chain.joint_names[k], r.chain.lower[k], r.chain.upper[k], r.chain.velocity[k], r.chain.effort[k]
                );
            }
            let tcp = r.tcp(r.home());
            let t = tcp.translation.vector;
            println!("home TCP: ({:.4}, {:.4}, {:.4}) m, axis-angle {:?}", t.x, t.y, t.z, tcp.rotation.scaled_axis().as_slice());
            println!("gripper {} on {}: stroke {:.3} m, max force {} N", r.gripper.name, r.config.gripper.mount_link, 2.0 * r.finger_travel(1.0), r.config.gripper.max_force);
        }
        Command::Demo { scene, seed, json, frames, no_render } => {
            let scene = SceneConfig::load(&scene)?;
            let report = demo::pick_demo(&scene, seed, (!no_render).then_some(frames.as_path()))?;
            for p in &report.picks {
                println!(
                    "{:<12} at ({:+.3}, {:+.3}): reached {}, grasped {}, lifted {:.3} m, held after 2 s: {}",
                    p.object, p.start_xy[0], p.start_xy[1], p.reached, p.grasped, p.lift_m, p.held_after_2s
                );
            }
            println!(
                "simulated {:.1} s ({} physics steps at {:.0} Hz) in {:.2} s wall",
                report.sim_seconds,
                report.physics_steps,
                report.physics_steps as f64 / report.sim_seconds.max(1e-9),
                report.wall_seconds
            );
            for f in &report.frames {
                println!("camera frame: {f}");
            }
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")?;
                println!("report: {}", path.display());
            }
        }
        Command::Render { scene, seed, out, buffers, backend, settle, task, split, instance, expert_steps } => {
            let (scene, world) = match task {
                Some(path) => {
                    let t = task::load(&path)?;
                    let scene = SceneConfig::load(&scene.unwrap_or_else(|| t.config().scene_path()))?;
                    let robot = Arc::new(Robot::load(&scene.robot_path())?);
                    let n = t.config().objects.get(split).len();
                    let (mut world, mut st, mut rng) = episode::reset(t.as_ref(), &scene, &robot, split, instance.unwrap_or(seed as usize % n), seed)?;
                    for _ in 0..expert_steps {
                        let a = t.expert(&world, &mut st, &mut rng);
                        world.control_step(&a)?;
                        t.after_step(&mut world, &mut st);
                    }
                    let conds = t.evaluate(&world, &mut st);
                    println!("{} {} seed {seed}: {} — sub-goal conditions now {:?}", t.config().name, split.name(), world.object_spec(st.main).name, t.subgoals().iter().zip(conds).collect::<Vec<_>>());
                    (scene, world)
                }
                None => {
                    let scene = SceneConfig::load(&scene.unwrap_or_else(|| PathBuf::from("scenes/default.toml")))?;
                    let varied = variation::apply(&scene.with_object_jitter(seed, 0.03), seed);
                    let mut world = World::new(&varied, Arc::new(Robot::load(&varied.robot_path())?))?;
                    world.set_seed(seed);
                    variation::place_clutter(&mut world, &varied, seed, &[])?;
                    world.step_for(settle);
                    (varied, world)
                }
            };
            let mut renderer = Renderer::new(backend)?;
            let view = SceneView::new(&mut renderer, &world);
            let frame = renderer.render(&view.render_scene(&world), &world.scene().camera.camera(), buffers)?;
            frame.save_rgb(&out)?;
            println!("rendered {}x{} from {} with {}: {}", frame.width, frame.height, scene.source.display(), renderer.adapter(), out.display());
            if buffers {
                for p in frame.save_buffers(&out)? {
                    println!("  {}", p.display());
                }
            }
        }
        Command::Demos { task, scene, split, n, out, seed, keep_failures } => {
            let t = task::load(&task)?;
            let scene = SceneConfig::load(&scene.unwrap_or_else(|| t.config().scene_path()))?;
            let robot = Arc::new(Robot::load(&scene.robot_path())?);
            let k = t.config().objects.get(split).len();
            let bar = progress(n as u64, "demos");
            let results: Vec<_> = (0..n)
                .into_par_iter()
                .map(|i| -> anyhow::Result<(u64, bool)> {
                    let s = seed + i as u64;
                    let r = episode::run_episode(t.as_ref(), &scene, &robot, split, i % k, s, true, &mut episode::expert_agent)?;
                    if r.success || keep_failures {
                        let meta = data::EpisodeMeta {
                            format: data::FORMAT,
                            task: r.task.clone(),
                            task_file: task.display().to_string(),
                            split,
                            instance: r.instance.clone(),
                            seed: s,
                            steps: r.steps,
                            control_hz: robot.config.control.rate_hz,
                            success: r.success,
                            subgoal_names: r.subgoal_names.clone(),
                            first_step: r.first_step.clone(),
                            object_names: vec![],
                        };
                        data::write_episode(&out, &r, &meta)?;
                    }
                    bar.inc(1);
                    Ok((s, r.success))
                })
                .collect::<anyhow::Result<_>>()?;
            bar.finish_and_clear();
            let ok = results.iter().filter(|r| r.1).count();
            println!("{ok}/{n} expert episodes succeeded; {} written to {}", if keep_failures { n } else { ok }, out.display());
        }
        Command::Keypoints { task, scene, split, seed, instance, out, perception, tracker, strategy, k, quantile, smooth, full_frame, eval, episodes, steps, results } => {
            let t = task::load(&task)?;
            let scene = SceneConfig::load(&scene.unwrap_or_else(|| t.config().scene_path()))?;
            let robot = Arc::new(Robot::load(&scene.robot_path())?);
            let cfg = keypoints::PipelineConfig { k_object: k, quantile, smooth, strategy, full_frame, ..Default::default() };
            let mut pipe = keypoints::PerceptionSpec { perception, tracker, config: cfg }.build()?;
            if eval {
                let bar = progress(3 * episodes as u64, "keypoint episodes");
                let report = kpeval::evaluate(t.as_ref(), &scene, &robot, &mut pipe, episodes, steps, experts::EVAL_SEED_BASE, &bar)?;
                bar.finish_and_clear();
                println!("{}, strategy {}, with {} (oracle = ground truth)", report.task, report.strategy, report.pipeline);
                for s in &report.splits {
                    println!(
                        "{:<7} mask IoU {:.3}  on affordance {:>5.1}%  same part {:>5.1}%  canon err {:.3}  track err median {:.2} px p90 {:.2} px kept {:.1}%  first frame {:.1} ms  tracking {:.3} ms/step",
                        s.split.name(), s.mask_iou_mean, 100.0 * s.on_affordance, 100.0 * s.same_part, s.canonical_error_median, s.track_error_median_px, s.track_error_p90_px, 100.0 * s.track_kept, s.first_frame_ms_median, s.tracking_ms_per_step_median
                    );
                }
                kpeval::write(&results, &report)?;
                println!("written to {}", results.display());
            } else {
                let n = t.config().objects.get(split).len();
                let first = kpeval::picture(t.as_ref(), &scene, &robot, &mut pipe, split, instance.unwrap_or(seed as usize % n), seed, &out)?;
                let tm = first.times;
                println!(
                    "{} {} seed {seed}, {}: {} object + {} end-effector keypoints; regions {:.1} ms, features {:.1} ms, matching {:.1} ms -> {}",
                    t.config().name, split.name(), pipe.strategy_label(), first.keypoints.n_object, first.keypoints.points.len() - first.keypoints.n_object, tm.affordance_ms, tm.features_ms, tm.matching_ms, out.display()
                );
            }
        }
        Command::TrainPerception { scene, per_task, steps, batch, crop, lr, seed, out, models, descriptor_steps, affordance_init, descriptor_init, descriptor_lr } => {
            let scene = SceneConfig::load(&scene)?;
            let robot = Arc::new(Robot::load(&scene.robot_path())?);
            let tasks = task::TASKS.iter().map(|t| task::load(&PathBuf::from(format!("tasks/{t}.toml")))).collect::<Result<Vec<_>, _>>()?;
            let bar = progress((tasks.len() * per_task) as u64, "renders");
            let cfg = keypoints::learned::TrainConfig { steps, batch, crop, lr, seed, ..Default::default() };
            let dcfg = keypoints::learned::descriptors::DescriptorTrainConfig { steps: descriptor_steps, seed, lr: descriptor_lr, ..Default::default() };
            let init = afford2act::eval::perception::Init { affordance: affordance_init, descriptors: descriptor_init };
            let records = afford2act::eval::perception::train_perception(&tasks, &scene, &robot, per_task, models, &cfg, &dcfg, &init, &out, &bar)?;
            bar.finish_and_clear();
            for r in &records {
                let l: Vec<f32> = serde_json::from_value(r.train["losses"].clone()).unwrap_or_default();
                println!("{} net: {} parameters, loss {:.3} -> {:.3}, {:.0} s training; written to {}", r.model, r.parameters, l.first().unwrap_or(&f32::NAN), l.last().unwrap_or(&f32::NAN), r.train["seconds"].as_f64().unwrap_or(0.0), out.join(format!("{}.safetensors", r.model)).display());
            }
        }
        Command::Prompts { task, out } => {
            let files = if task.is_empty() { task::TASKS.iter().map(|t| PathBuf::from(format!("tasks/{t}.toml"))).collect() } else { task };
            let cfgs = files.iter().map(|f| afford2act::config::task::TaskConfig::load(f)).collect::<Result<Vec<_>, _>>()?;
            let t0 = std::time::Instant::now();
            let enc = keypoints::text::TextEncoder::installed()?;
            let load_ms = t0.elapsed().as_secs_f64() * 1e3;
            let report = afford2act::eval::prompts::study(&enc, &cfgs)?;
            println!("MiniLM loaded in {load_ms:.0} ms; nearest canonical prompt correct: raw {:.0}%, template {:.0}% ({} paraphrases)", 100.0 * report.raw_accuracy, 100.0 * report.template_accuracy, report.rows.len());
            for r in &report.rows {
                println!("  {:<16} ({:<8}) raw -> {:<8} {:+.3}   template -> {:<8} {:+.3}", r.prompt, r.affordance, r.raw_nearest, r.raw_margin, r.template_nearest, r.template_margin);
            }
            afford2act::eval::prompts::write(&out, &report)?;
            println!("written to {}", out.display());
        }
        Command::Experts { task, scene, n, out } => {
            let t = task::load(&task)?;
            let scene_file = scene.unwrap_or_else(|| t.config().scene_path());
            let scene = SceneConfig::load(&scene_file)?;
            let robot = Arc::new(Robot::load(&scene.robot_path())?);
            let bar = progress(3 * n as u64, "expert episodes");
            let report = experts::evaluate(&t, &scene, &robot, n, &bar)?;
            bar.finish_and_clear();
            for s in &report.splits {
                println!("{:<7} {:>3}/{:<3} {:>5.1}%  95% CI [{:.0}%, {:.0}%]", s.split.name(), s.successes, s.episodes, 100.0 * s.rate, 100.0 * s.ci95.0, 100.0 * s.ci95.1);
            }
            let name = if scene.name == "default" { report.task.clone() } else { format!("{}_{}", report.task, scene.name) };
            experts::write(&out, &name, &report)?;
            println!("written to {}", out.display());
        }
        Command::Train { task, scene, demos, demos_dir, steps, batch, seed, k, no_gating, history, perception, tracker, out } => {
            let t = task::load(&task)?;
            let scene = SceneConfig::load(&scene.unwrap_or_else(|| t.config().scene_path()))?;
            let robot = Arc::new(Robot::load(&scene.robot_path())?);
            let spec = keypoints::PerceptionSpec { perception, tracker, config: keypoints::PipelineConfig { k_object: k, ..Default::default() } };
            let pc = afford2act::policy::PolicyConfig { k_object: k, gating: !no_gating, history, ..Default::default() };
            let tc = afford2act::policy::train::TrainConfig { steps, batch, seed, ..Default::default() };
            let dbar = progress(demos as u64, "demonstrations");
            let tbar = progress(steps as u64, "training");
            let (reference, data) = match &demos_dir {
                Some(dir) => afford2act::eval::suite::recorded_demonstrations(&t, &scene, &robot, &spec, dir, &dbar)?,
                None => afford2act::eval::suite::demonstrations(&t, &scene, &robot, &spec, demos, &dbar)?,
            };
            dbar.finish_and_clear();
            let ckpt = afford2act::eval::suite::fit(t.as_ref(), &reference, &data, &spec, pc, &tc, &|s, l| {
                tbar.set_position(s as u64 + 1);
                tbar.set_message(format!("training (loss {l:.4})"));
            })?;
            dbar.finish_and_clear();
            tbar.finish_and_clear();
            ckpt.save(&out)?;
            let s = &ckpt.meta.summary;
            println!(
                "{}: {} train + {} validation demos, {} samples, {} parameters, {:.1} s; loss {:.4} -> {:.4}{}; written to {}",
                t.config().name, s.train_demos, s.val_demos, s.samples, s.parameters, s.seconds,
                s.losses.first().map_or(f32::NAN, |l| l.1), s.losses.last().map_or(f32::NAN, |l| l.1),
                s.val_losses.last().map_or(String::new(), |v| format!(", validation {:.4}", v.1)),
                out.with_extension("safetensors").display()
            );
        }
        Command::Eval { checkpoint, task, scene, episodes, splits, out, record } => {
            let started = std::time::Instant::now();
            let t = task::load(&task)?;
            let scene = SceneConfig::load(&scene.unwrap_or_else(|| t.config().scene_path()))?;
            let robot = Arc::new(Robot::load(&scene.robot_path())?);
            let ckpt = Arc::new(afford2act::policy::Checkpoint::load(&checkpoint)?);
            anyhow::ensure!(ckpt.meta.task == t.config().name, "{}: trained for task '{}', not '{}'", checkpoint.display(), ckpt.meta.task, t.config().name);
            let bar = progress((episodes * splits.len()) as u64, "episodes");
            let variant = if ckpt.meta.policy.gating { "gated" } else { "no-gating" };
            let res = afford2act::eval::suite::evaluate_policy(&t, &scene, &robot, &ckpt, variant, &splits, episodes, &bar)?;
            bar.finish_and_clear();
            afford2act::eval::report::write_records(&out, &res)?;
            if let (Some(path), Some(&split)) = (record, splits.first()) {
                let mut rec = afford2act::viz::Recording::create(&path)?;
                let mut agent = afford2act::policy::KeypointAgent::new(ckpt.clone())?;
                let mut renderer = Renderer::new(Backend::Auto)?;
                let seed = afford2act::eval::closed_loop::POLICY_SEED_BASE;
                let (r, _) = afford2act::eval::closed_loop::episode(&t, &scene, &robot, &mut agent, variant, split, 0, seed, &mut renderer, Some(&mut |v| rec.log_step(v)))?;
                rec.finish()?;
                println!("recorded {} episode seed {seed} ({} steps, success {}) to {}", split.name(), r.steps, r.success, path.display());
            }
            let m = bench::machine();
            let records: Vec<_> = res.into_iter().map(|r| r.0).collect();
            let table = afford2act::eval::report::Table {
                suite: format!("eval {}", checkpoint.display()),
                machine: format!("{} ({} cores, {})", m.cpu, m.cores, m.profile),
                perception: format!("{} (oracle = ground truth)", ckpt.meta.reference.backend),
                wall_seconds: started.elapsed().as_secs_f64(),
                notes: vec![format!("checkpoint {} (task {}, commit {})", checkpoint.display(), ckpt.meta.task, ckpt.meta.git_commit)],
                rows: afford2act::eval::report::rows(&records),
            };
            afford2act::eval::report::write(&out, &table)?;
            print!("{}", afford2act::eval::report::markdown(&table));
            println!("\nwritten to {}", out.display());
        }
        Command::RtdeSim { robot, host, port, secondary_port, gripper_port, task, split, instance, seed, seconds } => {
            use afford2act::real::rtde_sim;
            rtde_sim::serve(&rtde_sim::RtdeSimOptions { robot, host, rtde_port: port, secondary_port, gripper_port, task, split, instance, seed, seconds })?;
        }
        Command::Calibration { scene, out } => {
            let scene = SceneConfig::load(&scene)?;
            afford2act::real::camera::Calibration::from_camera(&scene.camera.camera()).save(&out)?;
            println!("written to {}", out.display());
        }
        Command::Deploy { checkpoint, robot, camera, calibration, dry_run, task, scene, split, instance, seed, steps, rtde_port, secondary_port, gripper_port, no_gripper, no_pace, out } => {
            use afford2act::real::{deploy, ur3e::Ur3eOptions};
            let ur = Ur3eOptions { host: robot, rtde_port, secondary_port, gripper_port, dry_run, pace: !no_pace, use_gripper: !no_gripper, ..Default::default() };
            let cfg = deploy::DeployConfig { checkpoint, camera, calibration, task, scene, split, instance, seed, steps, ur };
            let o = deploy::deploy(&cfg)?;
            print!("{}", o.summary());
            println!("written to {}", o.write(&out)?.display());
        }
        Command::Bench { suite, scene, out, check, short } => {
            struct Bars;
            impl afford2act::eval::suite::SuiteProgress for Bars {
                fn phase(&self, what: &str, len: u64) -> ProgressBar {
                    progress(len, what)
                }
            }
            if let Some(s) = afford2act::eval::suite::Suite::by_name(&suite) {
                let out = out.unwrap_or_else(|| PathBuf::from("results").join(&suite));
                let table = afford2act::eval::suite::run_suite(&s, scene.as_deref(), &out, &Bars)?;
                print!("{}", afford2act::eval::report::markdown(&table));
                println!("\nwritten to {}", out.display());
                if let Some(reference) = check {
                    let text = std::fs::read_to_string(&reference).map_err(|e| anyhow::anyhow!("{}: {e}", reference.display()))?;
                    let rt: afford2act::eval::report::Table = serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", reference.display()))?;
                    let bad = afford2act::eval::report::regressions(&table, &rt);
                    anyhow::ensure!(bad.is_empty(), "regression against {}:\n{}", reference.display(), bad.join("\n"));
                    println!("no regression against {} ({} rows)", reference.display(), rt.rows.len());
                }
                return Ok(());
            }
            anyhow::ensure!(check.is_none(), "--check applies to the quick and paper suites");
            let out = out.unwrap_or_else(|| PathBuf::from("results/bench"));
            let scene = SceneConfig::load(&scene.unwrap_or_else(|| PathBuf::from("scenes/default.toml")))?;
            let figures = afford2act::eval::speed::speed_suite(&suite, &scene, short, &Bars)?;
            print!("{}", bench::summary(&figures));
            bench::write(&out, &suite, &figures)?;
            println!("written to {}", out.display());
        }
    }
    Ok(())
}
