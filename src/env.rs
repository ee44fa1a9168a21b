//! The interface shared by the simulator and the real robot: `Action` out, `Observation` in.

use nalgebra::Point3;

use crate::error::{Error, Result};
use crate::math::Iso;
use crate::render::{Camera, Frame, Renderer};
use crate::sim::World;
use crate::sim::view::{FIRST_OBJECT, SceneView};

/// What a policy outputs each control step.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Action {
    /// TCP delta in the base frame: translation (m) then axis-angle rotation (rad).
    pub ee_delta: [f32; 6],
    /// Gripper command in [0, 1]: 0 open, 1 closed.
    pub gripper: f32,
}

impl Action {
    /// Refuses NaN/inf before anything moves; names the offending component.
    pub fn validate(&self) -> Result<()> {
        const NAMES: [&str; 6] = ["dx", "dy", "dz", "rx", "ry", "rz"];
        for (i, v) in self.ee_delta.iter().enumerate() {
            if !v.is_finite() {
                return Err(Error::Runtime(format!("action.ee_delta[{i}] ({}) is {v}", NAMES[i])));
            }
        }
        if !self.gripper.is_finite() {
            return Err(Error::Runtime(format!("action.gripper is {}", self.gripper)));
        }
        Ok(())
    }
}

/// Ground truth that only the `oracle` perception backend and the keypoint metrics read: what
/// each (instance, part) id of the rendered frame is, and where its object is.
#[derive(Debug, Clone, PartialEq)]
pub struct PartTruth {
    pub instance_id: u16,
    /// 1-based, as in `Frame::part_id`.
    pub part_id: u16,
    pub object: String,
    pub family: String,
    pub part: String,
    pub affordances: Vec<String>,
    /// The object's pose in the base frame.
    pub pose: Iso,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct GroundTruth {
    pub parts: Vec<PartTruth>,
}

impl GroundTruth {
    pub fn part(&self, instance_id: u16, part_id: u16) -> Option<&PartTruth> {
        self.parts.iter().find(|p| p.instance_id == instance_id && p.part_id == part_id)
    }

    pub fn object_pose(&self, instance_id: u16) -> Option<Iso> {
        self.parts.iter().find(|p| p.instance_id == instance_id).map(|p| p.pose)
    }
}

/// What the agent sees each control step: the camera frame and the robot's own state (as RTDE
/// reports it on the real robot), plus ground truth in simulation for the oracle only.
#[derive(Debug, Clone)]
pub struct Observation {
    pub frame: Frame,
    pub camera: Camera,
    pub q: Vec<f64>,
    pub tcp: Iso,
    /// Commanded gripper closure in [0, 1].
    pub gripper: f64,
    /// Where the fingers are, as a closure in [0, 1]: short of `gripper` when they stopped on
    /// an object (a real gripper reports its position).
    pub gripper_position: f64,
    /// The end-effector keypoints (base frame) from forward kinematics.
    pub ee_points: Vec<Point3<f64>>,
    /// Seconds since the episode began.
    pub t: f64,
    pub truth: Option<GroundTruth>,
}

/// Renders the world's camera and assembles the observation; `truth` also renders the
/// ground-truth buffers and fills `Observation::truth`.
pub fn observe(renderer: &mut Renderer, view: &mut SceneView, world: &World, truth: bool) -> Result<Observation> {
    view.sync_objects(renderer, world);
    let camera = world.scene().camera.camera();
    let frame = renderer.render(&view.render_scene(world), &camera, truth)?;
    let robot = world.robot();
    let travel = world.finger_travel().first().copied().unwrap_or(0.0);
    let truth = truth.then(|| GroundTruth {
        parts: world
            .objects()
            .flat_map(|(id, spec)| {
                let pose = world.object_pose(id);
                spec.parts.iter().enumerate().map(move |(k, p)| PartTruth {
                    instance_id: FIRST_OBJECT + id.0 as u16,
                    part_id: k as u16 + 1,
                    object: spec.name.clone(),
                    family: spec.family.clone(),
                    part: p.name.clone(),
                    affordances: p.affordances.clone(),
                    pose,
                })
            })
            .collect(),
    });
    Ok(Observation {
        frame,
        camera,
        q: world.q().to_vec(),
        tcp: world.tcp_pose(),
        gripper: world.gripper_command(),
        gripper_position: robot.closure_of_travel(travel),
        ee_points: robot.ee_keypoints(world.q(), travel),
        t: world.time(),
        truth,
    })
}

/// The loop shared by the simulator and the real robot: observe, act, one control step at a
/// time. Scoring is not part of it (the real robot has no rubric oracle).
pub trait Env {
    /// The current observation; `truth` asks the simulator for ground-truth buffers too (the
    /// oracle backend); a real robot returns none.
    fn observe(&mut self, truth: bool) -> Result<Observation>;
    /// Applies one action for one control period.
    fn step(&mut self, action: &Action) -> Result<()>;
}

/// A task episode in the simulator as an `Env`, with the rubric latched after every step.
pub struct SimEnv<'r> {
    pub task: std::sync::Arc<dyn crate::task::Task>,
    pub world: World,
    pub state: crate::task::TaskState,
    pub rng: rand_chacha::ChaCha8Rng,
    pub rubric: crate::task::episode::Rubric,
    pub steps: usize,
    renderer: &'r mut Renderer,
    view: SceneView,
    meshes: usize,
}

impl<'r> SimEnv<'r> {
    /// Resets `task` for instance `index` of `split` with `seed` (see `episode::reset`).
    pub fn new(
        task: std::sync::Arc<dyn crate::task::Task>,
        scene: &crate::config::SceneConfig,
        robot: &std::sync::Arc<crate::sim::Robot>,
        split: crate::config::task::Split,
        index: usize,
        seed: u64,
        renderer: &'r mut Renderer,
    ) -> Result<Self> {
        let (world, mut state, rng) = crate::task::episode::reset(task.as_ref(), scene, robot, split, index, seed)?;
        let mut rubric = crate::task::episode::Rubric::new(task.subgoals().len());
        rubric.latch(&task.evaluate(&world, &mut state), 0);
        let meshes = renderer.mesh_count();
        let view = SceneView::new(renderer, &world);
        Ok(SimEnv { task, world, state, rng, rubric, steps: 0, renderer, view, meshes })
    }

    /// The scripted expert's action for the current state (privileged: demonstrations only).
    pub fn expert_action(&mut self) -> Action {
        self.task.expert(&self.world, &mut self.state, &mut self.rng)
    }

    /// All sub-goals reached, or the task's horizon used up.
    pub fn done(&self) -> bool {
        self.rubric.complete() || self.steps >= self.task.config().horizon
    }
}

impl Env for SimEnv<'_> {
    fn observe(&mut self, truth: bool) -> Result<Observation> {
        observe(self.renderer, &mut self.view, &self.world, truth)
    }

    fn step(&mut self, action: &Action) -> Result<()> {
        action.validate()?;
        self.world.control_step(action)?;
        self.task.after_step(&mut self.world, &mut self.state);
        self.steps += 1;
        let conds = self.task.evaluate(&self.world, &mut self.state);
        self.rubric.latch(&conds, self.steps);
        Ok(())
    }
}

impl Drop for SimEnv<'_> {
    /// The episode's meshes leave the renderer with it (one renderer serves many episodes).
    fn drop(&mut self) {
        self.renderer.truncate_meshes(self.meshes);
    }
}
