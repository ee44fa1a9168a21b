//! The six tasks of the paper, one file each, with the same life cycle: `reset` (seeded),
//! a scripted `expert` on privileged state, per-step sub-goal conditions for the rubric, and
//! success. Tasks read the world only through `World`'s public state and act only through
//! `Action`s.

pub mod cut;
pub mod env;
pub mod episode;
pub mod expert;
pub mod hygiene;
pub mod kick;
pub mod lift;
pub mod pour;
pub mod stir;
pub mod sweep;

use std::path::Path;
use std::sync::Arc;

use nalgebra::Point3;
use rand_chacha::ChaCha8Rng;

use crate::config::task::{Split, TaskConfig};
use crate::error::{Error, Result};
use crate::math::Iso;
use crate::sim::objects::{ObjectSpec, families};
use crate::sim::{ObjectId, World};
use crate::types::Action;

pub use env::{ExpertAgent, IdleAgent, SimEnv};
pub use episode::StepRecord;

/// What a task keeps between steps of one episode (besides its expert's own state).
pub struct TaskState {
    /// The object the task is about (mug, ball, knife, …).
    pub main: ObjectId,
    /// Props by role name (goal zone, bowl, food, …).
    pub props: Vec<(String, ObjectId)>,
    pub initial: Vec<Iso>,
    /// Task-side memory for time-extended sub-goals (e.g. seconds held so far).
    pub timers: Vec<f64>,
}

impl TaskState {
    pub fn prop(&self, role: &str) -> ObjectId {
        self.props.iter().find(|(r, _)| r == role).map(|(_, id)| *id).expect("task created this prop")
    }
}

/// One task's implementation (one file each): its scripted expert's per-episode state is the
/// typed `Expert`, created by `reset` and handed back to every later call.
pub trait TaskSpec: Send + Sync + 'static {
    type Expert: Send + 'static;
    fn config(&self) -> &TaskConfig;
    /// Rubric sub-goals in order (each counts only after every earlier one); the last is the
    /// task's physical outcome, i.e. success.
    fn subgoals(&self) -> &'static [&'static str];
    /// Rubric entries recorded beside the chain that count for neither it nor success (an
    /// expert-specific waypoint, say); `evaluate` returns their conditions after the chain's.
    fn diagnostics(&self) -> &'static [&'static str] {
        &[]
    }
    /// Places the task's objects (the world already holds the robot at home).
    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<(TaskState, Self::Expert)>;
    /// The scripted expert's next action (privileged state allowed).
    fn expert(&self, world: &World, st: &mut TaskState, ex: &mut Self::Expert, rng: &mut ChaCha8Rng) -> Result<Action>;
    /// Discs `[x, y, radius]` of table the task needs clear beyond its objects' own footprints
    /// (where the arm will work), kept free of clutter at reset.
    fn keep_out(&self, _world: &World, _st: &TaskState, _ex: &Self::Expert) -> Vec<[f64; 3]> {
        Vec::new()
    }
    /// Task-specific physics after each control step (e.g. a bond that breaks under a blade).
    fn after_step(&self, _world: &mut World, _st: &mut TaskState, _ex: &mut Self::Expert) {}
    /// This step's sub-goal conditions (the rubric latches them).
    fn evaluate(&self, world: &World, st: &mut TaskState, ex: &Self::Expert) -> Result<Vec<bool>>;
    /// Points (base frame) at what the expert reads that varies at reset, always as many for
    /// a task: the observability diagnostic feeds them to a privileged learner. By default
    /// the pose of the task's object and of each prop, as its centre and a point 5 cm along
    /// its local x axis (so the heading is there too); a task adds what else its expert reads.
    fn expert_reads(&self, world: &World, st: &TaskState, _ex: &Self::Expert) -> Vec<Point3<f64>> {
        pose_points(world, st)
    }
    /// Named continuous quantities behind the rubric's conditions (cut: the blade's offset from
    /// the seam), for episode traces (`eval --trace`); a failure analysis reads how close an
    /// episode came, which the latched booleans do not say. None by default.
    fn measures(&self, _world: &World, _st: &TaskState, _ex: &Self::Expert) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
}

