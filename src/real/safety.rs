//! Nothing reaches the real robot unchecked: each action becomes a target pose only if it is
//! finite, inside the workspace box and within the tool-tilt limit; its speed is limited to
//! the TCP translation and rotation limits, and a target just outside the box is clipped onto
//! it, as the simulator clips (so a policy that leans on the table behaves the same on both),
//! but one that would need more than `CLIP_TOLERANCE` of clipping is refused. A refusal stops
//! the episode and the robot holds; a scaled or clipped step is reported but not an error.

use nalgebra::Vector3;

use crate::config::RobotConfig;
use crate::types::Action;
use crate::math::{Iso, apply_delta, clamp_norm};

#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    /// m/s and rad/s.
    pub max_tcp_speed: f64,
    pub max_tcp_rot_speed: f64,
    /// rad between the tool z axis and straight down.
    pub max_tool_tilt: f64,
    /// Control period (s).
    pub dt: f64,
}

impl Limits {
    pub fn from_robot(cfg: &RobotConfig) -> Self {
        let l = &cfg.limits;
        Limits {
            workspace_min: l.workspace_min,
            workspace_max: l.workspace_max,
            max_tcp_speed: l.max_tcp_speed,
            max_tcp_rot_speed: l.max_tcp_rot_speed,
            max_tool_tilt: l.max_tool_tilt,
            dt: 1.0 / cfg.control.rate_hz,
        }
    }
}

/// The most a target may lie outside the workspace box and be clipped onto it (m).
pub const CLIP_TOLERANCE: f64 = 0.01;

/// Why an action was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    NotFinite(String),
    OutsideWorkspace { axis: char, value: f64, min: f64, max: f64 },
    Tilt { angle: f64, max: f64 },
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::NotFinite(m) => write!(f, "refused a non-finite action: {m}"),
            Refusal::OutsideWorkspace { axis, value, min, max } => write!(f, "refused a target with {axis} = {value:.3} m outside the workspace [{min:.3}, {max:.3}]"),
            Refusal::Tilt { angle, max } => write!(f, "refused a target tilting the tool {:.0}° from vertical (limit {:.0}°)", angle.to_degrees(), max.to_degrees()),
        }
    }
}

/// A checked command: the target pose and whether its speed was scaled down.
#[derive(Debug, Clone, PartialEq)]
pub struct Checked {
    pub target: Iso,
    pub gripper: f64,
    pub scaled: bool,
    /// The target was clipped onto the workspace box.
    pub clipped: bool,
}

/// `current ⊕ action` if it is safe, speed-limited; a refusal otherwise.
pub fn check(limits: &Limits, current: &Iso, action: &Action) -> Result<Checked, Refusal> {
    action.validate().map_err(|e| Refusal::NotFinite(e.to_string()))?;
    let d = action.ee_delta.map(|v| v as f64);
    // Translation and rotation are limited each on its own, exactly as the simulator limits
    // them, so a policy sees the same motion on the emulated and the simulated arm.
    let (p, r) = (Vector3::new(d[0], d[1], d[2]), Vector3::new(d[3], d[4], d[5]));
    let dp = clamp_norm(p, limits.max_tcp_speed * limits.dt);
    let dr = clamp_norm(r, limits.max_tcp_rot_speed * limits.dt);
    let scaled = dp != p || dr != r;
    let mut target = apply_delta(current, dp, dr);
    let mut clipped = false;
    for (k, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
        let (lo, hi, v) = (limits.workspace_min[k], limits.workspace_max[k], target.translation.vector[k]);
        if !(lo - CLIP_TOLERANCE..=hi + CLIP_TOLERANCE).contains(&v) {
            return Err(Refusal::OutsideWorkspace { axis, value: v, min: lo, max: hi });
        }
        clipped |= v < lo || v > hi;
        target.translation.vector[k] = v.clamp(lo, hi);
    }
    let z = target.rotation * Vector3::z();
    let angle = z.dot(&-Vector3::z()).clamp(-1.0, 1.0).acos();
    if angle > limits.max_tool_tilt {
        return Err(Refusal::Tilt { angle, max: limits.max_tool_tilt });
    }
    Ok(Checked { target, gripper: (action.gripper as f64).clamp(0.0, 1.0), scaled, clipped })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn limits() -> Limits {
        Limits { workspace_min: [-0.5, -0.5, 0.01], workspace_max: [0.5, 0.5, 0.6], max_tcp_speed: 0.25, max_tcp_rot_speed: 1.0, max_tool_tilt: 1.0, dt: 0.1 }
    }

    /// Tool pointing down at (0, -0.3, 0.2).
    fn down() -> Iso {
        Iso::from_parts(Translation3::new(0.0, -0.3, 0.2), UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0))
    }

    fn act(d: [f32; 6]) -> Action {
        Action { ee_delta: d, gripper: 0.5 }
    }

    #[test]
    fn a_small_step_passes_unchanged() {
        let c = check(&limits(), &down(), &act([0.01, 0.0, -0.005, 0.0, 0.0, 0.02])).unwrap();
        assert!(!c.scaled);
        assert!((c.target.translation.vector - Vector3::new(0.01, -0.3, 0.195)).norm() < 1e-7);
    }

    #[test]
    fn fast_steps_are_scaled_to_the_speed_limits() {
        // 10 cm in 0.1 s = 1 m/s: scaled to 0.25 m/s = 2.5 cm.
        let c = check(&limits(), &down(), &act([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])).unwrap();
        assert!(c.scaled);
        assert!((c.target.translation.x - 0.025).abs() < 1e-6);
        // 0.5 rad in 0.1 s = 5 rad/s: scaled to 0.1 rad.
        let c = check(&limits(), &down(), &act([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])).unwrap();
        let angle = (c.target.rotation * down().rotation.inverse()).angle();
        assert!((angle - 0.1).abs() < 1e-6, "{angle}");
    }

    #[test]
    fn nan_out_of_box_and_steep_targets_are_refused() {
        let e = check(&limits(), &down(), &act([f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])).unwrap_err();
        assert!(matches!(e, Refusal::NotFinite(_)) && e.to_string().contains("ee_delta[0]"));
        let e = check(&limits(), &down(), &Action { ee_delta: [0.0; 6], gripper: f32::INFINITY }).unwrap_err();
        assert!(matches!(e, Refusal::NotFinite(_)));
        // 5 mm below the box: clipped onto it, as the simulator does.
        let low = Iso::from_parts(Translation3::new(0.0, -0.3, 0.015), down().rotation);
        let c = check(&limits(), &low, &act([0.0, 0.0, -0.01, 0.0, 0.0, 0.0])).unwrap();
        assert!(c.clipped && (c.target.translation.z - 0.01).abs() < 1e-12);
        // 2 cm below it (the arm is already outside): refused.
        let below = Iso::from_parts(Translation3::new(0.0, -0.3, 0.0), down().rotation);
        let e = check(&limits(), &below, &act([0.0, 0.0, -0.01, 0.0, 0.0, 0.0])).unwrap_err();
        assert!(matches!(e, Refusal::OutsideWorkspace { axis: 'z', .. }), "{e}");
        let tilted = Iso::from_parts(down().translation, UnitQuaternion::from_euler_angles(0.0, 0.95, 0.0) * down().rotation);
        let e = check(&limits(), &tilted, &act([0.0, 0.0, 0.0, 0.0, 0.1, 0.0])).unwrap_err();
        assert!(matches!(e, Refusal::Tilt { .. }), "{e}");
    }
}
