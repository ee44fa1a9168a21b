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
use crate::task::episode::Trace;
use crate::types::{EpisodeRecord, Rollout, RolloutOptions, rollout};

/// `n` expert episodes per split: seed `seeds.seed(i)`, instance i mod the split's size.
pub fn episodes(s: &Setup, seeds: &SeedRange, n: usize, bar: &ProgressBar) -> Result<Vec<EpisodeRecord>> {
    Ok(traced(s, seeds, n, bar, false)?.into_iter().map(|(r, _)| r.record).collect())
}

/// `episodes`, each also traced step by step (`Trace`) where `trace` is set.
fn traced(s: &Setup, seeds: &SeedRange, n: usize, bar: &ProgressBar, trace: bool) -> Result<Vec<(Rollout, Trace)>> {
    let mut jobs = Vec::new();
    for split in Split::ALL {
        let k = s.task.config().objects.get(split).len();
        if k == 0 {
            return Err(Error::invalid(&s.task.config().source, format!("objects.{}", split.name()), "has no instances"));
        }
        jobs.extend((0..n).map(|i| (split, i % k, seeds.seed(i))));
    }
    let episode = |_: &mut (), (split, index, seed): (Split, usize, u64)| -> Result<(Rollout, Trace)> {
        let mut env = s.env(None);
        let opts = RolloutOptions::new(split, index, seed).variant("expert");
        let mut t = Trace::default();
        let r = if trace { rollout(&mut env, &mut ExpertAgent::new(), &opts, &mut t)? } else { rollout(&mut env, &mut ExpertAgent::new(), &opts, &mut ())? };
        Ok((r, t))
    };
    crate::par::map_ordered(jobs, || Ok(()), episode, bar)
}

pub fn evaluate(s: &Setup, seeds: &SeedRange, n: usize, bar: &ProgressBar) -> Result<ExpertReport> {
    report(s, seeds, &episodes(s, seeds, n, bar)?)
}

fn report(s: &Setup, seeds: &SeedRange, records: &[EpisodeRecord]) -> Result<ExpertReport> {
    Ok(ExpertReport::from_records(s.name(), &s.task.subgoals().iter().chain(s.task.diagnostics()).copied().collect::<Vec<_>>(), seeds, records))
}

/// `experts`; with `trace`, every episode's step-by-step trace is also written there (the
/// format of `eval --trace`).
pub fn run(task: &Path, scene: Option<&Path>, n: usize, development: bool, out: &Path, trace: Option<&Path>) -> Result<()> {
    let s = Setup::load(task, scene)?;
    let bar = crate::jobs::bar(3 * n as u64, "expert episodes");
    let seeds = if development { &crate::eval::protocol::EXPERT_DEVELOPMENT } else { &TEST_EXPERTS };
    let runs = traced(&s, seeds, n, &bar, trace.is_some())?;
    let report = report(&s, seeds, &runs.iter().map(|(r, _)| r.record.clone()).collect::<Vec<_>>())?;
    bar.finish_and_clear();
    for r in &report.splits {
        println!("{:<20} {:>3}/{:<3} {:>5.1}%  95% CI [{:.0}%, {:.0}%]", r.label(), r.successes, r.episodes, 100.0 * r.rate, 100.0 * r.ci95.0, 100.0 * r.ci95.1);
    }
    let name = if s.scene.name == "default" { report.task.clone() } else { format!("{}_{}", report.task, s.scene.name) };
    write(out, &name, &report)?;
    println!("written to {}", out.display());
    // After the report: a trace file that cannot be written loses no result.
    if let Some(path) = trace {
        crate::jobs::eval::write_traces(path, &runs)?;
        println!("traces written to {}", path.display());
    }
    Ok(())
}
