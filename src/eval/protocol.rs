//! The benchmark's seed ranges, in one place. Three purposes, kept apart: **train** (what
//! demonstrations and perception training render), **validation** (where every choice is made:
//! training length, thresholds, variants, which model ships) and **test** (where every
//! reported table is measured). Each results file names the range it used.

use serde::Serialize;

/// A named, half-open range of episode seeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SeedRange {
    pub name: &'static str,
    pub purpose: &'static str,
    pub start: u64,
    pub end: u64,
}

impl SeedRange {
    /// The `i`-th seed of the range.
    pub fn seed(&self, i: usize) -> u64 {
        self.start + i as u64
    }

    pub fn contains(&self, seed: u64) -> bool {
        (self.start..self.end).contains(&seed)
    }

    /// `name [start, end)` for reports.
    pub fn label(&self) -> String {
        format!("{} seeds [{}, {})", self.name, self.start, self.end)
    }
}

/// Expert demonstrations for policy training (`demos`, `train`, the benchmark suites).
pub const TRAIN_DEMOS: SeedRange = SeedRange { name: "train", purpose: "demonstrations", start: 0, end: 100_000 };
/// Renders the learned perception nets train on.
pub const TRAIN_PERCEPTION: SeedRange = SeedRange { name: "train", purpose: "perception training renders", start: 500_000, end: 600_000 };
/// Where choices are made (none is made on the test ranges).
pub const VALIDATION: SeedRange = SeedRange { name: "validation", purpose: "choices: training length, thresholds, variants, model selection", start: 300_000, end: 400_000 };
/// Closed-loop policy tables.
pub const TEST_POLICY: SeedRange = SeedRange { name: "test", purpose: "closed-loop policy tables", start: 200_000, end: 300_000 };
/// Scripted-expert tables. The experts were tuned until seeds 100000–100039 passed, so their
/// success is reported on a range they have never run on.
pub const TEST_EXPERTS: SeedRange = SeedRange { name: "test", purpose: "scripted-expert tables", start: 400_000, end: 500_000 };
/// Keypoint tables (masks, correspondence, tracking, the E1 strategies); their settings are
/// compared with `keypoints --eval --validation`.
pub const TEST_KEYPOINTS: SeedRange = SeedRange { name: "test", purpose: "keypoint tables", start: 600_000, end: 700_000 };
/// The experts' development seeds (what they were tuned on; `experts --development`), and the
/// perception speed bench's episodes (timings, no choice).
pub const EXPERT_DEVELOPMENT: SeedRange = SeedRange { name: "development", purpose: "expert tuning; perception timings", start: 100_000, end: 200_000 };

/// Every range, for reports and the disjointness test.
pub const ALL: [SeedRange; 7] = [TRAIN_DEMOS, EXPERT_DEVELOPMENT, TEST_POLICY, VALIDATION, TEST_EXPERTS, TRAIN_PERCEPTION, TEST_KEYPOINTS];

/// `n` episode seeds from `start` (`eval --seed`, `sweep --seed`): refused where they reach
/// into a training range (the policy would be scored on what it learned from), named after the
/// range they lie in otherwise (`custom` outside every range).
pub fn range_at(start: u64, n: usize) -> crate::error::Result<SeedRange> {
    let end = start.checked_add(n as u64).ok_or_else(|| crate::error::Error::Runtime(format!("seed {start} + {n} episodes overflows")))?;
    for r in [TRAIN_DEMOS, TRAIN_PERCEPTION] {
        if start < r.end && r.start < end {
            return Err(crate::error::Error::Runtime(format!("seeds [{start}, {end}) overlap the {} range for {} [{}, {}): evaluate on test seeds", r.name, r.purpose, r.start, r.end)));
        }
    }
    let within = ALL.iter().find(|r| r.start <= start && end <= r.end);
    Ok(match within {
        Some(r) => SeedRange { start, end, ..*r },
        None => SeedRange { name: "custom", purpose: "episodes (outside the named ranges)", start, end },
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_seed_range_at_a_start_is_named_and_kept_off_training_seeds() {
        let r = super::range_at(250_000, 20).unwrap();
        assert_eq!((r.name, r.start, r.end, r.seed(3)), ("test", 250_000, 250_020, 250_003));
        assert_eq!(super::range_at(310_000, 5).unwrap().name, "validation");
        assert_eq!(super::range_at(5_000_000, 5).unwrap().name, "custom");
        assert!(super::range_at(99_990, 20).unwrap_err().to_string().contains("overlap the train range for demonstrations"));
        assert!(super::range_at(550_000, 1).unwrap_err().to_string().contains("perception training renders"));
    }

    #[test]
    fn the_ranges_are_disjoint() {
        for (i, a) in super::ALL.iter().enumerate() {
            for b in &super::ALL[i + 1..] {
                assert!(a.end <= b.start || b.end <= a.start, "{a:?} overlaps {b:?}");
            }
        }
    }
}
