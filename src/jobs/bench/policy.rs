//! `bench --suite quick|paper|gate`: the closed-loop policy benchmark. Per task: demonstrations
//! (once per front end), training of each variant (gated, the no-gating ablation, the learned
//! front end), closed-loop evaluation; checkpoints under
//! `<out>/models/`, episode records appended as each task finishes, then tables and plots.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use crate::config::task::Split;
use crate::error::Result;
use crate::eval::report::{self, Table};
use crate::jobs::train::{demonstrations, learn};
use crate::jobs::{Progress, Setup};
use crate::keypoints::{PerceptionSpec, Reference};
use crate::policy::{Checkpoint, PolicyConfig};
use crate::policy::train::{Demo, TrainConfig};
use crate::types::Rollout;

/// A benchmark suite: which tasks, how many demonstrations, how long to train, how many
/// episodes per split, and which policy variants to train and evaluate per task.
#[derive(Debug, Clone)]
pub struct Suite {
    pub name: String,
    pub tasks: Vec<PathBuf>,
    pub demos: usize,
    pub train: TrainConfig,
    pub policy: PolicyConfig,
    pub episodes: usize,
    pub splits: Vec<Split>,
    /// Policies trained per task and variant, from training seeds `train.seed + j`; each
    /// split's episodes are dealt to them in blocks (`eval::dealt`), so a row's rate is the
    /// method's over training runs, not one run's luck (on validation seeds one run's luck
    /// moved sweep by up to 18 of 60 episodes: `results/validation/train_seed/`).
    pub train_seeds: usize,
    /// The first is the one the others are compared with (paired, per episode).
    pub variants: Vec<Variant>,
}

/// One policy a suite trains per task: its name in the tables, the gate on or off, and the
/// perception its demonstrations' keypoints and its episodes run on.
#[derive(Debug, Clone)]
pub struct Variant {
    pub name: String,
    pub gating: bool,
    pub perception: PerceptionSpec,
}

impl Variant {
    fn new(name: &str, gating: bool, perception: &str) -> Self {
        Variant { name: name.into(), gating, perception: PerceptionSpec { perception: perception.into(), tracker: crate::config::task::DEFAULT_TRACKER.into(), config: Default::default() } }
    }

    /// The oracle front end (ground-truth masks and features, an upper bound), gated.
    pub fn gated() -> Self {
        Variant::new("gated", true, "oracle")
    }

    /// The paper's ablation: uniform token weights, oracle front end.
    pub fn no_gating() -> Self {
        Variant::new("no-gating", false, "oracle")
    }

    /// The paper's method end to end: the learned affordance and descriptor nets, gated.
    pub fn learned() -> Self {
        Variant::new("learned-gated", true, "learned")
    }
}

impl Suite {
    /// Two quick tasks, a few demonstrations, a few episodes per split: the README's first
    /// command. Training is the default schedule (100 epochs, the last step kept); the gated
    /// policy on the oracle front end and on the learned one.
    pub fn quick() -> Self {
        Suite {
            name: "quick".into(),
            tasks: vec!["tasks/lift.toml".into(), "tasks/kick.toml".into()],
            demos: 16,
            train: TrainConfig::default(),
            policy: PolicyConfig::default(),
            episodes: 6,
            splits: Split::ALL.to_vec(),
            train_seeds: 1,
            variants: vec![Variant::gated(), Variant::learned()],
        }
    }

    /// The paper's protocol: all six tasks, 40 demonstrations, 20 episodes per split, the
    /// gating ablation, the learned front end beside the oracle; each row three training
    /// runs (seeds 0, 1, 2) sharing its 20 episodes per split (7, 7 and 6).
    pub fn paper() -> Self {
        Suite {
            name: "paper".into(),
            tasks: crate::task::shipped_paths(),
            demos: 40,
            episodes: 20,
            train_seeds: 3,
            variants: vec![Variant::gated(), Variant::no_gating(), Variant::learned()],
            ..Suite::quick()
        }
    }

