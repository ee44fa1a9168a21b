//! The observability diagnostic's privileged input: the points the expert reads reach the
//! observation, stand where the task put them, and join the object tokens, frame after frame.
//! And fixes a real robot can run: tokens that remember the first frame, a head that reads the
//! episode's clock.

use crate::common;

use std::sync::Arc;

use afford2act::config::SceneConfig;
use afford2act::config::task::Split;
use afford2act::jobs::keypoints as kpeval;
use afford2act::jobs::train;
use afford2act::keypoints::{PerceptionSpec, Pipeline, PipelineConfig};
use afford2act::policy::train::TrainConfig;
use afford2act::policy::{Checkpoint, KeypointAgent, PolicyConfig};
use afford2act::render::Renderer;
use afford2act::sim::Robot;
use afford2act::task::{self, SimEnv};
use afford2act::types::{Action, Env, Needs, ResetOptions, RolloutOptions, rollout};
use indicatif::ProgressBar;

#[test]
fn the_privileged_pipeline_adds_the_experts_state_points_as_object_tokens() {
    let t = task::load(&common::path("tasks/sweep.toml")).unwrap();
    let scene = SceneConfig::load(&t.config().scene_path()).unwrap();
    let robot = Arc::new(Robot::load(&scene.robot_path()).unwrap());
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut pipe = Pipeline::oracle(PipelineConfig { privileged: true, ..Default::default() }, "lk").unwrap();
    assert!(pipe.tracking_needs_truth(), "the state points are read from every frame's ground truth");
    let (reference, _) = kpeval::reference(&t, &scene, &robot, &mut pipe, &mut r).unwrap();
    let k = reference.anchors.len();
    let (zone_distance, pile_radius) = (t.config().param("zone_distance"), t.config().param("pile_radius"));
    let mut env = SimEnv::new(t, &scene, robot, Some(&mut r));
    let needs = Needs { frames: true, truth_first: true, truth_tracking: true, ..Needs::default() };
    let step = env.reset(300_007, &ResetOptions { split: Split::Seen, instance: 0, needs }).unwrap();
    let obs = &step.observation;
    let state = obs.truth.as_ref().unwrap().state.clone();
    // Brush and zone, a centre and an x-axis point each, then the crumbs' centroid and where
    // the pile started.
    assert_eq!(state.len(), 6);
    // (Poses come from the f32 physics engine: agreement to its precision.)
    for i in [0, 2] {
        assert!(((state[i + 1] - state[i]).norm() - 0.05).abs() < 1e-6, "axis point {i}: {state:?}");
    }
    // The task file puts the zone `zone_distance` ahead of the pile, the crumbs round it.
    assert!(((state[2].xy() - state[5].xy()).norm() - zone_distance).abs() < 1e-5, "{state:?}");
    assert!((state[4].xy() - state[5].xy()).norm() < pile_radius, "{state:?}");
    let first = pipe.start(obs, &reference).unwrap();
    assert_eq!((first.keypoints.n_object, first.keypoints.points.len()), (k + 6, k + 6 + 4));
    for (i, p) in state.iter().enumerate() {
        let pr = obs.camera.project(p).unwrap();
        let got = first.keypoints.points[k + i];
        assert!((got[0] - pr.u as f32).abs() < 1e-3 && (got[1] - pr.v as f32).abs() < 1e-3, "state point {i}: {got:?} vs ({}, {})", pr.u, pr.v);
        assert_eq!(first.keypoints.confidence[k + i], 1.0, "state point {i} is in view and exact");
    }
    // A later frame: the tokens are there again, read from that frame's state.
    let s = env.step(&Action { ee_delta: [0.0; 6], gripper: 0.0 }).unwrap();
    let (later, _) = pipe.step(&s.observation).unwrap();
    assert_eq!(later.n_object, k + 6);
    // Without ground truth (a real camera) the privileged pipeline refuses by name.
    let mut plain = s.observation.clone();
    plain.truth = None;
    let e = pipe.step(&plain).unwrap_err().to_string();
    assert!(e.contains("privileged") && e.contains("ground truth"), "{e}");
}

