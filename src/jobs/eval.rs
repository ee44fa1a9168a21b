//! `eval`: closed-loop episodes of a trained policy. The agent acts in the simulator from the
//! camera and robot state alone, the task's rubric scores it. Episodes run in parallel, each
//! from its own seed, with one renderer and agent per worker, and come back in (split, seed)
//! order, so the table is the same at any thread count.
//!
//! An episode record holds only what the seed determines (byte-for-byte reproducible); the
//! step-time breakdown, which the machine determines, is kept beside it.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use indicatif::ProgressBar;

use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::eval::protocol::SeedRange;
use crate::eval::report;
use crate::jobs::Setup;
use crate::policy::{Checkpoint, KeypointAgent, Runtime};
use crate::render::{Backend, Renderer};
use crate::task::SimEnv;
use crate::task::episode::Trace;
use crate::types::{Agent, Decision, Hooks, Observation, Rollout, RolloutOptions, rollout};
use crate::viz::StepView;

/// Policy evaluation seeds: the test range (`protocol::TEST_POLICY`).
pub const POLICY_SEED_BASE: u64 = crate::eval::protocol::TEST_POLICY.start;

/// `n` episodes per split on seeds `POLICY_SEED_BASE + i` (instances in turn), with one
/// renderer and agent per worker thread (`make_agent` builds them).
pub fn evaluate<A: Agent>(s: &Setup, make_agent: &(dyn Fn() -> Result<A> + Sync), variant: &str, splits: &[Split], n: usize, bar: &ProgressBar) -> Result<Vec<Rollout>> {
    evaluate_on(s, make_agent, variant, splits, n, crate::eval::protocol::TEST_POLICY, bar)
}

/// `evaluate` on the first `n` seeds of `seeds` (the validation range, where choices are made).
pub fn evaluate_on<A: Agent>(s: &Setup, make_agent: &(dyn Fn() -> Result<A> + Sync), variant: &str, splits: &[Split], n: usize, seeds: SeedRange, bar: &ProgressBar) -> Result<Vec<Rollout>> {
    episodes(s, &|| Ok(vec![make_agent()?]), &|_| 0, variant, splits, n, seeds, bar)
}

/// `evaluate_on` with several agents per worker: episode `i` of each split runs on agent
/// `pick(i)` of `make_agents()` (an agent carries its episode's tracks and chunk buffer, so
/// each worker holds its own).
#[allow(clippy::too_many_arguments)]
fn episodes<A: Agent>(s: &Setup, make_agents: &(dyn Fn() -> Result<Vec<A>> + Sync), pick: &(dyn Fn(usize) -> usize + Sync), variant: &str, splits: &[Split], n: usize, seeds: SeedRange, bar: &ProgressBar) -> Result<Vec<Rollout>> {
    Ok(hooked(s, make_agents, pick, &|| (), variant, splits, n, seeds, bar)?.into_iter().map(|(r, ())| r).collect())
}

/// `episodes` with a fresh hook from `make_hook` on every episode, returned beside its rollout
/// (a hook only reads, so the records are `episodes`' own).
#[allow(clippy::too_many_arguments)]
fn hooked<A: Agent, H>(s: &Setup, make_agents: &(dyn Fn() -> Result<Vec<A>> + Sync), pick: &(dyn Fn(usize) -> usize + Sync), make_hook: &(dyn Fn() -> H + Sync), variant: &str, splits: &[Split], n: usize, seeds: SeedRange, bar: &ProgressBar) -> Result<Vec<(Rollout, H)>>
where
    H: for<'e> Hooks<SimEnv<'e>, A> + Send,
{
    let cfg = s.task.config();
    for &split in splits {
        if cfg.objects.get(split).is_empty() {
            return Err(Error::invalid(&cfg.source, format!("objects.{}", split.name()), "has no instances to evaluate on"));
        }
    }
    let jobs: Vec<(Split, usize)> = splits.iter().flat_map(|&split| (0..n).map(move |i| (split, i))).collect();
    let init = || Renderer::new(Backend::Auto).and_then(|r| Ok((r, make_agents()?)));
    let episode = |(renderer, agents): &mut (Renderer, Vec<A>), (split, i): (Split, usize)| {
        let mut env = s.env(Some(renderer));
        let k = cfg.objects.get(split).len();
        let mut hook = make_hook();
        let r = rollout(&mut env, &mut agents[pick(i)], &RolloutOptions::new(split, i % k, seeds.seed(i)).variant(variant), &mut hook)?;
        Ok((r, hook))
    };
    crate::par::map_ordered(jobs, init, episode, bar)
}

/// The policy of a row's `policies` that runs episode `i < n` of a split's `n`: contiguous
/// blocks (`i * policies / n`), so each block runs through the split's instances in turn
/// (dealing round-robin would tie a training seed to an instance wherever their counts share
/// a factor).
pub fn dealt(i: usize, n: usize, policies: usize) -> usize {
    if n == 0 { 0 } else { i * policies / n }
}

