//! The policy end to end: gradients reach every parameter, the gate's ablation is uniform,
//! checkpoints are checked on load, a policy trained on a few lift demos lifts the mug in
//! closed loop, episodes are reproducible at any thread count, NaN actions fail an episode,
//! DAgger's expert goes on from the policy's own grasp.

use crate::common;

use std::sync::{Arc, OnceLock};

use afford2act::config::SceneConfig;
use afford2act::config::task::Split;
use afford2act::jobs::train as suite;
use afford2act::jobs::{Setup, eval};
use afford2act::keypoints::{PerceptionSpec, PipelineConfig};
use afford2act::policy::train::TrainConfig;
use afford2act::policy::{Checkpoint, KeypointAgent, KeypointPolicy, PolicyConfig, k_eff};
use afford2act::render::{Backend, Renderer};
use afford2act::sim::Robot;
use afford2act::task::{self, Task};
use afford2act::types::{Agent, Decision, EpisodeRecord, Needs, Observation, Privileged, RolloutOptions, rollout};
use candle_core::{Device, Tensor};
use indicatif::ProgressBar;

fn setup() -> (Arc<dyn Task>, SceneConfig, Arc<Robot>) {
    let t = task::load(&common::path("tasks/lift.toml")).unwrap();
    let scene = SceneConfig::load(&t.config().scene_path()).unwrap();
    let robot = Arc::new(Robot::load(&scene.robot_path()).unwrap());
    (t, scene, robot)
}

fn perception() -> PerceptionSpec {
    PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: PipelineConfig::default() }
}

/// One lift policy for the whole file: 16 oracle-keypoint demos, the default schedule (the quick suite).
fn trained() -> &'static (Arc<Checkpoint>, Vec<f32>) {
    static CKPT: OnceLock<(Arc<Checkpoint>, Vec<f32>)> = OnceLock::new();
    CKPT.get_or_init(|| {
        let (t, scene, robot) = setup();
        let tc = TrainConfig::default();
        let c = suite::train_policy(&t, &scene, &robot, &perception(), PolicyConfig::default(), &tc, 16, &ProgressBar::hidden()).unwrap();
        let losses = c.meta.summary.losses.iter().map(|l| l.1).collect();
        (Arc::new(c), losses)
    })
}

fn batch(c: &PolicyConfig, b: usize) -> (Tensor, Tensor) {
    let n = b * c.tokens() * c.token_dim();
    let x: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
    (Tensor::from_vec(x, (b, c.tokens(), c.token_dim()), &Device::Cpu).unwrap(), Tensor::ones((b, 1), candle_core::DType::F32, &Device::Cpu).unwrap())
}

#[test]
fn every_parameter_gets_a_gradient() {
    for gating in [true, false] {
        let c = PolicyConfig { gating, ..PolicyConfig::default() };
        let p = KeypointPolicy::init(c.clone(), 3).unwrap();
        let (x, g) = batch(&c, 4);
        let out = p.forward(&x, &g).unwrap();
        let loss = (out.delta.sqr().unwrap().mean_all().unwrap() + out.grip.sqr().unwrap().mean_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        for (name, t) in p.params.iter() {
            // Without the gate its two parameters are unused, by design.
            if !gating && name.starts_with("gate.") {
                continue;
            }
            let gr = grads.get(t).unwrap_or_else(|| panic!("{name} has no gradient (gating {gating})"));
            let norm = gr.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0 && norm.is_finite(), "{name}: gradient norm {norm}");
        }
    }
}

