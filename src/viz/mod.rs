//! Recordings for the rerun viewer (`rerun out.rrd`, viewer 0.36): per control step (timeline
//! `step`) the camera frame, the keypoints with a ring whose radius follows the gate weight
//! (the paper's Fig. 3), the end-effector path, the action and K_eff as time series; on the
//! first step the affordance heatmap and mask per prompt.
//!
//! Recordings need the `rerun` cargo feature (`cargo build --release --features rerun`): rerun's
//! SDK brings ~400 crates (gRPC, Arrow, compression), a third of a cold build on 2 cores, which
//! the benchmark loop and CI do without. A build without it refuses `--record` before running
//! anything, naming the feature.

use crate::error::{Error, Result};
use crate::policy::KeypointAgent;
use crate::types::{Decision, Observation};

/// What a recorder sees each step.
pub struct StepView<'a> {
    pub step: usize,
    pub obs: &'a Observation,
    pub decision: &'a Decision,
    pub agent: &'a KeypointAgent,
    pub tcp: [f64; 3],
}

const NO_RERUN: &str = "this build has no rerun recordings: rebuild with the `rerun` feature (cargo build --release --features rerun)";

/// Ok when this build can write recordings; else the error that names the feature.
pub fn available() -> Result<()> {
    if cfg!(feature = "rerun") { Ok(()) } else { Err(Error::Runtime(NO_RERUN.into())) }
}

#[cfg(feature = "rerun")]
mod rrd;
#[cfg(feature = "rerun")]
pub use rrd::Recording;

/// Without the `rerun` feature no recording can be made (`create` refuses), so none exists.
#[cfg(not(feature = "rerun"))]
pub struct Recording(std::convert::Infallible);

#[cfg(not(feature = "rerun"))]
impl Recording {
    pub fn create(path: &std::path::Path) -> Result<Self> {
        Err(Error::Runtime(format!("{}: {NO_RERUN}", path.display())))
    }

    pub fn log_step(&mut self, _: &StepView) -> Result<()> {
        match self.0 {}
    }

    pub fn finish(self) -> Result<()> {
        match self.0 {}
    }
}
