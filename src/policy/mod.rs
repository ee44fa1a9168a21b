//! The keypoint policy (paper, section 3.B): tokens from the K = 15 + 4 keypoints, a small
//! Transformer, the softmax gate, an MLP with delta and gripper heads; behaviour-cloning
//! training; checkpoints; and the agent that runs pipeline + policy on observations.

pub mod agent;
pub mod checkpoint;
pub mod features;
pub mod model;
pub mod train;

pub use agent::{Agent, AgentStep, KeypointAgent};
pub use checkpoint::Checkpoint;
pub use model::{KeypointPolicy, PolicyConfig, k_eff};
