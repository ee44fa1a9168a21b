//! The scripted experts' table: success per split with its Wilson interval and per-sub-goal
//! rates (aggregated by `report::rows`, like every table), written to `results/experts/`.

use std::path::Path;

use serde::Serialize;

use crate::config::task::{Novelty, Split};
use crate::error::{Error, Result};
use crate::eval::protocol::SeedRange;
use crate::eval::report;
use crate::types::EpisodeRecord;

#[derive(Debug, Clone, Serialize)]
pub struct SplitRate {
    pub split: Split,
    /// The novel split's never-seen instances alone (a row beside the whole split's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub novelty: Option<Novelty>,
    pub episodes: usize,
    pub successes: usize,
    pub rate: f64,
    pub ci95: (f64, f64),
    /// Fraction of episodes reaching each sub-goal.
    pub subgoal_rates: Vec<f64>,
    pub failed_seeds: Vec<u64>,
}

impl SplitRate {
    pub fn label(&self) -> String {
        report::cell_label(self.split, self.novelty)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ExpertReport {
    pub task: String,
    /// The seed range the episodes ran on (`eval::protocol`).
    pub seeds: String,
    pub subgoals: Vec<String>,
    pub splits: Vec<SplitRate>,
    pub provenance: crate::eval::provenance::Provenance,
}

impl ExpertReport {
    /// The report of one task's expert episodes (any order; seeds sort the failures).
    pub fn from_records(task: &str, subgoals: &[&str], seeds: &SeedRange, records: &[EpisodeRecord]) -> Self {
        let splits = report::rows(records)
            .into_iter()
            .map(|r| {
                let mut failed: Vec<u64> = records.iter().filter(|e| e.split == r.split && r.novelty.is_none_or(|n| e.novelty == Some(n)) && !e.success).map(|e| e.seed).collect();
                failed.sort_unstable();
                SplitRate { split: r.split, novelty: r.novelty, episodes: r.episodes, successes: r.successes, rate: r.rate, ci95: r.ci95, subgoal_rates: r.subgoal_rates, failed_seeds: failed }
            })
            .collect();
        ExpertReport { task: task.into(), seeds: seeds.label(), subgoals: subgoals.iter().map(|s| s.to_string()).collect(), splits, provenance: crate::eval::provenance::current(None) }
    }
}

/// Writes `<dir>/<name>.json` and `<dir>/<name>.md`.
pub fn write(dir: &Path, name: &str, report: &ExpertReport) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let jp = dir.join(format!("{name}.json"));
    std::fs::write(&jp, serde_json::to_string_pretty(report).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))?;
    let mut md = format!("# Scripted expert: `{}`\n\nEpisodes on the {}; {}.\n\n", report.task, report.seeds, report.provenance.line());
    md += &format!("| split | success | rate | 95% CI | {} |\n|---|---:|---:|---|{}\n", report.subgoals.join(" | "), "---:|".repeat(report.subgoals.len()));
    for s in &report.splits {
        let sub: Vec<String> = s.subgoal_rates.iter().map(|r| format!("{:.0}%", 100.0 * r)).collect();
        md += &format!(
            "| {} | {}/{} | {:.0}% | [{:.0}%, {:.0}%] | {} |\n",
            s.label(), s.successes, s.episodes, 100.0 * s.rate, 100.0 * s.ci95.0, 100.0 * s.ci95.1, sub.join(" | ")
        );
    }
    let mp = dir.join(format!("{name}.md"));
    std::fs::write(&mp, md).map_err(|e| Error::io(&mp, e))?;
    Ok(())
}
