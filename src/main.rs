//! The `afford2act` command line: it parses the arguments and calls the verb's job
//! (`afford2act::jobs`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use afford2act::config::task::Split;
use afford2act::jobs;
use afford2act::keypoints;
use afford2act::render::Backend;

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
        /// Control steps each episode goes on after its goal is reached (as `train
        /// --demo-tail`; 0 = it ends at the goal).
        #[arg(long, default_value_t = 0)]
        tail: usize,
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
        /// Run on the expert-development seeds (for tuning an expert) instead of the test
        /// seeds the committed tables report.
        #[arg(long)]
        development: bool,
        /// Also write every episode's trace, step by step (the format of `eval --trace`).
        #[arg(long)]
        trace: Option<PathBuf>,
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
        /// Keypoints on each of the task's target prompts (0 = none).
        #[arg(long, default_value_t = 0)]
        k_target: usize,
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
        /// Which instances of each object prompt's mask the keypoints come from:
        /// `referenced` (the component nearest the task object's place, one-pixel gaps
        /// bridged, and the props the reference frame's mask covered), `nearest` (that
        /// component alone), `all` (the paper's whole mask), `largest` (the component with the
        /// most heatmap mass) or `objects` (nearest's component and each prop's own).
        #[arg(long, value_enum, default_value_t = keypoints::Instance::Referenced)]
        mask_instance: keypoints::Instance,
        #[arg(long)]
        eval: bool,
        #[arg(long, default_value_t = 5)]
        episodes: usize,
        /// Control steps per evaluation episode.
        #[arg(long, default_value_t = 150)]
        steps: usize,
        #[arg(long, default_value = "results/keypoints")]
        results: PathBuf,
        /// Measure on the validation seeds (where keypoint settings are chosen) instead of
        /// the test seeds the committed tables report.
        #[arg(long)]
        validation: bool,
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
        models: jobs::train_perception::Models,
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
        /// Also write the affordance net every this many steps to
        /// <out>/checkpoints/, for choosing the schedule on validation renders
        /// (scripts/affordance_schedule.sh); 0: only the final net.
        #[arg(long, default_value_t = 0)]
        save_every: usize,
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
        /// Passes over the training samples (the step count follows the data).
        #[arg(long, default_value_t = afford2act::policy::train::TrainConfig::default().epochs)]
        epochs: f32,
        /// A fixed number of AdamW steps instead of --epochs.
        #[arg(long)]
        steps: Option<usize>,
        /// Keep the weights of the validation check with the lowest loss instead of the last
        /// step's.
        #[arg(long)]
        keep_best: bool,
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
        /// Actions predicted per step, executed as ACT's temporal ensemble (1 = the paper's
        /// single-step head; 10 chosen on validation seeds).
        #[arg(long, default_value_t = 10)]
        chunk: usize,
        /// DART noise: std (m) of Gaussian noise on the demonstrations' executed steps, the
        /// labels staying the expert's corrections (0 = none).
        #[arg(long, default_value_t = 0.0)]
        dart: f32,
        /// Control steps each demonstration goes on after its goal is reached (the expert
        /// finishing its motion, within the horizon; 0 = it ends at the goal).
        #[arg(long, default_value_t = 0)]
        demo_tail: usize,
        /// DAgger rounds after the first fit: the policy drives new training-seed episodes,
        /// the scripted expert labels every state it visits, and the policy is refit on all
        /// of it (0 = behaviour cloning on the demonstrations alone, the paper's).
        #[arg(long, default_value_t = 0)]
        dagger: usize,
        /// Policy episodes per DAgger round (0 = as many as demonstrations).
        #[arg(long, default_value_t = 0)]
        dagger_episodes: usize,
        /// Keypoints on each of the task's target prompts (`[prompts] targets`: what the tool
        /// acts on), joining the object tokens (0 = the paper's prompts only; without it, the
        /// task file's `[policy] k_target` on oracle perception, else 0).
        #[arg(long)]
        k_target: Option<usize>,
        /// Transformer layers over the keypoint tokens (the paper's small transformer: 1).
        #[arg(long, default_value_t = 1)]
        layers: usize,
        /// Which instances of each object prompt's mask the keypoints come from:
        /// `referenced` (the component nearest the task object's place, one-pixel gaps
        /// bridged, and the props the reference frame's mask covered), `nearest` (that
        /// component alone), `all` (the paper's whole mask), `largest` (the component with the
        /// most heatmap mass) or `objects` (nearest's component and each prop's own).
        #[arg(long, value_enum, default_value_t = keypoints::Instance::Referenced)]
        mask_instance: keypoints::Instance,
        /// Weight of the gate's concentration Σ w² (1 / K_eff) in the training loss: a gate
        /// that collapses onto a few tokens pays for it (0 = the paper's loss).
        #[arg(long, default_value_t = 0.0)]
        gate_penalty: f32,
        /// The penalty on the normalised delta errors: mse (the default) or l1 (ACT's).
        #[arg(long, default_value = "mse")]
        loss: afford2act::policy::native::DeltaLoss,
        /// Dropout on the policy's head MLP while training (0 = none).
        #[arg(long, default_value_t = 0.0)]
        dropout: f32,
        /// Average the weights over training with this per-step decay (Polyak; e.g. 0.999):
        /// the average is checked and kept instead of the last step's weights (0 = off).
        #[arg(long, default_value_t = 0.0)]
        ema: f32,
        /// Each token also carries its point's displacement since the episode's first frame
        /// (where a task places a prop relative to the object, that says where the prop is).
        #[arg(long)]
        since_start: bool,
        /// The head also reads the episode's step count (where the expert repeats a motion
        /// from similar keypoints, it says which repetition the robot is in).
        #[arg(long)]
        clock: bool,
        /// The paper's 2D tokens: without it each token also carries its keypoint's depth from a
        /// depth camera (the default; a colour-only camera refuses such a policy).
        #[arg(long)]
        no_depth: bool,
        /// Tokens are the keypoints lifted to 3-D in the robot's base frame (back-projected
        /// from the depth image through the calibrated camera; the end-effector points from
        /// forward kinematics) instead of image positions. With --no-depth the token has no
        /// depth features of its own.
        #[arg(long)]
        xyz: bool,
        /// The head's deltas in the gripper's heading frame (the base frame turned about z by
        /// the gripper's turn since the first frame) instead of the base frame
        #[arg(long)]
        heading_frame: bool,
        /// The gate's weight drawn at random like the other weights (before stop 37); without
        /// it the weight starts at zero, i.e. uniform token weights at the first step.
        #[arg(long)]
        gate_random_init: bool,
        /// What the head also reads of the robot's TCP: off, rotation, or pose (position and
        /// rotation; base frame). Not given: the task file's `[policy]` table, else off.
        #[arg(long)]
        proprio: Option<afford2act::policy::Proprio>,
        /// The TCP inputs only while the gripper is commanded closed (the approach is left to
        /// the keypoints; with --proprio).
        #[arg(long, conflicts_with = "proprio_open")]
        proprio_held: bool,
        /// The TCP inputs only while the gripper is commanded open (what follows the grasp is
        /// left to the keypoints; with --proprio).
        #[arg(long)]
        proprio_open: bool,
        /// Independently trained networks whose predictions the agent averages (1 = the
        /// paper's single network). Not given: the task file's `[policy]` table, else 1.
        #[arg(long)]
        members: Option<usize>,
        /// Observability diagnostic: the points the task's expert reads (poses, sweep's
        /// crumbs) join the object tokens (simulation only).
        #[arg(long)]
        privileged: bool,
        /// With --privileged, only the object's pose ("object") or only the other state
        /// points ("others").
        #[arg(long, requires = "privileged")]
        privileged_subset: Option<keypoints::PrivilegedSubset>,
        #[arg(long, default_value = "oracle")]
        perception: String,
        /// The point tracker (see `keypoints --tracker`); without it, the task file's
        /// `[policy] tracker` on oracle perception, else `lk`.
        #[arg(long)]
        tracker: Option<String>,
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
        /// `rerun <file>`, viewer 0.36); needs a build with `--features rerun`.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Also write every episode's trace, step by step (TCP pose, gripper command, latched
        /// sub-goals and the task's measures, e.g. cut's blade offset from the seam), one JSON
        /// line per episode
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Run on the validation seeds (where training length and variants are chosen)
        /// instead of the test seeds the tables report.
        #[arg(long)]
        validation: bool,
        /// First episode seed (default: the test range's start; training seeds are refused).
        #[arg(long, conflicts_with = "validation")]
        seed: Option<u64>,
        /// Where the policy runs: `native` (the engine it trains on) or `onnx` (onnxruntime on
        /// the graph `scripts/export_onnx.py` wrote, default <checkpoint>.onnx).
        #[arg(long, value_enum, default_value = "native")]
        policy_runtime: PolicyRuntime,
        /// The exported policy for `--policy-runtime onnx`.
        #[arg(long)]
        policy_onnx: Option<PathBuf>,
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
        /// its renderer; `replay:<dir>`: the PNG frames of a directory (with `X.depth.png`
        /// beside `X.png`, its registered depth); `v4l2:<device>`: a live V4L2/UVC camera;
        /// `v4l2:<colour>+<depth>`: with a depth camera's Z16 node, registered to the colour
        /// image by the calibration's `[depth]` table.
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
        /// Where the policy runs: `native` (the engine it trains on) or `onnx` (onnxruntime on
        /// the graph `scripts/export_onnx.py` wrote, default <checkpoint>.onnx).
        #[arg(long, value_enum, default_value = "native")]
        policy_runtime: PolicyRuntime,
        /// The exported policy for `--policy-runtime onnx`.
        #[arg(long)]
        policy_onnx: Option<PathBuf>,
    },
    /// A sweep (`sweeps/<name>.toml`): a control arm and arms that each change one thing, on
    /// the same test seeds and instances; resumable, shardable (`--shard i/n`, then
    /// `sweep merge`). Report in <out>/sweep.{md,csv,json} and SVG plots.
    Sweep {
        /// `merge`: join the shards' records in <out> into the unsharded run's files.
        #[arg(value_parser = ["merge"])]
        action: Option<String>,
        #[arg(long)]
        spec: PathBuf,
        /// Default results/sweeps/<name>.
        #[arg(long)]
        out: Option<PathBuf>,
        /// First test seed (default: the spec's, else the policy test range's start).
        #[arg(long)]
        seed: Option<u64>,
        /// Run every n-th episode from the i-th (0-based), e.g. 0/4.
        #[arg(long, default_value = "0/1")]
        shard: jobs::sweep::plan::Shard,
        /// Phrases for `prompt = "file"` arms: a TOML table of affordance label -> [phrases].
        #[arg(long)]
        prompts: Option<PathBuf>,
        /// The trained-policy cache (default results/sweeps/models).
        #[arg(long)]
        models: Option<PathBuf>,
        /// Train the policies again even where the cache has them.
        #[arg(long)]
        retrain: bool,
        /// Only make sure this shard's policies are trained (a cluster's first job).
        #[arg(long)]
        train_only: bool,
    },
    /// Remakes a results folder's tables and plots from its episode records (episodes.jsonl),
    /// keeping its table.json header; adds the paired comparisons to older tables.
    Report {
        #[arg(long)]
        dir: PathBuf,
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
        /// Compare the episodes with a reference table.json's (the `episodes.jsonl` beside it),
        /// paired by seed and instance, and fail on a significant drop of success or of a
        /// sub-goal (one-sided McNemar exact test, Holm-corrected; the CI regression gate).
        #[arg(long)]
        check: Option<PathBuf>,
        /// Fewer iterations (for CI smoke runs; the figures are noisier). Suites: sim, render, tasks.
        #[arg(long)]
        short: bool,
    },
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum PolicyRuntime {
    /// candle, in process (the issue's `candle` is accepted as a synonym).
    #[value(alias = "candle")]
    Native,
    Onnx,
}

