//! An episode's world: the scene with this episode's variation, the task's reset, the clutter.
//! And what a demonstration stores of each step (`StepRecord`, written by `RecordSteps`).

use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::error::Result;
use crate::math::Iso;
use crate::sim::{Robot, World, variation};
use crate::task::env::SimEnv;
use crate::task::{Task, TaskEpisode, instance};
use crate::types::{Action, Decision, Hooks, Step};

#[derive(Debug, Clone, Serialize)]
pub struct StepRecord {
    pub action: Action,
    pub q: Vec<f64>,
    /// TCP position (m) and orientation quaternion (x, y, z, w), base frame.
    pub tcp: [f64; 7],
    pub gripper: f64,
    pub opening: f64,
    /// Every object's pose (position, quaternion x y z w), in world order.
    pub objects: Vec<[f64; 7]>,
    /// Latched sub-goals after this step.
    pub subgoals: Vec<bool>,
}

pub(crate) fn pose7(p: &Iso) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

/// Builds the episode's world: the scene (with this episode's variation: materials, lighting,
/// camera) without its own demo objects, the task's reset, then the scene's clutter around
/// the task objects.
pub fn reset(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, split: Split, index: usize, seed: u64) -> Result<(World, Box<dyn TaskEpisode>, ChaCha8Rng)> {
    let mut scene = variation::apply(scene, seed);
    scene.objects.clear();
    let mut world = World::new(&scene, robot.clone())?;
    world.set_seed(seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spec = instance(task.config(), split, index)?;
    let ep = task.clone().start(&mut world, spec, &mut rng)?;
    let keep_out = ep.keep_out(&world);
    if !variation::place_clutter(&mut world, &scene, seed, &keep_out)?.is_empty() {
        world.step_for(0.2);
    }
    Ok((world, ep, rng))
}

/// A hook that keeps every step's physical state (what `demos` writes).
#[derive(Default)]
pub struct RecordSteps {
    pub steps: Vec<StepRecord>,
}

impl<A: ?Sized> Hooks<SimEnv<'_>, A> for RecordSteps {
    fn stepped(&mut self, env: &SimEnv<'_>, step: &Step, decision: &Decision) -> Result<()> {
        let world = env.world();
        self.steps.push(StepRecord {
            action: decision.action,
            q: world.q().to_vec(),
            tcp: pose7(&world.tcp_pose()),
            gripper: world.gripper_command(),
            opening: world.gripper_opening(),
            objects: world.objects().map(|(id, _)| pose7(&world.object_pose(id))).collect(),
            subgoals: step.info.rubric.reached(),
        });
        Ok(())
    }
}

/// One step of an episode trace (`eval --trace`): the robot and the task's measures.
#[derive(Debug, Clone, Serialize)]
pub struct TraceStep {
    /// Control steps taken (0: the reset).
    pub step: usize,
    /// TCP position (m) and orientation quaternion (x, y, z, w), base frame.
    pub tcp: [f64; 7],
    pub gripper: f64,
    /// Latched sub-goals.
    pub subgoals: Vec<bool>,
    /// `TaskSpec::measures`, in the order of `Trace::names`.
    pub measures: Vec<f64>,
}

/// A hook that keeps every step's TCP, gripper command, latched sub-goals and task measures:
/// how close a failed episode came, beside its record.
#[derive(Default)]
pub struct Trace {
    pub names: Vec<&'static str>,
    pub steps: Vec<TraceStep>,
}

impl Trace {
    fn push(&mut self, env: &SimEnv<'_>, step: &Step) {
        let world = env.world();
        self.steps.push(TraceStep {
            step: step.info.step,
            tcp: pose7(&world.tcp_pose()),
            gripper: world.gripper_command(),
            subgoals: step.info.rubric.reached(),
            measures: env.measures().into_iter().map(|(_, v)| v).collect(),
        });
    }
}

impl<A: ?Sized> Hooks<SimEnv<'_>, A> for Trace {
    fn reset(&mut self, env: &SimEnv<'_>, step: &Step) -> Result<()> {
        // A task's measures are always the same names; read them once per episode.
        self.names = env.measures().into_iter().map(|(n, _)| n).collect();
        self.steps.clear();
        self.push(env, step);
        Ok(())
    }
    fn stepped(&mut self, env: &SimEnv<'_>, step: &Step, _decision: &Decision) -> Result<()> {
        self.push(env, step);
        Ok(())
    }
}
