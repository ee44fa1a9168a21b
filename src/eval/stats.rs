//! Paired statistics. Two variants evaluated on the same seeds and instances give paired
//! episodes, so they are compared by McNemar's exact test on the discordant pairs (not by
//! whether their intervals overlap), and the tests of one table are Holm-corrected together.

use serde::{Deserialize, Serialize};

use crate::types::{EpisodeRecord, Split};

/// P(X ≥ k) for X ~ Binomial(n, 1/2).
pub fn binomial_tail_half(k: usize, n: usize) -> f64 {
    if k == 0 {
        return 1.0;
    }
    if k > n {
        return 0.0;
    }
    // Terms in log space (n reaches hundreds for pooled cells), summed from the largest.
    let ln_choose = |i: usize| -> f64 { ln_factorial(n) - ln_factorial(i) - ln_factorial(n - i) };
    let ln_half_n = -(n as f64) * std::f64::consts::LN_2;
    (k..=n).map(|i| (ln_choose(i) + ln_half_n).exp()).sum::<f64>().min(1.0)
}

fn ln_factorial(n: usize) -> f64 {
    (2..=n).map(|i| (i as f64).ln()).sum()
}

/// McNemar's exact test, two-sided: `b` pairs where only the first variant succeeded, `c`
/// where only the second did.
pub fn mcnemar_exact(b: usize, c: usize) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    (2.0 * binomial_tail_half(b.max(c), n)).min(1.0)
}

/// One-sided: the probability of at least `worse` of the `worse + better` discordant pairs
/// going against the candidate if neither is better (a regression test).
pub fn mcnemar_one_sided(worse: usize, better: usize) -> f64 {
    binomial_tail_half(worse, worse + better)
}

/// Holm's step-down adjustment of `p` (same order out as in), monotone and capped at 1.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut out = vec![1.0; m];
    let mut running: f64 = 0.0;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

/// A paired comparison of variant `b` against variant `a` on one task's episodes of one split
/// (or pooled over the splits: `split` is `None`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    pub task: String,
    pub a: String,
    pub b: String,
    pub split: Option<Split>,
    /// Pairs (same seed and instance) in the cell.
    pub pairs: usize,
    pub a_successes: usize,
    pub b_successes: usize,
    /// Discordant pairs: only `a` succeeded / only `b` did.
    pub only_a: usize,
    pub only_b: usize,
    /// McNemar exact, two-sided.
    pub p: f64,
    /// Holm-adjusted across every comparison of the table.
    pub p_holm: f64,
}

/// The paired cells of `b` against `a` in `records`: per task and split, then pooled per task;
/// episodes pair up by (task, split, seed, instance). Holm-adjusted across all of them.
pub fn compare(records: &[EpisodeRecord], a: &str, b: &str) -> Vec<Paired> {
    with_holm(cells(records, a, b))
}

/// Sets every cell's `p_holm`: Holm over `cells` as one family.
fn with_holm(mut cells: Vec<Paired>) -> Vec<Paired> {
    let adjusted = holm(&cells.iter().map(|c| c.p).collect::<Vec<_>>());
    for (c, p) in cells.iter_mut().zip(adjusted) {
        c.p_holm = p;
    }
    cells
}

/// `compare`'s cells before any adjustment.
fn cells(records: &[EpisodeRecord], a: &str, b: &str) -> Vec<Paired> {
    let mut tasks: Vec<&str> = Vec::new();
    for r in records.iter().filter(|r| r.variant == a) {
        if !tasks.contains(&r.task.as_str()) {
            tasks.push(&r.task);
        }
    }
    let mut out = Vec::new();
    for task in tasks {
        let mut pooled: Vec<(bool, bool)> = Vec::new();
        for split in Split::ALL.into_iter().map(Some).chain([None]) {
            let pairs: Vec<(bool, bool)> = match split {
                None => std::mem::take(&mut pooled),
                Some(s) => {
                    let cell = |v: &str| -> Vec<&EpisodeRecord> { records.iter().filter(|r| r.task == task && r.variant == v && r.split == s).collect() };
                    let theirs = cell(b);
                    let p: Vec<(bool, bool)> = cell(a).into_iter().filter_map(|ra| theirs.iter().find(|rb| rb.seed == ra.seed && rb.instance == ra.instance).map(|rb| (ra.success, rb.success))).collect();
                    pooled.extend(&p);
                    p
                }
            };
            if pairs.is_empty() {
                continue;
            }
            let only_a = pairs.iter().filter(|p| p.0 && !p.1).count();
            let only_b = pairs.iter().filter(|p| !p.0 && p.1).count();
            out.push(Paired {
                task: task.into(),
                a: a.into(),
                b: b.into(),
                split,
                pairs: pairs.len(),
                a_successes: pairs.iter().filter(|p| p.0).count(),
                b_successes: pairs.iter().filter(|p| p.1).count(),
                only_a,
                only_b,
                p: mcnemar_exact(only_a, only_b),
                p_holm: 1.0,
            });
        }
    }
    out
}

