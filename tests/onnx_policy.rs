//! The policy on onnxruntime: `scripts/export_onnx.py` writes the graph from a checkpoint's
//! weights; its outputs equal the native engine's within 1e-4 (gated and no-gating), a whole
//! closed-loop episode's actions agree step by step when both see the same observations, and
//! a model that breaks the contract, a corrupt file or a missing one is refused by name.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use afford2act::config::task::Split;
use afford2act::policy::native::NativePolicy;
use afford2act::policy::onnx::OnnxPolicy;
use afford2act::policy::{Checkpoint, KeypointAgent, Runtime};
use afford2act::render::{Backend, Renderer};
use afford2act::task::SimEnv;
use afford2act::types::{Agent, Decision, Needs, Observation, Privileged, RolloutOptions, rollout};

fn export(stem: &str, out: &Path) {
    let st = Command::new("python3").arg(common::path("scripts/export_onnx.py")).arg("--checkpoint").arg(common::path(stem)).arg("--out").arg(out).status().expect("python3 runs");
    assert!(st.success(), "export of {stem} failed (scripts/setup.sh installs onnx)");
}

/// A fresh scratch directory, removed when the guard drops (a failing test's too).
fn tmp(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(&format!("a2a_onnx_{name}_")).tempdir().unwrap()
}

/// Deterministic pseudo-random inputs in [-2, 2].
fn inputs(len: usize, seed: u32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(12345);
    (0..len)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32) * 4.0 - 2.0
        })
        .collect()
}

#[test]
fn exported_policies_match_the_native_engine() {
    let scratch = tmp("match");
    let dir = scratch.path().to_path_buf();
    // The shipped policies have the default 10-step action chunk; a single-step head (the
    // paper's, and the sweeps' pinned one) is exported too: the graph's heads follow the width.
    let mut single = Checkpoint::load(&common::path("results/quick/models/lift_gated")).unwrap();
    single.meta.policy.chunk = 1;
    single.policy = afford2act::policy::KeypointPolicy::init(single.meta.policy.clone(), 5).unwrap();
    let single_stem = dir.join("lift_chunk1");
    single.save(&single_stem).unwrap();
    let single_stem = single_stem.to_string_lossy().into_owned();
    // And a head that reads the TCP pose (10 global inputs) over since-start tokens.
    let mut wide = Checkpoint::load(&common::path("results/quick/models/lift_gated")).unwrap();
    (wide.meta.policy.proprio, wide.meta.policy.since_start) = (afford2act::policy::Proprio::Pose, true);
    wide.policy = afford2act::policy::KeypointPolicy::init(wide.meta.policy.clone(), 6).unwrap();
    let (f, norm) = (wide.meta.policy.token_dim(), &mut wide.meta.normalizer);
    (norm.feature_mean, norm.feature_std) = (vec![0.0; f], vec![1.0; f]);
    (norm.proprio_mean, norm.proprio_std) = (vec![0.0; 9], vec![1.0; 9]);
    let wide_stem = dir.join("lift_proprio");
    wide.save(&wide_stem).unwrap();
    let wide_stem = wide_stem.to_string_lossy().into_owned();
    // Single networks: an ensemble's raw forward is its members' (the graph's mean is checked
    // in closed loop below), so the no-gating one is cut's, not stir's or sweep's ensemble.
    for stem in ["results/quick/models/lift_gated", "results/paper/models/cut_no-gating", single_stem.as_str(), wide_stem.as_str()] {
        let ckpt = Checkpoint::load(&common::path(stem)).unwrap();
        let c = &ckpt.policy.config;
        assert_eq!(c.members, 1, "{stem}");
        assert_eq!(c.chunk(), if stem == single_stem { 1 } else { 10 }, "{stem}");
        // Cut's head reads the TCP pose too (while the gripper is open, since stop 61).
        assert_eq!(c.global_dim(), if stem == wide_stem || stem.contains("cut_") { 10 } else { 1 }, "{stem}");
        let onnx = dir.join(format!("{}.onnx", stem.replace('/', "_")));
        export(stem, &onnx);
        let native = NativePolicy::from_params(c, &ckpt.policy.params).unwrap();
        let mut ort = OnnxPolicy::load(&onnx, c).unwrap();
        for (batch, seed) in [(1, 1), (7, 2)] {
            let tokens = inputs(batch * c.tokens() * c.token_dim(), seed);
            let global = inputs(batch * c.global_dim(), seed + 10);
            let a = native.forward(&tokens, &global, batch).unwrap();
            let b = ort.forward(&tokens, &global, batch).unwrap();
            for (what, x, y) in [("delta", &a.delta, &b.delta), ("grip", &a.grip, &b.grip), ("gate", &a.gate, &b.gate)] {
                assert_eq!(x.len(), y.len(), "{stem} {what}");
                let worst = x.iter().zip(y).map(|(p, q)| (p - q).abs() / p.abs().max(1.0)).fold(0.0f32, f32::max);
                assert!(worst < 1e-4, "{stem} batch {batch} {what}: differs by {worst}");
            }
            if !c.gating {
                assert!(b.gate.iter().all(|g| (g - 1.0 / c.tokens() as f32).abs() < 1e-7), "uniform weights");
            }
        }
    }
}

