//! Serial-chain kinematics built from the URDF: forward kinematics of every link, the geometric
//! Jacobian and damped-least-squares IK with joint limits. Nothing here knows DH parameters:
//! the chain is whatever the URDF says, so the simulator and the real robot agree by construction.

use nalgebra::{Cholesky, Matrix6, Unit, Vector3, Vector6};

use crate::error::{Error, Result};
use crate::math::{Iso, pose_error};
use crate::sim::urdf::{JointKind, RobotModel};

/// Chains longer than this are rejected; it lets the Jacobian live on the stack.
pub const MAX_DOF: usize = 8;

#[derive(Debug, Clone)]
struct ChainJoint {
    /// Joint frame in the previous joint's moving frame (fixed joints folded in).
    origin: Iso,
    axis: Unit<Vector3<f64>>,
    prismatic: bool,
}

#[derive(Debug, Clone)]
pub struct Chain {
    joints: Vec<ChainJoint>,
    /// From the last moving joint's frame to the tip link (fixed joints after it).
    tip_fixed: Iso,
    /// Extra offset after the tip link (e.g. the TCP of a gripper); identity by default.
    tool: Iso,
    pub joint_names: Vec<String>,
    /// Names of the child links of each moving joint, in chain order.
    pub link_names: Vec<String>,
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
pub struct IkParams {
    pub max_iters: usize,
    pub pos_tol: f64,
    pub rot_tol: f64,
    /// Largest joint change per iteration (rad or m): keeps big errors from flinging the arm.
    pub max_step: f64,
    /// Floor of the Levenberg–Marquardt damping.
    pub min_damping: f64,
}

impl Default for IkParams {
    fn default() -> Self {
        Self {
            max_iters: 100,
            pos_tol: 1e-5,
            rot_tol: 1e-4,
            max_step: 0.4,
            min_damping: 1e-6,
        }
    }
}

#[derive(Debug, Clone)]
pub struct IkSolution {
    pub q: Vec<f64>,
    pub converged: bool,
    pub iterations: usize,
    pub pos_err: f64,
    pub rot_err: f64,
}

impl Chain {
    /// Builds the chain of moving joints from `base` to `tip`.
    pub fn from_model(model: &RobotModel, base: &str, tip: &str) -> Result<Self> {
        let path = model.path_between(base, tip)?;
        let mut joints = Vec::new();
        let mut pending = Iso::identity();
        let mut chain = Chain {
            joints: Vec::new(),
            tip_fixed: Iso::identity(),
            tool: Iso::identity(),
            joint_names: Vec::new(),
            link_names: Vec::new(),
            lower: Vec::new(),
            upper: Vec::new(),
            velocity: Vec::new(),
            effort: Vec::new(),
        };
        for j in path {
            let jm = &model.joints[j];
            if jm.mimic.is_some() {
                return Err(Error::invalid(&model.path, format!("joint '{}'", jm.name), "mimic joints are not allowed in an arm chain"));
            }
            match jm.kind {
                JointKind::Fixed => pending *= jm.origin,
                kind => {
                    joints.push(ChainJoint {
                        origin: pending * jm.origin,
                        axis: jm.axis,
                        prismatic: kind == JointKind::Prismatic,
                    });
                    pending = Iso::identity();
                    chain.joint_names.push(jm.name.clone());
                    chain.link_names.push(model.links[jm.child].name.clone());
                    chain.lower.push(jm.lower);
                    chain.upper.push(jm.upper);
                    chain.velocity.push(jm.velocity);
                    chain.effort.push(jm.effort);
                }
            }
        }
        if joints.is_empty() || joints.len() > MAX_DOF {
            return Err(Error::invalid(
                &model.path,
                format!("chain '{base}' -> '{tip}'"),
                format!("has {} moving joints; 1..={MAX_DOF} supported", joints.len()),
            ));
        }
        chain.joints = joints;
        chain.tip_fixed = pending;
        Ok(chain)
    }

    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    pub fn set_tool(&mut self, tool: Iso) {
        self.tool = tool;
    }

    pub fn tool(&self) -> &Iso {
        &self.tool
    }

    fn motion(j: &ChainJoint, q: f64) -> Iso {
        if j.prismatic {
            Iso::translation(j.axis.x * q, j.axis.y * q, j.axis.z * q)
        } else {
            Iso::rotation(j.axis.into_inner() * q)
        }
    }

