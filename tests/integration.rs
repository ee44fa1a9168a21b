//! The integration tests, one test binary: on 2 cores every separate binary cost a link of
//! the whole dependency tree (rerun, candle, wgpu, rapier: ~40–80 MB each), and one binary
//! lets tests of different files share the cores. `cargo test --test integration text::`
//! runs one file's tests.

mod common;

mod bad_input;
mod dagger;
mod depth;
mod deploy;
mod hygiene;
mod keypoints;
mod kinematics;
mod native_policy;
mod objects;
mod observability;
mod onnx_perception;
mod onnx_policy;
mod physics;
mod policy;
mod render;
mod rtde;
mod suite;
mod sweep;
mod tasks;
mod text;
mod variation;
