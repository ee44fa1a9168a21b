//! The simulator behind `Env`: a task episode in a rapier world, observed through the
//! renderer, its rubric latched after every step. And the two agents that read the
//! simulator's privileged state through `Env::privileged`: the scripted expert and, for
//! rubric checks, an agent that never moves.

use std::sync::Arc;
use std::time::Instant;

use rand_chacha::ChaCha8Rng;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::render::{Buffers, Renderer};
use crate::sim::view::{self, SceneView};
use crate::sim::{Robot, World};
use crate::task::{Task, TaskEpisode, episode};
use crate::types::{Action, Agent, Decision, Env, EpisodeId, Info, Needs, Novelty, Observation, Privileged, ResetOptions, Rubric, Step};

/// One running episode.
struct Running {
    world: World,
    task: Box<dyn TaskEpisode>,
    rng: ChaCha8Rng,
    rubric: Rubric,
    steps: usize,
    split: Split,
    novelty: Option<Novelty>,
    seed: u64,
    needs: Needs,
    view: Option<SceneView>,
    /// The renderer's mesh count before this episode uploaded its own (none: nothing uploaded).
    meshes: Option<usize>,
}

impl Privileged for Running {
    fn expert_action(&mut self) -> Result<Action> {
        self.task.expert(&self.world, &mut self.rng)
    }
}

/// A task in the simulator as an `Env`. One renderer serves many episodes: each episode's
/// meshes leave it when the next episode starts or the environment is dropped. Without a
/// renderer the environment serves agents that need no frames (scripted experts).
pub struct SimEnv<'a> {
    task: Arc<dyn Task>,
    scene: &'a SceneConfig,
    robot: Arc<Robot>,
    renderer: Option<&'a mut Renderer>,
    ep: Option<Running>,
}

impl<'a> SimEnv<'a> {
    pub fn new(task: Arc<dyn Task>, scene: &'a SceneConfig, robot: Arc<Robot>, renderer: Option<&'a mut Renderer>) -> Self {
        SimEnv { task, scene, robot, renderer, ep: None }
    }

    fn running(&self) -> &Running {
        self.ep.as_ref().expect("SimEnv: reset before use")
    }

    /// The episode's world (privileged: scoring, demonstrations and the emulated robot).
    /// Panics before the first `reset`.
    pub fn world(&self) -> &World {
        &self.running().world
    }

    pub fn rubric(&self) -> &Rubric {
        &self.running().rubric
    }

    /// Control steps taken in this episode.
    pub fn steps(&self) -> usize {
        self.running().steps
    }

    /// The task's named measures of the current state (`TaskSpec::measures`).
    pub fn measures(&self) -> Vec<(&'static str, f64)> {
        let ep = self.running();
        ep.task.measures(&ep.world)
    }

    /// This step's sub-goal conditions, not latched (what `render --task` prints).
    pub fn conditions(&mut self) -> Result<Vec<bool>> {
        let ep = self.ep.as_mut().ok_or_else(|| Error::Runtime("SimEnv: no episode (reset first)".into()))?;
        ep.task.evaluate(&ep.world)
    }

    /// Renders the current frame (and ground truth with `truth`, depth when the episode's agent
    /// asked for it); an error without a renderer.
    pub fn observe(&mut self, truth: bool) -> Result<Observation> {
        let depth = self.ep.as_ref().is_some_and(|e| e.needs.depth);
        self.observe_with(truth, depth)
    }

    /// `observe` with the depth image asked for or not (the emulated robot's camera).
    pub fn observe_with(&mut self, truth: bool, depth: bool) -> Result<Observation> {
        self.observe_buffers(view::buffers(truth, depth), truth)
    }

    /// The buffers `which` names, and the ground truth with `truth`.
    fn observe_buffers(&mut self, which: Buffers, truth: bool) -> Result<Observation> {
        let ep = self.ep.as_mut().ok_or_else(|| Error::Runtime("SimEnv: no episode (reset first)".into()))?;
        match (self.renderer.as_deref_mut(), ep.view.as_mut()) {
            (Some(r), Some(v)) => {
                let mut obs = view::observe_buffers(r, v, &ep.world, which, truth)?;
                if let Some(t) = obs.truth.as_mut() {
                    t.state = ep.task.expert_reads(&ep.world);
                }
                Ok(obs)
            }
            _ => Err(Error::Runtime("SimEnv: frames were not asked for (Needs::frames) or there is no renderer".into())),
        }
    }

    /// One control period: the action through IK and physics, the task's own physics, the
    /// rubric latched; no observation (the emulated robot renders only when its camera asks).
    pub fn advance(&mut self, action: &Action) -> Result<()> {
        let ep = self.ep.as_mut().ok_or_else(|| Error::Runtime("SimEnv: step before reset".into()))?;
        ep.world.control_step(action)?;
        // Late clutter comes into view with the first action (after the first frame).
        if ep.steps == 0 {
            ep.world.reveal_all();
        }
        ep.task.after_step(&mut ep.world);
        ep.steps += 1;
        let conds = ep.task.evaluate(&ep.world)?;
        ep.rubric.latch(&conds, ep.steps);
        Ok(())
    }