/// Closed-loop episodes of one row's policies (the same method trained from several seeds):
/// `n` per split on the test seeds, each split's episodes dealt to them in blocks (`dealt`),
/// each record naming its policy's training seed. One policy is `evaluate_policy`.
pub fn evaluate_policies(s: &Setup, ckpts: &[Arc<Checkpoint>], variant: &str, splits: &[Split], n: usize, bar: &ProgressBar) -> Result<Vec<Rollout>> {
    match ckpts {
        [] => return Err(Error::Runtime(format!("{variant}: no trained policy to evaluate"))),
        [one] => return evaluate_policy(s, one, variant, splits, n, bar),
        _ => {}
    }
    let pick = |i| dealt(i, n, ckpts.len());
    let make = || ckpts.iter().map(|c| crate::policy::agent(c.clone())).collect::<Result<Vec<_>>>();
    let mut out = episodes(s, &make, &pick, variant, splits, n, crate::eval::protocol::TEST_POLICY, bar)?;
    // In job order: split by split, episode i of a split at position i mod n.
    for (at, r) in out.iter_mut().enumerate() {
        r.record.policy_seed = Some(ckpts[pick(at % n)].meta.train.seed);
    }
    Ok(out)
}

/// Closed-loop episodes of a checkpoint: `n` per split.
pub fn evaluate_policy(s: &Setup, ckpt: &Arc<Checkpoint>, variant: &str, splits: &[Split], n: usize, bar: &ProgressBar) -> Result<Vec<Rollout>> {
    evaluate(s, &|| crate::policy::agent(ckpt.clone()), variant, splits, n, bar)
}

/// `evaluate_policy` on `seeds`.
pub fn evaluate_policy_on(s: &Setup, ckpt: &Arc<Checkpoint>, variant: &str, splits: &[Split], n: usize, seeds: SeedRange, bar: &ProgressBar) -> Result<Vec<Rollout>> {
    evaluate_policy_with(s, ckpt, &Runtime::Native, variant, splits, n, seeds, bar)
}

/// `evaluate_policy_on` with the policy on `runtime`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_policy_with(s: &Setup, ckpt: &Arc<Checkpoint>, runtime: &Runtime, variant: &str, splits: &[Split], n: usize, seeds: SeedRange, bar: &ProgressBar) -> Result<Vec<Rollout>> {
    evaluate_on(s, &|| crate::policy::agent_on(ckpt.clone(), runtime), variant, splits, n, seeds, bar)
}

/// `evaluate_policy_with`, each episode also traced step by step (`Trace`).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_traced(s: &Setup, ckpt: &Arc<Checkpoint>, runtime: &Runtime, variant: &str, splits: &[Split], n: usize, seeds: SeedRange, bar: &ProgressBar) -> Result<Vec<(Rollout, Trace)>> {
    hooked(s, &|| Ok(vec![crate::policy::agent_on(ckpt.clone(), runtime)?]), &|_| 0, &Trace::default, variant, splits, n, seeds, bar)
}

/// One line of `eval --trace`'s file: an episode's record and its steps.
#[derive(serde::Serialize)]
struct TraceLine<'a> {
    split: Split,
    instance: &'a str,
    seed: u64,
    success: bool,
    subgoal_names: &'a [String],
    measure_names: &'a [&'static str],
    steps: &'a [crate::task::episode::TraceStep],
}

/// Writes `traces` to `path`, one JSON line per episode, in the records' order.
pub fn write_traces(path: &Path, traces: &[(Rollout, Trace)]) -> Result<()> {
    use std::io::Write;
    let io = |e: std::io::Error| Error::Runtime(format!("--trace {}: {e}", path.display()));
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    for (r, t) in traces {
        let c = &r.record;
        let line = TraceLine { split: c.split, instance: &c.instance, seed: c.seed, success: c.success, subgoal_names: &c.subgoal_names, measure_names: &t.names, steps: &t.steps };
        serde_json::to_writer(&mut w, &line).map_err(|e| Error::Runtime(format!("--trace {}: {e}", path.display())))?;
        writeln!(w).map_err(io)?;
    }
    w.flush().map_err(io)
}

/// A hook that hands every step of a keypoint agent's episode to `f`.
pub struct Recorder<F>(pub F);

impl<F: FnMut(&StepView) -> Result<()>> Hooks<SimEnv<'_>, KeypointAgent> for Recorder<F> {
    fn decided(&mut self, env: &SimEnv<'_>, agent: &KeypointAgent, step: usize, obs: &Observation, decision: &Decision) -> Result<()> {
        let p = env.world().tcp_pose().translation.vector;
        (self.0)(&StepView { step, obs, decision, agent, tcp: [p.x, p.y, p.z] })
    }
}

pub struct EvalArgs {
    pub checkpoint: PathBuf,
    pub task: PathBuf,
    pub scene: Option<PathBuf>,
    pub episodes: usize,
    pub splits: Vec<Split>,
    pub out: PathBuf,
    pub record: Option<PathBuf>,
    /// Episodes on the validation seeds (for choices) instead of the test seeds.
    pub validation: bool,
    /// First seed instead of the test range's start (`protocol::range_at`).
    pub seed: Option<u64>,
    /// Where the policy runs (native engine or onnxruntime).
    pub runtime: Runtime,
    /// Also write every episode's step-by-step trace (TCP, gripper, sub-goals, the task's
    /// measures) to this JSONL file.
    pub trace: Option<PathBuf>,
}

