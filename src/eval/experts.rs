//! Scripted-expert success per split, in parallel and deterministic (results are keyed by seed
//! and sorted, so the thread count changes nothing), written to `results/experts/`.

use std::path::Path;
use std::sync::Arc;

use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::Serialize;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::eval::wilson;
use crate::sim::Robot;
use crate::task::{Task, episode};

/// Expert evaluation seeds start here, disjoint from demonstration seeds (0, 1, …).
pub const EVAL_SEED_BASE: u64 = 100_000;

#[derive(Debug, Clone, Serialize)]
pub struct SplitRate {
    pub split: Split,
    pub episodes: usize,
    pub successes: usize,
    pub rate: f64,
    pub ci95: (f64, f64),
    /// Fraction of episodes reaching each sub-goal.
    pub subgoal_rates: Vec<f64>,
    pub failed_seeds: Vec<u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ExpertReport {
    pub task: String,
    pub subgoals: Vec<String>,
    pub splits: Vec<SplitRate>,
}

pub fn evaluate(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, n: usize, bar: &ProgressBar) -> Result<ExpertReport> {
    let mut splits = Vec::new();
    for split in Split::ALL {
        let k = task.config().objects.get(split).len();
        let mut results = (0..n)
            .into_par_iter()
            .map(|i| {
                let seed = EVAL_SEED_BASE + i as u64;
                let r = episode::run_episode(task.as_ref(), scene, robot, split, i % k, seed, false, &mut episode::expert_agent);
                bar.inc(1);
                r
            })
            .collect::<Result<Vec<_>>>()?;
        results.sort_by_key(|r| r.seed);
        let successes = results.iter().filter(|r| r.success).count();
        let n_sub = task.subgoals().len();
        let subgoal_rates = (0..n_sub).map(|j| results.iter().filter(|r| r.subgoals[j]).count() as f64 / n as f64).collect();
        splits.push(SplitRate {
            split,
            episodes: n,
            successes,
            rate: successes as f64 / n as f64,
            ci95: wilson(successes, n),
            subgoal_rates,
            failed_seeds: results.iter().filter(|r| !r.success).map(|r| r.seed).collect(),
        });
    }
    Ok(ExpertReport { task: task.config().name.clone(), subgoals: task.subgoals().iter().map(|s| s.to_string()).collect(), splits })
}

/// Writes `<dir>/<name>.json` and `<dir>/<name>.md`.
pub fn write(dir: &Path, name: &str, report: &ExpertReport) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let m = crate::bench::machine();
    let jp = dir.join(format!("{name}.json"));
    std::fs::write(&jp, serde_json::to_string_pretty(report).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))?;
    let mut md = format!("# Scripted expert: `{}`\n\nSeeds from {EVAL_SEED_BASE}; machine {} ({} cores).\n\n", report.task, m.cpu, m.cores);
    md += &format!("| split | success | rate | 95% CI | {} |\n|---|---:|---:|---|{}\n", report.subgoals.join(" | "), "---:|".repeat(report.subgoals.len()));
    for s in &report.splits {
        let sub: Vec<String> = s.subgoal_rates.iter().map(|r| format!("{:.0}%", 100.0 * r)).collect();
        md += &format!(
            "| {} | {}/{} | {:.0}% | [{:.0}%, {:.0}%] | {} |\n",
            s.split.name(), s.successes, s.episodes, 100.0 * s.rate, 100.0 * s.ci95.0, 100.0 * s.ci95.1, sub.join(" | ")
        );
    }
    let mp = dir.join(format!("{name}.md"));
    std::fs::write(&mp, md).map_err(|e| Error::io(&mp, e))?;
    Ok(())
}
