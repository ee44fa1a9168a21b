//! A sweep's report: per task, arm and split (and pooled over the splits), success with its
//! Wilson interval, the drop from the control arm on the same seeds and instances with
//! McNemar's exact test (Holm-corrected across the report), and the ordered sub-goal rates.
//! Markdown, CSV, JSON and SVG; nothing in it depends on the clock, so a merged sharded run
//! writes the same bytes as an unsharded one.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::eval::plots::{Bar, index_of};
use crate::eval::protocol::SeedRange;
use crate::eval::provenance::Provenance;
use crate::eval::wilson;
use crate::types::{EpisodeRecord, Split};

/// What an arm is, per task (a paraphrase arm's phrase differs between tasks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmInfo {
    pub task: String,
    pub name: String,
    /// Its value on a numeric axis (K, demonstrations), for the curve.
    pub value: Option<f64>,
    pub changes: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    pub task: String,
    pub arm: String,
    /// `None`: pooled over the splits.
    pub split: Option<Split>,
    pub episodes: usize,
    pub successes: usize,
    pub rate: f64,
    pub ci95: (f64, f64),
    /// Control's rate minus this arm's on the same episodes (positive = worse than control).
    pub drop: Option<f64>,
    /// McNemar exact, two-sided, against the control; and Holm-adjusted over the report.
    pub p: Option<f64>,
    pub p_holm: Option<f64>,
    pub subgoal_names: Vec<String>,
    pub subgoal_rates: Vec<f64>,
    pub errors: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepReport {
    pub sweep: String,
    pub description: String,
    pub control: String,
    pub seeds: String,
    pub arms: Vec<ArmInfo>,
    pub rows: Vec<SweepRow>,
    pub provenance: Provenance,
}

fn label(split: Option<Split>) -> &'static str {
    split.map_or("pooled", |s| s.name())
}

impl SweepReport {
    /// The report of `records` (the control is `arms`' first arm of each task).
    pub fn of(sweep: &str, description: &str, seeds: &SeedRange, arms: &[ArmInfo], records: &[EpisodeRecord]) -> SweepReport {
        let control = arms.first().map(|a| a.name.clone()).unwrap_or_default();
        let tests = crate::eval::stats::against_first(records);
        let mut rows = Vec::new();
        for a in arms {
            let mine: Vec<&EpisodeRecord> = records.iter().filter(|r| r.task == a.task && r.variant == a.name).collect();
            let splits: Vec<Split> = Split::ALL.into_iter().filter(|s| mine.iter().any(|r| r.split == *s)).collect();
            for split in splits.into_iter().map(Some).chain([None]) {
                let eps: Vec<&EpisodeRecord> = mine.iter().copied().filter(|r| split.is_none_or(|s| r.split == s)).collect();
                let Some(first) = eps.first() else { continue };
                let (n, k) = (eps.len(), eps.iter().filter(|r| r.success).count());
                let test = tests.iter().find(|t| t.task == a.task && t.b == a.name && t.split == split);
                let names = first.subgoal_names.clone();
                rows.push(SweepRow {
                    task: a.task.clone(),
                    arm: a.name.clone(),
                    split,
                    episodes: n,
                    successes: k,
                    rate: k as f64 / n as f64,
                    ci95: wilson(k, n),
                    drop: test.map(|t| (t.a_successes as f64 - t.b_successes as f64) / t.pairs as f64),
                    p: test.map(|t| t.p),
                    p_holm: test.map(|t| t.p_holm),
                    subgoal_rates: (0..names.len()).map(|j| eps.iter().filter(|r| r.subgoals.get(j) == Some(&true)).count() as f64 / n as f64).collect(),
                    subgoal_names: names,
                    errors: eps.iter().filter(|r| r.error.is_some()).count(),
                });
            }
        }
        SweepReport { sweep: sweep.into(), description: description.into(), control, seeds: seeds.label(), arms: arms.to_vec(), rows, provenance: crate::eval::provenance::rendering() }
    }
}