    /// Pose of the child link of every moving joint, then the tip link, then the tool frame.
    pub fn link_poses(&self, q: &[f64]) -> Vec<Iso> {
        let mut out = Vec::with_capacity(self.dof() + 2);
        let mut t = Iso::identity();
        for (j, &qj) in self.joints.iter().zip(q) {
            t = t * j.origin * Self::motion(j, qj);
            out.push(t);
        }
        let tip = t * self.tip_fixed;
        out.push(tip);
        out.push(tip * self.tool);
        out
    }

    /// Pose of the tool frame (tip link when no tool is set).
    pub fn fk(&self, q: &[f64]) -> Iso {
        let mut t = Iso::identity();
        for (j, &qj) in self.joints.iter().zip(q) {
            t = t * j.origin * Self::motion(j, qj);
        }
        t * self.tip_fixed * self.tool
    }

    /// Tool pose and the geometric Jacobian (rows: linear velocity, angular velocity; base frame).
    pub fn jacobian(&self, q: &[f64]) -> (Iso, [Vector6<f64>; MAX_DOF]) {
        let mut frames = [(Vector3::zeros(), Vector3::zeros()); MAX_DOF];
        let mut t = Iso::identity();
        for (k, (j, &qj)) in self.joints.iter().zip(q).enumerate() {
            t *= j.origin;
            frames[k] = (t.translation.vector, t.rotation * j.axis.into_inner());
            t *= Self::motion(j, qj);
        }
        let tool = t * self.tip_fixed * self.tool;
        let p = tool.translation.vector;
        let mut cols = [Vector6::zeros(); MAX_DOF];
        for (k, j) in self.joints.iter().enumerate() {
            let (o, z) = frames[k];
            let (lin, ang) = if j.prismatic { (z, Vector3::zeros()) } else { (z.cross(&(p - o)), z) };
            cols[k] = Vector6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z);
        }
        (tool, cols)
    }

    pub fn clamp(&self, q: &mut [f64]) {
        for (k, v) in q.iter_mut().enumerate() {
            *v = v.clamp(self.lower[k], self.upper[k]);
        }
    }

    /// Levenberg–Marquardt IK (damping grows with the error, after Sugihara 2011), clamped to
    /// the joint limits every iteration. Never returns NaN: non-finite inputs are refused.
    pub fn ik(&self, target: &Iso, seed: &[f64], params: &IkParams) -> Result<IkSolution> {
        let n = self.dof();
        if seed.len() != n || seed.iter().any(|x| !x.is_finite()) {
            return Err(Error::Runtime(format!("IK seed must be {n} finite joint values, got {seed:?}")));
        }
        let tv = target.translation.vector;
        let tq = target.rotation.coords;
        if tv.iter().chain(tq.iter()).any(|x| !x.is_finite()) {
            return Err(Error::Runtime(format!("IK target pose is not finite: {target:?}")));
        }
        let mut q = seed.to_vec();
        self.clamp(&mut q);
        let mut best = (f64::INFINITY, q.clone(), 0.0, 0.0);
        for it in 0..params.max_iters {
            let (pose, cols) = self.jacobian(&q);
            let (dp, dr) = pose_error(&pose, target);
            let (pe, re) = (dp.norm(), dr.norm());
            let cost = pe * pe + re * re;
            if cost < best.0 {
                best = (cost, q.clone(), pe, re);
            }
            if pe <= params.pos_tol && re <= params.rot_tol {
                return Ok(IkSolution { q, converged: true, iterations: it, pos_err: pe, rot_err: re });
            }
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            let mut a = Matrix6::identity() * (0.5 * cost + params.min_damping);
            for c in &cols[..n] {
                a += c * c.transpose();
            }
            let Some(chol) = Cholesky::new(a) else { break };
            let y = chol.solve(&e);
            let mut dq = [0.0; MAX_DOF];
            let mut largest: f64 = 0.0;
            for k in 0..n {
                dq[k] = cols[k].dot(&y);
                largest = largest.max(dq[k].abs());
            }
            let scale = if largest > params.max_step { params.max_step / largest } else { 1.0 };
            for k in 0..n {
                q[k] = (q[k] + scale * dq[k]).clamp(self.lower[k], self.upper[k]);
            }
        }
        let (_, q, pe, re) = best;
        Ok(IkSolution { q, converged: false, iterations: params.max_iters, pos_err: pe, rot_err: re })
    }
}
