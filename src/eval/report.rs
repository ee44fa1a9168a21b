//! Result tables from episode records: success per task × variant × split with n and the
//! Wilson 95 % interval, the sub-goal rubric (the paper's Fig. 6), mean K_eff (Fig. 8a), as
//! Markdown, CSV and JSON, SVG plots of each, and the episode records themselves as JSONL so
//! every number traces back to its episodes.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::task::{Novelty, Split};
use crate::error::{Error, Result};
use crate::types::{EpisodeRecord, Rollout};
use crate::eval::protocol::{TEST_POLICY, TRAIN_DEMOS};
use crate::eval::provenance::Provenance;
use crate::eval::stats::Paired;
use crate::eval::wilson;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub task: String,
    pub variant: String,
    pub split: Split,
    /// A row of the novel split's never-seen instances only (beside the whole split's row).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub novelty: Option<Novelty>,
    pub episodes: usize,
    pub successes: usize,
    pub rate: f64,
    pub ci95: (f64, f64),
    pub subgoal_names: Vec<String>,
    pub subgoal_rates: Vec<f64>,
    /// Which sub-goals are diagnostics (outside the ordered chain and success).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub diagnostics: Vec<String>,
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
    /// Every variant against the first on the same seeds and instances (McNemar exact per
    /// cell and pooled per task, Holm-corrected across the table).
    #[serde(default)]
    pub comparisons: Vec<Paired>,
    /// The seed ranges the table's episodes came from (`eval::protocol`).
    #[serde(default)]
    pub seeds: Vec<String>,
    /// Which commit, CPU, SIMD set, renderer and crate versions made the table (absent from
    /// tables made before it was recorded).
    #[serde(default)]
    pub provenance: Option<Provenance>,
    /// Where a row's episodes were dealt to several trained policies: each one's successes,
    /// the spread a single training run would have hidden.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub by_training_seed: Vec<SeedRow>,
}

/// One trained policy's share of a row: its successes per split, in the table's split order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedRow {
    pub task: String,
    pub variant: String,
    pub training_seed: u64,
    /// (split, successes, episodes).
    pub splits: Vec<(Split, usize, usize)>,
}

/// The per-training-seed rows of records that name their policy's seed, in the order tasks,
/// variants and seeds first appear.
pub fn by_training_seed(records: &[EpisodeRecord]) -> Vec<SeedRow> {
    let mut out: Vec<SeedRow> = Vec::new();
    for r in records {
        let Some(seed) = r.policy_seed else { continue };
        let i = match out.iter().position(|s| s.task == r.task && s.variant == r.variant && s.training_seed == seed) {
            Some(i) => i,
            None => {
                out.push(SeedRow { task: r.task.clone(), variant: r.variant.clone(), training_seed: seed, splits: Vec::new() });
                out.len() - 1
            }
        };
        let splits = &mut out[i].splits;
        let j = match splits.iter().position(|c| c.0 == r.split) {
            Some(j) => j,
            None => {
                splits.push((r.split, 0, 0));
                splits.len() - 1
            }
        };
        splits[j].1 += r.success as usize;
        splits[j].2 += 1;
    }
    out
}

impl Table {
    /// The table of `records`: rows, paired comparisons and this run's provenance.
    pub fn of(suite: String, perception: String, wall_seconds: f64, notes: Vec<String>, records: &[EpisodeRecord]) -> Table {
        let m = crate::eval::provenance::machine();
        Table {
            suite,
            machine: format!("{} ({} cores, {})", m.cpu, m.cores, m.profile),
            perception,
            wall_seconds,
            notes,
            rows: rows(records),
            comparisons: crate::eval::stats::against_first(records),
            seeds: vec![format!("demonstrations on {}", TRAIN_DEMOS.label()), format!("episodes on {}", TEST_POLICY.label())],
            provenance: Some(crate::eval::provenance::rendering()),
            by_training_seed: by_training_seed(records),
        }
    }
}

