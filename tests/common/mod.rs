#![allow(dead_code)]
use std::path::{Path, PathBuf};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn path(rel: &str) -> PathBuf {
    root().join(rel)
}

/// A fresh scratch directory under the system's temp dir, removed with everything in it
/// when the guard drops, a failing test's too (the tests once left one folder per run).
pub fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new().prefix("afford2act-test-").tempdir().expect("a scratch directory in the temp dir")
}

pub fn exists(p: &Path) -> bool {
    p.exists()
}

use std::sync::Arc;

use afford2act::config::SceneConfig;
use afford2act::config::task::Split;
use afford2act::sim::Robot;
use afford2act::task::episode::RecordSteps;
use afford2act::task::{ExpertAgent, IdleAgent, SimEnv, StepRecord, Task};
use afford2act::types::{Agent, EpisodeRecord, RolloutOptions, rollout};

/// A shipped task with its scene and robot.
pub fn setup(name: &str) -> (Arc<dyn Task>, SceneConfig, Arc<Robot>) {
    let t = afford2act::task::load(&path(&format!("tasks/{name}.toml"))).unwrap();
    let scene = SceneConfig::load(&t.config().scene_path()).unwrap();
    let robot = Arc::new(Robot::load(&scene.robot_path()).unwrap());
    (t, scene, robot)
}

/// One episode of a frame-less agent (the expert, the idle agent) and its per-step states.
pub fn episode_with<A: Agent>(t: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, agent: &mut A, split: Split, index: usize, seed: u64) -> (EpisodeRecord, Vec<StepRecord>) {
    let mut env = SimEnv::new(t.clone(), scene, robot.clone(), None);
    let mut steps = RecordSteps::default();
    let r = rollout(&mut env, agent, &RolloutOptions::new(split, index, seed), &mut steps).unwrap();
    (r.record, steps.steps)
}

pub fn expert_episode(t: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, split: Split, index: usize, seed: u64) -> EpisodeRecord {
    episode_with(t, scene, robot, &mut ExpertAgent::new(), split, index, seed).0
}

pub fn idle_episode(t: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, split: Split, index: usize, seed: u64) -> EpisodeRecord {
    episode_with(t, scene, robot, &mut IdleAgent, split, index, seed).0
}
