//! What the renderer draws: meshes at poses with materials and ids, lights, background.
//! Plain data: the simulator (or a test) fills it; the renderer never sees rapier types.

use crate::math::Iso;
pub use crate::types::appearance::{Light, MAX_LIGHTS, Material, Pattern};

/// Index of a mesh uploaded to a `Renderer`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MeshId(pub u32);

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrawItem {
    pub mesh: MeshId,
    pub pose: Iso,
    pub material: Material,
    /// 0 is reserved for the background.
    pub instance_id: u16,
    pub part_id: u16,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RenderScene {
    pub items: Vec<DrawItem>,
    /// At most `MAX_LIGHTS`; extra lights are an error at render time.
    pub lights: Vec<Light>,
    pub ambient: [f32; 3],
    pub background: [f32; 3],
}

