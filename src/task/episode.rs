//! One episode: reset, then act at the control rate until success or the horizon, latching the
//! rubric's sub-goals (each checked on its own, Y once reached, as in the paper's semantic
//! trajectory metric).

use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::env::Action;
use crate::error::Result;
use crate::math::Iso;
use crate::sim::{Robot, World, variation};
use crate::task::{Task, TaskState, instance};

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

#[derive(Debug, Clone, Serialize)]
pub struct EpisodeResult {
    pub task: String,
    pub split: Split,
    pub instance: String,
    pub seed: u64,
    pub success: bool,
    pub subgoal_names: Vec<String>,
    pub subgoals: Vec<bool>,
    /// Control step at which each sub-goal was first reached.
    pub first_step: Vec<Option<usize>>,
    pub steps: usize,
    pub sim_seconds: f64,
    #[serde(skip)]
    pub records: Vec<StepRecord>,
}

/// The rubric's latch: the control step at which each sub-goal was first reached.
#[derive(Debug, Clone, PartialEq)]
pub struct Rubric {
    pub first_step: Vec<Option<usize>>,
}

impl Rubric {
    pub fn new(n: usize) -> Self {
        Rubric { first_step: vec![None; n] }
    }

    pub fn latch(&mut self, conds: &[bool], step: usize) {
        for (f, &c) in self.first_step.iter_mut().zip(conds) {
            if c && f.is_none() {
                *f = Some(step);
            }
        }
    }

    pub fn reached(&self) -> Vec<bool> {
        self.first_step.iter().map(|f| f.is_some()).collect()
    }

    /// Every sub-goal reached: success (a ball that rolls into the goal on its own is not a
    /// kick, so the earlier ones count too).
    pub fn complete(&self) -> bool {
        self.first_step.iter().all(|f| f.is_some())
    }
}

pub fn pose7(p: &Iso) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

/// Builds the episode's world: the scene (with this episode's variation: materials, lighting,
/// camera) without its own demo objects, the task's reset, then the scene's clutter around
/// the task objects.
pub fn reset(task: &dyn Task, scene: &SceneConfig, robot: &Arc<Robot>, split: Split, index: usize, seed: u64) -> Result<(World, TaskState, ChaCha8Rng)> {
    let mut scene = variation::apply(scene, seed);
    scene.objects.clear();
    let mut world = World::new(&scene, robot.clone())?;
    world.set_seed(seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spec = instance(task.config(), split, index)?;
    let st = task.reset(&mut world, spec, &mut rng)?;
    let keep_out = task.keep_out(&world, &st);
    if !variation::place_clutter(&mut world, &scene, seed, &keep_out)?.is_empty() {
        world.step_for(0.2);
    }
    Ok((world, st, rng))
}

/// Runs one episode with `agent` choosing actions (the expert, a policy, or nothing).
#[allow(clippy::too_many_arguments)]
pub fn run_episode(
    task: &dyn Task,
    scene: &SceneConfig,
    robot: &Arc<Robot>,
    split: Split,
    index: usize,
    seed: u64,
    record: bool,
    agent: &mut dyn FnMut(&dyn Task, &World, &mut TaskState, &mut ChaCha8Rng) -> Result<Action>,
) -> Result<EpisodeResult> {
    let (mut world, mut st, mut rng) = reset(task, scene, robot, split, index, seed)?;
    let names: Vec<String> = task.subgoals().iter().map(|s| s.to_string()).collect();
    let mut rubric = Rubric::new(names.len());
    rubric.latch(&task.evaluate(&world, &mut st), 0);
    let mut records = Vec::new();
    let mut steps = 0;
    for t in 0..task.config().horizon {
        if rubric.complete() {
            break;
        }
        let action = agent(task, &world, &mut st, &mut rng)?;
        world.control_step(&action)?;
        task.after_step(&mut world, &mut st);
        steps = t + 1;
        rubric.latch(&task.evaluate(&world, &mut st), steps);
        if record {
            records.push(StepRecord {
                action,
                q: world.q().to_vec(),
                tcp: pose7(&world.tcp_pose()),
                gripper: world.gripper_command(),
                opening: world.gripper_opening(),
                objects: world.objects().map(|(id, _)| pose7(&world.object_pose(id))).collect(),
                subgoals: rubric.reached(),
            });
        }
    }
    Ok(EpisodeResult {
        task: task.config().name.clone(),
        split,
        instance: world.object_spec(st.main).name.clone(),
        seed,
        success: rubric.complete(),
        subgoal_names: names,
        subgoals: rubric.reached(),
        first_step: rubric.first_step,
        steps,
        sim_seconds: world.time(),
        records,
    })
}

/// The scripted expert as an agent.
pub fn expert_agent(task: &dyn Task, world: &World, st: &mut TaskState, rng: &mut ChaCha8Rng) -> Result<Action> {
    Ok(task.expert(world, st, rng))
}

/// An agent that never moves (for rubric sanity checks).
pub fn idle_agent(_: &dyn Task, _: &World, _: &mut TaskState, _: &mut ChaCha8Rng) -> Result<Action> {
    Ok(Action::default())
}
