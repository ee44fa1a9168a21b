//! `Ur3eEnv`: the real UR3e (or the emulator) as an `Env`. Observations are the latest RTDE
//! state plus a camera frame; an action becomes `target = current TCP ⊕ ee_delta`, checked by
//! the safety layer, written to the control program's registers with the agent's step number,
//! and the step ends when the controller echoes it (and, on a real robot, when the control
//! period is over). A heartbeat thread keeps the watchdog counter moving only while the agent
//! is alive: if no command arrives for one control period plus `grace`, it stops counting and
//! the program's watchdog stops the arm. `dry_run` connects, reads, runs the policy and logs
//! each command, and never uploads the program or writes a register.

use std::io::Write;
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::types::{Action, Env, EpisodeId, Info, Needs, Observation, ResetOptions, Step};
use crate::error::{Error, Result};
use crate::real::camera::FrameSource;
use crate::real::client::{Client, Sample, Streaming};
use crate::real::emulator::ControllerState;
use crate::real::gripper::{GripperClient, position_request};
use crate::real::rtde::{Recipe, Value};
use crate::real::safety::{Limits, check};
use crate::real::script::{self, ServoParams};
use crate::real::{iso_from_rtde, rtde_pose};
use crate::types::Camera;
use crate::sim::Robot;

#[derive(Debug, Clone)]
pub struct Ur3eOptions {
    pub host: String,
    pub rtde_port: u16,
    pub secondary_port: u16,
    pub gripper_port: u16,
    pub dry_run: bool,
    /// Hold each step to the control period (a real robot); off, a step ends at the echo.
    pub pace: bool,
    /// How long a step may wait for the controller's echo.
    pub step_timeout: Duration,
    /// Extra time past one control period before the heartbeat gives up on the agent.
    pub grace: Duration,
    pub servo: ServoParams,
    pub gripper_force: u8,
    /// Drive the gripper over its socket (off: the arm alone).
    pub use_gripper: bool,
}

impl Default for Ur3eOptions {
    fn default() -> Self {
        Ur3eOptions {
            host: "127.0.0.1".into(),
            rtde_port: 30004,
            secondary_port: script::SECONDARY_PORT,
            gripper_port: crate::real::gripper::PORT,
            dry_run: false,
            pace: true,
            step_timeout: Duration::from_secs(2),
            grace: Duration::from_millis(50),
            servo: ServoParams::default(),
            gripper_force: 100,
            use_gripper: true,
        }
    }
}

const OUTPUTS: [&str; 11] = ["timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "actual_TCP_speed", "robot_mode", "safety_mode", "safety_status", "runtime_state", script::STATE_REGISTER, script::APPLIED_REGISTER];

/// The decoded state of one RTDE package.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    pub timestamp: f64,
    pub controller: ControllerState,
    pub program_state: i32,
    pub applied_step: i32,
}

impl RobotState {
    fn from_sample(s: &Sample) -> Result<Self> {
        let v = &s.values;
        let bad = |i: usize| Error::Runtime(format!("rtde: output {} has an unexpected type ({:?})", OUTPUTS[i], v.get(i)));
        let d = |i: usize| match v.get(i) {
            Some(Value::Double(x)) => Ok(*x),
            _ => Err(bad(i)),
        };
        let v6 = |i: usize| match v.get(i) {
            Some(Value::Vector6d(x)) => Ok(*x),
            _ => Err(bad(i)),
        };
        let int = |i: usize| match v.get(i) {
            Some(Value::Int32(x)) => Ok(*x),
            _ => Err(bad(i)),
        };
        let runtime_state = match v.get(8) {
            Some(Value::Uint32(x)) => *x,
            _ => return Err(bad(8)),
        };
        let q = v6(1)?;
        let controller = ControllerState { q, qd: v6(2)?, target_q: q, tcp: v6(3)?, tcp_speed: v6(4)?, robot_mode: int(5)?, safety_mode: int(6)?, safety_status: int(7)?, runtime_state };
        Ok(RobotState { timestamp: d(0)?, controller, program_state: int(9)?, applied_step: int(10)? })
    }