/// Every variant against the first one the records name (e.g. `no-gating` against `gated`).
pub fn against_first(records: &[EpisodeRecord]) -> Vec<Paired> {
    let mut variants: Vec<&str> = Vec::new();
    for r in records {
        if !variants.contains(&r.variant.as_str()) {
            variants.push(&r.variant);
        }
    }
    let Some((first, rest)) = variants.split_first() else { return Vec::new() };
    // One Holm family for the whole table.
    with_holm(rest.iter().flat_map(|b| cells(records, first, b)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_tails_match_hand_computed_binomials() {
        // P(X ≥ 9 | 10, ½) = (C(10,9) + C(10,10)) / 1024 = 11/1024.
        assert!((binomial_tail_half(9, 10) - 11.0 / 1024.0).abs() < 1e-12);
        assert!((binomial_tail_half(0, 7) - 1.0).abs() < 1e-12);
        // Symmetric: P(X ≥ 50 | 100) = ½ + C(100,50)/2^101 ≈ 0.539795.
        assert!((binomial_tail_half(50, 100) - 0.539_794_618_4).abs() < 1e-8);
        // McNemar exact: 0 vs 5 discordant is p = 2/32; 1 vs 9 is 22/1024; none is 1.
        assert!((mcnemar_exact(0, 5) - 0.0625).abs() < 1e-12);
        assert!((mcnemar_exact(9, 1) - 22.0 / 1024.0).abs() < 1e-12);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        assert!((mcnemar_one_sided(4, 0) - 1.0 / 16.0).abs() < 1e-12);
    }

    #[test]
    fn holm_steps_down_and_stays_monotone() {
        let adj = holm(&[0.01, 0.04, 0.03]);
        // Sorted 0.01·3 = 0.03, 0.03·2 = 0.06, max(0.04·1, 0.06) = 0.06.
        assert_eq!(adj.iter().map(|p| (p * 1e6).round() / 1e6).collect::<Vec<_>>(), vec![0.03, 0.06, 0.06]);
        assert_eq!(holm(&[0.5, 0.9]), vec![1.0, 1.0]);
    }

    fn rec(variant: &str, split: Split, seed: u64, success: bool) -> EpisodeRecord {
        EpisodeRecord {
            task: "cut".into(),
            variant: variant.into(),
            split,
            instance: format!("knife#{}", seed % 3),
            novelty: None,
            seed,
            policy_seed: None,
            success,
            subgoal_names: vec![],
            diagnostics: vec![],
            subgoals: vec![],
            first_step: vec![],
            steps: 1,
            error: None,
            k_eff_mean: 0.0,
            k_eff: vec![],
            gates: vec![],
        }
    }

    #[test]
    fn pairs_follow_seeds_and_pooling_sums_the_splits() {
        let mut r = Vec::new();
        for s in 0..10 {
            // Seen: gated wins 6 pairs outright; unseen: tied on every pair.
            r.push(rec("gated", Split::Seen, s, s < 8));
            r.push(rec("no-gating", Split::Seen, s, s < 2));
            r.push(rec("gated", Split::Unseen, s, s % 2 == 0));
            r.push(rec("no-gating", Split::Unseen, s, s % 2 == 0));
        }
        let c = against_first(&r);
        assert_eq!(c.len(), 3, "seen, unseen, pooled");
        let seen = &c[0];
        assert_eq!((seen.split, seen.pairs, seen.only_a, seen.only_b), (Some(Split::Seen), 10, 6, 0));
        assert!((seen.p - 2.0 / 64.0).abs() < 1e-12);
        assert_eq!((c[1].only_a, c[1].only_b, c[1].p), (0, 0, 1.0));
        let pooled = &c[2];
        assert_eq!((pooled.split, pooled.pairs, pooled.a_successes, pooled.b_successes), (None, 20, 13, 7));
        // Holm over three tests: the smallest p times 3.
        assert!((c.iter().map(|x| x.p_holm).fold(1.0, f64::min) - 3.0 * 2.0 / 64.0).abs() < 1e-12);
    }
}
