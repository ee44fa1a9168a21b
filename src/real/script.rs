//! The controller program: a URScript loop sent on the secondary interface (port 30002) that
//! each cycle reads the target TCP pose and a watchdog counter from RTDE input registers and
//! servos to the pose; it stops (`stopl`) when the counter stalls longer than the watchdog
//! time or the stop mode is set. The emulator runs the same register protocol on its
//! emulated arm (it emulates this program, not URScript in general).
//!
//! Registers: `input_double_register_0..5` target pose (x, y, z, rx, ry, rz; base frame, m and
//! axis-angle), `input_int_register_0` watchdog counter (the agent increments it with every
//! command, and a heartbeat thread while the agent is alive), `input_int_register_1` mode (0
//! hold, 1 servo, 2 stop), `input_int_register_2` the agent's step number, echoed on
//! `output_int_register_1` once the controller has taken the step's target (the agent waits
//! for the echo: the emulated scene advances one control period per step, in lockstep), and
//! `output_int_register_0` program state (1 running, 2 stopped).

use std::io::Read;
use std::net::{SocketAddr, TcpListener};
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::real::emulator::{Emulator, Handle, lock};
use crate::real::rtde::Value;

pub const SECONDARY_PORT: u16 = 30002;
pub const TARGET_REGISTERS: [&str; 6] = ["input_double_register_0", "input_double_register_1", "input_double_register_2", "input_double_register_3", "input_double_register_4", "input_double_register_5"];
pub const COUNTER_REGISTER: &str = "input_int_register_0";
pub const MODE_REGISTER: &str = "input_int_register_1";
pub const STEP_REGISTER: &str = "input_int_register_2";
pub const APPLIED_REGISTER: &str = "output_int_register_1";
pub const STATE_REGISTER: &str = "output_int_register_0";
const PROGRAM_NAME: &str = "afford2act_servo";

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoParams {
    /// Servo period (s): 0.002 on an e-Series.
    pub dt: f64,
    pub lookahead: f64,
    pub gain: f64,
    /// The counter may stall this long before the program stops the arm (s).
    pub watchdog: f64,
    /// Deceleration of the stop (m/s²).
    pub stop_decel: f64,
}

impl Default for ServoParams {
    fn default() -> Self {
        ServoParams { dt: 0.002, lookahead: 0.1, gain: 300.0, watchdog: 0.05, stop_decel: 2.0 }
    }
}

/// The URScript program text.
pub fn program(p: &ServoParams) -> String {
    format!(
        "def {PROGRAM_NAME}():
  write_output_integer_register(0, 1)
  last = read_input_integer_register(0)
  stale = 0.0
  while True:
    counter = read_input_integer_register(0)
    mode = read_input_integer_register(1)
    write_output_integer_register(1, read_input_integer_register(2))
    if counter != last:
      last = counter
      stale = 0.0
    else:
      stale = stale + {dt}
    end
    if mode == 2 or stale > {wd}:
      stopl({decel})
      write_output_integer_register(0, 2)
      break
    end
    if mode == 1:
      target = p[read_input_float_register(0), read_input_float_register(1), read_input_float_register(2), read_input_float_register(3), read_input_float_register(4), read_input_float_register(5)]
      # servoL: joint servo to the pose's inverse kinematics near the current joints
      servoj(get_inverse_kin(target, qnear=get_actual_joint_positions()), 0, 0, {dt}, {la}, {gain})
    else:
      sync()
    end
  end
end
{PROGRAM_NAME}()
",
        dt = p.dt,
        wd = p.watchdog,
        decel = p.stop_decel,
        la = p.lookahead,
        gain = p.gain
    )
}

pub(crate) fn register_f64(emu: &Handle, name: &str) -> f64 {
    match emu.input(name) {
        Some(Value::Double(v)) => v,
        _ => 0.0,
    }
}

pub(crate) fn register_i32(emu: &Handle, name: &str) -> i32 {
    match emu.input(name) {
        Some(Value::Int32(v)) => v,
        _ => 0,
    }
}

/// What the uploaded program does on the emulated arm.
#[derive(Clone)]
pub enum ProgramEmulation {
    /// The TCP moves toward the target registers in real time (at most `max_speed` m/s), the
    /// joints following by IK when a robot model is given; watchdog and stop as the URScript.
    Kinematic { params: ServoParams, max_speed: f64, robot: Option<std::sync::Arc<crate::sim::Robot>> },
    /// A simulated scene (`real::sim_robot`) takes each step's target in lockstep.
    Scene,
}

/// What the emulated program did, for tests and the emulator's log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ProgramLog {
    pub started: bool,
    /// Seconds from the last counter change to the stop, if the watchdog stopped the arm.
    pub watchdog_stop_after: Option<f64>,
    pub stopped_by_mode: bool,
    pub cycles: u64,
}

impl Emulator {
    /// Listens for the control program on `bind` (the secondary interface). A connection that
    /// sends our program starts its emulation on the emulated arm: each cycle the TCP moves
    /// toward the target registers (at most `max_speed` m/s), and the watchdog and stop mode
    /// stop it as the URScript would. Anything else is logged as an error and ignored.
    pub fn serve_program(&self, bind: &str, params: ServoParams, max_speed: f64, robot: Option<std::sync::Arc<crate::sim::Robot>>) -> Result<SocketAddr> {
        self.serve_program_as(bind, ProgramEmulation::Kinematic { params, max_speed, robot })
    }

