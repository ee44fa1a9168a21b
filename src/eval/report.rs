//! Result tables from episode records: success per task × variant × split with n and the
//! Wilson 95 % interval, the sub-goal rubric (the paper's Fig. 6), mean K_eff (Fig. 8a), as
//! Markdown, CSV and JSON, SVG plots of each, and the episode records themselves as JSONL so
//! every number traces back to its episodes.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::task::Split;
use crate::error::{Error, Result};
use crate::types::{EpisodeRecord, Rollout};
use crate::eval::wilson;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub task: String,
    pub variant: String,
    pub split: Split,
    pub episodes: usize,
    pub successes: usize,
    pub rate: f64,
    pub ci95: (f64, f64),
    pub subgoal_names: Vec<String>,
    pub subgoal_rates: Vec<f64>,
    pub k_eff_mean: f64,
    /// Episodes that ended on an error (e.g. a NaN action).
    pub errors: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Table {
    pub suite: String,
    pub machine: String,
    pub perception: String,
    pub wall_seconds: f64,
    /// Extra facts per task (demonstrations, training time, K), as `task: text`.
    pub notes: Vec<String>,
    pub rows: Vec<Row>,
}

/// Aggregates records into rows, in the order tasks and variants first appear, splits in
/// seen / unseen / novel order.
pub fn rows(records: &[EpisodeRecord]) -> Vec<Row> {
    let mut keys: Vec<(String, String)> = Vec::new();
    for r in records {
        let k = (r.task.clone(), r.variant.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    let mut out = Vec::new();
    for (task, variant) in keys {
        for split in Split::ALL {
            let eps: Vec<&EpisodeRecord> = records.iter().filter(|r| r.task == task && r.variant == variant && r.split == split).collect();
            if eps.is_empty() {
                continue;
            }
            let n = eps.len();
            let k = eps.iter().filter(|r| r.success).count();
            let names = eps[0].subgoal_names.clone();
            out.push(Row {
                task: task.clone(),
                variant: variant.clone(),
                split,
                episodes: n,
                successes: k,
                rate: k as f64 / n as f64,
                ci95: wilson(k, n),
                subgoal_rates: (0..names.len()).map(|j| eps.iter().filter(|r| r.subgoals.get(j) == Some(&true)).count() as f64 / n as f64).collect(),
                subgoal_names: names,
                k_eff_mean: eps.iter().map(|r| r.k_eff_mean as f64).sum::<f64>() / n as f64,
                errors: eps.iter().filter(|r| r.error.is_some()).count(),
            });
        }
    }
    out
}

fn pct(v: f64) -> String {
    format!("{:.0}%", 100.0 * v)
}

pub fn markdown(t: &Table) -> String {
    let mut md = format!("# Benchmark `{}`\n\nMachine: {}. Perception: {}. Wall time: {:.0} s.\n\n", t.suite, t.machine, t.perception, t.wall_seconds);
    for n in &t.notes {
        let _ = writeln!(md, "- {n}");
    }
    md += "\n## Success\n\n| task | policy | split | n | success | rate | 95% CI | K_eff | errors |\n|---|---|---|---:|---:|---:|---|---:|---:|\n";
    for r in &t.rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | [{}, {}] | {:.1} | {} |",
            r.task, r.variant, r.split.name(), r.episodes, r.successes, pct(r.rate), pct(r.ci95.0), pct(r.ci95.1), r.k_eff_mean, r.errors
        );
    }
    md += "\n## Sub-goal rubric (share of episodes reaching each sub-goal)\n";
    let mut last = String::new();
    for r in &t.rows {
        if r.task != last {
            let _ = write!(md, "\n### {}\n\n| policy | split | {} |\n|---|---|{}\n", r.task, r.subgoal_names.join(" | "), "---:|".repeat(r.subgoal_names.len()));
            last = r.task.clone();
        }
        let _ = writeln!(md, "| {} | {} | {} |", r.variant, r.split.name(), r.subgoal_rates.iter().map(|&v| pct(v)).collect::<Vec<_>>().join(" | "));
    }
    md
}

pub fn csv(t: &Table) -> String {
    let mut s = String::from("task,policy,split,episodes,successes,rate,ci95_low,ci95_high,k_eff_mean,errors,subgoals\n");
    for r in &t.rows {
        let sub: Vec<String> = r.subgoal_names.iter().zip(&r.subgoal_rates).map(|(n, v)| format!("{n}={v:.3}")).collect();
        let _ = writeln!(s, "{},{},{},{},{},{:.4},{:.4},{:.4},{:.3},{},{}", r.task, r.variant, r.split.name(), r.episodes, r.successes, r.rate, r.ci95.0, r.ci95.1, r.k_eff_mean, r.errors, sub.join(";"));
    }
    s
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// Appends records as JSON lines (one file per suite run; written as episodes finish, so an
/// interrupted run keeps what it had).
pub fn append_jsonl<T: Serialize>(path: &Path, items: &[T]) -> Result<()> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| Error::io(path, e))?;
    for it in items {
        let line = serde_json::to_string(it).map_err(|e| Error::Runtime(e.to_string()))?;
        writeln!(f, "{line}").map_err(|e| Error::io(path, e))?;
    }
    Ok(())
}