    /// Why the robot cannot take commands, if it cannot (RTDE guide codes).
    pub fn fault(&self) -> Option<String> {
        const SAFETY: [&str; 12] = ["?", "NORMAL", "REDUCED", "PROTECTIVE_STOP", "RECOVERY", "SAFEGUARD_STOP", "SYSTEM_EMERGENCY_STOP", "ROBOT_EMERGENCY_STOP", "VIOLATION", "FAULT", "VALIDATE_JOINT_ID", "UNDEFINED_SAFETY_MODE"];
        let name = |c: i32| SAFETY.get(c as usize).copied().unwrap_or("unknown");
        let c = &self.controller;
        if !matches!(c.safety_status, 1 | 2) {
            return Some(format!("safety status {} ({}): the robot stopped", c.safety_status, name(c.safety_status)));
        }
        if !matches!(c.safety_mode, 1 | 2) {
            return Some(format!("safety mode {} ({}): the robot stopped", c.safety_mode, name(c.safety_mode)));
        }
        if c.robot_mode != 7 {
            return Some(format!("robot mode {} (not RUNNING)", c.robot_mode));
        }
        None
    }
}

#[derive(Debug, Clone, Copy)]
struct Command {
    target: [f64; 6],
    mode: i32,
    step: i32,
    counter: i32,
    issued: Instant,
}

fn input_values(c: &Command) -> Vec<Value> {
    let mut v: Vec<Value> = c.target.iter().map(|&x| Value::Double(x)).collect();
    v.extend([Value::Int32(c.counter), Value::Int32(c.mode), Value::Int32(c.step)]);
    v
}

/// One command the agent issued (the log a dry run prints).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CommandLog {
    pub step: i32,
    /// x, y, z (m), rx, ry, rz (axis-angle, rad) in the base frame.
    pub target: [f64; 6],
    pub gripper: u8,
    pub speed_scaled: bool,
    /// Clipped onto the workspace box.
    pub clipped: bool,
    pub sent: bool,
}