/// The default `TaskSpec::expert_reads`: centre and x-axis point of the object and each prop.
pub fn pose_points(world: &World, st: &TaskState) -> Vec<Point3<f64>> {
    std::iter::once(st.main)
        .chain(st.props.iter().map(|(_, id)| *id))
        .flat_map(|id| {
            let pose = world.object_pose(id);
            [pose * Point3::origin(), pose * Point3::new(0.05, 0.0, 0.0)]
        })
        .collect()
}

/// A task as the rest of the crate holds it (`Arc<dyn Task>`, from `load`).
pub trait Task: Send + Sync {
    fn config(&self) -> &TaskConfig;
    fn subgoals(&self) -> &'static [&'static str];
    fn diagnostics(&self) -> &'static [&'static str];
    /// Places the task's objects and starts an episode of it.
    fn start(self: Arc<Self>, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<Box<dyn TaskEpisode>>;
}

/// One running episode of a task: its state and its expert's, typed inside.
pub trait TaskEpisode: Send {
    fn state(&self) -> &TaskState;
    fn expert(&mut self, world: &World, rng: &mut ChaCha8Rng) -> Result<Action>;
    fn keep_out(&self, world: &World) -> Vec<[f64; 3]>;
    fn after_step(&mut self, world: &mut World);
    fn evaluate(&mut self, world: &World) -> Result<Vec<bool>>;
    fn expert_reads(&self, world: &World) -> Vec<Point3<f64>>;
    fn measures(&self, world: &World) -> Vec<(&'static str, f64)>;
}

struct Running<T: TaskSpec> {
    task: Arc<T>,
    st: TaskState,
    ex: T::Expert,
}

impl<T: TaskSpec> TaskEpisode for Running<T> {
    fn state(&self) -> &TaskState {
        &self.st
    }
    fn expert(&mut self, world: &World, rng: &mut ChaCha8Rng) -> Result<Action> {
        self.task.expert(world, &mut self.st, &mut self.ex, rng)
    }
    fn keep_out(&self, world: &World) -> Vec<[f64; 3]> {
        self.task.keep_out(world, &self.st, &self.ex)
    }
    fn after_step(&mut self, world: &mut World) {
        self.task.after_step(world, &mut self.st, &mut self.ex)
    }
    fn evaluate(&mut self, world: &World) -> Result<Vec<bool>> {
        self.task.evaluate(world, &mut self.st, &self.ex)
    }
    fn expert_reads(&self, world: &World) -> Vec<Point3<f64>> {
        self.task.expert_reads(world, &self.st, &self.ex)
    }
    fn measures(&self, world: &World) -> Vec<(&'static str, f64)> {
        self.task.measures(world, &self.st, &self.ex)
    }
}

impl<T: TaskSpec> Task for T {
    fn config(&self) -> &TaskConfig {
        TaskSpec::config(self)
    }
    fn subgoals(&self) -> &'static [&'static str] {
        TaskSpec::subgoals(self)
    }
    fn diagnostics(&self) -> &'static [&'static str] {
        TaskSpec::diagnostics(self)
    }
    fn start(self: Arc<Self>, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<Box<dyn TaskEpisode>> {
        let (st, ex) = self.reset(world, main, rng)?;
        Ok(Box::new(Running { task: self, st, ex }))
    }
}

/// The task registry: a task file's `name` → its implementation. A new task is its file in
/// `tasks/`, its module here and one line in this list.
const REGISTRY: &[(&str, fn(TaskConfig) -> Result<Arc<dyn Task>>)] = &[
    ("lift", |c| Ok(Arc::new(lift::Lift::new(c)?))),
    ("kick", |c| Ok(Arc::new(kick::Kick::new(c)?))),
    ("pour", |c| Ok(Arc::new(pour::Pour::new(c)?))),
    ("stir", |c| Ok(Arc::new(stir::Stir::new(c)?))),
    ("sweep", |c| Ok(Arc::new(sweep::Sweep::new(c)?))),
    ("cut", |c| Ok(Arc::new(cut::Cut::new(c)?))),
];

