//! Cartesian motion through the same action interface a policy uses: the building block of
//! scripted experts and of physics tests.

use nalgebra::Vector3;

use crate::types::Action;
use crate::error::Result;
use crate::math::{Iso, pose_error};
use crate::sim::world::World;

/// Moves the TCP toward `target` with gripper command `gripper`, one control step at a time,
/// until within `tol` metres (and 0.02 rad) or `max_steps` control steps have passed.
/// Returns whether the target was reached.
pub fn move_tcp(world: &mut World, target: &Iso, gripper: f64, tol: f64, max_steps: usize) -> Result<bool> {
    for _ in 0..max_steps {
        let (dp, dr) = pose_error(&world.tcp_pose(), target);
        if dp.norm() <= tol && dr.norm() <= 0.02 {
            return Ok(true);
        }
        world.control_step(&delta_action(dp, dr, gripper))?;
    }
    let (dp, dr) = pose_error(&world.tcp_pose(), target);
    Ok(dp.norm() <= tol && dr.norm() <= 0.02)
}

/// Holds the current TCP pose for `seconds` with the given gripper command.
pub fn hold(world: &mut World, gripper: f64, seconds: f64) -> Result<()> {
    let rate = world.robot().config.control.rate_hz;
    let target = world.tcp_pose();
    for _ in 0..(seconds * rate).round() as usize {
        let (dp, dr) = pose_error(&world.tcp_pose(), &target);
        world.control_step(&delta_action(dp, dr, gripper))?;
    }
    Ok(())
}

/// The action that asks for the whole remaining error; `World` limits it to the TCP speed.
pub fn delta_action(dp: Vector3<f64>, dr: Vector3<f64>, gripper: f64) -> Action {
    Action {
        ee_delta: [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z].map(|v| v as f32),
        gripper: gripper as f32,
    }
}