pub struct Ur3eEnv {
    robot: Arc<Robot>,
    limits: Limits,
    camera: Camera,
    source: Box<dyn FrameSource>,
    stream: Arc<Streaming>,
    inputs: Option<Recipe>,
    command: Arc<Mutex<Command>>,
    alive: Arc<AtomicBool>,
    heartbeat: Option<JoinHandle<()>>,
    gripper: Option<GripperClient>,
    grip_request: u8,
    step: i32,
    last_step: Instant,
    opts: Ur3eOptions,
    /// What the agent asked to be observed (from `reset`).
    needs: Needs,
    pub log: Vec<CommandLog>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Ur3eEnv {
    /// Connects RTDE (and, unless a dry run, sets up the input registers, uploads the control
    /// program and activates the gripper), then waits for the first state package.
    pub fn connect(robot: Arc<Robot>, camera: Camera, source: Box<dyn FrameSource>, opts: Ur3eOptions) -> Result<Self> {
        let timeout = Duration::from_secs(2);
        let mut client = Client::connect(&format!("{}:{}", opts.host, opts.rtde_port), timeout)?;
        client.negotiate()?;
        let outputs = client.setup_outputs(&OUTPUTS, 500.0)?;
        let mut names: Vec<&str> = script::TARGET_REGISTERS.to_vec();
        names.extend([script::COUNTER_REGISTER, script::MODE_REGISTER, script::STEP_REGISTER]);
        let inputs = if opts.dry_run { None } else { Some(client.setup_inputs(&names)?) };
        let stream = Arc::new(client.start(outputs)?);
        let limits = Limits::from_robot(&robot.config);
        let mut env = Ur3eEnv {
            robot,
            limits,
            camera,
            source,
            stream,
            inputs,
            command: Arc::new(Mutex::new(Command { target: [0.0; 6], mode: 0, step: 0, counter: 0, issued: Instant::now() })),
            alive: Arc::new(AtomicBool::new(true)),
            heartbeat: None,
            gripper: None,
            grip_request: 0,
            step: 0,
            last_step: Instant::now(),
            opts,
            needs: Needs::default(),
            log: Vec::new(),
        };
        let first = env.wait_state(|_| true, timeout)?;
        if let Some(f) = first.fault() {
            return Err(Error::Runtime(format!("robot at {}: {f}", env.opts.host)));
        }
        if !env.opts.dry_run {
            env.start_program(&first)?;
            if env.opts.use_gripper {
                let mut g = GripperClient::connect(&format!("{}:{}", env.opts.host, env.opts.gripper_port), timeout)?;
                g.activate(env.opts.gripper_force)?;
                env.grip_request = g.get("PRE")?;
                env.gripper = Some(g);
            }
        }
        Ok(env)
    }

    fn start_program(&mut self, first: &RobotState) -> Result<()> {
        let (Some(recipe), stream) = (self.inputs.clone(), self.stream.clone()) else { return Ok(()) };
        // Hold at the current pose before the program reads the registers.
        self.command(|c| *c = Command { target: first.controller.tcp, mode: 0, step: 0, counter: 1, issued: Instant::now() })?;
        let addr = format!("{}:{}", self.opts.host, self.opts.secondary_port);
        let a = addr.to_socket_addrs().map_err(|e| Error::Runtime(format!("secondary interface {addr}: {e}")))?.next().ok_or_else(|| Error::Runtime(format!("secondary interface {addr}: no address")))?;
        let mut s = TcpStream::connect_timeout(&a, Duration::from_secs(2)).map_err(|e| Error::Runtime(format!("secondary interface {addr}: {e}")))?;
        s.write_all(script::program(&self.opts.servo).as_bytes()).map_err(|e| Error::Runtime(format!("secondary interface {addr}: {e}")))?;
        drop(s);
        // The heartbeat: the counter moves while the agent's last command is fresh.
        let (cmd, alive, period) = (self.command.clone(), self.alive.clone(), Duration::from_secs_f64(self.limits.dt) + self.opts.grace);
        self.heartbeat = Some(std::thread::spawn(move || {
            while alive.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(8));
                // Sent under the lock: a heartbeat never overtakes a newer command.
                let mut c = lock(&cmd);
                if c.mode == 1 && c.issued.elapsed() > period {
                    continue;
                }
                c.counter = c.counter.wrapping_add(1);
                if stream.send_inputs(&recipe, &input_values(&c)).is_err() {
                    return;
                }
            }
        }));
        self.wait_state(|s| s.program_state == 1, Duration::from_secs(3)).map_err(|_| Error::Runtime(format!("robot at {}: the control program did not start", self.opts.host)))?;
        Ok(())
    }

    /// The newest state package, waiting up to `timeout` for one that satisfies `cond`.
    fn wait_state(&self, cond: impl Fn(&RobotState) -> bool, timeout: Duration) -> Result<RobotState> {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.stream.latest()? {
                let st = RobotState::from_sample(&s)?;
                if cond(&st) {
                    return Ok(st);
                }
            }
            if t0.elapsed() > timeout {
                return Err(Error::Runtime(format!("robot at {}: no state package within {:.1} s", self.opts.host, timeout.as_secs_f64())));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    pub fn state(&self) -> Result<RobotState> {
        self.wait_state(|_| true, Duration::from_secs(1))
    }

    /// Replaces the command and sends it at once (under the lock the heartbeat takes too).
    fn command(&self, f: impl FnOnce(&mut Command)) -> Result<()> {
        let mut c = lock(&self.command);
        f(&mut c);
        c.issued = Instant::now();
        if let Some(r) = &self.inputs {
            c.counter = c.counter.wrapping_add(1);
            self.stream.send_inputs(r, &input_values(&c))?;
        }
        Ok(())
    }

    /// Stops the arm (mode 2) and the heartbeat; the program ends with `stopl`.
    pub fn stop(&mut self) {
        if self.inputs.is_some() {
            let _ = self.command(|c| c.mode = 2);
        }
        self.alive.store(false, Ordering::Relaxed);
        if let Some(h) = self.heartbeat.take() {
            let _ = h.join();
        }
    }
}

impl Drop for Ur3eEnv {
    fn drop(&mut self) {
        self.stop();
    }
}

impl Ur3eEnv {
    /// The robot's state and a camera frame (ground truth only from a simulated camera).
    pub fn observe(&mut self, truth: bool) -> Result<Observation> {
        let s = self.state()?;
        if let Some(f) = s.fault() {
            return Err(Error::Runtime(format!("robot at {}: {f}", self.opts.host)));
        }
        if !self.opts.dry_run && s.program_state == 2 {
            return Err(Error::Runtime(format!("robot at {}: the control program stopped the arm (watchdog or stop)", self.opts.host)));
        }
        let (frame, truth) = self.source.grab(truth, self.needs.depth)?;
        let k = &self.camera.intrinsics;
        if (frame.width, frame.height) != (k.width, k.height) {
            return Err(Error::Runtime(format!("camera {}: a {}x{} frame, but the calibration is for {}x{}", self.source.name(), frame.width, frame.height, k.width, k.height)));
        }
        let reported = match &mut self.gripper {
            Some(g) => Some(g.get("POS")? as f64 / 255.0),
            None => None,
        };
        let closure = reported.unwrap_or(0.0);
        let q = s.controller.q.to_vec();
        let ee_points = self.robot.ee_keypoints(&q, self.robot.finger_travel(closure));
        Ok(Observation { frame, camera: self.camera, q, tcp: iso_from_rtde(&s.controller.tcp), gripper: self.grip_request as f64 / 255.0, gripper_position: reported.unwrap_or(self.grip_request as f64 / 255.0), ee_points, t: self.step as f64 * self.limits.dt, truth })
    }

    /// Checks `action` against the safety limits and sends it; waits until the controller
    /// took it (or, in a dry run, only logs it).
    pub fn send(&mut self, action: &Action) -> Result<()> {
        let s = self.state()?;
        let checked = match check(&self.limits, &iso_from_rtde(&s.controller.tcp), action) {
            Ok(c) => c,
            Err(refusal) => {
                // Nothing is sent: the program keeps holding the last target.
                return Err(Error::Runtime(format!("step {}: {refusal}; the robot holds", self.step + 1)));
            }
        };
        let target = rtde_pose(&checked.target);
        let pos = position_request(checked.gripper);
        self.step += 1;
        self.log.push(CommandLog { step: self.step, target, gripper: pos, speed_scaled: checked.scaled, clipped: checked.clipped, sent: !self.opts.dry_run });
        if !self.opts.dry_run {
            if let Some(g) = &mut self.gripper
                && pos != self.grip_request
            {
                g.command(checked.gripper)?;
            }
            self.grip_request = pos;
            let (step, target) = (self.step, target);
            self.command(|c| {
                c.target = target;
                c.mode = 1;
                c.step = step;
            })?;
            let step = self.step;
            self.wait_state(|s| s.applied_step == step || s.program_state == 2, self.opts.step_timeout)
                .map_err(|_| Error::Runtime(format!("robot at {}: step {step} was not taken within {:.1} s", self.opts.host, self.opts.step_timeout.as_secs_f64())))?;
        }
        if self.opts.pace {
            let period = Duration::from_secs_f64(self.limits.dt);
            if let Some(rest) = (self.last_step + period).checked_duration_since(Instant::now()) {
                std::thread::sleep(rest);
            }
        }
        self.last_step = Instant::now();
        Ok(())
    }
}

/// The real robot in Gymnasium's shape: `reset` starts from wherever the arm stands (seed and
/// instance are the scene's business, not the robot's) and nothing terminates an episode but
/// its step limit, a refusal or a fault.
impl Env for Ur3eEnv {
    fn reset(&mut self, _seed: u64, options: &ResetOptions) -> Result<Step> {
        self.needs = options.needs;
        let observation = self.observe(options.needs.truth_first)?;
        Ok(Step { observation, terminated: false, truncated: false, info: Info { step: self.step as usize, ..Info::default() } })
    }

    fn step(&mut self, action: &Action) -> Result<Step> {
        let t = Instant::now();
        self.send(action)?;
        let wire_ms = t.elapsed().as_secs_f64() * 1e3;
        let observation = self.observe(self.needs.truth_tracking)?;
        Ok(Step { observation, terminated: false, truncated: false, info: Info { step: self.step as usize, physics_ms: wire_ms, ..Info::default() } })
    }

    fn episode(&self) -> EpisodeId {
        EpisodeId { task: String::new(), split: None, instance: format!("UR3e at {}", self.opts.host), novelty: None, seed: 0 }
    }
}
