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

#[cfg(test)]
mod tests {
    #[test]
    fn the_ranges_are_disjoint() {
        for (i, a) in super::ALL.iter().enumerate() {
            for b in &super::ALL[i + 1..] {
                assert!(a.end <= b.start || b.end <= a.start, "{a:?} overlaps {b:?}");
            }
        }
    }
}