/// `eval`: the table, plots and records of `episodes` per split in `out`; with `record`, a
/// rerun recording of the first episode of the first split.
pub fn run(a: &EvalArgs) -> Result<()> {
    let started = std::time::Instant::now();
    if let Some(path) = &a.record {
        // Before any episode runs: a build without the feature cannot write it.
        crate::viz::available().map_err(|e| Error::Runtime(format!("--record {}: {e}", path.display())))?;
    }
    let s = Setup::load(&a.task, a.scene.as_deref())?;
    let ckpt = Arc::new(Checkpoint::load(&a.checkpoint)?);
    if ckpt.meta.task != s.task.config().name {
        return Err(Error::Runtime(format!("{}: trained for task '{}', not '{}'", a.checkpoint.display(), ckpt.meta.task, s.name())));
    }
    let bar = crate::jobs::bar((a.episodes * a.splits.len()) as u64, "episodes");
    let variant = if ckpt.meta.policy.gating { "gated" } else { "no-gating" };
    let seeds = match (a.validation, a.seed) {
        (true, _) => crate::eval::protocol::VALIDATION,
        (false, Some(start)) => crate::eval::protocol::range_at(start, a.episodes)?,
        (false, None) => crate::eval::protocol::TEST_POLICY,
    };
    let res = match &a.trace {
        None => evaluate_policy_with(&s, &ckpt, &a.runtime, variant, &a.splits, a.episodes, seeds, &bar)?,
        Some(path) => {
            let traced = evaluate_traced(&s, &ckpt, &a.runtime, variant, &a.splits, a.episodes, seeds, &bar)?;
            write_traces(path, &traced)?;
            traced.into_iter().map(|(r, _)| r).collect()
        }
    };
    bar.finish_and_clear();
    report::write_records(&a.out, &res)?;
    if let (Some(path), Some(&split)) = (&a.record, a.splits.first()) {
        record(&s, &ckpt, variant, split, path)?;
    }
    let records: Vec<_> = res.into_iter().map(|r| r.record).collect();
    let runtime = match &a.runtime {
        Runtime::Native => "the native engine".to_string(),
        Runtime::Onnx(p) => format!("onnxruntime ({})", p.display()),
    };
    let notes = vec![format!("checkpoint {} (task {}, commit {}), policy on {runtime}", a.checkpoint.display(), ckpt.meta.task, ckpt.meta.git_commit)];
    let perception = format!("{} (oracle = ground truth)", ckpt.meta.reference.backend);
    let mut table = report::Table::of(format!("eval {}", a.checkpoint.display()), perception, started.elapsed().as_secs_f64(), notes, &records);
    if a.validation || a.seed.is_some() {
        table.seeds = vec![format!("demonstrations on {}", crate::eval::protocol::TRAIN_DEMOS.label()), format!("episodes on {}", seeds.label())];
    }
    report::write(&a.out, &table)?;
    print!("{}", report::markdown(&table));
    println!("\nwritten to {}", a.out.display());
    Ok(())
}

/// A rerun recording of the episode on `POLICY_SEED_BASE`, instance 0 of `split`.
pub fn record(s: &Setup, ckpt: &Arc<Checkpoint>, variant: &str, split: Split, path: &Path) -> Result<Rollout> {
    let mut rec = crate::viz::Recording::create(path)?;
    let mut agent = KeypointAgent::new(ckpt.clone())?.watched();
    let mut renderer = Renderer::new(Backend::Auto)?;
    let seed = POLICY_SEED_BASE;
    let r = {
        let mut env = s.env(Some(&mut renderer));
        rollout(&mut env, &mut agent, &RolloutOptions::new(split, 0, seed).variant(variant), &mut Recorder(|v: &StepView| rec.log_step(v)))?
    };
    rec.finish()?;
    println!("recorded {} episode seed {seed} ({} steps, success {}) to {}", split.name(), r.record.steps, r.record.success, path.display());
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::dealt;

    #[test]
    fn a_splits_episodes_are_dealt_in_blocks_that_each_cycle_the_instances() {
        let deal = |n: usize, p: usize| (0..n).map(|i| dealt(i, n, p)).collect::<Vec<_>>();
        assert_eq!(deal(20, 3), [vec![0; 7], vec![1; 7], vec![2; 6]].concat());
        assert_eq!(deal(6, 1), vec![0; 6]);
        assert_eq!(deal(2, 3), vec![0, 1]);
        // Episode i runs instance i % k: with 3 instances each block of 20 / 3 meets all three,
        // where round-robin (i % 3) would give seed j instance j alone.
        for j in 0..3 {
            let instances: std::collections::BTreeSet<usize> = (0..20).filter(|&i| dealt(i, 20, 3) == j).map(|i| i % 3).collect();
            assert_eq!(instances.len(), 3, "training seed {j}");
        }
    }
}
