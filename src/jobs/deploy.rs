//! `deploy`: the policy on the robot, one episode, through the same `rollout` as evaluation on
//! any `Env`; it stops at the step limit, when `done` says so (the emulated scene's rubric), at
//! the first refused or failed step (the robot holds, then stops), or on a robot fault. What
//! happened is returned even when the episode ended on an error.

use std::time::Instant;

use serde::Serialize;

use crate::config::task::Split;
use crate::error::Result;
use crate::types::{Action, Agent, Decision, Env, Hooks, OnError, RolloutOptions, Step, rollout};

#[derive(Debug, Clone, Default, Serialize)]
pub struct DeployRecord {
    pub steps: usize,
    /// Why the episode ended early (refusal, fault, lost connection), if it did.
    pub stopped: Option<String>,
    /// Milliseconds from asking for the observation to the command being taken, per step.
    pub step_ms: Vec<f64>,
    pub first_frame_ms: f64,
}

impl DeployRecord {
    pub fn percentile(&self, p: f64) -> f64 {
        let mut v = self.step_ms.clone();
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f64::total_cmp);
        v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
    }
}

/// Times each step (decision through the next observation) and stops the episode when the
/// emulated scene says it is done.
struct Deploying<'a> {
    mark: Instant,
    step_ms: Vec<f64>,
    done: &'a dyn Fn() -> bool,
    on_step: &'a mut dyn FnMut(usize, &Action),
}

impl<E: ?Sized, A: ?Sized> Hooks<E, A> for Deploying<'_> {
    fn reset(&mut self, _: &E, _: &Step) -> Result<()> {
        self.mark = Instant::now();
        Ok(())
    }

    fn decided(&mut self, _: &E, _: &A, step: usize, _: &crate::types::Observation, d: &Decision) -> Result<()> {
        (self.on_step)(step, &d.action);
        Ok(())
    }

    fn stepped(&mut self, _: &E, _: &Step, _: &Decision) -> Result<()> {
        self.step_ms.push(self.mark.elapsed().as_secs_f64() * 1e3);
        self.mark = Instant::now();
        Ok(())
    }

    fn stop(&mut self, _: &E) -> bool {
        (self.done)()
    }
}

/// Runs `agent` on `env` (the shared `rollout`) for at most `max_steps` steps; `on_step(step,
/// action)` sees each action before it is sent. A refusal, a fault or a lost connection ends
/// the episode with its reason.
pub fn run(agent: &mut dyn Agent, env: &mut dyn Env, max_steps: usize, done: &dyn Fn() -> bool, on_step: &mut dyn FnMut(usize, &Action)) -> DeployRecord {
    let mut hooks = Deploying { mark: Instant::now(), step_ms: Vec::new(), done, on_step };
    let opts = RolloutOptions { max_steps: Some(max_steps), on_error: OnError::EndEpisode, ..RolloutOptions::new(Split::Seen, 0, 0).variant("deploy") };
    match rollout(env, agent, &opts, &mut hooks) {
        Ok(r) => DeployRecord { steps: r.record.steps, stopped: r.record.error, step_ms: hooks.step_ms, first_frame_ms: r.times.first_frame_ms },
        // Only a hook can fail here, and these hooks do not.
        Err(e) => DeployRecord { steps: hooks.step_ms.len(), stopped: Some(e.to_string()), step_ms: hooks.step_ms, first_frame_ms: 0.0 },
    }
}

/// Everything `afford2act deploy` needs.
#[derive(Clone)]
pub struct DeployConfig {
    pub checkpoint: std::path::PathBuf,
    /// `sim` (start the emulated robot with the scene on `ur.host`) or `replay:<dir>`.
    pub camera: String,
    pub calibration: Option<std::path::PathBuf>,
    /// The emulated scene (sim camera only): task file, scene file, split, instance, seed.
    pub task: Option<std::path::PathBuf>,
    pub scene: Option<std::path::PathBuf>,
    pub split: crate::config::task::Split,
    pub instance: Option<usize>,
    pub seed: u64,
    pub steps: Option<usize>,
    pub ur: crate::real::ur3e::Ur3eOptions,
    /// Where the policy runs (native engine or onnxruntime).
    pub runtime: crate::policy::Runtime,
}

#[derive(Debug, Clone, Serialize)]
pub struct DeployOutcome {
    pub checkpoint: String,
    pub camera: String,
    pub dry_run: bool,
    pub record: DeployRecord,
    pub commands: Vec<crate::real::ur3e::CommandLog>,
    /// The emulated scene's own verdict (sim camera only).
    pub sim: Option<crate::real::sim_robot::SimReport>,
    pub subgoal_names: Vec<String>,
}

