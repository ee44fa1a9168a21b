//! `experts`: the scripted expert's success per split over `n` seeds of the experts' test range
//! (`protocol::TEST_EXPERTS`, never used to tune them), in parallel and deterministic
//! (records in job order), written to `results/experts/`.

use std::path::Path;

use indicatif::ProgressBar;

use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::eval::experts::{ExpertReport, write};
use crate::eval::protocol::{SeedRange, TEST_EXPERTS};
use crate::jobs::Setup;
use crate::task::ExpertAgent;
use crate::types::{EpisodeRecord, RolloutOptions, rollout};

/// `n` expert episodes per split: seed `seeds.seed(i)`, instance i mod the split's size.
pub fn episodes(s: &Setup, seeds: &SeedRange, n: usize, bar: &ProgressBar) -> Result<Vec<EpisodeRecord>> {
    let mut jobs = Vec::new();
    for split in Split::ALL {
        let k = s.task.config().objects.get(split).len();
        if k == 0 {
            return Err(Error::invalid(&s.task.config().source, format!("objects.{}", split.name()), "has no instances"));
        }
        jobs.extend((0..n).map(|i| (split, i % k, seeds.seed(i))));
    }
    let episode = |_: &mut (), (split, index, seed): (Split, usize, u64)| -> Result<EpisodeRecord> {
        let mut env = s.env(None);
        Ok(rollout(&mut env, &mut ExpertAgent::new(), &RolloutOptions::new(split, index, seed).variant("expert"), &mut ())?.record)
    };
    crate::par::map_ordered(jobs, || Ok(()), episode, bar)
}

pub fn evaluate(s: &Setup, seeds: &SeedRange, n: usize, bar: &ProgressBar) -> Result<ExpertReport> {
    Ok(ExpertReport::from_records(s.name(), &s.task.subgoals().iter().chain(s.task.diagnostics()).copied().collect::<Vec<_>>(), seeds, &episodes(s, seeds, n, bar)?))
}

pub fn run(task: &Path, scene: Option<&Path>, n: usize, development: bool, out: &Path) -> Result<()> {
    let s = Setup::load(task, scene)?;
    let bar = crate::jobs::bar(3 * n as u64, "expert episodes");
    let seeds = if development { &crate::eval::protocol::EXPERT_DEVELOPMENT } else { &TEST_EXPERTS };
    let report = evaluate(&s, seeds, n, &bar)?;
    bar.finish_and_clear();
    for r in &report.splits {
        println!("{:<20} {:>3}/{:<3} {:>5.1}%  95% CI [{:.0}%, {:.0}%]", r.label(), r.successes, r.episodes, 100.0 * r.rate, 100.0 * r.ci95.0, 100.0 * r.ci95.1);
    }
    let name = if s.scene.name == "default" { report.task.clone() } else { format!("{}_{}", report.task, s.scene.name) };
    write(out, &name, &report)?;
    println!("written to {}", out.display());
    Ok(())
}
