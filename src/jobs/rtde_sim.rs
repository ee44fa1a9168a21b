//! `afford2act rtde-sim`: a stand-in UR3e on loopback for `deploy` and for other RTDE clients:
//! either a task's simulated scene behind the emulated controller (lockstep: one control
//! period per agent step) or the kinematic arm alone, following servo targets in real time.

use std::path::PathBuf;
use std::sync::Arc;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::real::emulator::Emulator;
use crate::real::gripper::GripperEmulator;
use crate::real::script::ServoParams;
use crate::real::{rtde_pose, sim_robot};
use crate::sim::Robot;

pub struct RtdeSimOptions {
    /// The arm for the kinematic emulator (a task's scene names its own).
    pub robot: PathBuf,
    pub host: String,
    pub rtde_port: u16,
    pub secondary_port: u16,
    pub gripper_port: u16,
    /// The task whose scene stands behind the emulator (None: the kinematic arm).
    pub task: Option<PathBuf>,
    pub split: Split,
    pub instance: usize,
    pub seed: u64,
    /// Stop after this long (None: serve until killed).
    pub seconds: Option<f64>,
}

/// Starts the emulated robot, announces its ports on stdout (a line a caller can wait for),
/// serves for `seconds`, then reports the emulator's protocol errors on stderr.
pub fn serve(o: &RtdeSimOptions) -> Result<()> {
    // The servers live as long as these handles.
    let (mut sim, mut emulator, mut gripper): (Option<sim_robot::SimRobot>, Option<Emulator>, Option<GripperEmulator>) = (None, None, None);
    if let Some(task) = &o.task {
        let t = crate::task::load(task)?;
        let scene = SceneConfig::load(&t.config().scene_path())?;
        let robot = Arc::new(Robot::load(&scene.robot_path())?);
        let n = t.config().objects.get(o.split).len();
        let cfg = sim_robot::SimRobotConfig { task: t, scene, robot, split: o.split, index: o.instance % n.max(1), seed: o.seed, host: o.host.clone(), rtde_port: o.rtde_port, secondary_port: o.secondary_port, gripper_port: o.gripper_port };
        let s = sim_robot::SimRobot::start(cfg)?;
        println!("rtde-sim: {} scene; RTDE on {}, control program on {}, gripper on {}", task.display(), s.rtde, s.secondary, s.gripper);
        sim = Some(s);
    } else {
        let robot = Arc::new(Robot::load(&o.robot)?);
        let emu = Emulator::start(&format!("{}:{}", o.host, o.rtde_port))?;
        let home: [f64; 6] = robot.home().try_into().map_err(|_| Error::invalid(&o.robot, "joints", "rtde-sim needs a 6-joint arm"))?;
        let tcp = rtde_pose(&robot.tcp(&home));
        emu.set_state(|s| {
            s.q = home;
            s.target_q = home;
            s.tcp = tcp;
        });
        let max_speed = robot.config.limits.max_tcp_speed;
        let sec = emu.serve_program(&format!("{}:{}", o.host, o.secondary_port), ServoParams::default(), max_speed, Some(robot))?;
        let g = GripperEmulator::start(&format!("{}:{}", o.host, o.gripper_port))?;
        println!("rtde-sim: RTDE on {}, control program on {sec}, gripper on {}", emu.addr(), g.addr());
        gripper = Some(g);
        emulator = Some(emu);
    }
    use std::io::Write as _;
    std::io::stdout().flush().map_err(|e| Error::Runtime(format!("stdout: {e}")))?;
    let start = std::time::Instant::now();
    while o.seconds.is_none_or(|s| start.elapsed().as_secs_f64() < s) {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let errors = emulator.as_ref().or(sim.as_ref().map(|s| s.emulator())).map(Emulator::errors);
    for e in errors.unwrap_or_default() {
        eprintln!("rtde-sim: {e}");
    }
    drop((sim, gripper));
    Ok(())
}