#[test]
fn gating_off_is_uniform_and_k_eff_is_k() {
    let c = PolicyConfig { gating: false, ..PolicyConfig::default() };
    let p = KeypointPolicy::init(c.clone(), 1).unwrap();
    let (x, g) = batch(&c, 2);
    let w = p.forward(&x, &g).unwrap().gate.to_vec2::<f32>().unwrap();
    for row in &w {
        assert!(row.iter().all(|&v| (v - 1.0 / 19.0).abs() < 1e-6));
        assert!((k_eff(row) - 19.0).abs() < 1e-3);
    }
    // With the gate, weights are a distribution that depends on the input (once its weight is
    // not zero: the default zero start is uniform at the first step, see `policy::model`).
    let p = KeypointPolicy::init(PolicyConfig { gate_zero_init: false, ..PolicyConfig::default() }, 1).unwrap();
    let w = p.forward(&x, &g).unwrap().gate.to_vec2::<f32>().unwrap();
    assert!((w[0].iter().sum::<f32>() - 1.0).abs() < 1e-5);
    assert!(w[0].iter().zip(&w[0][1..]).any(|(a, b)| (a - b).abs() > 1e-6));
    assert!(k_eff(&w[0]) < 19.0);
}

#[test]
fn loss_falls_and_the_policy_lifts_the_mug_in_closed_loop() {
    let (ckpt, losses) = trained();
    let first: f32 = losses[..3].iter().sum::<f32>() / 3.0;
    let last: f32 = losses[losses.len() - 3..].iter().sum::<f32>() / 3.0;
    assert!(last < 0.5 * first, "training loss {first} -> {last}");
    let (t, scene, robot) = setup();
    let s = Setup { task: t, scene, robot };
    // Trained against untrained on the same ten seen seeds and instances: the learning must
    // show as a significant paired gain (one-sided McNemar exact, alpha 0.05: with none lost,
    // at least 5 gained). Ten episodes give the test its power: at the ~70 % this short
    // training reaches on seen mugs (the gate's reference), 5 or more of 10 is ~95 % likely.
    let n = 10;
    let trained = eval::evaluate_policy(&s, ckpt, "gated", &[Split::Seen], n, &ProgressBar::hidden()).unwrap();
    let untrained = Arc::new(Checkpoint { meta: ckpt.meta.clone(), policy: KeypointPolicy::init(ckpt.meta.policy.clone(), 99).unwrap() });
    let before = eval::evaluate_policy(&s, &untrained, "untrained", &[Split::Seen], n, &ProgressBar::hidden()).unwrap();
    let (mut gained, mut lost) = (0, 0);
    for (a, b) in trained.iter().zip(&before) {
        assert_eq!((a.record.seed, &a.record.instance), (b.record.seed, &b.record.instance), "paired episodes");
        match (a.record.success, b.record.success) {
            (true, false) => gained += 1,
            (false, true) => lost += 1,
            _ => {}
        }
    }
    let p = afford2act::eval::stats::mcnemar_one_sided(gained, lost);
    assert!(
        p < 0.05,
        "training gained {gained} and lost {lost} of {n} paired episodes (p = {p:.3}): {:?}",
        trained.iter().map(|r| (&r.record.subgoals, r.record.steps)).collect::<Vec<_>>()
    );
}

fn records(threads: usize) -> Vec<EpisodeRecord> {
    let (task, scene, robot) = setup();
    let s = Setup { task, scene, robot };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| eval::evaluate_policy(&s, &trained().0, "gated", &[Split::Unseen], 2, &ProgressBar::hidden()).unwrap()).into_iter().map(|r| r.record).collect()
}

#[test]
fn the_same_seed_reproduces_an_episode_record_at_any_thread_count() {
    let a = records(1);
    let b = records(2);
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    assert!(a.iter().all(|r| r.k_eff.len() == r.steps || r.error.is_some()));
    assert!(a[0].gates[0].len() == 19);
}

#[test]
fn training_is_deterministic() {
    let (t, scene, robot) = setup();
    let tc = TrainConfig { steps: 20, ..TrainConfig::default() };
    let run = || suite::train_policy(&t, &scene, &robot, &perception(), PolicyConfig::default(), &tc, 3, &ProgressBar::hidden()).unwrap().meta.summary.losses;
    assert_eq!(run(), run());
}

