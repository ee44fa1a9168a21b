//! The shared vocabulary at the bottom of the crate: what an agent sees (`Observation`) and
//! does (`Action`), the Gymnasium-shaped `Env` that the simulator, the emulated robot and the
//! real UR3e implement, the `Agent` that acts in it, and the one `rollout` loop that joins
//! them. It imports nothing above `math` and `error`; `sim`, `task`, `keypoints`, `policy`,
//! `render` and `real` build on it, never on each other sideways against the data flow.

pub mod appearance;
pub mod camera;
pub mod frame;
mod rollout;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::math::Iso;

pub use camera::{Camera, Intrinsics, Projection, look_at};
pub use frame::Frame;
pub use rollout::{EpisodeRecord, Hooks, OnError, Rollout, RolloutOptions, StepTimes, rollout};

/// Which object instances an episode draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Seen,
    Unseen,
    Novel,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Seen, Split::Unseen, Split::Novel];
    pub fn name(&self) -> &'static str {
        match self {
            Split::Seen => "seen",
            Split::Unseen => "unseen",
            Split::Novel => "novel",
        }
    }
}

/// What kind of new a novel-split instance is (the task file names it; `task::hygiene`
/// checks the claim). *Policy-novel*: absent from this task's demonstrations (the paper's
/// novel category: its perception models are foundation models trained on broad data).
/// *Never-seen*: a family absent from every training set, the perception nets' renders
/// included.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Novelty {
    Policy,
    NeverSeen,
}

impl Novelty {
    pub fn name(&self) -> &'static str {
        match self {
            Novelty::Policy => "policy-novel",
            Novelty::NeverSeen => "never-seen",
        }
    }
}

/// What a policy outputs each control step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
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

    /// The action as the 7 numbers demonstrations store: `ee_delta` then `gripper`.
    pub fn to_array(&self) -> [f32; 7] {
        let d = self.ee_delta;
        [d[0], d[1], d[2], d[3], d[4], d[5], self.gripper]
    }

    pub fn from_array(a: [f32; 7]) -> Self {
        Action { ee_delta: std::array::from_fn(|k| a[k]), gripper: a[6] }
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
    /// Affordances that hold on only part of the part's surface.
    pub regions: Vec<AffordanceRegion>,
    /// The object's pose in the base frame.
    pub pose: Iso,
}

impl PartTruth {
    /// Whether the affordance `label` (normalised) holds at the surface point `coord` of this
    /// part (`Frame::surface_coord`).
    pub fn affords(&self, label: &str, coord: Option<[f32; 3]>) -> bool {
        self.affordances.iter().any(|a| normalize_prompt(a) == label) || self.regions.iter().any(|r| normalize_prompt(&r.label) == label && coord.is_some_and(|c| r.contains(c)))
    }

    /// Whether any of this part's surface carries `label` (normalised).
    pub fn names(&self, label: &str) -> bool {
        self.affordances.iter().chain(self.regions.iter().map(|r| &r.label)).any(|a| normalize_prompt(a) == label)
    }
}

/// An affordance on the band of a part's surface where the canonical coordinate on `axis`
/// (`Frame::surface_coord`, normalised to [0, 1] over the part) lies in `[from, to]`: the
/// strip along cut's seam, say, which is a face's edge rather than a whole part.
#[derive(Debug, Clone, PartialEq)]
pub struct AffordanceRegion {
    pub label: String,
    pub axis: usize,
    pub from: f32,
    pub to: f32,
}

impl AffordanceRegion {
    pub fn contains(&self, coord: [f32; 3]) -> bool {
        coord.get(self.axis).is_some_and(|&v| v >= self.from && v <= self.to)
    }
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct GroundTruth {
    pub parts: Vec<PartTruth>,
    /// Base-frame points at what the task's scripted expert reads and what varies at reset
    /// (object and prop centres, sweep's zone and crumbs, …; `TaskSpec::expert_reads`): the
    /// observability diagnostic's privileged input (`PipelineConfig::privileged`), never a
    /// policy's in the benchmark proper.
    pub state: Vec<Point3<f64>>,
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
    /// Empty (0 × 0) when the agent asked for no frames (`Needs::frames`: scripted experts).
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

/// The rubric's latch: the control step at which each sub-goal was first reached. Sub-goals
/// form a chain, read as the paper's semantic trajectory: one counts only once every earlier
/// one has (it may be reached in the same step), and the last is the task's physical outcome.
/// Diagnostics (e.g. kick's `reach_behind`, an expert-specific waypoint) are latched on their
/// own and count neither for the chain nor for success.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Rubric {
    pub names: Vec<String>,
    pub first_step: Vec<Option<usize>>,
    /// Per entry: a diagnostic rather than a link of the chain.
    pub diagnostic: Vec<bool>,
}

impl Rubric {
    /// A chain of sub-goals, no diagnostics.
    pub fn new(names: &[&str]) -> Self {
        Rubric::with_diagnostics(names, &[])
    }

