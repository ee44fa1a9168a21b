//! A benchmark row trained from several seeds: each run is the run trained alone, the row's
//! episodes are dealt to the runs in blocks, and the table keeps each run's successes.

use crate::common;

use std::sync::Arc;

use afford2act::config::task::Split;
use afford2act::eval::report;
use afford2act::jobs::bench::policy::{Suite, Variant, run_suite};
use afford2act::jobs::train as suite;
use afford2act::jobs::{Quiet, Setup, eval};
use afford2act::policy::train::TrainConfig;
use afford2act::policy::{Checkpoint, PolicyConfig};
use indicatif::ProgressBar;

#[test]
fn a_row_trained_from_two_seeds_deals_its_episodes_to_runs_that_match_the_runs_trained_alone() {
    let scratch = common::scratch();
    let out = scratch.path().join(format!("a2a_two_seeds_{}", std::process::id()));
    let train = TrainConfig { steps: 40, ..TrainConfig::default() };
    let two = Suite {
        name: "two-seeds".into(),
        tasks: vec![common::path("tasks/lift.toml")],
        demos: 3,
        train: train.clone(),
        policy: PolicyConfig::default(),
        episodes: 4,
        splits: vec![Split::Unseen],
        train_seeds: 2,
        variants: vec![Variant::gated()],
    };
    let table = run_suite(&two, None, &out, &Quiet).unwrap();
    let records = report::read_records(&out.join("episodes.jsonl")).unwrap();
    assert_eq!(records.iter().map(|r| r.policy_seed).collect::<Vec<_>>(), vec![Some(0), Some(0), Some(1), Some(1)]);
    assert_eq!(table.by_training_seed.iter().map(|s| (s.training_seed, s.splits[0].2)).collect::<Vec<_>>(), vec![(0, 2), (1, 2)]);
    assert_eq!(table.rows[0].episodes, 4);

    // The first run keeps the one-policy file name; the second is named by its seed.
    let models = out.join("models");
    let (c0, c1) = (Checkpoint::load(&models.join("lift_gated")).unwrap(), Checkpoint::load(&models.join("lift_gated_seed1")).unwrap());
    assert_eq!((c0.meta.train.seed, c1.meta.train.seed), (0, 1));
    let weights = |p: &std::path::Path| std::fs::read(p.with_extension("safetensors")).unwrap();
    assert_ne!(weights(&models.join("lift_gated")), weights(&models.join("lift_gated_seed1")), "two seeds, one network");

    // Trained in parallel beside seed 0, seed 1's run is the one trained alone, bit for bit.
    let (t, scene, robot) = common::setup("lift");
    let alone = suite::train_policy(&t, &scene, &robot, &Variant::gated().perception, PolicyConfig::default(), &TrainConfig { seed: 1, ..train }, 3, &ProgressBar::hidden()).unwrap();
    let path = out.join("alone");
    alone.save(&path).unwrap();
    assert_eq!(weights(&path), weights(&models.join("lift_gated_seed1")));

    // Its block is what it gives alone on the same seeds (the other block is seed 0's).
    let s = Setup { task: t, scene, robot };
    let mine: Vec<_> = eval::evaluate_policy(&s, &Arc::new(c1), "gated", &[Split::Unseen], 4, &ProgressBar::hidden()).unwrap().into_iter().map(|r| r.record).collect();
    for i in 2..4 {
        let dealt = afford2act::types::EpisodeRecord { policy_seed: None, ..records[i].clone() };
        assert_eq!(dealt, mine[i], "episode {i}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// A task's variants train and run side by side: the records keep the variants' order, and
/// each variant's are the ones it gives in a suite of its own.
#[test]
fn variants_side_by_side_give_the_records_each_gives_alone() {
    let scratch = common::scratch();
    let out = scratch.path().join(format!("a2a_side_by_side_{}", std::process::id()));
    let suite = |variants: Vec<Variant>| Suite {
        name: "side-by-side".into(),
        tasks: vec![common::path("tasks/lift.toml")],
        demos: 3,
        train: TrainConfig { steps: 40, ..TrainConfig::default() },
        policy: PolicyConfig::default(),
        episodes: 2,
        splits: vec![Split::Unseen],
        train_seeds: 1,
        variants,
    };
    let run = |variants: Vec<Variant>, dir: &str| {
        let d = out.join(dir);
        run_suite(&suite(variants), None, &d, &Quiet).unwrap();
        report::read_records(&d.join("episodes.jsonl")).unwrap()
    };
    let both = run(vec![Variant::gated(), Variant::no_gating()], "both");
    assert_eq!(both.iter().map(|r| r.variant.as_str()).collect::<Vec<_>>(), ["gated", "gated", "no-gating", "no-gating"]);
    assert_eq!(both[2..], run(vec![Variant::no_gating()], "alone")[..]);
    assert_eq!(both[..2], run(vec![Variant::gated()], "gated")[..]);
    let _ = std::fs::remove_dir_all(&out);
}