/// Acts with the native agent and asks the ONNX one about the same observation.
struct Both {
    native: KeypointAgent,
    onnx: KeypointAgent,
    worst: f32,
    steps: usize,
}

impl Agent for Both {
    fn needs(&self) -> Needs {
        self.native.needs()
    }
    fn reset(&mut self) {
        self.native.reset();
        self.onnx.reset();
    }
    fn act(&mut self, obs: &Observation, _: Option<&mut dyn Privileged>) -> afford2act::Result<Decision> {
        let a = self.native.act(obs, None)?;
        let b = self.onnx.act(obs, None)?;
        let diff = a.action.ee_delta.iter().zip(&b.action.ee_delta).map(|(p, q)| (p - q).abs()).fold((a.action.gripper - b.action.gripper).abs(), f32::max);
        self.worst = self.worst.max(diff);
        self.steps += 1;
        Ok(a)
    }
}

/// One lift episode acted by the native agent on `ckpt`, the ONNX one on `onnx` asked the
/// same: (steps, the largest action difference).
fn side_by_side(ckpt: Arc<Checkpoint>, onnx: PathBuf, split: Split, instance: usize, seed: u64) -> (usize, f32) {
    let mut both = Both { native: KeypointAgent::on(ckpt.clone(), &Runtime::Native).unwrap(), onnx: KeypointAgent::on(ckpt, &Runtime::Onnx(onnx)).unwrap(), worst: 0.0, steps: 0 };
    let (task, scene, robot) = common::setup("lift");
    let mut r = Renderer::new(Backend::Auto).unwrap();
    let mut env = SimEnv::new(task, &scene, robot, Some(&mut r));
    rollout(&mut env, &mut both, &RolloutOptions::new(split, instance, seed), &mut ()).unwrap();
    (both.steps, both.worst)
}

#[test]
fn a_closed_loop_episode_gets_the_same_actions_on_onnxruntime() {
    let scratch = tmp("episode");
    let dir = scratch.path().to_path_buf();
    let stem = "results/quick/models/lift_gated";
    let onnx = dir.join("lift.onnx");
    export(stem, &onnx);
    let (steps, worst) = side_by_side(Arc::new(Checkpoint::load(&common::path(stem)).unwrap()), onnx, Split::Unseen, 1, 200_001);
    assert!(steps > 20, "{steps} steps");
    // Actions in m and rad per step (≤ a few cm) and the gripper command in [0, 1].
    assert!(worst < 1e-5, "largest action difference {worst}");
}

#[test]
fn an_exported_ensemble_acts_as_the_native_ensemble() {
    let scratch = tmp("ensemble");
    let dir = scratch.path().to_path_buf();
    let quick = Checkpoint::load(&common::path("results/quick/models/lift_gated")).unwrap();
    let single = quick.meta.policy.clone();
    let members = [quick.policy.member(0).unwrap(), afford2act::policy::KeypointPolicy::init(single.clone(), 8).unwrap()];
    let policy = afford2act::policy::KeypointPolicy::join(single, &members).unwrap();
    let meta = afford2act::policy::checkpoint::CheckpointMeta { policy: policy.config.clone(), ..quick.meta.clone() };
    let stem = dir.join("lift_ensemble");
    Checkpoint { meta, policy }.save(&stem).unwrap();
    let stem = stem.to_string_lossy().into_owned();
    let onnx = dir.join("lift_ensemble.onnx");
    export(&stem, &onnx);
    let ckpt = Arc::new(Checkpoint::load(std::path::Path::new(&stem)).unwrap());
    assert_eq!(ckpt.meta.policy.members, 2);
    let (steps, worst) = side_by_side(ckpt, onnx, Split::Seen, 0, 200_002);
    assert!(steps > 20, "{steps} steps");
    // The graph's mean delta and gate and the logit of the mean closing probability give the
    // native agent's mean actions.
    assert!(worst < 1e-5, "largest action difference {worst}");
}

#[test]
fn models_that_break_the_contract_or_the_file_are_refused_by_name() {
    let scratch = tmp("refuse");
    let dir = scratch.path().to_path_buf();
    let stem = "results/quick/models/lift_gated";
    let onnx = dir.join("lift.onnx");
    export(stem, &onnx);
    let ckpt = Checkpoint::load(&common::path(stem)).unwrap();
    // The graph of a K = 15 policy against a K = 10 architecture: the token count differs.
    let k10 = afford2act::policy::PolicyConfig { k_object: 10, ..ckpt.policy.config.clone() };
    let err = OnnxPolicy::load(&onnx, &k10).err().expect("refused").to_string();
    assert!(err.contains("lift.onnx") && err.contains("input 'tokens'") && err.contains("expected [?, 14, 10]"), "{err}");
    let corrupt = dir.join("corrupt.onnx");
    std::fs::write(&corrupt, b"\x08\x07not a model").unwrap();
    let err = OnnxPolicy::load(&corrupt, &ckpt.policy.config).err().expect("refused").to_string();
    assert!(err.contains("corrupt.onnx") && err.contains("not a loadable ONNX model"), "{err}");
    let err = OnnxPolicy::load(&dir.join("none.onnx"), &ckpt.policy.config).err().expect("refused").to_string();
    assert!(err.contains("none.onnx: no such ONNX model"), "{err}");
}
