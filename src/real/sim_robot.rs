//! The emulated robot with the whole simulated scene behind it: an RTDE emulator, the
//! secondary interface that accepts our control program, and the gripper socket, all driven
//! by a task episode in the simulator (`task::SimEnv`). It runs in lockstep: each time the
//! agent's step register advances, the scene takes that step's target pose and gripper
//! request and advances one control period, then the new state goes out on RTDE and the
//! step is echoed. Its camera (`SimCamera`) renders that scene, so
//! `deploy --camera sim` runs the real-robot code path end to end: policy → RTDE → emulator
//! → simulator → rendered frame → policy, with the same episode as `eval` for the same seed.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, SyncSender, channel, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::task::SimEnv;
use crate::types::{Action, Env, GroundTruth, Needs, ResetOptions};
use crate::error::{Error, Result};
use crate::math::pose_error;
use crate::real::camera::FrameSource;
use crate::real::emulator::{Emulator, Handle};
use crate::real::gripper::GripperEmulator;
use crate::real::rtde::Value;
use crate::real::script::{self, ProgramEmulation, register_f64, register_i32};
use crate::render::{Backend, Camera, Frame, Renderer};
use crate::sim::Robot;
use crate::task::Task;

/// Which episode the emulated robot runs, and where it listens (port 0: any free port).
#[derive(Clone)]
pub struct SimRobotConfig {
    pub task: Arc<dyn Task>,
    pub scene: SceneConfig,
    pub robot: Arc<Robot>,
    pub split: Split,
    pub index: usize,
    pub seed: u64,
    pub host: String,
    pub rtde_port: u16,
    pub secondary_port: u16,
    pub gripper_port: u16,
}

/// How the scene's episode went, as the simulator scores it.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct SimReport {
    pub steps: usize,
    pub reached: Vec<bool>,
    pub success: bool,
    pub error: Option<String>,
}

/// (ground truth, depth, where the frame goes).
type FrameRequest = (bool, bool, Sender<Result<(Frame, Option<GroundTruth>)>>);

pub struct SimRobot {
    pub rtde: SocketAddr,
    pub secondary: SocketAddr,
    pub gripper: SocketAddr,
    pub camera_model: Camera,
    report: Arc<Mutex<SimReport>>,
    frames: Sender<FrameRequest>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _emulator: Emulator,
    _gripper: Arc<GripperEmulator>,
}

fn publish(emu: &Handle, robot: &Robot, env: &SimEnv, grip: &GripperEmulator) {
    let w = env.world();
    let q: [f64; 6] = std::array::from_fn(|k| w.q().get(k).copied().unwrap_or(0.0));
    let qd: [f64; 6] = std::array::from_fn(|k| w.qd().get(k).copied().unwrap_or(0.0));
    let tcp = crate::real::rtde_pose(&w.tcp_pose());
    let travel = w.finger_travel().first().copied().unwrap_or(0.0);
    grip.set_position(crate::real::gripper::position_request(robot.closure_of_travel(travel)));
    emu.set_state(|s| {
        s.q = q;
        s.qd = qd;
        s.target_q = q;
        s.tcp = tcp;
    });
}