    /// The CI regression gate: every task, the quick suite's demonstrations, 10 episodes per
    /// split (a paired test can see a drop there; at 6 it barely can), the oracle front end
    /// only (the learned one would add ~7 minutes to CI's budget; `keypoints` tests cover it).
    pub fn gate() -> Self {
        Suite { name: "gate".into(), tasks: crate::task::shipped_paths(), episodes: 10, variants: vec![Variant::gated()], ..Suite::quick() }
    }
}

/// A phase's progress bar with a tag after its name (which training run it is).
struct Tagged<'a>(&'a dyn Progress, String);

impl Progress for Tagged<'_> {
    fn phase(&self, what: &str, len: u64) -> indicatif::ProgressBar {
        self.0.phase(&format!("{what}{}", self.1), len)
    }
}

/// A variant's policy: the suite's, with the task's proprioception, ensemble size and action
/// frame (its `[policy]` table) unless the suite names them.
fn suite_policy(task: &crate::config::task::TaskConfig, policy: &PolicyConfig, gating: bool, perception: &str) -> PolicyConfig {
    let (proprio, proprio_held, proprio_open) = if policy.proprio.is_off() { task.policy.resolve(None, None, None) } else { (policy.proprio, policy.proprio_held, policy.proprio_open) };
    let members = task.policy.members((policy.members > 1).then_some(policy.members));
    let heading_frame = task.policy.heading_frame(perception, policy.heading_frame.then_some(true));
    PolicyConfig { gating, proprio, proprio_held, proprio_open, members, heading_frame, ..policy.clone() }
}

/// The training seeds of a row's policies: `runs` training runs where each policy is an
/// ensemble of `members`. The runs are the members, so a row of three runs on a 3-member task
/// is one ensemble from `base` (its members' batches from `base`, `base + 1`, `base + 2`), at
/// the training cost of the three single runs; fewer runs than members still train one whole
/// ensemble.
fn policy_seeds(base: u64, runs: usize, members: usize) -> Vec<u64> {
    let m = members.max(1);
    (0..runs.max(1).div_ceil(m)).map(|q| base.wrapping_add((q * m) as u64)).collect()
}

