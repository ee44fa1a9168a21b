//! The sweep job end to end on a small spec: an unsharded run, the same sweep in three shards
//! merged, and a run killed mid-way and restarted all write the same records and report, byte
//! for byte; test-time arms share the control's policy, train-time arms train their own, and a
//! second run trains nothing.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use afford2act::jobs::sweep::plan::Shard;
use afford2act::jobs::sweep::{SweepArgs, merge, run};
use afford2act::jobs::Quiet;

/// A fresh scratch directory, removed when the guard drops (a failing test's too).
fn tmp(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(&format!("a2a_sweep_{name}_")).tempdir().unwrap()
}

fn spec(dir: &Path) -> PathBuf {
    let root = std::env::current_dir().unwrap();
    let p = dir.join("small.toml");
    std::fs::write(&p, include_str!("data/small_sweep.toml.in").replace("@ROOT@", &root.display().to_string())).unwrap();
    p
}

fn args(spec: &Path, out: &Path, models: &Path, shard: Shard) -> SweepArgs {
    SweepArgs { spec: spec.into(), out: Some(out.into()), seed: None, shard, prompts: None, models: Some(models.into()), retrain: false, train_only: false }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    ["episodes.jsonl", "sweep.md", "sweep.csv", "sweep.json", "success.svg", "curve.svg"].iter().map(|f| (f.to_string(), std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}")))).collect()
}

fn lines(p: &Path) -> usize {
    std::fs::read_to_string(p).map(|t| t.lines().count()).unwrap_or(0)
}

#[test]
fn sharded_merged_and_resumed_sweeps_equal_the_unsharded_run() {
    let scratch = tmp("equal");
    let dir = scratch.path().to_path_buf();
    let spec = spec(&dir);
    let models = dir.join("models");
    let whole = dir.join("whole");
    run(&args(&spec, &whole, &models, Shard::ALL), &Quiet).unwrap();
    // Two policies: the control's (shared by the camera arm) and K = 5's.
    let cached: Vec<_> = std::fs::read_dir(&models).unwrap().filter_map(|e| e.ok()).filter(|e| e.path().extension().is_some_and(|x| x == "safetensors")).collect();
    assert_eq!(cached.len(), 2, "{cached:?}");
    let reference = files(&whole);
    let recs = afford2act::eval::report::read_records(&whole.join("episodes.jsonl")).unwrap();
    assert_eq!(recs.len(), 3 * 2 * 3);
    assert_eq!(recs.iter().map(|r| r.variant.as_str()).collect::<std::collections::BTreeSet<_>>().len(), 3);
    let report: serde_json::Value = serde_json::from_slice(&reference[3].1).unwrap();
    assert_eq!(report["control"], "default");
    assert!(report["rows"].as_array().unwrap().iter().any(|r| r["arm"] == "camera" && r["split"].is_null() && r["p"].is_number()));

    // Three shards, then merge: the same bytes. The merge refuses while a shard is missing.
    let sharded = dir.join("sharded");
    for i in 0..2 {
        run(&args(&spec, &sharded, &models, Shard { index: i, count: 3 }), &Quiet).unwrap();
    }
    let err = merge(&args(&spec, &sharded, &models, Shard::ALL)).unwrap_err().to_string();
    assert!(err.contains("are not recorded yet"), "{err}");
    run(&args(&spec, &sharded, &models, Shard { index: 2, count: 3 }), &Quiet).unwrap();
    merge(&args(&spec, &sharded, &models, Shard::ALL)).unwrap();
    assert_eq!(files(&sharded), reference);

    // The binary killed once a few episodes are on disk, then restarted: nothing lost or doubled.
    let killed = dir.join("killed");
    let bin = env!("CARGO_BIN_EXE_afford2act");
    let cmd = |out: &Path| {
        let mut c = Command::new(bin);
        c.args(["sweep", "--spec"]).arg(&spec).arg("--out").arg(out).arg("--models").arg(&models);
        c
    };
    let mut child = cmd(&killed).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap();
    let file = killed.join("episodes.jsonl");
    let t = Instant::now();
    while lines(&file) < 4 && t.elapsed() < Duration::from_secs(300) {
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = lines(&file);
    assert!((4..18).contains(&before), "killed after {before} of 18 episodes");
    // A line cut off mid-write is dropped and its episode run again.
    std::fs::OpenOptions::new().append(true).open(&file).and_then(|mut f| std::io::Write::write_all(&mut f, b"{\"task\":\"li")).unwrap();
    let out = cmd(&killed).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains(&format!("{before} of 18 episodes already recorded")) && text.contains("0 policies trained"), "{text}");
    assert_eq!(files(&killed), reference);

    // A finished sweep run again runs nothing and writes the same report.
    let again = cmd(&whole).output().unwrap();
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    assert!(String::from_utf8_lossy(&again.stdout).contains("0 episodes run now"), "{}", String::from_utf8_lossy(&again.stdout));
    assert_eq!(files(&whole), reference);

    // Another spec in the same folder is refused rather than mixed in.
    let other = dir.join("other.toml");
    std::fs::write(&other, std::fs::read_to_string(&spec).unwrap().replace("episodes = 3", "episodes = 2")).unwrap();
    let err = run(&args(&other, &whole, &models, Shard::ALL), &Quiet).unwrap_err().to_string();
    assert!(err.contains("made by a different sweep"), "{err}");
    let err = merge(&args(&other, &sharded, &models, Shard::ALL)).unwrap_err().to_string();
    assert!(err.contains("made by a different sweep"), "{err}");
}

#[test]
fn every_shipped_spec_loads_and_plans() {
    use afford2act::config::sweep::SweepSpec;
    use afford2act::jobs::sweep::plan::Plan;
    let mut n = 0;
    for e in std::fs::read_dir("sweeps").unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let spec = SweepSpec::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            let prompts = vec![("hold".to_string(), vec!["grab it".to_string()])];
            // A validation spec is the record of a choice, made with one network per arm before
            // stir's and sweep's task files asked for three: it trains an ensemble only where it
            // names one. (Test-seed specs report the current method and follow the task files
            // once re-run.)
            let named = spec.base.members.is_some() || spec.arms.iter().any(|a| a.members.is_some());
            // Cut's heading frame and seam keypoints (stop 59) likewise.
            let names = |f: &dyn Fn(&afford2act::config::sweep::Arm) -> bool| f(&spec.base) || spec.arms.iter().any(|a| f(a));
            let (named_frame, named_targets) = (names(&|a| a.heading_frame.is_some()), names(&|a| a.k_target.is_some() || a.tracker.is_some()));
            // And cut's TCP pose while the gripper is open (stop 61), where the spec does not
            // run pour: a `proprio = false` pin would take pour's held pose (stop 27) from it
            // too, so specs that run both follow both task files if re-run (README, Sweeps).
            let named_proprio = names(&|a| a.proprio.is_some() || a.proprio_open.is_some());
            let plan = Plan::new(spec, None, &prompts).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert!(!plan.jobs().is_empty(), "{}", p.display());
            if plan.seeds.name == "validation" && !named {
                for tp in &plan.tasks {
                    assert!(tp.models.iter().all(|m| m.policy.members == 1), "{}: {} trains an ensemble its spec does not name", p.display(), tp.setup.task.config().name);
                }
            }
            if plan.seeds.name == "validation" {
                for tp in &plan.tasks {
                    let task = tp.setup.task.config().name.clone();
                    assert!(named_frame || tp.models.iter().all(|m| !m.policy.heading_frame), "{}: {task} trains a heading frame its spec does not name", p.display());
                    assert!(named_targets || tp.models.iter().all(|m| m.perception.config.k_target == 0), "{}: {task} trains target keypoints its spec does not name", p.display());
                }
                let runs = |name: &str| plan.tasks.iter().any(|tp| tp.setup.task.config().name == name);
                for tp in plan.tasks.iter().filter(|tp| tp.setup.task.config().name == "cut" && !runs("pour")) {
                    assert!(named_proprio || tp.models.iter().all(|m| m.policy.proprio.is_off()), "{}: cut reads a proprioception its spec does not name", p.display());
                }
            }
            n += 1;
        }
    }
    assert!(n >= 9, "the shipped specs are {n}");
}

