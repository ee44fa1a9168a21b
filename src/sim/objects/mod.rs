//! Objects as compounds of named parts. Each part carries affordance labels (`hold`, `pour`,
//! `cut_with`, …), collision primitives good enough for physical grasping, and render
//! primitives whose canonical surface coordinates are normalised per part, so the same part of
//! two instances of a family has corresponding coordinates.

pub mod families;

use serde::{Deserialize, Serialize};

use crate::config::scene::{ObjectConfig, ShapeConfig};
use crate::math::Iso;
use crate::render::Mesh;

/// A geometric primitive in the part's frame. Cylinders and capsules run along z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prim {
    Box { half: [f64; 3] },
    Cylinder { radius: f64, length: f64 },
    Capsule { radius: f64, length: f64 },
    Sphere { radius: f64 },
    /// A torus arc (mug handle) around local y, centred on +x: render only; collide with
    /// capsules along the arc (`families::handle_arc`).
    Torus { major: f64, minor: f64, arc: f64 },
}

impl From<crate::sim::urdf::Shape> for Prim {
    fn from(s: crate::sim::urdf::Shape) -> Self {
        use crate::sim::urdf::Shape;
        match s {
            Shape::Box { half } => Prim::Box { half },
            Shape::Cylinder { radius, length } => Prim::Cylinder { radius, length },
            Shape::Capsule { radius, length } => Prim::Capsule { radius, length },
            Shape::Sphere { radius } => Prim::Sphere { radius },
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Geom {
    pub prim: Prim,
    pub pose: Iso,
    pub collide: bool,
    pub render: bool,
}

impl Geom {
    pub fn both(prim: Prim, pose: Iso) -> Self {
        Geom { prim, pose, collide: true, render: true }
    }
    pub fn collide_only(prim: Prim, pose: Iso) -> Self {
        Geom { prim, pose, collide: true, render: false }
    }
    pub fn render_only(prim: Prim, pose: Iso) -> Self {
        Geom { prim, pose, collide: false, render: true }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    pub name: String,
    pub affordances: Vec<String>,
    /// Affordances on a band of the part's surface only (the oracle's regions; render and
    /// physics never read them).
    pub regions: Vec<crate::types::AffordanceRegion>,
    pub geoms: Vec<Geom>,
    pub color: [f32; 3],
    /// kg/m^3 of this part's collision volume.
    pub density: f64,
}

/// How an object takes part in physics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BodyKind {
    Dynamic,
    /// Fixed to the table (e.g. a bowl that must not be knocked over is still dynamic; a goal
    /// zone marker is fixed and has no collision).
    Fixed,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpec {
    pub family: String,
    /// Instance name, e.g. `mug#3`.
    pub name: String,
    pub parts: Vec<Part>,
    pub friction: f64,
    pub kind: BodyKind,
}

impl ObjectSpec {
    pub fn part_index(&self, name: &str) -> Option<usize> {
        self.parts.iter().position(|p| p.name == name)
    }

    /// Indices of parts with the given affordance label.
    pub fn parts_with(&self, affordance: &str) -> Vec<usize> {
        (0..self.parts.len()).filter(|&i| self.parts[i].affordances.iter().any(|a| a == affordance)).collect()
    }

    /// Centre and half extents of one part's collision geometry (object frame).
    pub fn part_box(&self, part: usize) -> (nalgebra::Point3<f64>, [f64; 3]) {
        let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
        for g in self.parts[part].geoms.iter().filter(|g| g.collide) {
            for v in prim_mesh(&g.prim).transformed(&g.pose).vertices {
                for k in 0..3 {
                    lo[k] = lo[k].min(v.pos[k] as f64);
                    hi[k] = hi[k].max(v.pos[k] as f64);
                }
            }
        }
        let centre = nalgebra::Point3::new((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0);
        (centre, [0, 1, 2].map(|k| (hi[k] - lo[k]) / 2.0))
    }

    /// Render mesh of one part, in the object frame, surface coordinates normalised over it.
    pub fn part_mesh(&self, part: usize) -> Mesh {
        let mut mesh = Mesh::default();
        for g in self.parts[part].geoms.iter().filter(|g| g.render) {
            mesh.append(&prim_mesh(&g.prim).transformed(&g.pose));
        }
        mesh.normalize_surface_coords();
        mesh
    }

    /// Lowest and highest point of the collision geometry in the object frame (render geometry
    /// for fixed markers without collision).
    pub fn z_range(&self) -> (f64, f64) {
        self.parts
            .iter()
            .flat_map(|p| p.geoms.iter())
            .filter(|g| g.collide || self.kind == BodyKind::Fixed)
            .flat_map(|g| prim_mesh(&g.prim).transformed(&g.pose).vertices.into_iter().map(|v| v.pos[2] as f64))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), z| (lo.min(z), hi.max(z)))
    }

    /// Lowest point of the collision geometry in the object frame (for resting on a surface).
    pub fn bottom_z(&self) -> f64 {
        self.z_range().0
    }

    /// A one-part object from a scene file's primitive object.
    pub fn from_config(o: &ObjectConfig) -> Self {
        let prim = match o.shape {
            ShapeConfig::Box { size } => Prim::Box { half: size.map(|x| x / 2.0) },
            ShapeConfig::Cylinder { radius, height } => Prim::Cylinder { radius, length: height },
            ShapeConfig::Sphere { radius } => Prim::Sphere { radius },
        };
        let density = o.mass / prim_volume(&prim);
        ObjectSpec {
            family: "primitive".into(),
            name: o.name.clone(),
            parts: vec![Part { name: "body".into(), affordances: vec!["hold".into()], regions: Vec::new(), geoms: vec![Geom::both(prim, Iso::identity())], color: o.color, density }],
            friction: o.friction,
            kind: BodyKind::Dynamic,
        }
    }
}

const SEGMENTS: u32 = 24;

pub fn prim_mesh(p: &Prim) -> Mesh {
    match *p {
        Prim::Box { half } => Mesh::cuboid(half.map(|x| x as f32)),
        Prim::Cylinder { radius, length } => Mesh::cylinder(radius as f32, length as f32, SEGMENTS),
        Prim::Capsule { radius, length } => Mesh::capsule(radius as f32, length as f32, SEGMENTS, 12),
        Prim::Sphere { radius } => Mesh::sphere(radius as f32, SEGMENTS, 12),
        Prim::Torus { major, minor, arc } => Mesh::torus_segment(major as f32, minor as f32, arc as f32, 20, 12),
    }
}

pub fn prim_volume(p: &Prim) -> f64 {
    use std::f64::consts::PI;
    match *p {
        Prim::Box { half } => 8.0 * half[0] * half[1] * half[2],
        Prim::Cylinder { radius, length } => PI * radius * radius * length,
        Prim::Capsule { radius, length } => PI * radius * radius * (length + 4.0 / 3.0 * radius),
        Prim::Sphere { radius } => 4.0 / 3.0 * PI * radius.powi(3),
        Prim::Torus { major, minor, arc } => PI * minor * minor * major * arc,
    }
}