impl SimRobot {
    pub fn start(cfg: SimRobotConfig) -> Result<SimRobot> {
        let emulator = Emulator::start(&format!("{}:{}", cfg.host, cfg.rtde_port))?;
        let secondary = emulator.serve_program_as(&format!("{}:{}", cfg.host, cfg.secondary_port), ProgramEmulation::Scene)?;
        let gripper = Arc::new(GripperEmulator::start(&format!("{}:{}", cfg.host, cfg.gripper_port))?);
        let camera_model = cfg.scene.camera.camera();
        let report = Arc::new(Mutex::new(SimReport::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (frames, requests) = channel::<FrameRequest>();
        let (ready_tx, ready_rx) = sync_channel::<Result<()>>(1);
        let (emu, g, rep, st) = (emulator.handle(), gripper.clone(), report.clone(), stop.clone());
        let thread = std::thread::spawn(move || controller(cfg, emu, g, rep, st, requests, ready_tx));
        ready_rx.recv().map_err(|_| Error::Runtime("emulated robot: the scene thread died while starting".into()))??;
        Ok(SimRobot { rtde: emulator.addr(), secondary, gripper: gripper.addr(), camera_model, report, frames, stop, thread: Some(thread), _emulator: emulator, _gripper: gripper })
    }

    pub fn report(&self) -> SimReport {
        self.report.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// The RTDE side (e.g. to raise a protective stop in a test).
    pub fn emulator(&self) -> &Emulator {
        &self._emulator
    }

    /// A camera on the emulated scene.
    pub fn camera(&self) -> SimCamera {
        SimCamera { requests: self.frames.clone() }
    }
}

impl Drop for SimRobot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The scene thread: it owns the renderer and the episode, serves frame requests and takes
/// each new step from the registers.
fn controller(cfg: SimRobotConfig, emu: Handle, grip: Arc<GripperEmulator>, report: Arc<Mutex<SimReport>>, stop: Arc<AtomicBool>, requests: Receiver<FrameRequest>, ready: SyncSender<Result<()>>) {
    let mut renderer = match Renderer::new(Backend::Auto) {
        Ok(r) => r,
        Err(e) => return drop(ready.send(Err(e))),
    };
    let mut env = SimEnv::new(cfg.task.clone(), &cfg.scene, cfg.robot.clone(), Some(&mut renderer));
    // Frames are rendered when the camera asks, with the ground truth it asks for.
    let options = ResetOptions { split: cfg.split, instance: cfg.index, needs: Needs { frames: true, ..Needs::default() } };
    if let Err(e) = env.reset(cfg.seed, &options) {
        return drop(ready.send(Err(e)));
    }
    publish(&emu, &cfg.robot, &env, &grip);
    emu.set_output(script::APPLIED_REGISTER, Value::Int32(0));
    let set_report = |env: &SimEnv, error: Option<String>| {
        let mut r = report.lock().unwrap_or_else(|p| p.into_inner());
        *r = SimReport { steps: env.steps(), reached: env.rubric().reached(), success: env.rubric().complete(), error };
    };
    set_report(&env, None);
    let _ = ready.send(Ok(()));
    let mut applied = 0i32;
    while !stop.load(Ordering::Relaxed) {
        match requests.recv_timeout(Duration::from_micros(300)) {
            Ok((truth, depth, reply)) => {
                let _ = reply.send(env.observe_with(truth, depth).map(|o| (o.frame, o.truth)));
                continue;
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {}
        }
        let step = register_i32(&emu, script::STEP_REGISTER);
        let running = emu.output(script::STATE_REGISTER) == Some(Value::Int32(1));
        if step == applied || !running || register_i32(&emu, script::MODE_REGISTER) != 1 {
            continue;
        }
        if step != applied + 1 {
            set_report(&env, Some(format!("step register jumped from {applied} to {step}")));
            emu.set_output(script::STATE_REGISTER, Value::Int32(2));
            break;
        }
        let target: [f64; 6] = std::array::from_fn(|k| register_f64(&emu, script::TARGET_REGISTERS[k]));
        let (dp, dr) = pose_error(&env.world().tcp_pose(), &crate::real::iso_from_rtde(&target));
        let action = Action { ee_delta: [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z].map(|v| v as f32), gripper: grip.request() as f32 / 255.0 };
        if let Err(e) = env.advance(&action) {
            set_report(&env, Some(e.to_string()));
            emu.set_output(script::STATE_REGISTER, Value::Int32(2));
            break;
        }
        // State first, then the echo: a package that carries the echo carries the new state.
        publish(&emu, &cfg.robot, &env, &grip);
        applied = step;
        emu.set_output(script::APPLIED_REGISTER, Value::Int32(step));
        set_report(&env, None);
    }
}

/// Frames of the emulated scene, rendered on its thread when asked.
pub struct SimCamera {
    requests: Sender<FrameRequest>,
}

impl FrameSource for SimCamera {
    fn grab(&mut self, truth: bool, depth: bool) -> Result<(Frame, Option<GroundTruth>)> {
        let (tx, rx) = channel();
        self.requests.send((truth, depth, tx)).map_err(|_| Error::Runtime("sim camera: the emulated scene has stopped".into()))?;
        rx.recv_timeout(Duration::from_secs(30)).map_err(|_| Error::Runtime("sim camera: no frame from the emulated scene".into()))?
    }

    fn name(&self) -> String {
        "sim (the emulated scene's renderer)".into()
    }
}

