//! URDF -> validated robot model.
//!
//! urdf-rs does the XML; this module checks everything the simulator relies on (tree shape,
//! limits, masses, supported geometry) and reports problems as `file: element: what`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Unit, Vector3};

use crate::error::{Error, Result, read_text};
use crate::math::{Iso, iso_from_xyz_rpy};

/// Collision/visual primitive, dimensions in metres. Cylinders and capsules run along local z
/// (URDF convention); `length` of a capsule is that of its cylindrical part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Box { half: [f64; 3] },
    Cylinder { radius: f64, length: f64 },
    Capsule { radius: f64, length: f64 },
    Sphere { radius: f64 },
}

#[derive(Debug, Clone)]
pub struct Geom {
    pub shape: Shape,
    pub origin: Iso,
    /// Visual colour (RGBA) where the URDF gives one.
    pub rgba: Option<[f32; 4]>,
}

#[derive(Debug, Clone)]
pub struct LinkModel {
    pub name: String,
    pub mass: f64,
    /// Centre of mass and inertia frame, in the link frame.
    pub inertial_origin: Iso,
    pub inertia: Matrix3<f64>,
    pub collisions: Vec<Geom>,
    pub visuals: Vec<Geom>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    /// Revolute without position limits.
    Continuous,
    Prismatic,
    Fixed,
}

#[derive(Debug, Clone)]
pub struct Mimic {
    pub joint: usize,
    pub multiplier: f64,
    pub offset: f64,
}

#[derive(Debug, Clone)]
pub struct JointModel {
    pub name: String,
    pub kind: JointKind,
    pub parent: usize,
    pub child: usize,
    /// Child frame in the parent frame at q = 0.
    pub origin: Iso,
    pub axis: Unit<Vector3<f64>>,
    pub lower: f64,
    pub upper: f64,
    pub velocity: f64,
    pub effort: f64,
    pub mimic: Option<Mimic>,
}

#[derive(Debug, Clone)]
pub struct RobotModel {
    pub name: String,
    pub path: PathBuf,
    pub links: Vec<LinkModel>,
    pub joints: Vec<JointModel>,
    /// Index of the joint whose child is link i (None for the root).
    pub parent_joint: Vec<Option<usize>>,
    pub root: usize,
}

impl RobotModel {
    pub fn load(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        Self::parse(&text, path)
    }

    /// Parses URDF text; `path` is used in error messages only.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| Error::Parse {
            path: path.to_path_buf(),
            message: format!("not a valid URDF document: {e}"),
        })?;
        build(robot, path)
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Joints from `base` down to `tip`, in order. Errors if `tip` does not descend from `base`.
    pub fn path_between(&self, base: &str, tip: &str) -> Result<Vec<usize>> {
        let b = self
            .link_index(base)
            .ok_or_else(|| Error::invalid(&self.path, format!("link '{base}'"), "no such link"))?;
        let t = self
            .link_index(tip)
            .ok_or_else(|| Error::invalid(&self.path, format!("link '{tip}'"), "no such link"))?;
        let mut path = Vec::new();
        let mut cur = t;
        while cur != b {
            let j = self.parent_joint[cur].ok_or_else(|| {
                Error::invalid(
                    &self.path,
                    format!("link '{tip}'"),
                    format!("is not a descendant of link '{base}'"),
                )
            })?;
            path.push(j);
            cur = self.joints[j].parent;
        }
        path.reverse();
        Ok(path)
    }

    /// Poses of every link in the root frame. `q[j]` is the position of joint j (ignored for
    /// fixed joints; mimic joints follow their leader).
    pub fn link_poses(&self, q: &[f64]) -> Vec<Iso> {
        let mut poses = vec![Iso::identity(); self.links.len()];
        for link in self.topological_order() {
            if let Some(j) = self.parent_joint[link] {
                let joint = &self.joints[j];
                let qj = match &joint.mimic {
                    Some(m) => m.multiplier * q[m.joint] + m.offset,
                    None => q[j],
                };
                poses[link] = poses[joint.parent] * joint.origin * joint.motion(qj);
            }
        }
        poses
    }

    fn topological_order(&self) -> Vec<usize> {
        let mut order = vec![self.root];
        let mut i = 0;
        while i < order.len() {
            let l = order[i];
            for j in &self.joints {
                if j.parent == l {
                    order.push(j.child);
                }
            }
            i += 1;
        }
        order
    }
}

impl JointModel {
    /// Transform contributed by the joint's own motion at position `q`.
    pub fn motion(&self, q: f64) -> Iso {
        match self.kind {
            JointKind::Revolute | JointKind::Continuous => Iso::rotation(self.axis.into_inner() * q),
            JointKind::Prismatic => Iso::translation(
                self.axis.x * q,
                self.axis.y * q,
                self.axis.z * q,
            ),
            JointKind::Fixed => Iso::identity(),
        }
    }

