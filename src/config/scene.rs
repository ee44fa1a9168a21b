//! `scenes/<name>.toml`: table, physics settings and the objects placed on the table.
//! (Camera, lights and variation factors join this file with the renderer and the tasks.)

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Check, load_toml, resolve};
use crate::error::{Error, Result};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    pub name: String,
    /// Robot file, relative to this file.
    pub robot: PathBuf,
    #[serde(default)]
    pub physics: PhysicsConfig,
    pub table: TableConfig,
    #[serde(default)]
    pub objects: Vec<ObjectConfig>,
    #[serde(skip)]
    pub source: PathBuf,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsConfig {
    pub gravity: [f64; 3],
    pub solver_iterations: usize,
    /// Typical object size (m). rapier scales its contact tolerances by it (allowed
    /// penetration 0.005 and prediction distance 0.02 times this); its default of 1 m lets
    /// centimetre-sized grasps float and sink by millimetres.
    #[serde(default = "default_length_unit")]
    pub length_unit: f64,
}

fn default_length_unit() -> f64 {
    0.1
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            gravity: [0.0, 0.0, -9.81],
            solver_iterations: 8,
            length_unit: default_length_unit(),
        }
    }
}

/// The robot base frame is the world frame; the table top is the plane z = `top_z`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableConfig {
    /// Centre of the table top in x, y (m).
    pub center: [f64; 2],
    /// Extent in x, y and thickness (m).
    pub size: [f64; 3],
    #[serde(default)]
    pub top_z: f64,
    pub friction: f64,
    #[serde(default = "default_table_color")]
    pub color: [f32; 3],
}

fn default_table_color() -> [f32; 3] {
    [0.62, 0.5, 0.38]
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ShapeConfig {
    /// Full extents (m).
    Box { size: [f64; 3] },
    /// Upright cylinder.
    Cylinder { radius: f64, height: f64 },
    Sphere { radius: f64 },
}

impl ShapeConfig {
    /// Height of the shape's centre above its resting surface.
    pub fn rest_height(&self) -> f64 {
        match self {
            ShapeConfig::Box { size } => size[2] / 2.0,
            ShapeConfig::Cylinder { height, .. } => height / 2.0,
            ShapeConfig::Sphere { radius } => *radius,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectConfig {
    pub name: String,
    pub shape: ShapeConfig,
    /// Position of the object on the table top (x, y); it is placed resting on the table.
    pub xy: [f64; 2],
    #[serde(default)]
    pub yaw: f64,
    pub mass: f64,
    pub friction: f64,
    #[serde(default = "default_object_color")]
    pub color: [f32; 3],
}

fn default_object_color() -> [f32; 3] {
    [0.85, 0.3, 0.25]
}

impl SceneConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let mut cfg: SceneConfig = load_toml(path)?;
        cfg.source = path.to_path_buf();
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn robot_path(&self) -> PathBuf {
        resolve(&self.source, &self.robot)
    }

    fn validate(&self) -> Result<()> {
        let p = &self.source;
        let c = Check { path: p };
        c.finite("physics.gravity", &self.physics.gravity)?;
        if !(1..=64).contains(&self.physics.solver_iterations) {
            return Err(Error::invalid(p, "physics.solver_iterations", "must be in 1..=64"));
        }
        c.range("physics.length_unit", self.physics.length_unit, 1e-3, 10.0)?;
        let t = &self.table;
        c.finite("table.center", &t.center)?;
        for (i, s) in t.size.iter().enumerate() {
            c.positive(&format!("table.size[{i}]"), *s)?;
        }
        c.finite("table.top_z", &[t.top_z])?;
        c.range("table.friction", t.friction, 0.0, 10.0)?;
        for (i, o) in self.objects.iter().enumerate() {
            let f = |name: &str| format!("objects[{i}].{name}");
            if o.name.is_empty() {
                return Err(Error::invalid(p, f("name"), "must not be empty"));
            }
            if self.objects[..i].iter().any(|x| x.name == o.name) {
                return Err(Error::invalid(p, f("name"), format!("'{}' is used twice", o.name)));
            }
            match o.shape {
                ShapeConfig::Box { size } => {
                    for (k, s) in size.iter().enumerate() {
                        c.positive(&f(&format!("shape.size[{k}]")), *s)?;
                    }
                }
                ShapeConfig::Cylinder { radius, height } => {
                    c.positive(&f("shape.radius"), radius)?;
                    c.positive(&f("shape.height"), height)?;
                }
                ShapeConfig::Sphere { radius } => c.positive(&f("shape.radius"), radius)?,
            }
            c.finite(&f("xy"), &o.xy)?;
            c.finite(&f("yaw"), &[o.yaw])?;
            c.positive(&f("mass"), o.mass)?;
            c.range(&f("friction"), o.friction, 0.0, 10.0)?;
        }
        Ok(())
    }
}