/// A table cell's split, and for a never-seen row its novelty: `novel (never-seen)`.
pub fn cell_label(split: Split, novelty: Option<Novelty>) -> String {
    match novelty {
        Some(n) => format!("{} ({})", split.name(), n.name()),
        None => split.name().to_string(),
    }
}

impl Row {
    pub fn label(&self) -> String {
        cell_label(self.split, self.novelty)
    }

    /// The same cell of another table.
    pub fn same_cell(&self, o: &Row) -> bool {
        self.task == o.task && self.variant == o.variant && self.split == o.split && self.novelty == o.novelty
    }
}

/// Aggregates records into rows, in the order tasks and variants first appear, splits in
/// seen / unseen / novel order; after the novel row, one of its never-seen instances alone
/// (where it has any).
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
        let cell = |split: Split, novelty: Option<Novelty>| -> Vec<&EpisodeRecord> {
            records.iter().filter(|r| r.task == task && r.variant == variant && r.split == split && novelty.is_none_or(|n| r.novelty == Some(n))).collect()
        };
        // A novel split of never-seen instances only is one row, labelled so; a mixed one has
        // a second row of its never-seen instances.
        let novel = cell(Split::Novel, None);
        let all_never = !novel.is_empty() && novel.iter().all(|r| r.novelty == Some(Novelty::NeverSeen));
        let mixed = !all_never && novel.iter().any(|r| r.novelty == Some(Novelty::NeverSeen));
        let mut cells = vec![(Split::Seen, None), (Split::Unseen, None), (Split::Novel, all_never.then_some(Novelty::NeverSeen))];
        if mixed {
            cells.push((Split::Novel, Some(Novelty::NeverSeen)));
        }
        for (split, novelty) in cells {
            let eps = cell(split, novelty);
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
                novelty,
                episodes: n,
                successes: k,
                rate: k as f64 / n as f64,
                ci95: wilson(k, n),
                subgoal_rates: (0..names.len()).map(|j| eps.iter().filter(|r| r.subgoals.get(j) == Some(&true)).count() as f64 / n as f64).collect(),
                subgoal_names: names,
                diagnostics: eps[0].diagnostics.clone(),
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
    if !t.seeds.is_empty() {
        let _ = writeln!(md, "Seeds: {}.\n", t.seeds.join("; "));
    }
    if let Some(p) = &t.provenance {
        let _ = writeln!(md, "Provenance: {}.\n", p.line());
    }
    for n in &t.notes {
        let _ = writeln!(md, "- {n}");
    }
    md += "\n## Success\n\n| task | policy | split | n | success | rate | 95% CI | K_eff | errors |\n|---|---|---|---:|---:|---:|---|---:|---:|\n";
    for r in &t.rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | [{}, {}] | {:.1} | {} |",
            r.task, r.variant, r.label(), r.episodes, r.successes, pct(r.rate), pct(r.ci95.0), pct(r.ci95.1), r.k_eff_mean, r.errors
        );
    }
    if !t.by_training_seed.is_empty() {
        md += "\n## By training seed (each row's episodes dealt to its policies in blocks per split)\n\n| task | policy | training seed | successes per split | all |\n|---|---|---:|---|---:|\n";
        for r in &t.by_training_seed {
            let cells: Vec<String> = r.splits.iter().map(|(s, k, n)| format!("{} {k}/{n}", s.name())).collect();
            let (k, n) = r.splits.iter().fold((0, 0), |a, c| (a.0 + c.1, a.1 + c.2));
            let _ = writeln!(md, "| {} | {} | {} | {} | {k}/{n} |", r.task, r.variant, r.training_seed, cells.join(", "));
        }
    }
    if !t.comparisons.is_empty() {
        md += "\n## Paired comparisons (same seeds and instances; McNemar exact, Holm-corrected across the table)\n\n| task | split | variants | pairs | successes | only first / only second | p | p (Holm) |\n|---|---|---|---:|---:|---:|---:|---:|\n";
        for c in &t.comparisons {
            let _ = writeln!(
                md,
                "| {} | {} | {} vs {} | {} | {} vs {} | {} / {} | {:.3} | {:.3} |",
                c.task,
                c.split.map_or("pooled", |s| s.name()),
                c.a,
                c.b,
                c.pairs,
                c.a_successes,
                c.b_successes,
                c.only_a,
                c.only_b,
                c.p,
                c.p_holm
            );
        }
    }
    md += "\n## Sub-goal rubric (share of episodes reaching each sub-goal, in order: one counts only after every earlier one; † a diagnostic, outside the chain and success)\n";
    let mut last = String::new();
    for r in &t.rows {
        if r.task != last {
            let names: Vec<String> = r.subgoal_names.iter().map(|n| if r.diagnostics.contains(n) { format!("{n} †") } else { n.clone() }).collect();
            let _ = write!(md, "\n### {}\n\n| policy | split | {} |\n|---|---|{}\n", r.task, names.join(" | "), "---:|".repeat(r.subgoal_names.len()));
            last = r.task.clone();
        }
        let _ = writeln!(md, "| {} | {} | {} |", r.variant, r.label(), r.subgoal_rates.iter().map(|&v| pct(v)).collect::<Vec<_>>().join(" | "));
    }
    md
}

