//! afford2act: a simulation-first benchmark for affordance-guided keypoint policies.
//!
//! The modules follow the data, bottom to top:
//!
//! - `error`, `math`, `nn`, `onnx`, `par`: errors that name the file and field, pose helpers,
//!   candle pieces, onnxruntime sessions checked against a stage's contract, parallel
//!   episodes in job order.
//! - `types`: the shared vocabulary (`Action`, `Observation`, `Split`, the camera model and
//!   the frame), the Gymnasium-shaped `Env`, the `Agent`, and the one `rollout` loop.
//! - `config`: the robot, scene and task files.
//! - `render` (wgpu, offscreen) and `sim` (rapier world, UR3e from URDF, kinematics, gripper,
//!   objects, variation; `sim::view` is where the world meets the renderer).
//! - `task`: the six tasks (reset, scripted expert, rubric) and `SimEnv`, the simulator as
//!   an `Env`.
//! - `keypoints` (the Afford2Act pipeline: affordance → mask → features → anchors → tracks)
//!   and `policy` (the gated keypoint transformer, its training and checkpoints, the
//!   `KeypointAgent`). Both see only `types`: never `sim`, `task` or `render`.
//! - `data` (demonstration files, keypoint trajectories), `real` (RTDE, the UR3e as an `Env`,
//!   the emulated controller), `viz` (rerun recordings).
//! - `eval`: metrics and reports only (Wilson intervals, tables, plots, provenance).
//! - `jobs`: one file per CLI verb, and `jobs::bench` with every benchmark suite; `main.rs`
//!   parses arguments and calls them.

pub mod config;
pub mod data;
pub mod error;
pub mod eval;
pub mod jobs;
pub mod keypoints;
pub mod math;
pub mod nn;
pub mod onnx;
pub(crate) mod par;
#[cfg(test)]
pub(crate) mod testing;
pub mod policy;
pub mod real;
pub mod render;
pub mod sim;
pub mod task;
pub mod types;
pub mod viz;

pub use error::{Error, Result};