fn pct(v: f64) -> String {
    format!("{:.0}%", 100.0 * v)
}

fn opt(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map_or("-".into(), f)
}

pub fn markdown(r: &SweepReport) -> String {
    let mut md = format!("# Sweep `{}`\n\n{}\n\nControl arm: `{}`. Episodes on {}.\n\nProvenance: {}.\n\n## Arms\n\n| task | arm | changes |\n|---|---|---|\n", r.sweep, r.description, r.control, r.seeds, r.provenance.line());
    for a in &r.arms {
        let _ = writeln!(md, "| {} | {} | {} |", a.task, a.name, a.changes);
    }
    md += "\n## Success, and the drop from the control on the same episodes\n\nDrop = control's rate − the arm's (positive: worse). p: McNemar exact, two-sided, on the paired episodes; Holm-corrected over every test in this report.\n\n| task | arm | split | n | success | rate | 95% CI | drop | p | p (Holm) | errors |\n|---|---|---|---:|---:|---:|---|---:|---:|---:|---:|\n";
    for row in &r.rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | [{}, {}] | {} | {} | {} | {} |",
            row.task,
            row.arm,
            label(row.split),
            row.episodes,
            row.successes,
            pct(row.rate),
            pct(row.ci95.0),
            pct(row.ci95.1),
            opt(row.drop, |d| format!("{:+.0} pp", 100.0 * d)),
            opt(row.p, |p| format!("{p:.3}")),
            opt(row.p_holm, |p| format!("{p:.3}")),
            row.errors
        );
    }
    md += "\n## Sub-goals (in order: one counts only after every earlier one)\n";
    let mut last = String::new();
    for row in &r.rows {
        if row.task != last {
            let _ = write!(md, "\n### {}\n\n| arm | split | {} |\n|---|---|{}\n", row.task, row.subgoal_names.join(" | "), "---:|".repeat(row.subgoal_names.len()));
            last = row.task.clone();
        }
        let _ = writeln!(md, "| {} | {} | {} |", row.arm, label(row.split), row.subgoal_rates.iter().map(|&v| pct(v)).collect::<Vec<_>>().join(" | "));
    }
    md
}

pub fn csv(r: &SweepReport) -> String {
    let mut s = String::from("task,arm,split,episodes,successes,rate,ci95_low,ci95_high,drop,p,p_holm,errors,subgoals\n");
    for row in &r.rows {
        let sub: Vec<String> = row.subgoal_names.iter().zip(&row.subgoal_rates).map(|(n, v)| format!("{n}={v:.3}")).collect();
        let o = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.4}"));
        let _ = writeln!(s, "{},{},{},{},{},{:.4},{:.4},{:.4},{},{},{},{},{}", row.task, row.arm, label(row.split), row.episodes, row.successes, row.rate, row.ci95.0, row.ci95.1, o(row.drop), o(row.p), o(row.p_holm), row.errors, sub.join(";"));
    }
    s
}

/// Success per task and arm, one panel per split and one pooled.
fn success_plot(path: &Path, r: &SweepReport) -> Result<()> {
    let (mut groups, mut series) = (Vec::new(), Vec::new());
    let mut panels: Vec<(String, Vec<Bar>)> = Vec::new();
    for row in &r.rows {
        let g = index_of(&mut groups, &row.task);
        let s = index_of(&mut series, &row.arm);
        let title = match row.split {
            Some(sp) => format!("{} objects", sp.name()),
            None => "pooled over the splits".to_string(),
        };
        let bar = Bar { group: g, series: s, value: row.rate, ci: Some(row.ci95) };
        match panels.iter_mut().find(|p| p.0 == title) {
            Some(p) => p.1.push(bar),
            None => panels.push((title, vec![bar])),
        }
    }
    crate::eval::plots::grouped_bars(path, &format!("sweep {}: success per arm (95% Wilson interval; first arm = control)", r.sweep), "success", &groups, &series, &panels)
}