    /// The chain's sub-goals, then the diagnostics (`latch` reads conditions in this order).
    pub fn with_diagnostics(chain: &[&str], diagnostics: &[&str]) -> Self {
        let names: Vec<String> = chain.iter().chain(diagnostics).map(|s| s.to_string()).collect();
        let diagnostic = (0..names.len()).map(|i| i >= chain.len()).collect();
        Rubric { first_step: vec![None; names.len()], names, diagnostic }
    }

    pub fn latch(&mut self, conds: &[bool], step: usize) {
        let mut earlier = true;
        for (i, f) in self.first_step.iter_mut().enumerate() {
            let c = conds.get(i) == Some(&true);
            let diagnostic = self.diagnostic.get(i) == Some(&true);
            if c && f.is_none() && (earlier || diagnostic) {
                *f = Some(step);
            }
            if !diagnostic {
                earlier &= f.is_some();
            }
        }
    }

    pub fn reached(&self) -> Vec<bool> {
        self.first_step.iter().map(|f| f.is_some()).collect()
    }

    /// The names of the diagnostics.
    pub fn diagnostics(&self) -> Vec<String> {
        self.names.iter().zip(&self.diagnostic).filter(|(_, d)| **d).map(|(n, _)| n.clone()).collect()
    }

    /// Every link of the chain reached, so the outcome (the last) too. An environment without
    /// a rubric (a real robot) never completes one.
    pub fn complete(&self) -> bool {
        let mut chain = self.first_step.iter().zip(&self.diagnostic).filter(|(_, d)| !**d).peekable();
        chain.peek().is_some() && chain.all(|(f, _)| f.is_some())
    }
}

/// What the environment reports with each observation (Gymnasium's `info`).
#[derive(Debug, Clone, Default)]
pub struct Info {
    /// Control steps taken so far in this episode.
    pub step: usize,
    /// The latched sub-goals (empty where nothing scores the episode: a real robot).
    pub rubric: Rubric,
    /// Wall time of this call spent rendering and in physics (or on the wire), in ms; not
    /// reproducible, so kept out of episode records.
    pub render_ms: f64,
    pub physics_ms: f64,
}

/// One `reset` or `step` result, in Gymnasium's shape.
#[derive(Debug, Clone)]
pub struct Step {
    pub observation: Observation,
    /// The episode reached its goal (every sub-goal) or ended by itself.
    pub terminated: bool,
    /// The horizon was used up.
    pub truncated: bool,
    pub info: Info,
}

/// What an agent needs from the environment's observations (Gymnasium's reset `options`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Needs {
    /// Render the camera at all (scripted experts act on privileged state alone).
    pub frames: bool,
    /// Ground-truth buffers with the first frame, and with every later one (oracle backends).
    pub truth_first: bool,
    pub truth_tracking: bool,
    /// With `truth_tracking`, later frames carry only metric depth besides the ground truth
    /// (no colour image, ids or surface coordinates): all that the exact-track oracle reads,
    /// at about half a software rasteriser's cost. Its depth is the full frame's, bit for bit.
    pub tracking_depth_only: bool,
    /// The privileged channel (`Env::privileged`): scripted experts only.
    pub privileged: bool,
    /// Metric depth with every frame, as a depth camera gives it (`Frame::depth`, none of the
    /// ground-truth ids): for policies whose tokens carry their keypoints' depth.
    pub depth: bool,
}

/// Which episode to start: the instance of a split, and what the agent needs observed. A real
/// robot's episode is whatever stands in front of it, so it reads `needs` only.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResetOptions {
    pub split: Split,
    pub instance: usize,
    pub needs: Needs,
}

/// Which episode ran, for its record.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeId {
    pub task: String,
    pub split: Option<Split>,
    pub instance: String,
    /// What the task file says a novel instance is new to.
    pub novelty: Option<Novelty>,
    pub seed: u64,
}

/// The one channel to privileged simulator state. Only scripted experts (and, through
/// `Observation::truth`, the oracle perception backends) read the simulator's truth.
pub trait Privileged {
    /// The task's scripted expert's action for the current state.
    fn expert_action(&mut self) -> Result<Action>;
}

/// An environment in Gymnasium's shape.
pub trait Env {
    /// Starts an episode from `seed` and returns its first observation.
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> Result<Step>;
    /// Applies one action for one control period and observes the result.
    fn step(&mut self, action: &Action) -> Result<Step>;
    /// Which episode is running.
    fn episode(&self) -> EpisodeId;
    /// The privileged channel; `None` where there is no simulator behind the environment.
    fn privileged(&mut self) -> Option<&mut dyn Privileged> {
        None
    }
}

