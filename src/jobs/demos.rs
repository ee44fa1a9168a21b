//! `demos`: scripted-expert demonstrations on disk, in parallel and deterministically
//! (episode i: seed S + i, instance i mod the split's size), one safetensors + JSON file each.

use std::path::Path;

use crate::config::task::Split;
use crate::data::{self, EpisodeMeta};
use crate::error::Result;
use crate::jobs::Setup;
use crate::task::ExpertAgent;
use crate::task::episode::RecordSteps;
use crate::types::{RolloutOptions, rollout};

pub struct DemosArgs<'a> {
    pub task: &'a Path,
    pub scene: Option<&'a Path>,
    pub split: Split,
    pub n: usize,
    pub out: &'a Path,
    pub seed: u64,
    pub keep_failures: bool,
    /// Steps recorded after the goal is reached (`RolloutOptions::tail`).
    pub tail: usize,
}

/// Records the episodes; returns (seed, success) per episode in seed order.
pub fn record(a: &DemosArgs, bar: &indicatif::ProgressBar) -> Result<Vec<(u64, bool)>> {
    let s = Setup::load(a.task, a.scene)?;
    let k = s.task.config().objects.get(a.split).len();
    let episode = |_: &mut (), i: usize| -> Result<(u64, bool)> {
        let seed = a.seed + i as u64;
        let mut env = s.env(None);
        let mut steps = RecordSteps::default();
        let r = rollout(&mut env, &mut ExpertAgent::new(), &RolloutOptions { tail: a.tail, ..RolloutOptions::new(a.split, i % k.max(1), seed).variant("expert") }, &mut steps)?.record;
        if r.success || a.keep_failures {
            let meta = EpisodeMeta {
                format: data::FORMAT,
                task: r.task.clone(),
                task_file: a.task.display().to_string(),
                split: a.split,
                instance: r.instance.clone(),
                seed,
                steps: r.steps,
                control_hz: s.robot.config.control.rate_hz,
                success: r.success,
                subgoal_names: r.subgoal_names.clone(),
                first_step: r.first_step.clone(),
                object_names: vec![],
            };
            data::write_episode(a.out, &steps.steps, &meta)?;
        }
        Ok((seed, r.success))
    };
    crate::par::map_ordered((0..a.n).collect(), || Ok(()), episode, bar)
}

pub fn run(a: &DemosArgs) -> Result<()> {
    let bar = crate::jobs::bar(a.n as u64, "demos");
    let results = record(a, &bar)?;
    bar.finish_and_clear();
    let ok = results.iter().filter(|r| r.1).count();
    println!("{ok}/{} expert episodes succeeded; {} written to {}", a.n, if a.keep_failures { a.n } else { ok }, a.out.display());
    Ok(())
}
