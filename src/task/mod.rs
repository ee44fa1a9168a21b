//! The six tasks of the paper, one file each, with the same life cycle: `reset` (seeded),
//! a scripted `expert` on privileged state, per-step sub-goal conditions for the rubric, and
//! success. Tasks read the world only through `World`'s public state and act only through
//! `Action`s.

pub mod cut;
pub mod episode;
pub mod expert;
pub mod kick;
pub mod lift;
pub mod pour;
pub mod stir;
pub mod sweep;

use std::any::Any;
use std::path::Path;
use std::sync::Arc;

use rand_chacha::ChaCha8Rng;

use crate::config::task::{Split, TaskConfig};
use crate::env::Action;
use crate::error::{Error, Result};
use crate::math::Iso;
use crate::sim::objects::{ObjectSpec, families};
use crate::sim::{ObjectId, World};

pub use episode::{EpisodeResult, StepRecord, run_episode};

/// What a task keeps between steps of one episode.
pub struct TaskState {
    /// The object the task is about (mug, ball, knife, …).
    pub main: ObjectId,
    /// Props by role name (goal zone, bowl, food, …).
    pub props: Vec<(String, ObjectId)>,
    pub initial: Vec<Iso>,
    /// The expert's own per-episode state.
    pub expert: Box<dyn Any + Send>,
    /// Task-side memory for time-extended sub-goals (e.g. seconds held so far).
    pub timers: Vec<f64>,
}

impl TaskState {
    pub fn prop(&self, role: &str) -> ObjectId {
        self.props.iter().find(|(r, _)| r == role).map(|(_, id)| *id).expect("task created this prop")
    }
}

pub trait Task: Send + Sync {
    fn config(&self) -> &TaskConfig;
    /// Rubric sub-goals in order; the last is success.
    fn subgoals(&self) -> &'static [&'static str];
    /// Places the task's objects (the world already holds the robot at home).
    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<TaskState>;
    /// The scripted expert's next action (privileged state allowed).
    fn expert(&self, world: &World, st: &mut TaskState, rng: &mut ChaCha8Rng) -> Action;
    /// Discs `[x, y, radius]` of table the task needs clear beyond its objects' own footprints
    /// (where the arm will work), kept free of clutter at reset.
    fn keep_out(&self, _world: &World, _st: &TaskState) -> Vec<[f64; 3]> {
        Vec::new()
    }
    /// Task-specific physics after each control step (e.g. a bond that breaks under a blade).
    fn after_step(&self, _world: &mut World, _st: &mut TaskState) {}
    /// This step's sub-goal conditions (the rubric latches them).
    fn evaluate(&self, world: &World, st: &mut TaskState) -> Vec<bool>;
}

pub const TASKS: &[&str] = &["lift", "kick", "pour", "stir", "sweep", "cut"];

/// Loads a task file and builds its task by `name`.
pub fn load(path: &Path) -> Result<Arc<dyn Task>> {
    let cfg = TaskConfig::load(path)?;
    let task: Arc<dyn Task> = match cfg.name.as_str() {
        "lift" => Arc::new(lift::Lift::new(cfg)?),
        "kick" => Arc::new(kick::Kick::new(cfg)?),
        "pour" => Arc::new(pour::Pour::new(cfg)?),
        "stir" => Arc::new(stir::Stir::new(cfg)?),
        "sweep" => Arc::new(sweep::Sweep::new(cfg)?),
        "cut" => Arc::new(cut::Cut::new(cfg)?),
        other => {
            return Err(Error::invalid(path, "name", format!("unknown task '{other}' (implemented: {})", TASKS.join(", "))));
        }
    };
    Ok(task)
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