impl DeployOutcome {
    /// One line per command sent (or withheld in a dry run), then the step times, why it
    /// stopped, and the emulated scene's verdict.
    pub fn summary(&self) -> String {
        let mut out = String::new();
        for c in &self.commands {
            let t = c.target;
            let notes = [(c.speed_scaled, " (speed-scaled)"), (c.clipped, " (clipped to the workspace)"), (!c.sent, " [dry run: not sent]")];
            let notes: String = notes.iter().filter(|(on, _)| *on).map(|(_, n)| *n).collect();
            out += &format!("step {:>3}: target x {:+.4} y {:+.4} z {:+.4} m, r [{:+.4} {:+.4} {:+.4}] rad, gripper {:>3}{notes}\n", c.step, t[0], t[1], t[2], t[3], t[4], t[5], c.gripper);
        }
        let r = &self.record;
        out += &format!("{} steps, step time median {:.1} ms, p99 {:.1} ms, first frame {:.1} ms\n", r.steps, r.percentile(0.5), r.percentile(0.99), r.first_frame_ms);
        if let Some(why) = &r.stopped {
            out += &format!("stopped: {why}\n");
        }
        if let Some(s) = &self.sim {
            let marks: Vec<String> = self.subgoal_names.iter().zip(&s.reached).map(|(n, r)| format!("{n} {}", if *r { "Y" } else { "-" })).collect();
            out += &format!("emulated scene: success {} after {} steps ({})\n", s.success, s.steps, marks.join(", "));
            if let Some(e) = &s.error {
                out += &format!("emulated scene stopped: {e}\n");
            }
        }
        out
    }

    /// Writes the outcome as `<dir>/<checkpoint stem>[_dry_run].json` and returns the path.
    pub fn write(&self, dir: &std::path::Path) -> crate::error::Result<std::path::PathBuf> {
        use crate::error::Error;
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let stem = std::path::Path::new(&self.checkpoint).file_stem().map_or_else(|| "policy".into(), |s| s.to_string_lossy().into_owned());
        let path = dir.join(format!("{stem}{}.json", if self.dry_run { "_dry_run" } else { "" }));
        let json = serde_json::to_string_pretty(self).map_err(|e| Error::Runtime(e.to_string()))?;
        std::fs::write(&path, json + "\n").map_err(|e| Error::io(&path, e))?;
        Ok(path)
    }
}

/// `--camera v4l2:<colour>[+<depth>]`: the colour node, and a depth node registered to it by
/// the calibration's `[depth]` table (`calib_path`, named when the table is missing).
fn v4l2_source(devs: &str, calib: &crate::real::camera::Calibration, calib_path: &std::path::Path) -> crate::error::Result<Box<dyn crate::real::camera::FrameSource>> {
    let (colour, depth) = match devs.split_once('+') {
        Some((c, d)) => (c, Some(d)),
        None => (devs, None),
    };
    let depth = match depth {
        Some(d) => {
            let table = calib.depth.clone().ok_or_else(|| {
                crate::error::Error::invalid(calib_path, "depth", format!("missing: --camera v4l2:{devs} reads a depth node, and registering it to the colour image needs the depth sensor's intrinsics and its pose in the colour camera's frame"))
            })?;
            Some((d, table))
        }
        None => None,
    };
    open_v4l2(colour, depth, &calib.intrinsics)
}

#[cfg(target_os = "linux")]
fn open_v4l2(colour: &str, depth: Option<(&str, crate::real::depth::DepthCalibration)>, k: &crate::types::Intrinsics) -> crate::error::Result<Box<dyn crate::real::camera::FrameSource>> {
    use std::path::Path;
    let src = crate::real::v4l2::V4l2Source::open(Path::new(colour), k.width, k.height)?;
    Ok(Box::new(match depth {
        Some((d, table)) => src.with_depth(Path::new(d), table, *k)?,
        None => src,
    }))
}

#[cfg(not(target_os = "linux"))]
fn open_v4l2(colour: &str, _: Option<(&str, crate::real::depth::DepthCalibration)>, _: &crate::types::Intrinsics) -> crate::error::Result<Box<dyn crate::real::camera::FrameSource>> {
    Err(crate::error::Error::Runtime(format!("--camera v4l2:{colour}: V4L2 exists on Linux only")))
}