/// Runs a suite: per task, demonstrations, training (and the no-gating ablation), closed-loop
/// evaluation; checkpoints under `<out>/models/`, episode records appended to
/// `<out>/episodes.jsonl` as each task finishes, then the tables and plots.
pub fn run_suite(suite: &Suite, scene: Option<&Path>, out: &Path, progress: &dyn Progress) -> Result<Table> {
    let start = Instant::now();
    report::write_records(out, &[])?;
    let mut records = Vec::new();
    let mut notes = Vec::new();
    // Where a task's [policy] table changes a variant's perception.
    let mut overrides: Vec<String> = Vec::new();
    for path in &suite.tasks {
        let setup = Setup::load(path, scene)?;
        let Setup { task, scene, robot } = &setup;
        let name = task.config().name.clone();
        // Demonstrations once per front end: the variants on one share them.
        let mut collected: Vec<(String, Arc<(Reference, Vec<Demo>)>)> = Vec::new();
        let mut plans = Vec::new();
        for v in &suite.variants {
            // The task's own target keypoints and tracker (its `[policy]` table), where the
            // variant's perception lights target prompts.
            let spec = task.config().policy.perception(&v.perception);
            let frame = !suite.policy.heading_frame && task.config().policy.heading_frame(&v.perception.perception, None);
            if spec != v.perception || frame {
                let frame = if frame { ", the head's deltas in the heading frame" } else { "" };
                let note = format!("{name}'s {}: tracker `{}`, {} keypoints per target prompt ({}){frame}", v.perception.perception, spec.tracker, spec.config.k_target, task.config().prompts.targets.join(", "));
                if !overrides.contains(&note) {
                    overrides.push(note);
                }
            }
            let key = format!("{}/{}/{}", spec.perception, spec.tracker, spec.config.k_target);
            let data = match collected.iter().find(|(k, _)| *k == key) {
                Some((_, d)) => d.clone(),
                None => {
                    let bar = progress.phase(&format!("{name}: demonstrations ({key})"), suite.demos as u64);
                    let d = Arc::new(demonstrations(task, scene, robot, &spec, suite.demos, &suite.train, &bar)?);
                    bar.finish_and_clear();
                    collected.push((key, d.clone()));
                    d
                }
            };
            plans.push((v, spec, data));
        }
        // The variants' training and evaluation side by side on the pool, so that no core
        // waits for a row's last training run or last episode: each one's policies and
        // records are the same whatever runs beside it (both are the same at any thread
        // count), and the notes and records keep the variants' order.
        let rows = plans
            .par_iter()
            .map(|(v, spec, data)| variant_row(suite, &setup, out, v, spec, data, progress))
            .collect::<Result<Vec<_>>>()?;
        for (row_notes, res) in rows {
            notes.extend(row_notes);
            report::append_records(out, &res)?;
            records.extend(res.into_iter().map(|r| r.record));
        }
    }
    let perception = suite.variants.iter().map(|v| format!("{}: affordance and features `{}`, tracker `{}`", v.name, v.perception.perception, v.perception.tracker)).collect::<Vec<_>>().join("; ") + " (oracle = ground truth, an upper bound)" + &overrides.iter().map(|o| format!("; {o} (its [policy] table)")).collect::<String>();
    let table = Table::of(suite.name.clone(), perception, start.elapsed().as_secs_f64(), notes, &records);
    report::write(out, &table)?;
    Ok(table)
}

