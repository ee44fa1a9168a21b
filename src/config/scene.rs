//! `scenes/<name>.toml`: table, physics settings and the objects placed on the table.
//! (Camera, lights and variation factors join this file with the renderer and the tasks.)

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Check, load_toml, resolve};
use crate::error::{Error, Result};
use crate::config::variation::VariationConfig;
use crate::types::appearance::{Light, MAX_LIGHTS, Material};
use crate::types::camera::{Camera, Intrinsics, look_at};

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
    pub camera: CameraConfig,
    pub lighting: LightingConfig,
    pub background: BackgroundConfig,
    /// Per-episode variation factors; absent = the scene as written.
    #[serde(default)]
    pub variation: VariationConfig,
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
    /// Natural frequency of contact springs (Hz); rapier's default is 30.
    #[serde(default = "default_contact_hz")]
    pub contact_hz: f64,
    /// Projected Gauss–Seidel sweeps inside each solver iteration (rapier's default is 1).
    /// More sweeps converge the pads' friction better, so a held vessel creeps less.
    #[serde(default = "default_pgs_iterations")]
    pub pgs_iterations: usize,
}

fn default_pgs_iterations() -> usize {
    1
}

fn default_contact_hz() -> f64 {
    120.0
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
            pgs_iterations: default_pgs_iterations(),
            contact_hz: default_contact_hz(),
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
    pub material: Material,
}

/// The external camera (OpenCV axes). Intrinsics from `vfov_deg` unless `fx, fy, cx, cy` are
/// all given (a calibrated camera); pose from `eye`/`target`/`up` unless `pose_xyz` +
/// `pose_rpy` (camera frame in the robot base, URDF rpy convention) are given.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    /// Vertical field of view (degrees); square pixels, centred principal point.
    pub vfov_deg: f64,
    #[serde(default)]
    pub fx: Option<f64>,
    #[serde(default)]
    pub fy: Option<f64>,
    #[serde(default)]
    pub cx: Option<f64>,
    #[serde(default)]
    pub cy: Option<f64>,
    pub eye: [f64; 3],
    pub target: [f64; 3],
    #[serde(default)]
    pub pose_xyz: Option<[f64; 3]>,
    #[serde(default)]
    pub pose_rpy: Option<[f64; 3]>,
    #[serde(default = "z_up")]
    pub up: [f64; 3],
    #[serde(default = "default_near")]
    pub near: f64,
    #[serde(default = "default_far")]
    pub far: f64,
}

fn z_up() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}
fn default_near() -> f64 {
    0.05
}
fn default_far() -> f64 {
    5.0
}

