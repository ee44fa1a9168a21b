//! The robot as the simulator and the real-robot layer both see it: the arm URDF, the gripper
//! URDF bolted to it, the TCP chain used for IK, and the four end-effector keypoints.

use std::path::Path;

use nalgebra::Point3;

use crate::config::RobotConfig;
use crate::error::{Error, Result};
use crate::math::{Iso, iso_from_xyz_rpy};
use crate::sim::kinematics::Chain;
use crate::sim::urdf::{JointKind, RobotModel};

#[derive(Debug, Clone)]
pub struct Robot {
    pub config: RobotConfig,
    pub arm: RobotModel,
    pub gripper: RobotModel,
    /// Base link -> TCP (tool link followed by `config.tool`).
    pub chain: Chain,
    /// For each chain joint, its index in `arm.joints`.
    pub arm_joint_index: Vec<usize>,
    pub mount_link: usize,
    pub mount: Iso,
    pub finger_joint: usize,
    /// Where each EE keypoint is attached: (in gripper?, link index, point in link frame).
    ee_points: Vec<(bool, usize, Point3<f64>)>,
}

impl Robot {
    pub fn load(path: &Path) -> Result<Self> {
        let config = RobotConfig::load(path)?;
        let arm = RobotModel::load(&config.urdf_path())?;
        let gripper = RobotModel::load(&config.gripper_urdf_path())?;
        Self::assemble(config, arm, gripper)
    }

    pub fn assemble(config: RobotConfig, arm: RobotModel, gripper: RobotModel) -> Result<Self> {
        let src = config.source.clone();
        let mut chain = Chain::from_model(&arm, &config.base_link, &config.tool_link)?;
        if chain.joint_names != config.joints {
            return Err(Error::invalid(
                &src,
                "joints",
                format!(
                    "URDF {} chain {} -> {} has joints {:?}, the robot file expects {:?}",
                    arm.path.display(),
                    config.base_link,
                    config.tool_link,
                    chain.joint_names,
                    config.joints
                ),
            ));
        }
        chain.set_tool(iso_from_xyz_rpy(config.tool.xyz, config.tool.rpy));
        for (i, (&h, name)) in config.home.iter().zip(&chain.joint_names).enumerate() {
            if h < chain.lower[i] || h > chain.upper[i] {
                return Err(Error::invalid(&src, format!("home[{i}]"), format!("{h} is outside the limits of {name}")));
            }
        }
        let arm_joint_index = chain
            .joint_names
            .iter()
            .map(|n| arm.joint_index(n).expect("chain joints come from the model"))
            .collect();
        let mount_link = arm.link_index(&config.gripper.mount_link).ok_or_else(|| {
            Error::invalid(&src, "gripper.mount_link", format!("no link '{}' in {}", config.gripper.mount_link, arm.path.display()))
        })?;
        let finger_joint = gripper.joint_index(&config.gripper.finger_joint).ok_or_else(|| {
            Error::invalid(&src, "gripper.finger_joint", format!("no joint '{}' in {}", config.gripper.finger_joint, gripper.path.display()))
        })?;
        let fj = &gripper.joints[finger_joint];
        if fj.kind != JointKind::Prismatic || fj.mimic.is_some() {
            return Err(Error::invalid(&src, "gripper.finger_joint", format!("'{}' must be a prismatic joint that mimics nothing", fj.name)));
        }
        // Every other moving gripper joint must follow the finger joint, or nothing would drive it.
        if let Some(j) = gripper.joints.iter().enumerate().find_map(|(k, j)| {
            let follows = j.mimic.as_ref().is_some_and(|m| m.joint == finger_joint);
            (k != finger_joint && j.kind != JointKind::Fixed && !follows).then_some(j)
        }) {
            return Err(Error::invalid(&gripper.path, format!("joint '{}'.mimic", j.name), format!("must mimic the finger joint '{}'", fj.name)));
        }
        let mut ee_points = Vec::new();
        for (i, k) in config.ee_keypoints.iter().enumerate() {
            let p = Point3::from(k.xyz);
            if let Some(l) = gripper.link_index(&k.link) {
                ee_points.push((true, l, p));
            } else if let Some(l) = arm.link_index(&k.link) {
                ee_points.push((false, l, p));
            } else {
                return Err(Error::invalid(&src, format!("ee_keypoints[{i}].link"), format!("no link '{}' in the arm or gripper URDF", k.link)));
            }
        }
        let mount = iso_from_xyz_rpy(config.gripper.mount_xyz, config.gripper.mount_rpy);
        Ok(Robot { config, arm, gripper, chain, arm_joint_index, mount_link, mount, finger_joint, ee_points })
    }

    pub fn dof(&self) -> usize {
        self.chain.dof()
    }

    pub fn home(&self) -> &[f64] {
        &self.config.home
    }

    pub fn tcp(&self, q: &[f64]) -> Iso {
        self.chain.fk(q)
    }

    /// Travel of each finger at gripper command `g` (0 open, 1 closed).
    pub fn finger_travel(&self, g: f64) -> f64 {
        let j = &self.gripper.joints[self.finger_joint];
        j.lower + g.clamp(0.0, 1.0) * (j.upper - j.lower)
    }

    /// The gripper command whose travel is `travel` (the inverse of `finger_travel`).
    pub fn closure_of_travel(&self, travel: f64) -> f64 {
        let j = &self.gripper.joints[self.finger_joint];
        ((travel - j.lower) / (j.upper - j.lower)).clamp(0.0, 1.0)
    }

    /// Full-model joint vector of the arm from chain joint values.
    pub fn arm_q_full(&self, q: &[f64]) -> Vec<f64> {
        let mut full = vec![0.0; self.arm.joints.len()];
        for (k, &j) in self.arm_joint_index.iter().enumerate() {
            full[j] = q[k];
        }
        full
    }

    /// Poses of every arm link and every gripper link (base frame) at arm joints `q` and
    /// finger travel `finger`.
    pub fn link_poses(&self, q: &[f64], finger: f64) -> (Vec<Iso>, Vec<Iso>) {
        let arm = self.arm.link_poses(&self.arm_q_full(q));
        let gbase = arm[self.mount_link] * self.mount;
        let mut gq = vec![0.0; self.gripper.joints.len()];
        gq[self.finger_joint] = finger;
        let grip = self.gripper.link_poses(&gq).into_iter().map(|p| gbase * p).collect();
        (arm, grip)
    }

    /// The 4 end-effector keypoints in the base frame.
    pub fn ee_keypoints(&self, q: &[f64], finger: f64) -> Vec<Point3<f64>> {
        let (arm, grip) = self.link_poses(q, finger);
        self.ee_points
            .iter()
            .map(|&(in_gripper, l, p)| if in_gripper { grip[l] * p } else { arm[l] * p })
            .collect()
    }
}
