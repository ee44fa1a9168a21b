//! A sweep's record files: one JSON line per finished episode, appended as it ends (a kill
//! loses at most the line being written, which the next run drops and re-runs), per shard
//! `episodes.shard-<i>-of-<n>.jsonl` or, unsharded, `episodes.jsonl`; `plan.json` fingerprints
//! the plan so a resumed run cannot mix two different sweeps in one folder.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::jobs::sweep::plan::{Plan, Shard};
use crate::types::{EpisodeRecord, Split};

pub fn file(out: &Path, shard: Shard) -> PathBuf {
    if shard == Shard::ALL { out.join("episodes.jsonl") } else { out.join(format!("episodes.shard-{}.jsonl", shard.label())) }
}

/// The shard files in `out`, sorted by name.
pub fn shard_files(out: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(out).map_err(|e| Error::io(out, e))?;
    let mut v: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("episodes.shard-") && n.ends_with(".jsonl"))).collect();
    v.sort();
    Ok(v)
}

pub fn key(r: &EpisodeRecord) -> (String, String, Split, u64) {
    (r.task.clone(), r.variant.clone(), r.split, r.seed)
}

/// A sweep keeps the per-episode K_eff mean, not every step's gate weights (which would make a
/// few thousand episodes tens of megabytes; the paper suite keeps them).
pub fn slim(mut r: EpisodeRecord) -> EpisodeRecord {
    r.k_eff.clear();
    r.gates.clear();
    r
}

#[derive(Serialize)]
struct Fingerprint<'a> {
    spec: &'a crate::config::sweep::SweepSpec,
    seeds: (u64, u64),
    policies: Vec<String>,
    arms: Vec<(String, String, String)>,
}

/// Writes `<out>/plan.json`, or checks that the one there is this plan's. (Its own file: the
/// report's `sweep.json` replaces nothing it needs, so a finished sweep can be run again.)
pub fn claim(out: &Path, plan: &Plan, stems: &[Vec<PathBuf>]) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let fp = Fingerprint {
        spec: &plan.spec,
        seeds: (plan.seeds.start, plan.seeds.end),
        policies: stems.iter().flatten().map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()).collect(),
        arms: plan.tasks.iter().flat_map(|t| t.arms.iter().map(|a| (t.setup.name().to_string(), a.name.clone(), a.changes.clone()))).collect(),
    };
    let text = serde_json::to_string_pretty(&fp).map_err(|e| Error::Runtime(e.to_string()))? + "\n";
    let path = out.join("plan.json");
    if path.exists() {
        let old = crate::error::read_text(&path)?;
        if old != text {
            return Err(Error::Runtime(format!("{}: made by a different sweep (spec, seeds or policies changed); give another --out or remove the folder", path.display())));
        }
        return Ok(());
    }
    std::fs::write(&path, text).map_err(|e| Error::io(&path, e))
}

/// The records in `path` (none when it does not exist). A last line cut off by a kill is
/// dropped from the file; a malformed line before it is an error naming the line.
pub fn read_resumable(path: &Path) -> Result<Vec<EpisodeRecord>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = crate::error::read_text(path)?;
    let mut out = Vec::new();
    let mut good_bytes = 0;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        if !line.ends_with('\n') {
            // Only the last line can lack its newline: the run stopped while writing it.
            eprintln!("{}: dropping an unfinished last line (the run was stopped while writing it)", path.display());
            let f = std::fs::OpenOptions::new().write(true).open(path).map_err(|e| Error::io(path, e))?;
            f.set_len(good_bytes as u64).map_err(|e| Error::io(path, e))?;
            break;
        }
        let r = serde_json::from_str::<EpisodeRecord>(line.trim_end()).map_err(|e| Error::Parse { path: path.to_path_buf(), message: format!("line {}: {e}", i + 1) })?;
        out.push(r);
        good_bytes += line.len();
    }
    Ok(out)
}

/// Appends one record as a line, flushed before returning.
pub fn append(path: &Path, r: &EpisodeRecord) -> Result<()> {
    let line = serde_json::to_string(r).map_err(|e| Error::Runtime(e.to_string()))? + "\n";
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| Error::io(path, e))?;
    f.write_all(line.as_bytes()).and_then(|_| f.flush()).map_err(|e| Error::io(path, e))
}