impl PolicyRuntime {
    fn resolve(self, checkpoint: &std::path::Path, onnx: Option<PathBuf>) -> afford2act::policy::Runtime {
        match self {
            PolicyRuntime::Native => afford2act::policy::Runtime::Native,
            PolicyRuntime::Onnx => afford2act::policy::Runtime::Onnx(onnx.unwrap_or_else(|| checkpoint.with_extension("onnx"))),
        }
    }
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

fn run(cli: Cli) -> afford2act::Result<()> {
    match cli.command {
        Command::Robot { robot } => jobs::robot::run(&robot),
        Command::Demo { scene, seed, json, frames, no_render } => jobs::demo::run(&scene, seed, json.as_deref(), (!no_render).then_some(frames.as_path())),
        Command::Render { scene, seed, out, buffers, backend, settle, task, split, instance, expert_steps } => {
            jobs::render::run(&jobs::render::RenderArgs { scene, seed, out, buffers, backend, settle, task, split, instance, expert_steps })
        }
        Command::Demos { task, scene, split, n, out, seed, keep_failures, tail } => {
            jobs::demos::run(&jobs::demos::DemosArgs { task: &task, scene: scene.as_deref(), split, n, out: &out, seed, keep_failures, tail })
        }
        Command::Keypoints { task, scene, split, seed, instance, out, perception, tracker, strategy, k, k_target, quantile, smooth, full_frame, mask_instance, eval, episodes, steps, results, validation } => {
            let config = keypoints::PipelineConfig { k_object: k, k_target, quantile, smooth, strategy, full_frame, instance: mask_instance, ..Default::default() };
            let spec = keypoints::PerceptionSpec { perception, tracker, config };
            jobs::keypoints::run(jobs::keypoints::KeypointsArgs { task, scene, split, seed, instance, out, spec, eval, episodes, steps, results, validation })
        }
        Command::TrainPerception { scene, per_task, steps, batch, crop, lr, seed, out, models, descriptor_steps, affordance_init, descriptor_init, descriptor_lr, save_every } => {
            let cfg = keypoints::learned::TrainConfig { steps, batch, crop, lr, seed, ..Default::default() };
            let dcfg = keypoints::learned::descriptors::DescriptorTrainConfig { steps: descriptor_steps, seed, lr: descriptor_lr, ..Default::default() };
            let init = jobs::train_perception::Init { affordance: affordance_init, descriptors: descriptor_init };
            jobs::train_perception::run(&scene, per_task, models, &cfg, &dcfg, &init, save_every, &out)
        }
        Command::Prompts { task, out } => jobs::prompts::run(&task, &out),
        Command::Experts { task, scene, n, out, development, trace } => jobs::experts::run(&task, scene.as_deref(), n, development, &out, trace.as_deref()),
        Command::Train { task, scene, demos, demos_dir, epochs, steps, keep_best, batch, seed, k, no_gating, history, chunk, dart, demo_tail, dagger, dagger_episodes, k_target, layers, mask_instance, gate_penalty, loss, dropout, ema, since_start, clock, no_depth, xyz, heading_frame, gate_random_init, proprio, proprio_held, proprio_open, members, privileged, privileged_subset, perception, tracker, out } => {
            // Without --tracker and --k-target the task file's [policy] table decides (jobs::train::run).
            let targets = (tracker, k_target);
            let pipeline = keypoints::PipelineConfig { k_object: k, privileged, privileged_subset, instance: mask_instance, ..Default::default() };
            let policy = afford2act::policy::PolicyConfig { k_object: k, gating: !no_gating, layers, history, chunk, dropout, since_start, clock, depth: !no_depth, xyz, heading_frame, gate_zero_init: !gate_random_init, ..Default::default() };
            // Without --proprio (or --members) the task file's [policy] table decides (jobs::train::run).
            let explicit = proprio.is_some() || proprio_held || proprio_open;
            let proprio = (proprio, explicit.then_some(proprio_held), explicit.then_some(proprio_open));
            let train = afford2act::policy::train::TrainConfig { epochs, steps: steps.unwrap_or(0), keep_best, batch, seed, dart, demo_tail, gate_penalty, loss, dagger, dagger_episodes, ema, ..Default::default() };
            jobs::train::run(&jobs::train::TrainArgs { task, scene, demos, demos_dir, perception, pipeline, targets, policy, proprio, members, train, out })
        }
        Command::Eval { checkpoint, task, scene, episodes, splits, out, record, trace, validation, seed, policy_runtime, policy_onnx } => {
            let runtime = policy_runtime.resolve(&checkpoint, policy_onnx);
            jobs::eval::run(&jobs::eval::EvalArgs { checkpoint, task, scene, episodes, splits, out, record, validation, seed, runtime, trace })
        }
        Command::RtdeSim { robot, host, port, secondary_port, gripper_port, task, split, instance, seed, seconds } => {
            jobs::rtde_sim::serve(&jobs::rtde_sim::RtdeSimOptions { robot, host, rtde_port: port, secondary_port, gripper_port, task, split, instance, seed, seconds })
        }
        Command::Calibration { scene, out } => jobs::robot::calibration(&scene, &out),
        Command::Deploy { checkpoint, robot, camera, calibration, dry_run, task, scene, split, instance, seed, steps, rtde_port, secondary_port, gripper_port, no_gripper, no_pace, out, policy_runtime, policy_onnx } => {
            let runtime = policy_runtime.resolve(&checkpoint, policy_onnx);
            use afford2act::real::ur3e::Ur3eOptions;
            let ur = Ur3eOptions { host: robot, rtde_port, secondary_port, gripper_port, dry_run, pace: !no_pace, use_gripper: !no_gripper, ..Default::default() };
            jobs::deploy::run_job(&jobs::deploy::DeployConfig { checkpoint, camera, calibration, task, scene, split, instance, seed, steps, ur, runtime }, &out)
        }
        Command::Report { dir } => jobs::report::run(&dir),
        Command::Sweep { action, spec, out, seed, shard, prompts, models, retrain, train_only } => {
            let args = jobs::sweep::SweepArgs { spec, out, seed, shard, prompts, models, retrain, train_only };
            match action.as_deref() {
                Some("merge") => jobs::sweep::merge(&args),
                _ => jobs::sweep::run(&args, &jobs::Bars),
            }
        }
        Command::Bench { suite, scene, out, check, short } => jobs::bench::run(&jobs::bench::BenchArgs { suite, scene, out, check, short }, &jobs::Bars),
    }
}