/// An arm that sets only `te_decay` runs the control's trained policy (no policy of its own)
/// with its own execution setting; a decay whose weights overflow is refused naming the arm.
#[test]
fn a_te_decay_arm_runs_the_controls_policy_and_a_bad_one_is_refused() {
    use afford2act::config::sweep::SweepSpec;
    use afford2act::jobs::sweep::plan::Plan;
    let scratch = tmp("te_decay");
    let dir = scratch.path().to_path_buf();
    let root = std::env::current_dir().unwrap();
    let write = |k: &str| {
        let p = dir.join("te.toml");
        std::fs::write(&p, format!("name = \"te\"\ntasks = [\"{}/tasks/cut.toml\"]\nepisodes = 2\n[[arms]]\nname = \"default\"\n[[arms]]\nname = \"newest\"\nte_decay = {k}\n", root.display())).unwrap();
        SweepSpec::load(&p).unwrap()
    };
    let plan = Plan::new(write("-0.5"), None, &[]).unwrap();
    let tp = &plan.tasks[0];
    assert_eq!(tp.models.len(), 1, "one trained policy for both arms");
    assert_eq!((tp.arms[0].model, tp.arms[1].model), (0, 0));
    assert_eq!((tp.arms[0].te_decay, tp.arms[1].te_decay), (None, Some(-0.5)));
    assert!(tp.arms[1].changes.contains("temporal ensemble k = -0.5"), "{}", tp.arms[1].changes);
    for bad in ["10.0", "nan"] {
        let err = Plan::new(write(bad), None, &[]).err().expect("refused").to_string();
        assert!(err.contains("te.toml") && err.contains("arms[1].te_decay"), "{bad}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A cached policy is keyed by the renderer that drew its demonstrations: llvmpipe through GL
/// and through Vulkan draw different pixels, so a policy trained under one is not reused under
/// the other (stop 58 found one that was).
#[test]
fn the_policy_cache_key_names_the_renderer() {
    use afford2act::config::sweep::SweepSpec;
    use afford2act::jobs::sweep::{models, plan::Plan};
    let plan = Plan::new(SweepSpec::load(Path::new("sweeps/k.toml")).unwrap(), None, &[]).unwrap();
    let (tp, dir) = (&plan.tasks[0], Path::new("cache"));
    let key = |r: &str| models::path(dir, tp, &tp.models[0], r).unwrap();
    let (gl, vk) = ("llvmpipe (LLVM 15.0.6, 256 bits) (Gl, Cpu), driver 4.5 (Core Profile) Mesa 22.3.6", "llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, Cpu), driver llvmpipe Mesa 22.3.6");
    assert_eq!(key(gl), key(gl));
    assert_ne!(key(gl), key(vk));
    let stem = key(vk);
    assert!(stem.parent() == Some(dir) && stem.file_name().unwrap().to_string_lossy().starts_with("lift-"), "{}", stem.display());
}

/// The paraphrase sweep runs only the phrases the learned affordance backend accepts: the arms
/// it drops are exactly those whose phrase `LearnedAffordance` refuses, and the rest run.
#[test]
fn the_paraphrase_sweep_drops_exactly_the_phrases_the_backend_refuses() {
    use afford2act::config::sweep::SweepSpec;
    use afford2act::jobs::sweep::plan::Plan;
    use afford2act::keypoints::learned::LearnedAffordance;
    let spec = || SweepSpec::load(std::path::Path::new("sweeps/paraphrase.toml")).unwrap();
    let full = Plan::new(spec(), None, &[]).unwrap();
    let mut aff = LearnedAffordance::load(std::path::Path::new(afford2act::keypoints::AFFORDANCE_MODEL), afford2act::keypoints::text::TextEncoder::installed().unwrap()).unwrap();
    let mut refused = Vec::new();
    let mut kept = 0;
    for tp in &full.tasks {
        let canonical = &tp.setup.task.config().prompts.canonical;
        for arm in &tp.arms {
            let phrases: Vec<&String> = arm.prompts.iter().flatten().filter(|p| !canonical.contains(p)).collect();
            match phrases.iter().any(|p| aff.embedding(p).is_err()) {
                true => refused.push(format!("{} / {}", tp.setup.task.config().name, arm.name)),
                false => kept += 1,
            }
        }
    }
    let mut plan = Plan::new(spec(), None, &[]).unwrap();
    let dropped = afford2act::jobs::sweep::drop_refused_phrases(&mut plan).unwrap();
    let names: Vec<String> = dropped.iter().map(|d| d.split(':').next().unwrap().to_string()).collect();
    assert_eq!(names, refused);
    assert!(dropped.iter().all(|d| d.contains("is ambiguous")), "{dropped:?}");
    assert_eq!(plan.tasks.iter().map(|t| t.arms.len()).sum::<usize>(), kept);
}