/// Pooled success against the arms' values (K, demonstrations), a line per task and the mean.
fn curve_plot(path: &Path, r: &SweepReport) -> Result<()> {
    let value = |task: &str, arm: &str| r.arms.iter().find(|a| a.task == task && a.name == arm).and_then(|a| a.value);
    let mut lines: Vec<crate::eval::plots::Line> = Vec::new();
    for row in r.rows.iter().filter(|x| x.split.is_none()) {
        let Some(v) = value(&row.task, &row.arm) else { continue };
        match lines.iter_mut().find(|l| l.0 == row.task) {
            Some(l) => l.1.push((v, row.rate, row.ci95)),
            None => lines.push((row.task.clone(), vec![(v, row.rate, row.ci95)])),
        }
    }
    if lines.is_empty() {
        return Ok(());
    }
    for l in &mut lines {
        l.1.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let mut xs: Vec<f64> = lines.iter().flat_map(|l| l.1.iter().map(|p| p.0)).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    let mean: Vec<(f64, f64, (f64, f64))> = xs
        .iter()
        .map(|&x| {
            let ys: Vec<f64> = lines.iter().filter_map(|l| l.1.iter().find(|p| p.0 == x).map(|p| p.1)).collect();
            let m = ys.iter().sum::<f64>() / ys.len() as f64;
            (x, m, (m, m))
        })
        .collect();
    lines.push(("mean".into(), mean));
    crate::eval::plots::curve(path, &format!("sweep {}: success pooled over splits", r.sweep), &axis_name(r), "success", &lines)
}

/// The curve's x axis, named by what the valued arms change ("8 clutter objects" → "clutter
/// objects", "K = 5" → "K"): the changes text without its numbers.
fn axis_name(r: &SweepReport) -> String {
    let changes = r.arms.iter().find(|a| a.value.is_some() && a.name != r.control).map(|a| a.changes.as_str()).unwrap_or("");
    let words: Vec<&str> = changes.split_whitespace().filter(|w| *w != "=" && w.parse::<f64>().is_err()).collect();
    if words.is_empty() || changes.contains(',') { "arm value".into() } else { words.join(" ") }
}

/// `sweep.{md,csv,json}`, `success.svg` and, where arms carry values, `curve.svg`.
pub fn write(dir: &Path, r: &SweepReport) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let put = |name: &str, text: String| -> Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, text).map_err(|e| Error::io(&p, e))
    };
    put("sweep.md", markdown(r))?;
    put("sweep.csv", csv(r))?;
    put("sweep.json", serde_json::to_string_pretty(r).map_err(|e| Error::Runtime(e.to_string()))? + "\n")?;
    success_plot(&dir.join("success.svg"), r)?;
    curve_plot(&dir.join("curve.svg"), r)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(changes: &[(&str, Option<f64>, &str)]) -> SweepReport {
        SweepReport {
            sweep: "s".into(),
            description: String::new(),
            control: changes[0].0.into(),
            seeds: String::new(),
            arms: changes.iter().map(|(n, v, c)| ArmInfo { task: "lift".into(), name: (*n).into(), value: *v, changes: (*c).into() }).collect(),
            rows: Vec::new(),
            provenance: Provenance::default(),
        }
    }

    #[test]
    fn the_curve_axis_is_named_by_what_the_valued_arms_change() {
        assert_eq!(axis_name(&report(&[("N=0", Some(0.0), "the control"), ("N=2", Some(2.0), "2 clutter objects")])), "clutter objects");
        assert_eq!(axis_name(&report(&[("K=15", Some(15.0), "the control"), ("K=5", Some(5.0), "K = 5")])), "K");
        assert_eq!(axis_name(&report(&[("40", Some(40.0), "the control"), ("10", Some(10.0), "10 demonstrations")])), "demonstrations");
        assert_eq!(axis_name(&report(&[("a", Some(1.0), "the control"), ("b", Some(2.0), "K = 5, 10 demonstrations")])), "arm value");
    }
}
