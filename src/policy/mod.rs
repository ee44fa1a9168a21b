//! The keypoint policy (paper, section 3.B): tokens from the K = 15 + 4 keypoints, a small
//! Transformer, the softmax gate, an MLP with delta and gripper heads; behaviour-cloning
//! training; checkpoints; and the agent that runs pipeline + policy on observations.

pub mod agent;
pub mod checkpoint;
pub mod ensemble;
pub mod features;
pub mod model;
pub mod native;
pub mod onnx;
pub mod train;

pub use agent::{KeypointAgent, Runtime};
pub use checkpoint::Checkpoint;
pub use model::{KeypointPolicy, PolicyConfig, Proprio, k_eff};

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::types::Agent;

type MakeAgent = fn(Arc<Checkpoint>, &Runtime) -> Result<Box<dyn Agent>>;

/// The agents a checkpoint can name (`CheckpointMeta::agent`). A new baseline (an image
/// policy) is its file and one line here.
pub const AGENTS: &[(&str, MakeAgent)] = &[("keypoint", |c, r| Ok(Box::new(KeypointAgent::on(c, r)?)))];

/// The agent that runs `ckpt` (its policy on the native engine).
pub fn agent(ckpt: Arc<Checkpoint>) -> Result<Box<dyn Agent>> {
    agent_on(ckpt, &Runtime::Native)
}

/// The agent that runs `ckpt` with its policy on `runtime`.
pub fn agent_on(ckpt: Arc<Checkpoint>, runtime: &Runtime) -> Result<Box<dyn Agent>> {
    let make = AGENTS.iter().find(|(n, _)| *n == ckpt.meta.agent).map(|(_, f)| *f).ok_or_else(|| {
        let known: Vec<&str> = AGENTS.iter().map(|(n, _)| *n).collect();
        Error::Runtime(format!("checkpoint of task '{}': unknown agent '{}' (known: {})", ckpt.meta.task, ckpt.meta.agent, known.join(", ")))
    })?;
    make(ckpt, runtime)
}