/// The shipped tasks, in the order tables list them.
pub const TASKS: &[&str] = &["lift", "kick", "pour", "stir", "sweep", "cut"];

/// Loads a task file and builds its task by `name`.
pub fn load(path: &Path) -> Result<Arc<dyn Task>> {
    let cfg = TaskConfig::load(path)?;
    match REGISTRY.iter().find(|(n, _)| *n == cfg.name) {
        Some((_, make)) => make(cfg),
        None => {
            let known: Vec<&str> = REGISTRY.iter().map(|(n, _)| *n).collect();
            Err(Error::invalid(path, "name", format!("unknown task '{}' (implemented: {})", cfg.name, known.join(", "))))
        }
    }
}

/// `tasks/<name>.toml` of every shipped task.
pub fn shipped_paths() -> Vec<std::path::PathBuf> {
    TASKS.iter().map(|t| std::path::PathBuf::from(format!("tasks/{t}.toml"))).collect()
}

/// The object spec of instance `index` of `split`.
pub fn instance(cfg: &TaskConfig, split: Split, index: usize) -> Result<Arc<ObjectSpec>> {
    let list = cfg.objects.get(split);
    let inst = list.get(index).ok_or_else(|| {
        Error::invalid(&cfg.source, format!("objects.{}", split.name()), format!("has {} instances, asked for #{index}", list.len()))
    })?;
    let spec = families::build(&inst.family, inst.seed).expect("families validated at load");
    Ok(Arc::new(spec))
}

/// A prop by role from the task file.
pub fn prop(cfg: &TaskConfig, role: &str) -> Result<Arc<ObjectSpec>> {
    let inst = cfg.props.get(role).ok_or_else(|| Error::invalid(&cfg.source, format!("props.{role}"), format!("task '{}' needs this prop", cfg.name)))?;
    Ok(Arc::new(families::build(&inst.family, inst.seed).expect("families validated at load")))
}

/// Inner radius and height of an open vessel (a bowl, mug, pitcher): its floor disk's radius
/// and its top; `None` for anything without a floor disk.
pub fn vessel_size(spec: &ObjectSpec) -> Option<(f64, f64)> {
    let floor = spec.parts.iter().flat_map(|p| &p.geoms).find_map(|g| match g.prim {
        crate::sim::objects::Prim::Cylinder { radius, .. } if g.pose.translation.z < 0.01 => Some(radius),
        _ => None,
    })?;
    Some((floor, spec.z_range().1))
}

/// A prop that must be an open vessel, with its inner radius and height; an error naming the
/// task file and `props.<role>` otherwise.
pub fn vessel_prop(cfg: &TaskConfig, role: &str) -> Result<(Arc<ObjectSpec>, f64, f64)> {
    let spec = prop(cfg, role)?;
    let (r, h) = vessel_size(&spec).ok_or_else(|| Error::invalid(&cfg.source, format!("props.{role}"), format!("'{}' is not an open vessel (no floor disk)", spec.family)))?;
    Ok((spec, r, h))
}

/// The index of `spec`'s first part with `affordance`, or an error naming the task file.
pub fn required_part(cfg: &TaskConfig, spec: &ObjectSpec, affordance: &str) -> Result<usize> {
    spec.parts_with(affordance)
        .first()
        .copied()
        .ok_or_else(|| Error::invalid(&cfg.source, "objects", format!("{} has no part with the '{affordance}' affordance", spec.name)))
}

/// A position drawn uniformly from the task's initial box.
pub fn sample_xy(cfg: &TaskConfig, rng: &mut ChaCha8Rng) -> (f64, f64) {
    use rand::Rng;
    let i = &cfg.init;
    (rng.random_range(i.xy_min[0]..=i.xy_max[0]), rng.random_range(i.xy_min[1]..=i.xy_max[1]))
}
