//! The interface shared by the simulator and the real robot (Gymnasium-like; the full `Env`
//! trait with observations arrives with the camera and tasks).

use crate::error::{Error, Result};

/// What a policy outputs each control step.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Action {
    /// TCP delta in the base frame: translation (m) then axis-angle rotation (rad).
    pub ee_delta: [f32; 6],
    /// Gripper command in [0, 1]: 0 open, 1 closed.
    pub gripper: f32,
}

impl Action {
    /// Refuses NaN/inf before anything moves; names the offending component.
    pub fn validate(&self) -> Result<()> {
        const NAMES: [&str; 6] = ["dx", "dy", "dz", "rx", "ry", "rz"];
        for (i, v) in self.ee_delta.iter().enumerate() {
            if !v.is_finite() {
                return Err(Error::Runtime(format!("action.ee_delta[{i}] ({}) is {v}", NAMES[i])));
            }
        }
        if !self.gripper.is_finite() {
            return Err(Error::Runtime(format!("action.gripper is {}", self.gripper)));
        }
        Ok(())
    }
}
