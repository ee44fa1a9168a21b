//! `bench --suite quick|paper`: the closed-loop policy benchmark. Per task: demonstrations,
//! training (and the no-gating ablation), closed-loop evaluation; checkpoints under
//! `<out>/models/`, episode records appended as each task finishes, then tables and plots.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use crate::config::task::Split;
use crate::error::Result;
use crate::eval::report::{self, Table};
use crate::jobs::train::{demonstrations, fit};
use crate::jobs::{Progress, Setup};
use crate::keypoints::PerceptionSpec;
use crate::policy::PolicyConfig;
use crate::policy::train::TrainConfig;

/// A benchmark suite: which tasks, how many demonstrations, how long to train, how many
/// episodes per split, and whether to run the gating ablation.
#[derive(Debug, Clone)]
pub struct Suite {
    pub name: String,
    pub tasks: Vec<PathBuf>,
    pub demos: usize,
    pub train: TrainConfig,
    pub policy: PolicyConfig,
    pub episodes: usize,
    pub splits: Vec<Split>,
    pub ablation: bool,
    pub perception: PerceptionSpec,
}

impl Suite {
    /// Two quick tasks, a few demonstrations, a few episodes per split: the README's first
    /// command. Training is the default schedule (100 epochs, the last step kept).
    pub fn quick() -> Self {
        Suite {
            name: "quick".into(),
            tasks: vec!["tasks/lift.toml".into(), "tasks/kick.toml".into()],
            demos: 16,
            train: TrainConfig::default(),
            policy: PolicyConfig::default(),
            episodes: 6,
            splits: Split::ALL.to_vec(),
            ablation: false,
            perception: PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: Default::default() },
        }
    }

    /// The paper's protocol: all six tasks, 40 demonstrations, 20 episodes per split, the
    /// gating ablation.
    pub fn paper() -> Self {
        Suite {
            name: "paper".into(),
            tasks: crate::task::shipped_paths(),
            demos: 40,
            train: TrainConfig::default(),
            episodes: 20,
            ablation: true,
            ..Suite::quick()
        }
    }

    /// The CI regression gate: every task, the quick suite's demonstrations, 10 episodes per split
    /// (a paired test can see a drop there; at 6 it barely can).
    pub fn gate() -> Self {
        Suite { name: "gate".into(), tasks: crate::task::shipped_paths(), episodes: 10, ..Suite::quick() }
    }
}

/// Runs a suite: per task, demonstrations, training (and the no-gating ablation), closed-loop
/// evaluation; checkpoints under `<out>/models/`, episode records appended to
/// `<out>/episodes.jsonl` as each task finishes, then the tables and plots.
pub fn run_suite(suite: &Suite, scene: Option<&Path>, out: &Path, progress: &dyn Progress) -> Result<Table> {
    let start = Instant::now();
    report::write_records(out, &[])?;
    let mut records = Vec::new();
    let mut notes = Vec::new();
    for path in &suite.tasks {
        let setup = Setup::load(path, scene)?;
        let Setup { task, scene, robot } = &setup;
        let name = task.config().name.clone();
        let bar = progress.phase(&format!("{name}: demonstrations"), suite.demos as u64);
        let (reference, demos) = demonstrations(&task, &scene, &robot, &suite.perception, suite.demos, suite.train.dart, &bar)?;
        bar.finish_and_clear();
        let variants: &[(&str, bool)] = if suite.ablation { &[("gated", true), ("no-gating", false)] } else { &[("gated", true)] };
        for &(variant, gating) in variants {
            let bar = progress.phase(&format!("{name}: training {variant}"), 1);
            let ckpt = fit(task.as_ref(), &reference, &demos, &suite.perception, PolicyConfig { gating, ..suite.policy.clone() }, &suite.train, &|s, steps, l| {
                bar.set_length(steps as u64);
                bar.set_position(s as u64 + 1);
                bar.set_message(format!("{name}: training {variant} (loss {l:.3})"));
            })?;
            bar.finish_and_clear();
            crate::jobs::train::save(&ckpt, &out.join("models").join(format!("{name}_{variant}")))?;
            let s = &ckpt.meta.summary;
            notes.push(format!(
                "{name} / {variant}: {} of {} demonstrations succeeded and were used ({} train, {} validation), K = {} + {}, {} parameters, {} steps in {:.1} s (weights of step {} kept), final loss {:.3}{}",
                demos.len(), suite.demos, s.train_demos, s.val_demos, ckpt.meta.policy.k_object, ckpt.meta.policy.n_ee, s.parameters, s.steps, s.seconds, s.selected_step,
                s.losses.last().map_or(f32::NAN, |l| l.1),
                s.val_losses.last().map_or(String::new(), |v| format!(" (validation {:.3})", v.1)),
            ));
            let ckpt = Arc::new(ckpt);
            let bar = progress.phase(&format!("{name}: evaluating {variant}"), (suite.episodes * suite.splits.len()) as u64);
            let res = crate::jobs::eval::evaluate_policy(&setup, &ckpt, variant, &suite.splits, suite.episodes, &bar)?;
            bar.finish_and_clear();
            report::append_records(out, &res)?;
            records.extend(res.into_iter().map(|r| r.record));
        }
    }
    let perception = format!("affordance and features `{}`, tracker `{}` (oracle = ground truth, an upper bound)", suite.perception.perception, suite.perception.tracker);
    let table = Table::of(suite.name.clone(), perception, start.elapsed().as_secs_f64(), notes, &records);
    report::write(out, &table)?;
    Ok(table)
}