pub fn csv(t: &Table) -> String {
    let mut s = String::from("task,policy,split,episodes,successes,rate,ci95_low,ci95_high,k_eff_mean,errors,subgoals\n");
    for r in &t.rows {
        let sub: Vec<String> = r.subgoal_names.iter().zip(&r.subgoal_rates).map(|(n, v)| format!("{n}={v:.3}")).collect();
        let _ = writeln!(s, "{},{},{},{},{},{:.4},{:.4},{:.4},{:.3},{},{}", r.task, r.variant, r.label(), r.episodes, r.successes, r.rate, r.ci95.0, r.ci95.1, r.k_eff_mean, r.errors, sub.join(";"));
    }
    s
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// Appends records as JSON lines (one file per suite run; written as episodes finish, so an
/// interrupted run keeps what it had).
pub(crate) fn append_jsonl<T: Serialize>(path: &Path, items: &[T]) -> Result<()> {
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

/// What the regression gate found: failures (significant drops) and notes (changes that are
/// not failures).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Gate {
    pub failures: Vec<String>,
    pub notes: Vec<String>,
}

/// The regression gate. Current and reference episodes share seeds and instances, so each
/// (task, policy) is compared pair by pair: success and every rubric sub-goal, per split and
/// pooled over the splits, by a one-sided McNemar exact test for a drop, Holm-corrected across
/// the whole gate. A drop with adjusted p < `alpha` fails; a cell the reference has and this
/// run lacks fails. Records that differ at all are reported, and called out when the run is
/// on the reference's platform (same CPU, SIMD set and renderer), where they should match bit
/// for bit.
pub fn regressions(current: &Table, reference: &Table, cur: &[EpisodeRecord], refs: &[EpisodeRecord], alpha: f64) -> Gate {
    let mut gate = Gate::default();
    for r in &reference.rows {
        if !current.rows.iter().any(|c| c.same_cell(r)) {
            gate.failures.push(format!("{} / {} / {}: missing from this run", r.task, r.variant, r.label()));
        }
    }
    // (label, worse, better): worse = reached in the reference's episode, not in this run's.
    let mut tests: Vec<(String, usize, usize)> = Vec::new();
    let mut changed = 0;
    let mut keys: Vec<(&str, &str)> = Vec::new();
    for r in refs {
        if !keys.contains(&(r.task.as_str(), r.variant.as_str())) {
            keys.push((&r.task, &r.variant));
        }
    }
    for (task, variant) in keys {
        let pairs: Vec<(&EpisodeRecord, &EpisodeRecord)> = refs
            .iter()
            .filter(|r| r.task == task && r.variant == variant)
            .filter_map(|r| cur.iter().find(|c| c.task == r.task && c.variant == r.variant && c.split == r.split && c.seed == r.seed && c.instance == r.instance).map(|c| (r, c)))
            .collect();
        changed += pairs.iter().filter(|(r, c)| r != c).count();
        let names = pairs.first().map(|p| p.0.subgoal_names.clone()).unwrap_or_default();
        let outcomes: Vec<(String, Box<dyn Fn(&EpisodeRecord) -> bool>)> = std::iter::once(("success".to_string(), Box::new(|e: &EpisodeRecord| e.success) as Box<dyn Fn(&EpisodeRecord) -> bool>))
            .chain(names.iter().enumerate().map(|(j, n)| (n.clone(), Box::new(move |e: &EpisodeRecord| e.subgoals.get(j) == Some(&true)) as Box<dyn Fn(&EpisodeRecord) -> bool>)))
            .collect();
        for split in Split::ALL.into_iter().map(Some).chain([None]) {
            let cell: Vec<_> = pairs.iter().filter(|(r, _)| split.is_none_or(|s| r.split == s)).collect();
            if cell.is_empty() {
                continue;
            }
            for (what, reached) in &outcomes {
                let worse = cell.iter().filter(|(r, c)| reached(r) && !reached(c)).count();
                let better = cell.iter().filter(|(r, c)| !reached(r) && reached(c)).count();
                tests.push((format!("{task} / {variant} / {} / {what}", split.map_or("pooled", |s| s.name())), worse, better));
            }
        }
    }
    let p: Vec<f64> = tests.iter().map(|t| crate::eval::stats::mcnemar_one_sided(t.1, t.2)).collect();
    for ((label, worse, better), (p, q)) in tests.iter().zip(p.iter().zip(crate::eval::stats::holm(&p))) {
        if q < alpha {
            gate.failures.push(format!("{label}: reached in {worse} reference episodes this run missed, the reverse in {better} (McNemar one-sided p = {p:.4}, Holm {q:.4} < {alpha})"));
        }
    }
    let same = match (&current.provenance, &reference.provenance) {
        (Some(a), Some(b)) => a.same_platform(b),
        _ => false,
    };
    if changed > 0 {
        let platform = if same { "on the reference's platform, where they should be identical: something changed the episodes" } else { "on another platform (CPU, SIMD set or renderer), where training may round differently" };
        gate.notes.push(format!("{changed} of {} episode records differ from the reference's, {platform}", refs.len()));
    }
    gate
}

/// Reads `episodes.jsonl` (one record a line); an error names the file and the line.
pub fn read_records(path: &Path) -> Result<Vec<EpisodeRecord>> {
    let text = crate::error::read_text(path)?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| Error::Parse { path: path.to_path_buf(), message: format!("line {}: {e}", i + 1) }))
        .collect()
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
            novelty: None,
            seed,
            policy_seed: None,
            success: sub.iter().all(|&s| s),
            subgoal_names: vec!["reach".into(), "done".into()],
            diagnostics: vec![],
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
        Table { suite: "t".into(), machine: "m".into(), perception: "p".into(), wall_seconds: 1.0, notes: vec![], rows: rows(records), comparisons: vec![], seeds: vec![], provenance: None, by_training_seed: vec![] }
    }

    #[test]
    fn each_training_seed_gets_its_own_successes_and_one_policy_rows_none() {
        assert!(by_training_seed(&[rec("lift", Split::Seen, 0, [true, true])]).is_empty());
        let mut r: Vec<EpisodeRecord> = Vec::new();
        for (split, seeds) in [(Split::Seen, [true, true, false, false, true, true]), (Split::Novel, [false, true, true, true, false, false])] {
            for (i, ok) in seeds.into_iter().enumerate() {
                r.push(EpisodeRecord { policy_seed: Some(i as u64 / 3), ..rec("sweep", split, i as u64, [true, ok]) });
            }
        }
        let t = Table { by_training_seed: by_training_seed(&r), ..table(&r) };
        let got: Vec<(u64, Vec<(Split, usize, usize)>)> = t.by_training_seed.iter().map(|s| (s.training_seed, s.splits.clone())).collect();
        assert_eq!(got, vec![(0, vec![(Split::Seen, 2, 3), (Split::Novel, 2, 3)]), (1, vec![(Split::Seen, 2, 3), (Split::Novel, 1, 3)])]);
        let md = markdown(&t);
        assert!(md.contains("| sweep | gated | 1 | seen 2/3, novel 1/3 | 3/6 |"), "{md}");
        // The row itself still pools both policies' episodes.
        assert_eq!((t.rows[0].episodes, t.rows[0].successes), (6, 4));
    }

    #[test]
    fn never_seen_instances_get_their_own_row() {
        let novel = |seed: u64, n: Option<Novelty>| EpisodeRecord { novelty: n, ..rec("pour", Split::Novel, seed, [true, seed % 2 == 0]) };
        // Mixed: the whole split, then its never-seen instances alone.
        let r: Vec<EpisodeRecord> = (0..6).map(|i| novel(i, if i < 4 { Some(Novelty::Policy) } else { Some(Novelty::NeverSeen) })).collect();
        let t = table(&r);
        let labels: Vec<(String, usize, usize)> = t.rows.iter().map(|r| (r.label(), r.episodes, r.successes)).collect();
        assert_eq!(labels, vec![("novel".to_string(), 6, 3), ("novel (never-seen)".to_string(), 2, 1)]);
        assert!(markdown(&t).contains("| pour | gated | novel (never-seen) | 2 | 1 |"));
        // Only never-seen instances: one row, labelled so.
        let r: Vec<EpisodeRecord> = (0..4).map(|i| novel(i, Some(Novelty::NeverSeen))).collect();
        let t = table(&r);
        assert_eq!(t.rows.iter().map(|r| r.label()).collect::<Vec<_>>(), vec!["novel (never-seen)"]);
        // A reference whose never-seen row this run lacks fails the gate.
        let mixed: Vec<EpisodeRecord> = (0..6).map(|i| novel(i, if i < 4 { Some(Novelty::Policy) } else { Some(Novelty::NeverSeen) })).collect();
        let policy_only: Vec<EpisodeRecord> = (0..4).map(|i| novel(i, Some(Novelty::Policy))).collect();
        let g = regressions(&table(&policy_only), &table(&mixed), &policy_only, &mixed, 0.05);
        assert!(g.failures.iter().any(|f| f.contains("novel (never-seen): missing")), "{:?}", g.failures);
    }

    #[test]
    fn rows_count_successes_and_subgoals_and_the_gate_tests_paired_drops() {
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
        // The gate pairs episodes by seed: the same records pass with no note.
        let g = regressions(&t, &t, &r, &r, 0.05);
        assert_eq!(g, Gate::default());
        // Three of eight seen successes lost: a drop, but not a significant one at n = 10.
        let mut three = r.clone();
        for e in three.iter_mut().filter(|e| e.split == Split::Seen && (5..8).contains(&e.seed)) {
            (e.success, e.subgoals) = (false, vec![true, false]);
        }
        let g = regressions(&table(&three), &t, &three, &r, 0.05);
        assert!(g.failures.is_empty(), "{:?}", g.failures);
        assert!(g.notes[0].starts_with("3 of 14 episode records differ") && g.notes[0].contains("another platform"), "{:?}", g.notes);
        // Every seen success lost, and the novel cell missing: both fail.
        let none: Vec<EpisodeRecord> = (0..10).map(|i| rec("lift", Split::Seen, i, [true, false])).collect();
        let g = regressions(&table(&none), &t, &none, &r, 0.05);
        assert_eq!(g.failures.len(), 5, "{:?}", g.failures);
        assert!(g.failures[0].contains("novel: missing"));
        assert!(g.failures.iter().any(|f| f.starts_with("lift / gated / seen / success:") && f.contains("8 reference episodes")), "{:?}", g.failures);
        assert!(!g.failures.iter().any(|f| f.contains("/ reach:")), "reach never dropped");
    }
}