    /// As `serve_program`, with the program's effect chosen by `emulation`.
    pub fn serve_program_as(&self, bind: &str, emulation: ProgramEmulation) -> Result<SocketAddr> {
        let listener = TcpListener::bind(bind).map_err(|e| Error::Runtime(format!("secondary interface: cannot listen on {bind}: {e}")))?;
        let addr = listener.local_addr().map_err(|e| Error::Runtime(e.to_string()))?;
        listener.set_nonblocking(true).map_err(|e| Error::Runtime(e.to_string()))?;
        let emu = self.handle();
        std::thread::spawn(move || {
            while !emu.stopped() {
                match listener.accept() {
                    Ok((mut sock, _)) => {
                        let _ = sock.set_read_timeout(Some(Duration::from_millis(200)));
                        let mut text = Vec::new();
                        let mut buf = [0u8; 4096];
                        while let Ok(n) = sock.read(&mut buf) {
                            if n == 0 || text.len() > 1 << 20 {
                                break;
                            }
                            text.extend_from_slice(&buf[..n]);
                            if text.ends_with(format!("{PROGRAM_NAME}()\n").as_bytes()) {
                                break;
                            }
                        }
                        let text = String::from_utf8_lossy(&text);
                        if text.contains(&format!("def {PROGRAM_NAME}():")) {
                            let e = emu.clone();
                            match emulation.clone() {
                                ProgramEmulation::Kinematic { params, max_speed, robot } => {
                                    std::thread::spawn(move || run_program(&e, params, max_speed, robot.as_deref()));
                                }
                                // The scene's controller thread follows the registers itself.
                                ProgramEmulation::Scene => {
                                    e.set_output(STATE_REGISTER, Value::Int32(1));
                                    e.record_program(ProgramLog { started: true, ..Default::default() });
                                }
                            }
                        } else {
                            lock(&emu.shared().errors).push(format!("secondary interface: not the {PROGRAM_NAME} program ({} bytes)", text.len()));
                        }
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        });
        Ok(addr)
    }
}

/// The emulated program: the register protocol on the emulated TCP.
fn run_program(emu: &Handle, p: ServoParams, max_speed: f64, robot: Option<&crate::sim::Robot>) {
    emu.set_output(STATE_REGISTER, Value::Int32(1));
    let mut log = ProgramLog { started: true, ..Default::default() };
    let mut last = register_i32(emu, COUNTER_REGISTER);
    let mut last_change = Instant::now();
    let t0 = Instant::now();
    let period = Duration::from_secs_f64(p.dt);
    while !emu.stopped() {
        log.cycles += 1;
        let deadline = t0 + period * log.cycles as u32;
        if let Some(d) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        let counter = register_i32(emu, COUNTER_REGISTER);
        if counter != last {
            last = counter;
            last_change = Instant::now();
        }
        let mode = register_i32(emu, MODE_REGISTER);
        emu.set_output(APPLIED_REGISTER, Value::Int32(register_i32(emu, STEP_REGISTER)));
        let stale = last_change.elapsed().as_secs_f64();
        if mode == 2 || stale > p.watchdog {
            emu.set_state(|s| {
                s.tcp_speed = [0.0; 6];
                s.qd = [0.0; 6];
            });
            emu.set_output(STATE_REGISTER, Value::Int32(2));
            if mode == 2 {
                log.stopped_by_mode = true;
            } else {
                log.watchdog_stop_after = Some(stale);
            }
            break;
        }
        if mode == 1 {
            let target: [f64; 6] = std::array::from_fn(|k| register_f64(emu, TARGET_REGISTERS[k]));
            emu.set_state(|s| {
                let d: [f64; 3] = std::array::from_fn(|k| target[k] - s.tcp[k]);
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let step = (max_speed * p.dt).min(n);
                let f = if n > 0.0 { step / n } else { 0.0 };
                for k in 0..3 {
                    s.tcp[k] += d[k] * f;
                    s.tcp_speed[k] = d[k] * f / p.dt;
                }
                s.tcp[3..].copy_from_slice(&target[3..]);
                // With a robot model behind it, the joints follow the TCP by inverse kinematics.
                if let Some(r) = robot {
                    let goal = crate::real::iso_from_rtde(&s.tcp);
                    if let Ok(sol) = r.chain.ik(&goal, &s.q, &crate::sim::IkParams::default()) {
                        for k in 0..6.min(sol.q.len()) {
                            s.qd[k] = (sol.q[k] - s.q[k]) / p.dt;
                            s.q[k] = sol.q[k];
                        }
                        s.target_q = s.q;
                    }
                }
            });
        }
    }
    emu.record_program(log);
}

/// Whether the emulated program has stopped the arm.
pub fn is_stopped(emu: &Emulator) -> bool {
    emu.handle().output(STATE_REGISTER) == Some(Value::Int32(2))
}
