//! `robot`: load and validate a robot file (and its URDFs) or a bare URDF and print the model;
//! `calibration`: write a scene camera's calibration file.

use std::path::Path;

use crate::error::Result;
use crate::sim::{Robot, RobotModel};

pub fn run(robot: &Path) -> Result<()> {
    if robot.extension().is_some_and(|e| e == "urdf") {
        let m = RobotModel::load(robot)?;
        println!("URDF {} ({}): {} links, {} joints, root '{}'", m.name, robot.display(), m.links.len(), m.joints.len(), m.links[m.root].name);
        for j in &m.joints {
            println!("  {:<22} {:?} {} -> {}", j.name, j.kind, m.links[j.parent].name, m.links[j.child].name);
        }
        return Ok(());
    }
    let r = Robot::load(robot)?;
    println!("robot {} ({} dof) from {}", r.config.name, r.dof(), r.arm.path.display());
    for k in 0..r.dof() {
        println!(
            "  {:<20} [{:>8.4}, {:>8.4}] rad  v<={:.3} rad/s  effort {:.0} N m",
            r.chain.joint_names[k], r.chain.lower[k], r.chain.upper[k], r.chain.velocity[k], r.chain.effort[k]
        );
    }
    let tcp = r.tcp(r.home());
    let t = tcp.translation.vector;
    println!("home TCP: ({:.4}, {:.4}, {:.4}) m, axis-angle {:?}", t.x, t.y, t.z, tcp.rotation.scaled_axis().as_slice());
    println!("gripper {} on {}: stroke {:.3} m, max force {} N", r.gripper.name, r.config.gripper.mount_link, 2.0 * r.finger_travel(1.0), r.config.gripper.max_force);
    Ok(())
}

/// `calibration`: the scene camera as a calibration file (the format `deploy --calibration`
/// reads; a template for a real camera's).
pub fn calibration(scene: &Path, out: &Path) -> Result<()> {
    let scene = crate::config::SceneConfig::load(scene)?;
    crate::real::camera::Calibration::from_camera(&scene.camera.camera()).save(out)?;
    println!("written to {}", out.display());
    Ok(())
}