    fn end_episode(&mut self) {
        if let (Some(Running { meshes: Some(m), .. }), Some(r)) = (self.ep.take(), self.renderer.as_deref_mut()) {
            r.truncate_meshes(m);
        }
    }

    /// The episode's step, its frame rendered as the agent's needs ask for the `first` frame or
    /// a later one.
    fn current(&mut self, first: bool) -> Result<Step> {
        let t = Instant::now();
        let needs = self.running().needs;
        let frames = needs.frames;
        let observation = match (frames, first) {
            (false, _) => view::unrendered(self.world()),
            (true, true) => self.observe(needs.truth_first)?,
            (true, false) if needs.truth_tracking && needs.tracking_depth_only => self.observe_buffers(Buffers::Depth, true)?,
            (true, false) => self.observe(needs.truth_tracking)?,
        };
        let render_ms = if frames { t.elapsed().as_secs_f64() * 1e3 } else { 0.0 };
        let ep = self.running();
        Ok(Step {
            observation,
            terminated: ep.rubric.complete(),
            truncated: ep.steps >= self.task.config().horizon,
            info: Info { step: ep.steps, rubric: ep.rubric.clone(), render_ms, physics_ms: 0.0 },
        })
    }
}

impl Env for SimEnv<'_> {
    /// Resets the task for instance `options.instance` of `options.split` with `seed` (see
    /// `episode::reset`).
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> Result<Step> {
        self.end_episode();
        let (world, mut task, rng) = episode::reset(&self.task, self.scene, &self.robot, options.split, options.instance, seed)?;
        let mut rubric = Rubric::with_diagnostics(self.task.subgoals(), self.task.diagnostics());
        rubric.latch(&task.evaluate(&world)?, 0);
        let needs = options.needs;
        let (view, meshes) = match (needs.frames, self.renderer.as_deref_mut()) {
            (false, _) => (None, None),
            (true, Some(r)) => {
                let meshes = r.mesh_count();
                (Some(SceneView::new(r, &world)), Some(meshes))
            }
            (true, None) => return Err(Error::Runtime(format!("{}: the agent needs camera frames, but this environment has no renderer", self.task.config().name))),
        };
        let novelty = self.task.config().objects.get(options.split).get(options.instance).and_then(|i| i.novelty);
        self.ep = Some(Running { world, task, rng, rubric, steps: 0, split: options.split, novelty, seed, needs, view, meshes });
        self.current(true)
    }

    fn step(&mut self, action: &Action) -> Result<Step> {
        let t = Instant::now();
        self.advance(action)?;
        let physics_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut s = self.current(false)?;
        s.info.physics_ms = physics_ms;
        Ok(s)
    }

    fn episode(&self) -> EpisodeId {
        match &self.ep {
            Some(ep) => EpisodeId {
                task: self.task.config().name.clone(),
                split: Some(ep.split),
                instance: ep.world.object_spec(ep.task.state().main).name.clone(),
                novelty: ep.novelty,
                seed: ep.seed,
            },
            None => EpisodeId { task: self.task.config().name.clone(), ..Default::default() },
        }
    }

    fn privileged(&mut self) -> Option<&mut dyn Privileged> {
        self.ep.as_mut().map(|e| e as &mut dyn Privileged)
    }
}

impl Drop for SimEnv<'_> {
    fn drop(&mut self) {
        self.end_episode();
    }
}

/// The task's scripted expert: acts on privileged state. It needs no frames; `observing`
/// renders them anyway, for jobs that watch the expert's episodes (keypoint metrics, speed).
#[derive(Debug, Clone, Copy, Default)]
pub struct ExpertAgent {
    observe: Needs,
}

impl ExpertAgent {
    pub fn new() -> Self {
        ExpertAgent::default()
    }

    pub fn observing(observe: Needs) -> Self {
        ExpertAgent { observe }
    }
}

impl Agent for ExpertAgent {
    fn needs(&self) -> Needs {
        Needs { privileged: true, ..self.observe }
    }

    fn reset(&mut self) {}

    fn act(&mut self, _: &Observation, privileged: Option<&mut dyn Privileged>) -> Result<Decision> {
        let p = privileged.ok_or_else(|| Error::Runtime("the scripted expert needs the simulator's privileged state; this environment has none".into()))?;
        Ok(Decision::new(p.expert_action()?))
    }
}

/// An agent that never moves (for rubric sanity checks).
pub struct IdleAgent;

impl Agent for IdleAgent {
    fn needs(&self) -> Needs {
        Needs::default()
    }

    fn reset(&mut self) {}

    fn act(&mut self, _: &Observation, _: Option<&mut dyn Privileged>) -> Result<Decision> {
        Ok(Decision::new(Action::default()))
    }
}
