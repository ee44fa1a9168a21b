//! The external camera: a headless wgpu renderer with ground-truth buffers, and the camera
//! model shared with the real robot. Takes meshes and poses; knows nothing of rapier.

pub mod camera;
pub mod frame;
pub mod gpu;
pub mod mesh;
pub mod scene;

pub use camera::{Camera, Intrinsics, Projection, look_at};
pub use frame::Frame;
pub use gpu::{Backend, RenderTimings, Renderer};
pub use mesh::Mesh;
pub use scene::{DrawItem, Light, Material, MeshId, Pattern, RenderScene};
