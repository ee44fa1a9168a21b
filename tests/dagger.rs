//! DAgger: the policy drives the episode, the scripted expert labels every state it reaches;
//! `learn` refits on the demonstrations and those episodes, and refuses rounds that would
//! leave the training seeds before it trains anything.

use crate::common;

use std::sync::Arc;

use afford2act::config::SceneConfig;
use afford2act::config::task::Split;
use afford2act::data::trajectories;
use afford2act::jobs::{Quiet, train};
use afford2act::keypoints::{PerceptionSpec, PipelineConfig};
use afford2act::policy::train::TrainConfig;
use afford2act::policy::{KeypointAgent, PolicyConfig};
use afford2act::render::Renderer;
use afford2act::sim::Robot;
use afford2act::task::{self, SimEnv, Task};
use afford2act::types::{Agent, Decision, Needs, Observation, Privileged, RolloutOptions, rollout};
use indicatif::ProgressBar;

fn setup() -> (Arc<dyn Task>, SceneConfig, Arc<Robot>, PerceptionSpec) {
    let t = task::load(&common::path("tasks/lift.toml")).unwrap();
    let scene = SceneConfig::load(&t.config().scene_path()).unwrap();
    let robot = Arc::new(Robot::load(&scene.robot_path()).unwrap());
    (t, scene, robot, PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: PipelineConfig::default() })
}

/// The policy alone, keeping the actions it executed.
struct Executed(KeypointAgent, Vec<[f32; 7]>);

impl Agent for Executed {
    fn needs(&self) -> Needs {
        self.0.needs()
    }
    fn reset(&mut self) {
        self.0.reset();
        self.1.clear();
    }
    fn act(&mut self, obs: &Observation, p: Option<&mut dyn Privileged>) -> afford2act::Result<Decision> {
        let d = self.0.act(obs, p)?;
        self.1.push(d.action.to_array());
        Ok(d)
    }
}

#[test]
fn dagger_episodes_run_the_policys_actions_under_the_experts_labels() {
    let (t, scene, robot, spec) = setup();
    let bar = ProgressBar::hidden();
    let (reference, demos) = train::demonstrations(&t, &scene, &robot, &spec, 3, &TrainConfig::default(), &bar).unwrap();
    // A barely trained policy: its actions are far from the expert's.
    let tc = TrainConfig { steps: 20, ..TrainConfig::default() };
    let ckpt = Arc::new(train::fit(t.as_ref(), &reference, &demos, &spec, PolicyConfig::default(), &tc, &|_, _, _| {}).unwrap());
    let seed = train::dagger_seed0(1, 2).unwrap();
    assert_eq!(seed, 10_000);
    let on = trajectories::collect_on_policy(&t, &scene, &robot, &ckpt, 2, seed, &bar).unwrap();
    assert_eq!(on.len(), 2, "every episode is kept, failed or not");
    assert_eq!((on[0].seed, on[1].seed), (10_000, 10_001));
    // The policy alone on the same reset: the same number of steps (its actions were the
    // ones executed), and actions other than the labels.
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut env = SimEnv::new(t.clone(), &scene, robot.clone(), Some(&mut r));
    let mut alone = Executed(KeypointAgent::new(ckpt.clone()).unwrap(), Vec::new());
    let rec = rollout(&mut env, &mut alone, &RolloutOptions::new(Split::Seen, 0, seed), &mut ()).unwrap().record;
    assert!(rec.error.is_none(), "{:?}", rec.error);
    assert_eq!(on[0].frames.len(), rec.steps);
    assert_eq!(on[0].actions.len(), rec.steps);
    let gap: f32 = on[0].actions.iter().zip(&alone.1).map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f32>()).sum();
    assert!(gap > 1e-3 * rec.steps as f32, "labels equal the executed actions (gap {gap})");
    // The labels are the expert's: at the reset, before the policy has moved anything, the
    // label equals the expert demonstration's first action on that seed; later the scene the
    // policy made differs from the expert's own.
    let expert = trajectories::collect(&t, &scene, &robot, &spec, &reference, 1, seed, &TrainConfig::default(), &bar).unwrap();
    assert_eq!(expert[0].actions[0], on[0].actions[0]);
    assert_eq!(expert[0].frames[0], on[0].frames[0]);
    assert_ne!(expert[0].frames[5], on[0].frames[5]);
}

#[test]
fn learn_refits_on_the_policy_episodes_and_holds_out_the_same_number_of_demos() {
    let (t, scene, robot, spec) = setup();
    let bar = ProgressBar::hidden();
    let (reference, demos) = train::demonstrations(&t, &scene, &robot, &spec, 4, &TrainConfig::default(), &bar).unwrap();
    let bc = TrainConfig { steps: 20, ..TrainConfig::default() };
    let plain = train::learn(&t, &scene, &robot, &reference, &demos, &spec, PolicyConfig::default(), &bc, &Quiet).unwrap();
    let tc = TrainConfig { dagger: 1, dagger_episodes: 3, ..bc.clone() };
    let c = train::learn(&t, &scene, &robot, &reference, &demos, &spec, PolicyConfig::default(), &tc, &Quiet).unwrap();
    let (s, p) = (&c.meta.summary, &plain.meta.summary);
    assert_eq!((s.policy_episodes, s.train_demos, s.val_demos), (3, 3 + p.train_demos, p.val_demos));
    assert!(s.samples > p.samples);
    assert_eq!((c.meta.train.dagger, c.meta.train.dagger_episodes), (1, 3));
    assert_eq!(p.policy_episodes, 0);
    // Ten rounds would run past the training seeds: refused before any training.
    let e = train::learn(&t, &scene, &robot, &reference, &demos, &spec, PolicyConfig::default(), &TrainConfig { dagger: 10, ..bc }, &Quiet).err().expect("refused").to_string();
    assert!(e.contains("DAgger round 10") && e.contains("training seeds"), "{e}");
}