impl CameraConfig {
    pub fn camera(&self) -> Camera {
        let intrinsics = match (self.fx, self.fy, self.cx, self.cy) {
            (Some(fx), Some(fy), Some(cx), Some(cy)) => Intrinsics { width: self.width, height: self.height, fx, fy, cx, cy },
            _ => Intrinsics::from_vfov(self.width, self.height, self.vfov_deg),
        };
        let pose = match (self.pose_xyz, self.pose_rpy) {
            (Some(xyz), Some(rpy)) => crate::math::iso_from_xyz_rpy(xyz, rpy),
            _ => look_at(self.eye.into(), self.target.into(), self.up.into()),
        };
        Camera { intrinsics, pose, near: self.near, far: self.far }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingConfig {
    pub ambient: [f32; 3],
    pub lights: Vec<Light>,
}

/// A backdrop wall behind the table and a floor below it, so the camera never sees the void.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackgroundConfig {
    /// Clear colour where nothing is drawn.
    pub sky: [f32; 3],
    pub wall: Material,
    /// Wall plane: distance behind the table's far edge (m), along the camera's view.
    #[serde(default = "default_wall_distance")]
    pub wall_distance: f64,
    pub floor: Material,
}

fn default_wall_distance() -> f64 {
    0.6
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

    /// A copy with every object moved by up to ±`max` metres in x and y (seeded).
    pub fn with_object_jitter(&self, seed: u64, max: f64) -> SceneConfig {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut s = self.clone();
        for o in &mut s.objects {
            o.xy[0] += rng.random_range(-max..=max);
            o.xy[1] += rng.random_range(-max..=max);
        }
        s
    }

    pub fn robot_path(&self) -> PathBuf {
        resolve(&self.source, &self.robot)
    }

    fn validate_variation(&self) -> Result<()> {
        let p = &self.source;
        let c = Check { path: p };
        let v = &self.variation;
        for (name, knob, min) in [("variation.background", &v.background, 4), ("variation.table", &v.table, 3)] {
            if let Some(k) = knob {
                if k.choices.len() < min {
                    return Err(Error::invalid(p, format!("{name}.choices"), format!("needs at least {min} choices, got {}", k.choices.len())));
                }
            }
        }
        if let Some(l) = &v.lighting {
            if l.presets.len() < 3 {
                return Err(Error::invalid(p, "variation.lighting.presets", format!("needs at least 3 presets, got {}", l.presets.len())));
            }
            for (i, pr) in l.presets.iter().enumerate() {
                if pr.lights.is_empty() || pr.lights.len() > MAX_LIGHTS {
                    return Err(Error::invalid(p, format!("variation.lighting.presets[{i}].lights"), "needs 1 to 4 lights"));
                }
            }
            c.range("variation.lighting.direction_jitter", l.direction_jitter as f64, 0.0, 1.0)?;
            if !(l.intensity_scale[0] > 0.0 && l.intensity_scale[0] <= l.intensity_scale[1]) {
                return Err(Error::invalid(p, "variation.lighting.intensity_scale", "needs [low, high] with 0 < low <= high"));
            }
        }
        if let Some(k) = &v.camera {
            c.range("variation.camera.eye_jitter", k.eye_jitter, 0.0, 0.5)?;
            c.range("variation.camera.target_jitter", k.target_jitter, 0.0, 0.5)?;
        }
        if let Some(k) = &v.clutter {
            if k.count[0] > k.count[1] || k.count[1] > 30 {
                return Err(Error::invalid(p, "variation.clutter.count", "needs [low, high] with low <= high <= 30"));
            }
            if let Some(f) = k.families.iter().find(|f| !super::FAMILIES.contains(&f.as_str())) {
                return Err(Error::invalid(p, "variation.clutter.families", format!("unknown object family '{f}'")));
            }
            if k.families.is_empty() {
                return Err(Error::invalid(p, "variation.clutter.families", "must not be empty"));
            }
            if (0..2).any(|i| k.region_min[i] >= k.region_max[i]) {
                return Err(Error::invalid(p, "variation.clutter.region_min", "must be below region_max"));
            }
            c.range("variation.clutter.clearance", k.clearance, 0.0, 0.5)?;
            if k.late && !k.ghost {
                return Err(Error::invalid(p, "variation.clutter.late", "hides clutter from the first frame only when it is render-only: set ghost = true"));
            }
        }
        if let Some(k) = &v.distractor {
            if !(k.speed[0] > 0.0 && k.speed[0] <= k.speed[1]) || !(k.height[0] > 0.5 && k.height[0] <= k.height[1]) {
                return Err(Error::invalid(p, "variation.distractor", "speed needs 0 < low <= high, height 0.5 < low <= high"));
            }
        }
        Ok(())
    }

    fn validate(&self) -> Result<()> {
        let p = &self.source;
        let c = Check { path: p };
        c.finite("physics.gravity", &self.physics.gravity)?;
        if !(1..=64).contains(&self.physics.solver_iterations) {
            return Err(Error::invalid(p, "physics.solver_iterations", "must be in 1..=64"));
        }
        c.range("physics.length_unit", self.physics.length_unit, 1e-3, 10.0)?;
        c.range("physics.contact_hz", self.physics.contact_hz, 1.0, 1000.0)?;
        let t = &self.table;
        c.finite("table.center", &t.center)?;
        for (i, s) in t.size.iter().enumerate() {
            c.positive(&format!("table.size[{i}]"), *s)?;
        }
        c.finite("table.top_z", &[t.top_z])?;
        c.range("table.friction", t.friction, 0.0, 10.0)?;
        let cam = &self.camera;
        if !(16..=4096).contains(&cam.width) || !(16..=4096).contains(&cam.height) {
            return Err(Error::invalid(p, "camera.width", "width and height must be in 16..=4096"));
        }
        c.range("camera.vfov_deg", cam.vfov_deg, 1.0, 170.0)?;
        let given = [cam.fx, cam.fy, cam.cx, cam.cy].iter().filter(|v| v.is_some()).count();
        if given != 0 && given != 4 {
            return Err(Error::invalid(p, "camera.fx", "give all of fx, fy, cx, cy or none"));
        }
        for (name, v) in [("camera.fx", cam.fx), ("camera.fy", cam.fy)] {
            if let Some(v) = v {
                c.positive(name, v)?;
            }
        }
        if cam.pose_xyz.is_some() != cam.pose_rpy.is_some() {
            return Err(Error::invalid(p, "camera.pose_xyz", "give both pose_xyz and pose_rpy or neither"));
        }
        c.finite("camera.eye", &cam.eye)?;
        c.finite("camera.target", &cam.target)?;
        c.positive("camera.near", cam.near)?;
        if !(cam.far > cam.near) {
            return Err(Error::invalid(p, "camera.far", "must be greater than camera.near"));
        }
        let view = nalgebra::Vector3::from(cam.target) - nalgebra::Vector3::from(cam.eye);
        if view.norm() < 1e-6 || view.normalize().cross(&nalgebra::Vector3::from(cam.up)).norm() < 1e-3 {
            return Err(Error::invalid(p, "camera.target", "must differ from camera.eye and not lie along camera.up"));
        }
        if self.lighting.lights.len() > MAX_LIGHTS {
            return Err(Error::invalid(p, "lighting.lights", format!("at most {} lights", MAX_LIGHTS)));
        }
        for (i, l) in self.lighting.lights.iter().enumerate() {
            let d = l.direction.map(|x| x as f64);
            c.finite(&format!("lighting.lights[{i}].direction"), &d)?;
            if d.iter().map(|x| x * x).sum::<f64>() < 1e-12 {
                return Err(Error::invalid(p, format!("lighting.lights[{i}].direction"), "must be non-zero"));
            }
            c.range(&format!("lighting.lights[{i}].intensity"), l.intensity as f64, 0.0, 100.0)?;
        }
        self.validate_variation()?;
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