    pub fn is_actuated(&self) -> bool {
        self.kind != JointKind::Fixed && self.mimic.is_none()
    }
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn convert_geom(
    path: &Path,
    elem: &str,
    origin: &urdf_rs::Pose,
    geometry: &urdf_rs::Geometry,
    rgba: Option<[f32; 4]>,
) -> Result<Geom> {
    if !finite3(&origin.xyz) || !finite3(&origin.rpy) {
        return Err(Error::invalid(path, format!("{elem}.origin"), "xyz/rpy must be finite numbers"));
    }
    let positive = |v: f64, what: &str| -> Result<f64> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(Error::invalid(path, format!("{elem}.geometry.{what}"), format!("must be > 0, got {v}")))
        }
    };
    let shape = match geometry {
        urdf_rs::Geometry::Box { size } => Shape::Box {
            half: [
                positive(size[0], "box.size[0]")? / 2.0,
                positive(size[1], "box.size[1]")? / 2.0,
                positive(size[2], "box.size[2]")? / 2.0,
            ],
        },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius: positive(*radius, "cylinder.radius")?,
            length: positive(*length, "cylinder.length")?,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius: positive(*radius, "capsule.radius")?,
            length: positive(*length, "capsule.length")?,
        },
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere {
            radius: positive(*radius, "sphere.radius")?,
        },
        urdf_rs::Geometry::Mesh { filename, .. } => {
            return Err(Error::invalid(
                path,
                format!("{elem}.geometry.mesh"),
                format!("mesh geometry ('{filename}') is not supported; use box, cylinder, capsule or sphere"),
            ));
        }
    };
    Ok(Geom {
        shape,
        origin: iso_from_xyz_rpy(origin.xyz.0, origin.rpy.0),
        rgba,
    })
}