/// Writes `table.{md,csv,json}` and the plots to `dir`.
pub fn write(dir: &Path, t: &Table) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    write_file(&dir.join("table.md"), &markdown(t))?;
    write_file(&dir.join("table.csv"), &csv(t))?;
    write_file(&dir.join("table.json"), &(serde_json::to_string_pretty(t).map_err(|e| Error::Runtime(e.to_string()))? + "\n"))?;
    crate::eval::plots::success(&dir.join("success.svg"), t)?;
    crate::eval::plots::rubric(&dir.join("rubric.svg"), t)?;
    crate::eval::plots::k_eff(&dir.join("k_eff.svg"), t)?;
    Ok(())
}

/// Writes the records and timings of a run as `episodes.jsonl` and `timings.jsonl` (replacing
/// earlier files).
pub fn write_records(dir: &Path, results: &[Rollout]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    for name in ["episodes.jsonl", "timings.jsonl"] {
        let p = dir.join(name);
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    append_records(dir, results)
}

pub fn append_records(dir: &Path, results: &[Rollout]) -> Result<()> {
    let recs: Vec<&EpisodeRecord> = results.iter().map(|r| &r.record).collect();
    let times: Vec<_> = results.iter().map(|r| &r.times).collect();
    append_jsonl(&dir.join("episodes.jsonl"), &recs)?;
    append_jsonl(&dir.join("timings.jsonl"), &times)
}

/// A regression check: every row of `current` whose (task, policy, split) is in `reference`
/// must not fall below the reference's 95 % interval. Returns the failures, one line each.
pub fn regressions(current: &Table, reference: &Table) -> Vec<String> {
    let mut out = Vec::new();
    for r in &reference.rows {
        match current.rows.iter().find(|c| c.task == r.task && c.variant == r.variant && c.split == r.split) {
            None => out.push(format!("{} / {} / {}: missing from this run", r.task, r.variant, r.split.name())),
            Some(c) if c.rate < r.ci95.0 - 1e-9 => out.push(format!(
                "{} / {} / {}: success {} is below the reference's interval [{}, {}] (reference {}/{})",
                r.task, r.variant, r.split.name(), pct(c.rate), pct(r.ci95.0), pct(r.ci95.1), r.successes, r.episodes
            )),
            _ => {}
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(task: &str, split: Split, seed: u64, sub: [bool; 2]) -> EpisodeRecord {
        EpisodeRecord {
            task: task.into(),
            variant: "gated".into(),
            split,
            instance: "x".into(),
            seed,
            success: sub.iter().all(|&s| s),
            subgoal_names: vec!["reach".into(), "done".into()],
            subgoals: sub.to_vec(),
            first_step: sub.iter().map(|&s| s.then_some(1)).collect(),
            steps: 10,
            error: None,
            k_eff_mean: 4.0,
            k_eff: vec![],
            gates: vec![],
        }
    }

    fn table(records: &[EpisodeRecord]) -> Table {
        Table { suite: "t".into(), machine: "m".into(), perception: "p".into(), wall_seconds: 1.0, notes: vec![], rows: rows(records) }
    }

    #[test]
    fn rows_count_successes_and_subgoals_and_regressions_use_the_interval() {
        let mut r: Vec<EpisodeRecord> = (0..10).map(|i| rec("lift", Split::Seen, i, [true, i < 8])).collect();
        r.extend((0..4).map(|i| rec("lift", Split::Novel, i, [i < 2, false])));
        let t = table(&r);
        assert_eq!(t.rows.len(), 2);
        let seen = &t.rows[0];
        assert_eq!((seen.split, seen.episodes, seen.successes), (Split::Seen, 10, 8));
        assert_eq!(seen.subgoal_rates, vec![1.0, 0.8]);
        assert!((seen.ci95.0 - 0.4902).abs() < 1e-4);
        assert_eq!(t.rows[1].subgoal_rates, vec![0.5, 0.0]);
        assert!(csv(&t).lines().nth(1).unwrap().starts_with("lift,gated,seen,10,8,0.8000"));
        // 5/10 is inside [49 %, 94 %]: fine; 4/10 is below it; a missing row fails too.
        let five: Vec<EpisodeRecord> = (0..10).map(|i| rec("lift", Split::Seen, i, [true, i < 5])).collect();
        let mut cur = table(&five);
        cur.rows.push(t.rows[1].clone());
        assert!(regressions(&cur, &t).is_empty());
        let four: Vec<EpisodeRecord> = (0..10).map(|i| rec("lift", Split::Seen, i, [true, i < 4])).collect();
        let bad = regressions(&table(&four), &t);
        assert_eq!(bad.len(), 2, "{bad:?}");
        assert!(bad[0].contains("below") && bad[1].contains("missing"));
    }
}