#[test]
fn a_privileged_policy_trains_saves_loads_and_runs_an_episode() {
    let t = task::load(&common::path("tasks/lift.toml")).unwrap();
    let scene = SceneConfig::load(&t.config().scene_path()).unwrap();
    let robot = Arc::new(Robot::load(&scene.robot_path()).unwrap());
    let spec = PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: PipelineConfig { privileged: true, ..Default::default() } };
    let tc = TrainConfig { steps: 20, ..TrainConfig::default() };
    let c = train::train_policy(&t, &scene, &robot, &spec, PolicyConfig::default(), &tc, 3, &ProgressBar::hidden()).unwrap();
    // Lift's expert reads the mug's pose alone: two state points after the 15 anchors.
    assert_eq!((c.meta.reference.anchors.len(), c.meta.policy.k_object, c.meta.perception.config.k_object), (15, 17, 15));
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_privileged_{}", std::process::id()));
    let stem = dir.join("lift");
    train::save(&c, &stem).unwrap();
    let loaded = Arc::new(Checkpoint::load(&stem).unwrap());
    assert!(loaded.meta.perception.reads_truth(), "never on a real camera");
    let mut agent = KeypointAgent::new(loaded).unwrap();
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut env = SimEnv::new(t, &scene, robot, Some(&mut r));
    let rec = rollout(&mut env, &mut agent, &RolloutOptions::new(Split::Seen, 0, 300_011).variant("privileged"), &mut ()).unwrap().record;
    assert!(rec.error.is_none() && rec.steps > 10, "{:?} after {} steps", rec.error, rec.steps);
    // A privileged checkpoint whose K does not exceed its anchors is refused by field.
    let js = stem.with_extension("json");
    let text = std::fs::read_to_string(&js).unwrap().replace("\"k_object\": 17", "\"k_object\": 15");
    std::fs::write(&js, text).unwrap();
    let e = Checkpoint::load(&stem).err().expect("refused").to_string();
    assert!(e.contains("policy.k_object") && e.contains("lift.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Trains a lift policy with `pc` (3 demos, 20 steps), saves and loads it, and returns the
/// trained checkpoint, the loaded one, and an episode on seed B after one on seed A beside a
/// fresh agent's on B: what an option that keeps per-episode state must make equal.
fn trained_and_replayed(pc: PolicyConfig, tag: &str, seeds: (u64, u64)) -> (Checkpoint, Arc<Checkpoint>, [afford2act::types::EpisodeRecord; 3]) {
    let t = task::load(&common::path("tasks/lift.toml")).unwrap();
    let scene = SceneConfig::load(&t.config().scene_path()).unwrap();
    let robot = Arc::new(Robot::load(&scene.robot_path()).unwrap());
    let spec = PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: PipelineConfig::default() };
    let tc = TrainConfig { steps: 20, ..TrainConfig::default() };
    let c = train::train_policy(&t, &scene, &robot, &spec, pc, &tc, 3, &ProgressBar::hidden()).unwrap();
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_{tag}_{}", std::process::id()));
    let stem = dir.join("lift");
    train::save(&c, &stem).unwrap();
    let loaded = Arc::new(Checkpoint::load(&stem).unwrap());
    let _ = std::fs::remove_dir_all(&dir);
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut env = SimEnv::new(t, &scene, robot, Some(&mut r));
    let opts = |seed| RolloutOptions::new(Split::Seen, 1, seed).variant(tag);
    let mut agent = KeypointAgent::new(loaded.clone()).unwrap();
    let a = rollout(&mut env, &mut agent, &opts(seeds.0), &mut ()).unwrap().record;
    let after_a = rollout(&mut env, &mut agent, &opts(seeds.1), &mut ()).unwrap().record;
    let fresh = rollout(&mut env, &mut KeypointAgent::new(loaded.clone()).unwrap(), &opts(seeds.1), &mut ()).unwrap().record;
    assert!(a.error.is_none() && fresh.error.is_none() && fresh.steps > 10, "{:?} / {:?}", a.error, fresh.error);
    (c, loaded, [a, after_a, fresh])
}

#[test]
fn a_since_start_policy_remembers_its_own_episodes_first_frame_and_no_other() {
    let pc = PolicyConfig { since_start: true, ..PolicyConfig::default() };
    let (c, loaded, [_, after_a, fresh]) = trained_and_replayed(pc.clone(), "since_start", (300_021, 300_022));
    assert!(c.meta.policy.since_start && c.meta.normalizer.feature_mean.len() == pc.token_dim());
    assert!(loaded.meta.policy.since_start, "the option survives the checkpoint");
    // A start frame carried over from the last episode would change every token, and so the gates.
    assert_eq!(after_a, fresh);
}

#[test]
fn a_clock_policy_reads_its_step_count_from_zero_in_every_episode() {
    let pc = PolicyConfig { clock: true, ..PolicyConfig::default() };
    let (c, loaded, [_, after_a, fresh]) = trained_and_replayed(pc.clone(), "clock", (300_023, 300_024));
    // The head reads one more global input, standardised with the demonstrations' steps: their
    // mean is past the first step and they spread over many.
    let n = &c.meta.normalizer;
    assert_eq!((pc.global_dim(), n.proprio_mean.len()), (2, 1));
    assert!(n.proprio_mean[0] > 5.0 && n.proprio_std[0] > 3.0, "clock statistics {:?} {:?}", n.proprio_mean, n.proprio_std);
    assert!(loaded.meta.policy.clock, "the option survives the checkpoint");
    // A clock carried over from the last episode would shift every decision, and so the gates.
    assert_eq!(after_a, fresh);
}
