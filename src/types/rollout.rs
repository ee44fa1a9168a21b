//! The one episode loop: reset, then the agent decides and the environment steps until the
//! episode terminates, is truncated, or an error ends it. Evaluation, demonstrations,
//! training data, benchmarks and deploy all run it; what they add goes through `Hooks`.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{Agent, Decision, Env, Observation, ResetOptions, Split, Step};
use crate::error::{Error, Result};

/// What happens to an error inside the loop (an agent, the environment). An invalid action
/// (NaN, inf) always ends the episode as failed with the reason recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnError {
    /// Return the error: a broken set-up fails the job instead of filling a table with errors.
    #[default]
    Propagate,
    /// End the episode with the reason recorded (a robot that faults or drops the connection
    /// still leaves its record).
    EndEpisode,
}

#[derive(Debug, Clone)]
pub struct RolloutOptions {
    pub reset: ResetOptions,
    pub seed: u64,
    /// The record's `variant` (e.g. `gated`, `no-gating`, `expert`).
    pub variant: String,
    /// Stop after this many steps even if the environment has not (default: its horizon).
    pub max_steps: Option<usize>,
    /// Keep stepping after the episode terminated (metrics that follow the whole motion).
    pub past_termination: bool,
    /// Steps taken after the goal was reached before the episode ends (within the horizon):
    /// a demonstration that finishes its motion instead of stopping the instant the rubric
    /// fires (`TrainConfig::demo_tail`). 0 ends at the goal.
    pub tail: usize,
    pub on_error: OnError,
}

impl RolloutOptions {
    /// Instance `instance` of `split` from `seed`; what is observed is the agent's `needs`.
    pub fn new(split: Split, instance: usize, seed: u64) -> Self {
        RolloutOptions { reset: ResetOptions { split, instance, needs: super::Needs::default() }, seed, variant: String::new(), max_steps: None, past_termination: false, tail: 0, on_error: OnError::Propagate }
    }

    pub fn variant(mut self, v: &str) -> Self {
        self.variant = v.into();
        self
    }
}

/// What a job adds to the loop; every method has a do-nothing default.
pub trait Hooks<E: ?Sized, A: ?Sized> {
    /// After `reset`.
    fn reset(&mut self, _env: &E, _step: &Step) -> Result<()> {
        Ok(())
    }
    /// After the agent decided on `obs` (control step `step`), before the action is checked
    /// and sent.
    fn decided(&mut self, _env: &E, _agent: &A, _step: usize, _obs: &Observation, _decision: &Decision) -> Result<()> {
        Ok(())
    }
    /// After the environment took the step.
    fn stepped(&mut self, _env: &E, _step: &Step, _decision: &Decision) -> Result<()> {
        Ok(())
    }
    /// Asked before every decision: end the episode now.
    fn stop(&mut self, _env: &E) -> bool {
        false
    }
}

impl<E: ?Sized, A: ?Sized> Hooks<E, A> for () {}

/// One episode's record: only what the seed determines, so byte-for-byte reproducible.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub task: String,
    /// Which agent (e.g. `gated`, `no-gating`, `expert`).
    pub variant: String,
    pub split: Split,
    pub instance: String,
    /// A novel instance's kind of novelty (`types::Novelty`); absent for seen and unseen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub novelty: Option<crate::types::Novelty>,
    pub seed: u64,
    /// The training seed of the policy that ran the episode, where a row's episodes are dealt
    /// to several trained policies (`bench`'s `train_seeds`); absent for one policy per row.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_seed: Option<u64>,
    pub success: bool,
    pub subgoal_names: Vec<String>,
    /// Which of `subgoal_names` are diagnostics, outside the ordered chain and success.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub diagnostics: Vec<String>,
    pub subgoals: Vec<bool>,
    pub first_step: Vec<Option<usize>>,
    pub steps: usize,
    /// Why the episode stopped early (e.g. a NaN action), if it did.
    pub error: Option<String>,
    pub k_eff_mean: f32,
    /// Per step: K_eff and the gate weights (rounded to 1e-4).
    pub k_eff: Vec<f32>,
    pub gates: Vec<Vec<f32>>,
}

