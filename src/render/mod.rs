//! The external camera: a headless wgpu renderer with ground-truth buffers, and the camera
//! model shared with the real robot. Takes meshes and poses; knows nothing of rapier.

pub mod gpu;
pub mod mesh;
pub mod scene;

// The camera model and the frame are the shared vocabulary (`types`): perception and the
// real robot use them without the renderer.
pub use crate::types::{camera, frame};
pub use crate::types::camera::{Camera, Intrinsics, Projection, look_at};
pub use crate::types::frame::Frame;
pub use gpu::{Backend, Buffers, RenderTimings, Renderer};
pub use mesh::Mesh;
pub use scene::{DrawItem, Light, Material, MeshId, Pattern, RenderScene};