/// One decision of an agent, with what reports show.
#[derive(Debug, Clone, Default)]
pub struct Decision {
    pub action: Action,
    /// Gate weights ŵ over the keypoint tokens (empty for agents without a gate).
    pub gate: Vec<f32>,
    pub perception_ms: f64,
    pub policy_ms: f64,
}

impl Decision {
    pub fn new(action: Action) -> Self {
        Decision { action, ..Default::default() }
    }

    pub fn k_eff(&self) -> f32 {
        k_eff(&self.gate)
    }
}

/// Effective number of tokens of gate weights `w`: 1 / Σ w² (the paper's K_eff).
pub fn k_eff(w: &[f32]) -> f32 {
    let s: f32 = w.iter().map(|x| x * x).sum();
    if s > 0.0 { 1.0 / s } else { 0.0 }
}

/// Observations in, actions out: a policy, a scripted expert, a replay of recorded actions.
pub trait Agent: Send {
    /// What the agent needs observed (asked once, before each episode).
    fn needs(&self) -> Needs;
    /// Forget the episode (the next observation is a first frame).
    fn reset(&mut self);
    /// The next action; `privileged` is given to agents whose `needs` ask for it.
    fn act(&mut self, obs: &Observation, privileged: Option<&mut dyn Privileged>) -> Result<Decision>;
}

impl<A: Agent + ?Sized> Agent for Box<A> {
    fn needs(&self) -> Needs {
        (**self).needs()
    }

    fn reset(&mut self) {
        (**self).reset()
    }

    fn act(&mut self, obs: &Observation, privileged: Option<&mut dyn Privileged>) -> Result<Decision> {
        (**self).act(obs, privileged)
    }
}

/// `cut_with`, `Cut With ` and `cut with` are one prompt.
pub fn normalize_prompt(p: &str) -> String {
    p.trim().to_lowercase().split(|c: char| c == '_' || c.is_whitespace()).filter(|s| !s.is_empty()).collect::<Vec<_>>().join("_")
}

#[cfg(test)]
mod tests {
    use super::{AffordanceRegion, PartTruth, Rubric};

    #[test]
    fn a_region_affordance_holds_only_on_its_band_of_the_part() {
        let band = AffordanceRegion { label: "Seam".into(), axis: 0, from: 0.8, to: 1.0 };
        let part = PartTruth { instance_id: 16, part_id: 1, object: "food_a".into(), family: "food".into(), part: "body".into(), affordances: vec!["food".into()], regions: vec![band], pose: crate::math::Iso::identity() };
        // The whole-part label holds everywhere, the band's only where x is in [0.8, 1].
        assert!(part.affords("food", Some([0.1, 0.5, 0.5])));
        assert!(part.affords("seam", Some([0.9, 0.2, 1.0])) && part.affords("seam", Some([0.8, 0.0, 0.0])));
        assert!(!part.affords("seam", Some([0.79, 0.5, 1.0])));
        assert!(!part.affords("seam", None), "no surface coordinate, no band");
        assert!(part.names("seam") && part.names("food") && !part.names("cut_with"));
    }

    #[test]
    fn sub_goals_count_only_after_every_earlier_one() {
        let mut r = Rubric::new(&["grasp", "tilted", "poured"]);
        // Beads in the bowl before the vessel was grasped or tilted: nothing counts.
        r.latch(&[false, false, true], 1);
        assert_eq!(r.reached(), vec![false, false, false]);
        r.latch(&[true, false, true], 2);
        assert_eq!(r.first_step, vec![Some(2), None, None]);
        // Tilted and poured in the same step both count, in order.
        r.latch(&[true, true, true], 5);
        assert_eq!(r.first_step, vec![Some(2), Some(5), Some(5)]);
        assert!(r.complete());
        // Latched: losing the grasp later undoes nothing.
        r.latch(&[false, false, false], 6);
        assert!(r.complete());
    }

    #[test]
    fn diagnostics_latch_alone_and_do_not_gate_success() {
        let mut r = Rubric::with_diagnostics(&["contact", "goal"], &["reach_behind"]);
        assert_eq!(r.diagnostics(), vec!["reach_behind".to_string()]);
        r.latch(&[false, false, true], 1);
        assert_eq!(r.first_step, vec![None, None, Some(1)]);
        let mut s = Rubric::with_diagnostics(&["contact", "goal"], &["reach_behind"]);
        s.latch(&[true, true, false], 3);
        assert!(s.complete(), "a policy that never visits the expert's waypoint still succeeds");
        assert_eq!(s.reached(), vec![true, true, false]);
        assert!(!Rubric::default().complete(), "no rubric, no success");
        assert!(!Rubric::with_diagnostics(&[], &["x"]).complete());
    }
}