/// Mean milliseconds per control step spent in each part of the loop (what the machine
/// determines, kept beside the record).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepTimes {
    pub task: String,
    pub variant: String,
    pub split: Split,
    pub seed: u64,
    pub render_ms: f64,
    pub perception_ms: f64,
    pub policy_ms: f64,
    pub physics_ms: f64,
    pub first_frame_ms: f64,
}

#[derive(Debug, Clone)]
pub struct Rollout {
    pub record: EpisodeRecord,
    pub times: StepTimes,
}

fn round4(v: f32) -> f32 {
    (v * 1e4).round() / 1e4
}

/// Runs one episode of `agent` in `env`.
pub fn rollout<E, A, H>(env: &mut E, agent: &mut A, opts: &RolloutOptions, hooks: &mut H) -> Result<Rollout>
where
    E: Env + ?Sized,
    A: Agent + ?Sized,
    H: Hooks<E, A> + ?Sized,
{
    let needs = agent.needs();
    let reset = ResetOptions { needs, ..opts.reset };
    agent.reset();
    let (mut k_eff, mut gates, mut error) = (Vec::new(), Vec::new(), None::<String>);
    let (mut render, mut perception, mut policy, mut physics, mut first_frame) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut steps = 0usize;
    let mut rubric = super::Rubric::default();
    let keep = |e: Error, steps: usize| -> Result<String> {
        match opts.on_error {
            OnError::Propagate => Err(e),
            OnError::EndEpisode => Ok(format!("step {steps}: {e}")),
        }
    };
    match env.reset(opts.seed, &reset) {
        Err(e) => error = Some(keep(e, 0)?),
        Ok(mut current) => {
            hooks.reset(env, &current)?;
            render += current.info.render_ms;
            rubric = current.info.rubric.clone();
            let limit = opts.max_steps.unwrap_or(usize::MAX);
            // Steps since the goal was reached (the step that reached it is the first).
            let mut after = current.terminated as usize;
            let ended = |s: &Step, after: usize| s.truncated || (s.terminated && after > opts.tail);
            while steps < limit && (opts.past_termination || !ended(&current, after)) && !hooks.stop(env) {
                let privileged = if needs.privileged { env.privileged() } else { None };
                let d = match agent.act(&current.observation, privileged) {
                    Ok(d) => d,
                    Err(e) => {
                        error = Some(keep(e, steps)?);
                        break;
                    }
                };
                if steps == 0 {
                    first_frame = d.perception_ms;
                } else {
                    perception += d.perception_ms;
                }
                policy += d.policy_ms;
                if !d.gate.is_empty() {
                    k_eff.push(round4(d.k_eff()));
                    gates.push(d.gate.iter().map(|&g| round4(g)).collect());
                }
                hooks.decided(env, agent, steps, &current.observation, &d)?;
                if let Err(e) = d.action.validate() {
                    error = Some(format!("step {steps}: refused a non-finite action: {e}"));
                    break;
                }
                let t = Instant::now();
                match env.step(&d.action) {
                    Ok(next) => {
                        steps += 1;
                        let wall = t.elapsed().as_secs_f64() * 1e3;
                        render += next.info.render_ms;
                        physics += (wall - next.info.render_ms).max(0.0);
                        rubric = next.info.rubric.clone();
                        hooks.stepped(env, &next, &d)?;
                        after += next.terminated as usize;
                        current = next;
                    }
                    Err(e) => {
                        error = Some(keep(e, steps)?);
                        break;
                    }
                }
            }
        }
    }
    let id = env.episode();
    let n = steps.max(1) as f64;
    let split = id.split.unwrap_or(opts.reset.split);
    let times = StepTimes {
        task: id.task.clone(),
        variant: opts.variant.clone(),
        split,
        seed: opts.seed,
        render_ms: render / n,
        perception_ms: perception / (steps.max(2) - 1) as f64,
        policy_ms: policy / n,
        physics_ms: physics / n,
        first_frame_ms: first_frame,
    };
    let record = EpisodeRecord {
        task: id.task,
        variant: opts.variant.clone(),
        split,
        instance: id.instance,
        novelty: id.novelty,
        seed: opts.seed,
        policy_seed: None,
        success: rubric.complete() && error.is_none(),
        subgoals: rubric.reached(),
        diagnostics: rubric.diagnostics(),
        subgoal_names: rubric.names,
        first_step: rubric.first_step,
        steps,
        error,
        k_eff_mean: round4(if k_eff.is_empty() { 0.0 } else { k_eff.iter().sum::<f32>() / k_eff.len() as f32 }),
        k_eff,
        gates,
    };
    Ok(Rollout { record, times })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Iso;
    use crate::types::{Action, Camera, EpisodeId, Frame, Info, Intrinsics, Needs, Privileged, Rubric};

    /// A 1-D world: the action's dx moves a point; the goal is reached at x ≥ 3; the horizon
    /// is 5 steps; a step with gripper > 0.5 fails (a "fault").
    struct Line {
        x: f32,
        steps: usize,
        rubric: Rubric,
    }

    impl Line {
        fn step_of(&self) -> Step {
            let observation = Observation {
                frame: Frame::empty(),
                camera: Camera { intrinsics: Intrinsics::from_vfov(1, 1, 60.0), pose: Iso::identity(), near: 0.1, far: 1.0 },
                q: vec![self.x as f64],
                tcp: Iso::identity(),
                gripper: 0.0,
                gripper_position: 0.0,
                ee_points: vec![],
                t: self.steps as f64,
                truth: None,
            };
            Step { observation, terminated: self.rubric.complete(), truncated: self.steps >= 5, info: Info { step: self.steps, rubric: self.rubric.clone(), ..Info::default() } }
        }
    }

    impl Env for Line {
        fn reset(&mut self, seed: u64, _: &ResetOptions) -> Result<Step> {
            (self.x, self.steps, self.rubric) = (seed as f32, 0, Rubric::new(&["moved", "goal"]));
            Ok(self.step_of())
        }
        fn step(&mut self, a: &Action) -> Result<Step> {
            if a.gripper > 0.5 {
                return Err(Error::Runtime("fault".into()));
            }
            self.x += a.ee_delta[0];
            self.steps += 1;
            self.rubric.latch(&[self.x != 0.0, self.x >= 3.0], self.steps);
            Ok(self.step_of())
        }
        fn episode(&self) -> EpisodeId {
            EpisodeId { task: "line".into(), split: None, instance: "point".into(), novelty: None, seed: 0 }
        }
    }

    /// Moves by `dx` each step; at step `bad` it sends `bad_action` instead.
    struct Mover {
        dx: f32,
        bad: usize,
        bad_action: Action,
        n: usize,
    }

    impl Agent for Mover {
        fn needs(&self) -> Needs {
            Needs::default()
        }
        fn reset(&mut self) {
            self.n = 0;
        }
        fn act(&mut self, _: &Observation, _: Option<&mut dyn Privileged>) -> Result<Decision> {
            self.n += 1;
            let a = if self.n - 1 == self.bad { self.bad_action } else { Action { ee_delta: [self.dx, 0.0, 0.0, 0.0, 0.0, 0.0], gripper: 0.0 } };
            Ok(Decision { action: a, gate: vec![0.5, 0.5], ..Decision::default() })
        }
    }

    #[derive(Default)]
    struct Count {
        resets: usize,
        decided: usize,
        stepped: usize,
    }

    impl<E: ?Sized, A: ?Sized> Hooks<E, A> for Count {
        fn reset(&mut self, _: &E, _: &Step) -> Result<()> {
            self.resets += 1;
            Ok(())
        }
        fn decided(&mut self, _: &E, _: &A, step: usize, _: &Observation, _: &Decision) -> Result<()> {
            assert_eq!(step, self.decided, "decisions are numbered by the steps taken");
            self.decided += 1;
            Ok(())
        }
        fn stepped(&mut self, _: &E, _: &Step, _: &Decision) -> Result<()> {
            self.stepped += 1;
            Ok(())
        }
    }

    fn line() -> Line {
        Line { x: 0.0, steps: 0, rubric: Rubric::default() }
    }

    fn mover(dx: f32) -> Mover {
        Mover { dx, bad: usize::MAX, bad_action: Action::default(), n: 0 }
    }

    fn opts() -> RolloutOptions {
        RolloutOptions::new(Split::Seen, 0, 0).variant("test")
    }

    #[test]
    fn an_episode_ends_on_success_or_at_the_horizon_and_records_the_rubric() {
        let mut hooks = Count::default();
        let r = rollout(&mut line(), &mut mover(1.0), &opts(), &mut hooks).unwrap().record;
        assert!(r.success && r.error.is_none());
        assert_eq!((r.steps, r.first_step.clone()), (3, vec![Some(1), Some(3)]));
        assert_eq!((hooks.resets, hooks.decided, hooks.stepped), (1, 3, 3));
        assert_eq!((r.k_eff.len(), r.k_eff_mean), (3, 2.0));
        assert_eq!(r.subgoal_names, vec!["moved", "goal"]);
        // Too slow to reach the goal: truncated at the horizon, a failure.
        let r = rollout(&mut line(), &mut mover(0.1), &opts(), &mut ()).unwrap().record;
        assert!(!r.success);
        assert_eq!(r.steps, 5);
        // A step limit below the horizon, and stepping on past success.
        let o = RolloutOptions { max_steps: Some(2), ..opts() };
        assert_eq!(rollout(&mut line(), &mut mover(1.0), &o, &mut ()).unwrap().record.steps, 2);
        let o = RolloutOptions { max_steps: Some(4), past_termination: true, ..opts() };
        let r = rollout(&mut line(), &mut mover(1.0), &o, &mut ()).unwrap().record;
        assert_eq!((r.steps, r.success), (4, true));
    }

    #[test]
    fn a_tail_keeps_stepping_after_the_goal_within_the_horizon() {
        // The goal (x ≥ 3) is reached at step 3 (x = 3.0); one step of tail ends at 4.
        let o = RolloutOptions { tail: 1, ..opts() };
        let r = rollout(&mut line(), &mut mover(1.0), &o, &mut ()).unwrap().record;
        assert_eq!((r.steps, r.success, r.first_step.clone()), (4, true, vec![Some(1), Some(3)]));
        // The horizon (5 steps) still ends the episode: 1.5 a step reaches the goal at step 2.
        let o = RolloutOptions { tail: 10, ..opts() };
        let r = rollout(&mut line(), &mut mover(1.5), &o, &mut ()).unwrap().record;
        assert_eq!((r.steps, r.success, r.first_step[1]), (5, true, Some(2)));
    }

    #[test]
    fn a_non_finite_action_ends_the_episode_before_it_is_sent() {
        let mut agent = Mover { bad: 1, bad_action: Action { ee_delta: [f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], gripper: 0.0 }, ..mover(1.0) };
        let mut env = line();
        let r = rollout(&mut env, &mut agent, &opts(), &mut ()).unwrap().record;
        assert!(!r.success);
        assert_eq!(r.steps, 1);
        assert_eq!(env.x, 1.0, "the NaN step never reached the environment");
        let e = r.error.unwrap();
        assert!(e.starts_with("step 1: refused a non-finite action") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn environment_errors_propagate_or_end_the_episode_as_asked() {
        let fault = Action { gripper: 1.0, ..Action::default() };
        let mut agent = Mover { bad: 2, bad_action: fault, ..mover(0.5) };
        let e = rollout(&mut line(), &mut agent, &opts(), &mut ()).unwrap_err().to_string();
        assert_eq!(e, "fault");
        let o = RolloutOptions { on_error: OnError::EndEpisode, ..opts() };
        let r = rollout(&mut line(), &mut agent, &o, &mut ()).unwrap().record;
        assert_eq!((r.steps, r.error.as_deref()), (2, Some("step 2: fault")));
        assert_eq!(r.first_step, vec![Some(1), None], "what was reached before the fault is kept");
    }
}