#[test]
fn truncated_or_mismatched_checkpoints_are_clear_errors() {
    let (ckpt, _) = trained();
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_ckpt_{}", std::process::id()));
    let stem = dir.join("lift");
    ckpt.save(&stem).unwrap();
    let back = Checkpoint::load(&stem).unwrap();
    assert_eq!(back.meta, ckpt.meta);
    // Truncated weights.
    let st = stem.with_extension("safetensors");
    let bytes = std::fs::read(&st).unwrap();
    std::fs::write(&st, &bytes[..bytes.len() / 2]).unwrap();
    let e = Checkpoint::load(&stem).err().expect("truncated file refused").to_string();
    assert!(e.contains("lift.safetensors"), "{e}");
    std::fs::write(&st, &bytes).unwrap();
    // A K that does not match the reference's anchors.
    let js = stem.with_extension("json");
    let text = std::fs::read_to_string(&js).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["policy"]["k_object"] = 12.into();
    std::fs::write(&js, serde_json::to_string(&v).unwrap()).unwrap();
    let e = Checkpoint::load(&stem).err().expect("wrong K refused").to_string();
    assert!(e.contains("lift.json") && e.contains("policy.k_object"), "{e}");
    // A head said to read the TCP pose, without the statistics to standardise it.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["policy"]["proprio"] = true.into();
    std::fs::write(&js, serde_json::to_string(&v).unwrap()).unwrap();
    let e = Checkpoint::load(&stem).err().expect("proprio without statistics refused").to_string();
    assert!(e.contains("lift.json") && e.contains("normalizer.proprio_mean"), "{e}");
    // A head said to read the clock, without its statistics.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["policy"]["clock"] = true.into();
    std::fs::write(&js, serde_json::to_string(&v).unwrap()).unwrap();
    let e = Checkpoint::load(&stem).err().expect("a clock without statistics refused").to_string();
    assert!(e.contains("lift.json") && e.contains("normalizer.proprio_mean") && e.contains("clock"), "{e}");
    // Held-phase proprioception on a head that reads none.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["policy"]["proprio_held"] = true.into();
    std::fs::write(&js, serde_json::to_string(&v).unwrap()).unwrap();
    let e = Checkpoint::load(&stem).err().expect("proprio_held without proprio refused").to_string();
    assert!(e.contains("lift.json") && e.contains("policy.proprio_held"), "{e}");
    // Its mirror likewise, and the two together (the TCP read in no phase).
    for held in [false, true] {
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["policy"]["proprio_open"] = true.into();
        if held {
            v["policy"]["proprio"] = true.into();
            v["policy"]["proprio_held"] = true.into();
        }
        std::fs::write(&js, serde_json::to_string(&v).unwrap()).unwrap();
        let e = Checkpoint::load(&stem).err().expect("proprio_open without proprio, or with proprio_held, refused").to_string();
        assert!(e.contains("lift.json") && e.contains("policy.proprio_open"), "{e}");
    }
    // A temporal-ensemble decay whose weights overflow over the chunk.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["policy"]["te_decay"] = 50.0.into();
    std::fs::write(&js, serde_json::to_string(&v).unwrap()).unwrap();
    let e = Checkpoint::load(&stem).err().expect("an overflowing te_decay refused").to_string();
    assert!(e.contains("lift.json") && e.contains("policy.te_decay"), "{e}");
    // Garbage JSON.
    std::fs::write(&js, "{ not json").unwrap();
    assert!(Checkpoint::load(&stem).err().unwrap().to_string().contains("lift.json"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A broken policy: the keypoint agent's perception, then NaN.
struct NanAgent(KeypointAgent);

impl Agent for NanAgent {
    fn reset(&mut self) {
        self.0.reset()
    }
    fn needs(&self) -> Needs {
        self.0.needs()
    }
    fn act(&mut self, obs: &Observation, p: Option<&mut dyn Privileged>) -> afford2act::Result<Decision> {
        let mut s = self.0.act(obs, p)?;
        if obs.t > 1.0 {
            s.action.ee_delta[2] = f32::NAN;
        }
        Ok(s)
    }
}

#[test]
fn a_nan_action_fails_the_episode_without_a_crash() {
    let (t, scene, robot) = setup();
    let mut agent = NanAgent(KeypointAgent::new(trained().0.clone()).unwrap());
    let mut renderer = Renderer::new(Backend::Auto).unwrap();
    let mut env = afford2act::task::SimEnv::new(t, &scene, robot, Some(&mut renderer));
    let r = rollout(&mut env, &mut agent, &RolloutOptions::new(Split::Seen, 0, 7).variant("nan"), &mut ()).unwrap().record;
    assert!(!r.success);
    let e = r.error.expect("error recorded");
    assert!(e.contains("ee_delta[2]") && e.contains("NaN"), "{e}");
    assert!(r.steps > 5 && r.steps < 20, "stopped at step {}", r.steps);
}

#[cfg(feature = "rerun")]
#[test]
fn a_recorded_episode_is_a_rerun_file_with_every_step() {
    let (t, scene, robot) = setup();
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_rrd_{}", std::process::id()));
    let path = dir.join("lift.rrd");
    let mut rec = afford2act::viz::Recording::create(&path).unwrap();
    let mut agent = KeypointAgent::new(trained().0.clone()).unwrap();
    let mut renderer = Renderer::new(Backend::Auto).unwrap();
    let mut logged = 0;
    let mut env = afford2act::task::SimEnv::new(t, &scene, robot, Some(&mut renderer));
    let mut hook = eval::Recorder(|v: &afford2act::viz::StepView| {
        assert_eq!(v.step, logged);
        assert_eq!(v.agent.first_frame().is_some(), logged == 0);
        logged += 1;
        rec.log_step(v)
    });
    let r = rollout(&mut env, &mut agent, &RolloutOptions::new(Split::Seen, 1, 11).variant("gated"), &mut hook).unwrap().record;
    drop(hook);
    rec.finish().unwrap();
    assert_eq!(logged, r.steps);
    let bytes = std::fs::read(&path).unwrap();
    // The rrd stream header, then one camera frame per step (224×224 RGB, compressed).
    assert!(bytes.starts_with(b"RRF2"), "{:?}", &bytes[..8]);
    assert!(bytes.len() > 5_000 * r.steps, "{} bytes for {} steps", bytes.len(), r.steps);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Without the `rerun` feature `eval --record` stops before any episode, naming the feature and
/// the file, and writes nothing.
#[cfg(not(feature = "rerun"))]
#[test]
fn without_the_rerun_feature_record_is_refused_before_any_episode() {
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_norrd_{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_afford2act"))
        .args(["eval", "--checkpoint", common::path("results/quick/models/lift_gated").to_str().unwrap(), "--task", common::path("tasks/lift.toml").to_str().unwrap(), "--episodes", "1", "--out"])
        .arg(dir.join("eval"))
        .arg("--record")
        .arg(dir.join("x.rrd"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("--record") && err.contains("x.rrd") && err.contains("--features rerun"), "{err}");
    assert!(!dir.exists(), "nothing is written: {:?}", std::fs::read_dir(&dir).map(|d| d.count()));
}

#[test]
fn recorded_demos_replay_to_the_same_keypoint_trajectories() {
    let (t, scene, robot) = setup();
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_demos_{}", std::process::id()));
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_afford2act"))
        .args(["demos", "--task", common::path("tasks/lift.toml").to_str().unwrap(), "--split", "seen", "--n", "2", "--out", dir.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(st.success());
    let bar = ProgressBar::hidden();
    let (reference, live) = suite::demonstrations(&t, &scene, &robot, &perception(), 2, &TrainConfig::default(), &bar).unwrap();
    let (_, replayed) = suite::recorded_demonstrations(&t, &scene, &robot, &perception(), &dir, &bar).unwrap();
    assert_eq!(reference.anchors.len(), 15);
    assert_eq!(live.len(), 2);
    assert_eq!(serde_json::to_string(&live).unwrap(), serde_json::to_string(&replayed).unwrap());
    // A file of another task is refused by name.
    let kick = task::load(&common::path("tasks/kick.toml")).unwrap();
    let e = suite::recorded_demonstrations(&kick, &scene, &robot, &perception(), &dir, &bar).err().unwrap().to_string();
    assert!(e.contains("episode_000000.safetensors") && e.contains("task"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn dart_demos_run_perturbed_and_are_labelled_with_the_experts_corrections() {
    let (t, scene, robot) = setup();
    let bar = ProgressBar::hidden();
    let demos = |dart: f32| suite::demonstrations(&t, &scene, &robot, &perception(), 2, &TrainConfig { dart, ..TrainConfig::default() }, &bar).unwrap().1;
    let (clean, noisy) = (demos(0.0), demos(0.004));
    assert_eq!(serde_json::to_string(&noisy).unwrap(), serde_json::to_string(&demos(0.004)).unwrap(), "DART noise is seeded by the episode");
    assert_eq!(noisy.len(), 2, "the expert corrects 4 mm perturbations and still lifts the mug");
    let k = PolicyConfig::default().k_object;
    for (c, n) in clean.iter().zip(&noisy) {
        assert_eq!(c.seed, n.seed);
        // The gripper's keypoints follow the perturbed path, not the clean one ...
        let moved = c.frames.iter().zip(&n.frames).skip(1).take(10).any(|(a, b)| a.points[k..] != b.points[k..]);
        assert!(moved, "seed {}: DART did not change the executed steps", c.seed);
        // ... and the labels are the expert's answers from there, not the clean demo's.
        assert_ne!(c.actions[1..5], n.actions[1..5], "seed {}: the labels ignore the perturbation", c.seed);
    }
    let e = suite::demonstrations(&t, &scene, &robot, &perception(), 2, &TrainConfig { dart: f32::NAN, ..TrainConfig::default() }, &bar).err().unwrap().to_string();
    assert!(e.contains("DART"), "{e}");
}

#[test]
fn a_demo_tail_records_the_expert_past_its_goal_and_changes_nothing_before() {
    let (t, scene, robot) = setup();
    let bar = ProgressBar::hidden();
    let demos = |demo_tail: usize| suite::demonstrations(&t, &scene, &robot, &perception(), 2, &TrainConfig { demo_tail, ..TrainConfig::default() }, &bar).unwrap().1;
    let (short, long) = (demos(0), demos(12));
    let horizon = t.config().horizon;
    assert_eq!(short.len(), 2);
    for (s, l) in short.iter().zip(&long) {
        assert!(s.actions.len() < horizon, "seed {}: the untailed demo ends at its goal, before the horizon", s.seed);
        assert_eq!(l.actions.len(), (s.actions.len() + 12).min(horizon), "seed {}", s.seed);
        assert_eq!(l.frames.len(), l.actions.len());
        assert_eq!(serde_json::to_string(&l.actions[..s.actions.len()]).unwrap(), serde_json::to_string(&s.actions).unwrap(), "seed {}: the steps up to the goal are the same", s.seed);
    }
}

/// Keeps its agent's first action and ends the episode at the second step.
struct FirstAction(KeypointAgent, Option<afford2act::types::Action>);

impl Agent for FirstAction {
    fn needs(&self) -> Needs {
        self.0.needs()
    }
    fn reset(&mut self) {
        self.0.reset()
    }
    fn act(&mut self, obs: &Observation, p: Option<&mut dyn Privileged>) -> afford2act::Result<Decision> {
        if self.1.is_some() {
            return Err(afford2act::Error::Runtime("first action taken".into()));
        }
        let d = self.0.act(obs, p)?;
        self.1 = Some(d.action);
        Ok(d)
    }
}

#[test]
fn an_ensemble_acts_on_its_members_mean_and_survives_its_checkpoint() {
    let (ckpt, _) = trained();
    let (t, scene, robot) = setup();
    let single = ckpt.meta.policy.clone();
    // The trained network and an untrained one: their first actions differ widely.
    let members = [ckpt.policy.member(0).unwrap(), KeypointPolicy::init(single.clone(), 9).unwrap()];
    let joined = KeypointPolicy::join(single.clone(), &members).unwrap();
    assert_eq!((joined.config.members, joined.params.count()), (2, 2 * ckpt.policy.params.count()));
    let meta = afford2act::policy::checkpoint::CheckpointMeta { policy: joined.config.clone(), ..ckpt.meta.clone() };
    let ens = Checkpoint { meta, policy: joined };
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_ensemble_{}", std::process::id()));
    let stem = dir.join("lift");
    ens.save(&stem).unwrap();
    let back = Arc::new(Checkpoint::load(&stem).unwrap());
    assert_eq!(back.meta.policy.members, 2);
    let mut renderer = Renderer::new(Backend::Auto).unwrap();
    let mut env = afford2act::task::SimEnv::new(t, &scene, robot, Some(&mut renderer));
    let mut first = |c: Arc<Checkpoint>| {
        let mut a = FirstAction(KeypointAgent::new(c).unwrap(), None);
        // The spy's stop at the second step is the rollout's error.
        let _ = rollout(&mut env, &mut a, &RolloutOptions::new(Split::Seen, 0, 11).variant("ensemble"), &mut ());
        a.1.expect("a first action")
    };
    let m: Vec<_> = members.iter().map(|p| first(Arc::new(Checkpoint { meta: ckpt.meta.clone(), policy: p.member(0).unwrap() }))).collect();
    let e = first(back.clone());
    assert!((m[0].ee_delta[0] - m[1].ee_delta[0]).abs() > 1e-4, "the members agree: {m:?}");
    for k in 0..6 {
        let mean = 0.5 * (m[0].ee_delta[k] + m[1].ee_delta[k]);
        assert!((e.ee_delta[k] - mean).abs() < 1e-6, "ee_delta[{k}]: ensemble {} vs members' mean {mean}", e.ee_delta[k]);
    }
    assert!((e.gripper - 0.5 * (m[0].gripper + m[1].gripper)).abs() < 1e-6);
    // A member's tensors missing from the file are named.
    let st = stem.with_extension("safetensors");
    ckpt.policy.params.save(&st).unwrap();
    let err = Checkpoint::load(&stem).err().expect("an ensemble file without member 1 refused").to_string();
    assert!(err.contains("lift.safetensors") && err.contains("m1.embed.w"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_dagger_expert_goes_on_from_the_policys_own_grasp() {
    // The trained policy closes on the handle wherever its approach ends, often a centimetre
    // from the expert's grasp point; the expert, whose own approach never reached its 3 mm
    // tolerance, must not label "open, go to my grasp point" for the rest of the episode.
    let (ckpt, _) = trained();
    let (t, scene, robot) = setup();
    let on = afford2act::data::trajectories::collect_on_policy(&t, &scene, &robot, ckpt, 3, 10_000, &ProgressBar::hidden()).unwrap();
    let mut held = 0;
    for ep in &on {
        let n = ep.frames.len();
        // Held: the policy's gripper closed over the last 10 steps.
        if n > 30 && ep.frames[n - 10..].iter().all(|f| f.gripper > 0.9) {
            held += 1;
            let open = ep.actions[n - 10..].iter().filter(|a| a[6] < 0.5).count();
            assert_eq!(open, 0, "seed {}: the expert labels a release of the policy's grasp", ep.seed);
        }
    }
    assert!(held >= 2, "the policy held the mug in {held} of 3 episodes");
}
