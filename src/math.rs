//! Small pose helpers shared by kinematics, the simulator and (later) the real robot.
//!
//! Kinematics run in f64 (nalgebra); rapier runs in f32 with glam types. Conversions live here
//! so neither side leaks into the other.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::Pose as RPose;

pub type Iso = Isometry3<f64>;

/// URDF convention: `rpy` = fixed-axis roll (x), pitch (y), yaw (z): R = Rz(y) Ry(p) Rx(r).
pub fn iso_from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Iso {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// Pose error `target ⊖ current` as (translation, axis-angle), both in the base frame.
pub fn pose_error(current: &Iso, target: &Iso) -> (Vector3<f64>, Vector3<f64>) {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    (dp, dr)
}

/// Applies a base-frame delta (translation in m, axis-angle in rad) to a pose:
/// p' = p + dp, R' = exp(dr) R. This is the meaning of `Action::ee_delta`.
pub fn apply_delta(pose: &Iso, dp: Vector3<f64>, dr: Vector3<f64>) -> Iso {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + dp),
        UnitQuaternion::from_scaled_axis(dr) * pose.rotation,
    )
}

pub fn to_rapier(iso: &Iso) -> RPose {
    let f: Isometry3<f32> = iso.cast::<f32>();
    RPose::from(f)
}

pub fn from_rapier(pose: &RPose) -> Iso {
    let f: Isometry3<f32> = (*pose).into();
    f.cast::<f64>()
}

/// `v` scaled down to norm `max` if longer (the speed limits of one control period).
/// A turn wrapped to ±π/2, for an axis with no front (a parallel jaw's closing axis, a blade's
/// plane): a turn past a quarter is the smaller one the other way.
pub fn wrap_half_turn(angle: f64) -> f64 {
    if angle > std::f64::consts::FRAC_PI_2 {
        angle - std::f64::consts::PI
    } else if angle < -std::f64::consts::FRAC_PI_2 {
        angle + std::f64::consts::PI
    } else {
        angle
    }
}

pub fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max { v * (max / n) } else { v }
}
