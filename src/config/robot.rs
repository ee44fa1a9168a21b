//! `robots/<name>.toml`: which URDF, the arm chain, home pose, limits, tool and gripper.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Check, load_toml, resolve};
use crate::error::{Error, Result};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub name: String,
    /// Arm URDF, relative to this file.
    pub urdf: PathBuf,
    pub base_link: String,
    pub tool_link: String,
    /// Expected arm joints in chain order; loading fails if the URDF chain differs, which keeps
    /// simulated joint vectors in the same order as the controller's (RTDE `actual_q`).
    pub joints: Vec<String>,
    pub home: Vec<f64>,
    pub control: ControlConfig,
    pub limits: LimitsConfig,
    pub tool: ToolConfig,
    pub gripper: GripperConfig,
    /// The end-effector keypoints of the keypoint pipeline (exactly 4, as in the paper).
    pub ee_keypoints: Vec<EeKeypoint>,
    #[serde(skip)]
    pub source: PathBuf,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// Policy/control rate (Hz); the paper's robot runs at 10 Hz.
    pub rate_hz: f64,
    /// Physics rate (Hz); at least 240.
    pub physics_hz: f64,
    /// Position-tracking gain of the joint servo (1/s).
    pub servo_gain: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// Fraction of the URDF joint velocity limits the servo may use.
    pub joint_speed_scale: f64,
    /// Joint acceleration limits (rad/s^2), one per arm joint.
    pub joint_acceleration: Vec<f64>,
    /// Largest TCP translation speed an action may ask for (m/s).
    pub max_tcp_speed: f64,
    /// Largest TCP rotation speed an action may ask for (rad/s).
    pub max_tcp_rot_speed: f64,
    /// TCP targets are clipped into this box (base frame, m); on the real robot a target
    /// outside it is refused.
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    /// Largest angle (rad) between the tool's z axis and straight down that the real robot
    /// may be commanded to (pouring tilts the tool; nothing should point it at the ceiling).
    #[serde(default = "default_tilt")]
    pub max_tool_tilt: f64,
}

fn default_tilt() -> f64 {
    2.0
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolConfig {
    /// TCP in the tool link frame (between the gripper pads).
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    pub urdf: PathBuf,
    /// Arm link the gripper base is bolted to, and the mount transform.
    pub mount_link: String,
    pub mount_xyz: [f64; 3],
    pub mount_rpy: [f64; 3],
    /// The actuated finger joint; its mimic partners follow it.
    pub finger_joint: String,
    /// Finger speed limit (m/s per finger) and grip force limit (N per finger).
    pub max_speed: f64,
    pub max_force: f64,
    /// Friction coefficient of the pad colliders (rubber on plastic ~ 1).
    pub pad_friction: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EeKeypoint {
    pub name: String,
    /// Link of the arm or gripper URDF the point is fixed to.
    pub link: String,
    pub xyz: [f64; 3],
}

impl RobotConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let mut cfg: RobotConfig = load_toml(path)?;
        cfg.source = path.to_path_buf();
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn urdf_path(&self) -> PathBuf {
        resolve(&self.source, &self.urdf)
    }

    pub fn gripper_urdf_path(&self) -> PathBuf {
        resolve(&self.source, &self.gripper.urdf)
    }

    fn validate(&self) -> Result<()> {
        let p = &self.source;
        let c = Check { path: p };
        let n = self.joints.len();
        if n == 0 {
            return Err(Error::invalid(p, "joints", "must list the arm joints"));
        }
        if self.home.len() != n {
            return Err(Error::invalid(p, "home", format!("needs {n} values (one per joint), got {}", self.home.len())));
        }
        c.finite("home", &self.home)?;
        c.positive("control.rate_hz", self.control.rate_hz)?;
        c.positive("control.servo_gain", self.control.servo_gain)?;
        if !(self.control.physics_hz >= 240.0 && self.control.physics_hz.is_finite()) {
            return Err(Error::invalid(p, "control.physics_hz", format!("must be >= 240, got {}", self.control.physics_hz)));
        }
        if self.control.physics_hz < self.control.rate_hz {
            return Err(Error::invalid(p, "control.physics_hz", "must be >= control.rate_hz"));
        }
        let l = &self.limits;
        c.range("limits.joint_speed_scale", l.joint_speed_scale, 1e-3, 1.0)?;
        if l.joint_acceleration.len() != n {
            return Err(Error::invalid(p, "limits.joint_acceleration", format!("needs {n} values, got {}", l.joint_acceleration.len())));
        }
        for (i, a) in l.joint_acceleration.iter().enumerate() {
            c.positive(&format!("limits.joint_acceleration[{i}]"), *a)?;
        }
        c.positive("limits.max_tcp_speed", l.max_tcp_speed)?;
        c.positive("limits.max_tcp_rot_speed", l.max_tcp_rot_speed)?;
        c.finite("limits.workspace_min", &l.workspace_min)?;
        c.finite("limits.workspace_max", &l.workspace_max)?;
        c.range("limits.max_tool_tilt", l.max_tool_tilt, 0.0, std::f64::consts::PI)?;
        if (0..3).any(|i| l.workspace_min[i] >= l.workspace_max[i]) {
            return Err(Error::invalid(p, "limits.workspace_min", "must be below limits.workspace_max on every axis"));
        }
        c.finite("tool.xyz", &self.tool.xyz)?;
        c.finite("tool.rpy", &self.tool.rpy)?;
        let g = &self.gripper;
        c.finite("gripper.mount_xyz", &g.mount_xyz)?;
        c.finite("gripper.mount_rpy", &g.mount_rpy)?;
        c.positive("gripper.max_speed", g.max_speed)?;
        c.positive("gripper.max_force", g.max_force)?;
        c.range("gripper.pad_friction", g.pad_friction, 0.0, 10.0)?;
        if self.ee_keypoints.len() != 4 {
            return Err(Error::invalid(p, "ee_keypoints", format!("needs exactly 4 points, got {}", self.ee_keypoints.len())));
        }
        for (i, k) in self.ee_keypoints.iter().enumerate() {
            c.finite(&format!("ee_keypoints[{i}].xyz"), &k.xyz)?;
        }
        Ok(())
    }
}