/// Loads the policy, connects (starting the emulated robot for `--camera sim`), runs one
/// episode and returns what happened. Errors before the first step are errors; an episode
/// that ends early is an outcome with the reason in `record.stopped`.
pub fn deploy(cfg: &DeployConfig) -> crate::error::Result<DeployOutcome> {
    use crate::error::Error;
    use std::sync::Arc;
    let ckpt = Arc::new(crate::policy::Checkpoint::load(&cfg.checkpoint)?);
    let mut agent = crate::policy::agent_on(ckpt.clone(), &cfg.runtime)?;
    let task_path = cfg.task.clone().unwrap_or_else(|| std::path::PathBuf::from(format!("tasks/{}.toml", ckpt.meta.task)));
    let task = crate::task::load(&task_path)?;
    if task.config().name != ckpt.meta.task {
        return Err(Error::Runtime(format!("{}: trained for task '{}', not '{}'", cfg.checkpoint.display(), ckpt.meta.task, task.config().name)));
    }
    let scene = crate::config::SceneConfig::load(&cfg.scene.clone().unwrap_or_else(|| task.config().scene_path()))?;
    let robot = Arc::new(crate::sim::Robot::load(&scene.robot_path())?);
    let mut ur = cfg.ur.clone();
    let (sim, source, camera): (Option<crate::real::sim_robot::SimRobot>, Box<dyn crate::real::camera::FrameSource>, crate::types::Camera) = if cfg.camera == "sim" {
        let n = task.config().objects.get(cfg.split).len();
        let index = cfg.instance.unwrap_or(0) % n.max(1);
        let s = crate::real::sim_robot::SimRobot::start(crate::real::sim_robot::SimRobotConfig {
            task: task.clone(),
            scene: scene.clone(),
            robot: robot.clone(),
            split: cfg.split,
            index,
            seed: cfg.seed,
            host: ur.host.clone(),
            rtde_port: ur.rtde_port,
            secondary_port: ur.secondary_port,
            gripper_port: ur.gripper_port,
        })?;
        // Port 0 asked for free ports: connect to the ones it got.
        (ur.rtde_port, ur.secondary_port, ur.gripper_port) = (s.rtde.port(), s.secondary.port(), s.gripper.port());
        let cam = match &cfg.calibration {
            Some(p) => crate::real::camera::Calibration::load(p)?.camera(),
            None => s.camera_model,
        };
        let src = Box::new(s.camera());
        (Some(s), src, cam)
    } else if let Some(dir) = cfg.camera.strip_prefix("replay:") {
        let calib = cfg.calibration.as_ref().ok_or_else(|| Error::Runtime(format!("--camera {}: a real camera needs --calibration <file.toml>", cfg.camera)))?;
        (None, Box::new(crate::real::camera::ReplaySource::open(std::path::Path::new(dir))?), crate::real::camera::Calibration::load(calib)?.camera())
    } else if let Some(dev) = cfg.camera.strip_prefix("v4l2:") {
        let calib = cfg.calibration.as_ref().ok_or_else(|| Error::Runtime(format!("--camera {}: a real camera needs --calibration <file.toml>", cfg.camera)))?;
        let cal = crate::real::camera::Calibration::load(calib)?;
        (None, v4l2_source(dev, &cal, calib)?, cal.camera())
    } else {
        return Err(Error::Runtime(format!("--camera {}: expected sim, replay:<dir> or v4l2:<device>[+<depth device>]", cfg.camera)));
    };
    if ckpt.meta.perception.reads_truth() && sim.is_none() {
        return Err(Error::Runtime(format!("{}: its perception backend ({}) reads simulator ground truth; on a real camera use a learned-perception policy", cfg.checkpoint.display(), ckpt.meta.perception.perception)));
    }
    let mut env = crate::real::ur3e::Ur3eEnv::connect(robot.clone(), camera, source, ur.clone())?;
    let max_steps = cfg.steps.unwrap_or(task.config().horizon);
    // A dry run moves nothing, so the scene's rubric cannot end it: it runs its steps.
    let done = || !ur.dry_run && sim.as_ref().is_some_and(|s| s.report().success);
    let record = run(&mut agent, &mut env, max_steps, &done, &mut |_, _| {});
    env.stop();
    let commands = std::mem::take(&mut env.log);
    drop(env);
    Ok(DeployOutcome {
        checkpoint: cfg.checkpoint.display().to_string(),
        camera: cfg.camera.clone(),
        dry_run: ur.dry_run,
        record,
        commands,
        sim: sim.as_ref().map(|s| s.report()),
        subgoal_names: task.subgoals().iter().map(|s| s.to_string()).collect(),
    })
}

/// `deploy`: one episode, its commands printed and the outcome written to `out`.
pub fn run_job(cfg: &DeployConfig, out: &std::path::Path) -> crate::error::Result<()> {
    let o = deploy(cfg)?;
    print!("{}", o.summary());
    println!("written to {}", o.write(out)?.display());
    Ok(())
}
