//! The real UR3e over RTDE: the wire format (`rtde`), the controller's variable tables
//! (`vars`), a client (`client`), an emulated controller (`emulator`) that speaks the protocol
//! on loopback, the control program and its watchdog (`script`), the safety checks every
//! command passes (`safety`), the gripper socket (`gripper`), camera frame sources (`camera`,
//! `v4l2`), a depth sensor's registration to the colour image (`depth`), the UR3e as an `Env`
//! (`ur3e`) and the emulated robot with the simulated scene behind it (`sim_robot`). The
//! `deploy` and `rtde-sim` verbs are in `jobs/`.

pub mod camera;
pub mod client;
pub mod depth;
pub mod emulator;
pub mod gripper;
pub mod rtde;
pub mod safety;
pub mod script;
pub mod sim_robot;
pub mod ur3e;
#[cfg(target_os = "linux")]
pub mod v4l2;
pub mod vars;

use nalgebra::{Translation3, UnitQuaternion, Vector3};

use crate::math::Iso;

/// A pose as RTDE reports it: position (m) and rotation vector (axis × angle, rad).
pub fn rtde_pose(p: &Iso) -> [f64; 6] {
    let t = p.translation.vector;
    let r = p.rotation.scaled_axis();
    [t.x, t.y, t.z, r.x, r.y, r.z]
}

pub fn iso_from_rtde(p: &[f64; 6]) -> Iso {
    Iso::from_parts(Translation3::new(p[0], p[1], p[2]), UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5])))
}