/// One variant's row of a task: its training runs (checkpoints saved under `<out>/models/`),
/// their notes, and its closed-loop episodes.
fn variant_row(suite: &Suite, setup: &Setup, out: &Path, v: &Variant, spec: &PerceptionSpec, data: &(Reference, Vec<Demo>), progress: &dyn Progress) -> Result<(Vec<String>, Vec<Rollout>)> {
    let Setup { task, scene, robot } = setup;
    let name = &task.config().name;
    let (reference, demos) = (&data.0, &data.1);
    let variant = v.name.as_str();
    let policy = suite_policy(task.config(), &suite.policy, v.gating, &spec.perception);
    // The seeds' runs in parallel (each is the same at any thread count), and an
    // ensemble's members side by side within its run (`policy::train::train`).
    let seeds = policy_seeds(suite.train.seed, suite.train_seeds, policy.members());
    let ckpts = seeds
        .par_iter()
        .map(|&seed| {
            let tc = TrainConfig { seed, ..suite.train.clone() };
            let tag = if seeds.len() > 1 { format!(" [training seed {seed}]") } else { String::new() };
            learn(task, scene, robot, reference, demos, spec, policy.clone(), &tc, &Tagged(progress, tag))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut notes = Vec::new();
    for (j, ckpt) in ckpts.iter().enumerate() {
        let seed = ckpt.meta.train.seed;
        let m = ckpt.meta.policy.members();
        let seeded = match (ckpts.len() > 1, m > 1) {
            (true, true) => format!(" (an ensemble of {m} from training seed {seed})"),
            (true, false) => format!(" (training seed {seed})"),
            (false, true) => format!(" (an ensemble of {m}, members' training seeds {seed} to {})", seed.wrapping_add(m as u64 - 1)),
            (false, false) => String::new(),
        };
        // The first run's file keeps the one-policy name, where `eval` and `deploy` look.
        let file = if j == 0 { format!("{name}_{variant}") } else { format!("{name}_{variant}_seed{seed}") };
        crate::jobs::train::save(ckpt, &out.join("models").join(file))?;
        let s = &ckpt.meta.summary;
        notes.push(format!(
            "{name} / {variant}{seeded}: {} of {} demonstrations succeeded and were used ({} train, {} validation), K = {} + {}, chunk {}, {} parameters, {} steps{} in {:.1} s (weights of step {} kept), {}final loss {:.3}{}",
            demos.len(), suite.demos, s.train_demos, s.val_demos, ckpt.meta.policy.k_object, ckpt.meta.policy.n_ee, ckpt.meta.policy.chunk(), s.parameters, s.steps, if m > 1 { " per member" } else { "" }, s.seconds, s.selected_step, if m > 1 { "member 0's " } else { "" },
            s.losses.last().map_or(f32::NAN, |l| l.1),
            s.val_losses.last().map_or(String::new(), |v| format!(" (validation {:.3})", v.1)),
        ));
    }
    let ckpts: Vec<Arc<Checkpoint>> = ckpts.into_iter().map(Arc::new).collect();
    let bar = progress.phase(&format!("{name}: evaluating {variant}"), (suite.episodes * suite.splits.len()) as u64);
    let res = crate::jobs::eval::evaluate_policies(setup, &ckpts, variant, &suite.splits, suite.episodes, &bar)?;
    bar.finish_and_clear();
    Ok((notes, res))
}

#[cfg(test)]
mod tests {
    use super::suite_policy;
    use crate::config::task::{TaskConfig, TaskPolicy};
    use crate::policy::{PolicyConfig, Proprio};

    #[test]
    fn a_suite_trains_each_task_with_its_files_proprioception_unless_it_names_one() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/pour.toml");
        let mut pour = TaskConfig::load(&path).expect("the shipped pour task");
        let p = suite_policy(&pour, &PolicyConfig::default(), false, "oracle");
        assert_eq!((p.proprio, p.proprio_held, p.gating), (Proprio::Pose, true, false));
        let rotation = PolicyConfig { proprio: Proprio::Rotation, ..PolicyConfig::default() };
        let p = suite_policy(&pour, &rotation, true, "oracle");
        assert_eq!((p.proprio, p.proprio_held), (Proprio::Rotation, false));
        pour.policy = TaskPolicy::default();
        assert_eq!(suite_policy(&pour, &PolicyConfig::default(), true, "oracle"), PolicyConfig::default());
        // The ensemble's size the same way: the task's unless the suite asks for one.
        pour.policy.members = Some(3);
        assert_eq!(suite_policy(&pour, &PolicyConfig::default(), true, "oracle").members, 3);
        assert_eq!(suite_policy(&pour, &PolicyConfig { members: 2, ..PolicyConfig::default() }, true, "oracle").members, 2);
        // The heading frame goes with the table's target keypoints: on the oracle, not on the
        // learned front end (no target labels), unless the suite asks for it.
        pour.policy.heading_frame = Some(true);
        assert!(suite_policy(&pour, &PolicyConfig::default(), true, "oracle").heading_frame);
        assert!(!suite_policy(&pour, &PolicyConfig::default(), true, "learned").heading_frame);
        assert!(suite_policy(&pour, &PolicyConfig { heading_frame: true, ..PolicyConfig::default() }, true, "learned").heading_frame);
    }

    #[test]
    fn a_rows_runs_are_its_ensembles_members() {
        use super::policy_seeds;
        // Three runs of single networks; three runs as one 3-member ensemble; one run of a
        // 3-member task still trains the whole ensemble; members never share a seed.
        assert_eq!(policy_seeds(0, 3, 1), vec![0, 1, 2]);
        assert_eq!(policy_seeds(0, 3, 3), vec![0]);
        assert_eq!(policy_seeds(0, 1, 3), vec![0]);
        assert_eq!(policy_seeds(5, 3, 2), vec![5, 7]);
        assert_eq!(policy_seeds(0, 0, 0), vec![0]);
    }
}