fn build(robot: urdf_rs::Robot, path: &Path) -> Result<RobotModel> {
    if robot.links.is_empty() {
        return Err(Error::invalid(path, "robot", "has no <link> elements"));
    }
    let materials: HashMap<&str, [f32; 4]> = robot
        .materials
        .iter()
        .filter_map(|m| m.color.as_ref().map(|c| (m.name.as_str(), c.rgba.0.map(|x| x as f32))))
        .collect();

    let mut links = Vec::with_capacity(robot.links.len());
    let mut index: HashMap<&str, usize> = HashMap::new();
    for l in &robot.links {
        let elem = format!("link '{}'", l.name);
        if l.name.is_empty() {
            return Err(Error::invalid(path, "link", "a <link> has no name"));
        }
        if index.insert(l.name.as_str(), links.len()).is_some() {
            return Err(Error::invalid(path, elem, "is defined twice"));
        }
        let mass = l.inertial.mass.value;
        if !mass.is_finite() || mass < 0.0 {
            return Err(Error::invalid(path, format!("{elem}.inertial.mass"), format!("must be >= 0, got {mass}")));
        }
        let i = &l.inertial.inertia;
        let inertia = Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
        if inertia.iter().any(|x| !x.is_finite()) || (mass > 0.0 && (i.ixx <= 0.0 || i.iyy <= 0.0 || i.izz <= 0.0)) {
            return Err(Error::invalid(path, format!("{elem}.inertial.inertia"), "diagonal terms must be > 0 for a link with mass"));
        }
        let collisions = l
            .collision
            .iter()
            .enumerate()
            .map(|(k, c)| convert_geom(path, &format!("{elem}.collision[{k}]"), &c.origin, &c.geometry, None))
            .collect::<Result<Vec<_>>>()?;
        let visuals = l
            .visual
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let rgba = v.material.as_ref().and_then(|m| {
                    m.color.as_ref().map(|c| c.rgba.0.map(|x| x as f32)).or_else(|| materials.get(m.name.as_str()).copied())
                });
                convert_geom(path, &format!("{elem}.visual[{k}]"), &v.origin, &v.geometry, rgba)
            })
            .collect::<Result<Vec<_>>>()?;
        links.push(LinkModel {
            name: l.name.clone(),
            mass,
            inertial_origin: iso_from_xyz_rpy(l.inertial.origin.xyz.0, l.inertial.origin.rpy.0),
            inertia,
            collisions,
            visuals,
        });
    }

    let mut joints = Vec::with_capacity(robot.joints.len());
    let mut parent_joint = vec![None; links.len()];
    let mut joint_names: HashMap<&str, usize> = HashMap::new();
    for j in &robot.joints {
        let elem = format!("joint '{}'", j.name);
        if j.name.is_empty() {
            return Err(Error::invalid(path, "joint", "a <joint> has no name"));
        }
        if joint_names.insert(j.name.as_str(), joints.len()).is_some() {
            return Err(Error::invalid(path, elem, "is defined twice"));
        }
        let parent = *index.get(j.parent.link.as_str()).ok_or_else(|| {
            Error::invalid(path, format!("{elem}.parent"), format!("link '{}' is not defined", j.parent.link))
        })?;
        let child = *index.get(j.child.link.as_str()).ok_or_else(|| {
            Error::invalid(path, format!("{elem}.child"), format!("link '{}' is not defined", j.child.link))
        })?;
        if parent == child {
            return Err(Error::invalid(path, elem, "parent and child are the same link"));
        }
        if let Some(other) = parent_joint[child] {
            let other: &JointModel = &joints[other];
            return Err(Error::invalid(
                path,
                format!("{elem}.child"),
                format!("link '{}' already has parent joint '{}'", j.child.link, other.name),
            ));
        }
        let kind = match j.joint_type {
            urdf_rs::JointType::Revolute => JointKind::Revolute,
            urdf_rs::JointType::Continuous => JointKind::Continuous,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            urdf_rs::JointType::Fixed => JointKind::Fixed,
            ref other => {
                return Err(Error::invalid(path, format!("{elem}.type"), format!("{other:?} joints are not supported")));
            }
        };
        if !finite3(&j.origin.xyz) || !finite3(&j.origin.rpy) {
            return Err(Error::invalid(path, format!("{elem}.origin"), "xyz/rpy must be finite numbers"));
        }
        let axis_v = Vector3::from(j.axis.xyz.0);
        let axis = if kind == JointKind::Fixed {
            Vector3::x_axis()
        } else {
            if !axis_v.iter().all(|x| x.is_finite()) || axis_v.norm() < 1e-9 {
                return Err(Error::invalid(path, format!("{elem}.axis"), "must be a finite, non-zero vector"));
            }
            Unit::new_normalize(axis_v)
        };
        let lim = &j.limit;
        let (mut lower, mut upper) = (lim.lower, lim.upper);
        match kind {
            JointKind::Revolute | JointKind::Prismatic => {
                if !(lower.is_finite() && upper.is_finite() && lower < upper) {
                    return Err(Error::invalid(
                        path,
                        format!("{elem}.limit"),
                        format!("needs finite lower < upper (got lower={lower}, upper={upper}); is <limit> missing?"),
                    ));
                }
            }
            JointKind::Continuous => {
                lower = f64::NEG_INFINITY;
                upper = f64::INFINITY;
            }
            JointKind::Fixed => {}
        }
        if kind != JointKind::Fixed {
            if !(lim.velocity.is_finite() && lim.velocity > 0.0) {
                return Err(Error::invalid(path, format!("{elem}.limit.velocity"), format!("must be > 0, got {}", lim.velocity)));
            }
            if !(lim.effort.is_finite() && lim.effort > 0.0) {
                return Err(Error::invalid(path, format!("{elem}.limit.effort"), format!("must be > 0, got {}", lim.effort)));
            }
        }
        parent_joint[child] = Some(joints.len());
        joints.push(JointModel {
            name: j.name.clone(),
            kind,
            parent,
            child,
            origin: iso_from_xyz_rpy(j.origin.xyz.0, j.origin.rpy.0),
            axis,
            lower,
            upper,
            velocity: lim.velocity,
            effort: lim.effort,
            mimic: None,
        });
    }
    // Mimic references may point forward, so resolve them once every joint is known.
    for (k, j) in robot.joints.iter().enumerate() {
        if let Some(m) = &j.mimic {
            let leader = *joint_names.get(m.joint.as_str()).ok_or_else(|| {
                Error::invalid(path, format!("joint '{}'.mimic.joint", j.name), format!("joint '{}' is not defined", m.joint))
            })?;
            if leader == k || robot.joints[leader].mimic.is_some() {
                return Err(Error::invalid(path, format!("joint '{}'.mimic.joint", j.name), "must name a joint that is not itself a mimic"));
            }
            joints[k].mimic = Some(Mimic {
                joint: leader,
                multiplier: m.multiplier.unwrap_or(1.0),
                offset: m.offset.unwrap_or(0.0),
            });
        }
    }

    let roots: Vec<usize> = (0..links.len()).filter(|&l| parent_joint[l].is_none()).collect();
    if roots.len() != 1 {
        let names: Vec<&str> = roots.iter().map(|&l| links[l].name.as_str()).collect();
        return Err(Error::invalid(path, "robot", format!("links must form one tree; found {} roots: {}", roots.len(), names.join(", "))));
    }
    let model = RobotModel {
        name: robot.name,
        path: path.to_path_buf(),
        links,
        joints,
        parent_joint,
        root: roots[0],
    };
    // A cycle would leave some links unreachable from the root.
    if model.topological_order().len() != model.links.len() {
        return Err(Error::invalid(path, "robot", "joints form a cycle"));
    }
    Ok(model)
}
