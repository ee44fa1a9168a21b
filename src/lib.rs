//! afford2act: a simulation-first benchmark for affordance-guided keypoint policies.
//!
//! The modules follow the data: `config` (files) -> `sim` (rapier world, UR3e, gripper,
//! kinematics) -> `env` (the Gymnasium-like interface shared with the real robot).

pub mod bench;
pub mod config;
pub mod data;
pub mod demo;
pub mod env;
pub mod keypoints;
pub mod error;
pub mod eval;
pub mod math;
pub mod nn;
pub mod policy;
pub mod render;
pub mod sim;
pub mod real;
pub mod task;
pub mod viz;

pub use error::{Error, Result};
