//! Indexed triangle meshes and the primitives objects and robot links are built from.
//! Every vertex carries its canonical surface coordinate (position in the part's frame,
//! normalised to the part's bounding box) for ground-truth correspondences.

use std::f32::consts::{PI, TAU};

use bytemuck::{Pod, Zeroable};
use nalgebra::{Point3, Vector3};

use crate::math::Iso;

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct Vertex {
    pub pos: [f32; 3],
    pub normal: [f32; 3],
    pub surf: [f32; 3],
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<Vertex>,
    pub indices: Vec<u32>,
}

impl Mesh {
    fn push(&mut self, pos: [f32; 3], normal: [f32; 3]) -> u32 {
        self.vertices.push(Vertex { pos, normal, surf: [0.0; 3] });
        (self.vertices.len() - 1) as u32
    }

    pub fn triangles(&self) -> usize {
        self.indices.len() / 3
    }

    /// Axis-aligned box with half extents `h`, centred at the origin.
    pub fn cuboid(h: [f32; 3]) -> Mesh {
        let mut m = Mesh::default();
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let mut n = [0.0; 3];
                n[axis] = sign;
                let base = m.vertices.len() as u32;
                for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                    let mut p = [0.0; 3];
                    p[axis] = sign * h[axis];
                    p[u] = a * h[u];
                    p[v] = b * h[v];
                    m.push(p, n);
                }
                // Counter-clockwise seen from outside.
                if sign > 0.0 {
                    m.indices.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
                } else {
                    m.indices.extend([base, base + 2, base + 1, base, base + 3, base + 2]);
                }
            }
        }
        m.normalize_surface_coords();
        m
    }

    /// Cylinder along z, centred at the origin, with caps.
    pub fn cylinder(radius: f32, length: f32, segments: u32) -> Mesh {
        let mut m = Mesh::default();
        let hz = length / 2.0;
        for i in 0..=segments {
            let a = TAU * i as f32 / segments as f32;
            let (c, s) = (a.cos(), a.sin());
            m.push([radius * c, radius * s, -hz], [c, s, 0.0]);
            m.push([radius * c, radius * s, hz], [c, s, 0.0]);
        }
        for i in 0..segments {
            let k = 2 * i;
            m.indices.extend([k, k + 2, k + 1, k + 1, k + 2, k + 3]);
        }
        for (z, nz) in [(-hz, -1.0f32), (hz, 1.0)] {
            let centre = m.push([0.0, 0.0, z], [0.0, 0.0, nz]);
            let first = m.vertices.len() as u32;
            for i in 0..=segments {
                let a = TAU * i as f32 / segments as f32;
                m.push([radius * a.cos(), radius * a.sin(), z], [0.0, 0.0, nz]);
            }
            for i in 0..segments {
                if nz > 0.0 {
                    m.indices.extend([centre, first + i, first + i + 1]);
                } else {
                    m.indices.extend([centre, first + i + 1, first + i]);
                }
            }
        }
        m.normalize_surface_coords();
        m
    }

    /// UV sphere stretched into a capsule along z: `length` is the cylindrical part.
    pub fn capsule(radius: f32, length: f32, segments: u32, rings: u32) -> Mesh {
        let mut m = Mesh::default();
        let rings = rings.max(2) & !1; // even, so the equator splits the two caps
        for r in 0..=rings {
            let phi = PI * r as f32 / rings as f32; // 0 at +z
            let (sp, cp) = (phi.sin(), phi.cos());
            let offset = if r <= rings / 2 { length / 2.0 } else { -length / 2.0 };
            for i in 0..=segments {
                let a = TAU * i as f32 / segments as f32;
                let n = [sp * a.cos(), sp * a.sin(), cp];
                m.push([radius * n[0], radius * n[1], radius * n[2] + offset], n);
            }
            // Duplicate the equator so the straight part gets its own band.
            if r == rings / 2 && length > 0.0 {
                for i in 0..=segments {
                    let a = TAU * i as f32 / segments as f32;
                    let n = [a.cos(), a.sin(), 0.0];
                    m.push([radius * n[0], radius * n[1], -length / 2.0], n);
                }
            }
        }
        let bands = if length > 0.0 { rings + 1 } else { rings };
        let row = segments + 1;
        for r in 0..bands {
            for i in 0..segments {
                let (a, b) = (r * row + i, (r + 1) * row + i);
                m.indices.extend([a, b, a + 1, a + 1, b, b + 1]);
            }
        }
        m.normalize_surface_coords();
        m
    }

    pub fn sphere(radius: f32, segments: u32, rings: u32) -> Mesh {
        Self::capsule(radius, 0.0, segments, rings)
    }

    /// A bent tube (a mug handle): a torus arc of `arc` radians around the y axis, centred on
    /// +x, with tube radius `minor` and bend radius `major`.
    pub fn torus_segment(major: f32, minor: f32, arc: f32, seg_major: u32, seg_minor: u32) -> Mesh {
        let mut m = Mesh::default();
        for i in 0..=seg_major {
            let t = -arc / 2.0 + arc * i as f32 / seg_major as f32;
            let (ct, st) = (t.cos(), t.sin());
            let centre = Vector3::new(major * ct, 0.0, major * st);
            let radial = Vector3::new(ct, 0.0, st);
            for j in 0..=seg_minor {
                let p = TAU * j as f32 / seg_minor as f32;
                let n = radial * p.cos() + Vector3::y() * p.sin();
                let pos = centre + n * minor;
                m.push([pos.x, pos.y, pos.z], [n.x, n.y, n.z]);
            }
        }
        let row = seg_minor + 1;
        for i in 0..seg_major {
            for j in 0..seg_minor {
                let (a, b) = (i * row + j, (i + 1) * row + j);
                m.indices.extend([a, a + 1, b, a + 1, b + 1, b]);
            }
        }
        m.normalize_surface_coords();
        m
    }

    /// The mesh moved by a rigid transform (normals rotated; surface coordinates unchanged,
    /// since they are canonical to the part, not to where it sits).
    pub fn transformed(&self, t: &Iso) -> Mesh {
        let t = t.cast::<f32>();
        let vertices = self
            .vertices
            .iter()
            .map(|v| {
                let p = t * Point3::from(v.pos);
                let n = t.rotation * Vector3::from(v.normal);
                Vertex { pos: [p.x, p.y, p.z], normal: [n.x, n.y, n.z], surf: v.surf }
            })
            .collect();
        Mesh { vertices, indices: self.indices.clone() }
    }

    /// Appends `other`; call `normalize_surface_coords` after merging a part's pieces.
    pub fn append(&mut self, other: &Mesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.indices.extend(other.indices.iter().map(|i| i + base));
    }

    /// Sets each vertex's surface coordinate to its position normalised to the mesh's
    /// bounding box, i.e. the canonical frame of the part the mesh represents.
    pub fn normalize_surface_coords(&mut self) {
        let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
        for v in &self.vertices {
            for k in 0..3 {
                lo[k] = lo[k].min(v.pos[k]);
                hi[k] = hi[k].max(v.pos[k]);
            }
        }
        for v in &mut self.vertices {
            for k in 0..3 {
                let ext = hi[k] - lo[k];
                v.surf[k] = if ext > 1e-9 { (v.pos[k] - lo[k]) / ext } else { 0.5 };
            }
        }
    }
}