/// `records` in the plan's job order; an error when one is missing, foreign, or recorded twice
/// with different contents (the same episode twice, identical, is kept once).
pub fn in_plan_order(plan: &Plan, records: Vec<EpisodeRecord>) -> Result<Vec<EpisodeRecord>> {
    let mut by_key: std::collections::BTreeMap<_, EpisodeRecord> = std::collections::BTreeMap::new();
    for r in records {
        let k = key(&r);
        if let Some(old) = by_key.get(&k) {
            if *old != r {
                return Err(Error::Runtime(format!("{} / {} / {} / seed {}: recorded twice with different outcomes", k.0, k.1, k.2.name(), k.3)));
            }
            continue;
        }
        by_key.insert(k, r);
    }
    let jobs = plan.jobs();
    let mut out = Vec::with_capacity(jobs.len());
    let mut missing = Vec::new();
    for j in &jobs {
        match by_key.remove(&plan.key(j)) {
            Some(r) => out.push(r),
            None => missing.push(j),
        }
    }
    if let Some(j) = missing.first() {
        let (t, a, s, seed) = plan.key(j);
        return Err(Error::Runtime(format!("{} of {} episodes are not recorded yet (first: {t} / {a} / {} / seed {seed}); run the missing shards", missing.len(), jobs.len(), s.name())));
    }
    if let Some((k, _)) = by_key.into_iter().next() {
        return Err(Error::Runtime(format!("a record ({} / {} / {} / seed {}) is not an episode of this sweep", k.0, k.1, k.2.name(), k.3)));
    }
    Ok(out)
}

/// Writes `records` to `path` through a temporary file and a rename.
pub fn write_ordered(path: &Path, records: &[EpisodeRecord]) -> Result<()> {
    let mut text = String::new();
    for r in records {
        text += &(serde_json::to_string(r).map_err(|e| Error::Runtime(e.to_string()))? + "\n");
    }
    let tmp = path.with_extension("jsonl.tmp");
    std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

#[derive(Serialize)]
struct Run {
    shard: String,
    seconds: f64,
    training_seconds: f64,
    episodes_run: usize,
    episodes_resumed: usize,
    policies_trained: usize,
    machine: String,
}

/// A run's wall time, and the part of it spent training (or loading) policies.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    pub seconds: f64,
    pub training_seconds: f64,
}

/// Appends this run's wall time to `<out>/runs.jsonl` (kept out of the report, which must not
/// depend on the clock).
pub fn log_run(out: &Path, shard: Shard, t: Timing, run: usize, resumed: usize, trained: usize) -> Result<()> {
    let m = crate::eval::provenance::machine();
    let r = Run { shard: shard.label(), seconds: t.seconds, training_seconds: t.training_seconds, episodes_run: run, episodes_resumed: resumed, policies_trained: trained, machine: format!("{} ({} cores, {})", m.cpu, m.cores, m.profile) };
    crate::eval::report::append_jsonl(&out.join("runs.jsonl"), &[r])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cut_off_last_line_is_dropped_and_a_bad_line_before_it_is_named() {
        let scratch = crate::testing::scratch();
        let dir = scratch.path().to_path_buf();
        let p = dir.join("episodes.jsonl");
        let rec = EpisodeRecord {
            task: "lift".into(),
            variant: "default".into(),
            split: Split::Seen,
            instance: "mug#1".into(),
            novelty: None,
            seed: 200_000,
            policy_seed: None,
            success: true,
            subgoal_names: vec!["reach".into()],
            diagnostics: vec![],
            subgoals: vec![true],
            first_step: vec![Some(3)],
            steps: 9,
            error: None,
            k_eff_mean: 3.0,
            k_eff: vec![3.0],
            gates: vec![vec![0.5, 0.5]],
        };
        append(&p, &slim(rec.clone())).unwrap();
        let whole = std::fs::read(&p).unwrap();
        std::fs::write(&p, [whole.as_slice(), b"{\"task\":\"lift\",\"var"].concat()).unwrap();
        let got = read_resumable(&p).unwrap();
        assert_eq!(got, vec![EpisodeRecord { k_eff: vec![], gates: vec![], ..rec.clone() }]);
        assert_eq!(std::fs::read(&p).unwrap(), whole, "the cut-off line is gone from the file");
        std::fs::write(&p, [b"not json\n".as_slice(), whole.as_slice()].concat()).unwrap();
        let err = read_resumable(&p).unwrap_err().to_string();
        assert!(err.contains("episodes.jsonl") && err.contains("line 1"), "{err}");
    }
}
