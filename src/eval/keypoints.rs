//! The keypoint pipeline's table: mask IoU against the ground-truth affordance parts,
//! cross-instance correspondence, tracking error over expert episodes and stage timings, per
//! split (measured by `jobs::keypoints`), written to `results/keypoints/`.

use std::path::Path;

use serde::Serialize;

use crate::config::task::Split;
use crate::error::{Error, Result};

#[derive(Debug, Clone, Serialize)]
pub struct SplitMetrics {
    pub split: Split,
    pub episodes: usize,
    pub mask_iou_mean: f64,
    /// Share of keypoints landing on a part of the same name as their reference anchor's.
    pub same_part: f64,
    /// Share of keypoints on a part carrying one of the task's prompts (the functional parts).
    pub on_affordance: f64,
    /// Median canonical-coordinate distance (of [0, 1]^3) between a match and its anchor.
    pub canonical_error_median: f64,
    /// Tracker error against the exact tracks, pixels, over every step's points the frame
    /// shows (ground-truth visibility), whether the tracker kept them or not.
    pub track_error_median_px: f64,
    pub track_error_p90_px: f64,
    /// Share of (point, step) pairs the tracker kept.
    pub track_kept: f64,
    pub steps: usize,
    pub first_frame_ms_median: f64,
    pub tracking_ms_per_step_median: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct KeypointReport {
    pub task: String,
    pub strategy: String,
    pub pipeline: String,
    pub k_object: usize,
    /// The affordance stage looked at the whole frame instead of the task's workspace.
    pub full_frame: bool,
    /// The seed range of the episodes (`eval::protocol`).
    pub seeds: String,
    pub splits: Vec<SplitMetrics>,
    pub provenance: crate::eval::provenance::Provenance,
}

pub(crate) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub(crate) fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Writes `<dir>/<task>_<pipeline>.{json,md}`.
pub fn write(dir: &Path, r: &KeypointReport) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = format!("{}_{}_{}{}", r.task, r.strategy.replace('+', "_"), r.pipeline.replace('+', "_"), if r.full_frame { "_fullframe" } else { "" });
    let jp = dir.join(format!("{name}.json"));
    std::fs::write(&jp, serde_json::to_string_pretty(r).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))?;
    let mut md = format!(
        "# Keypoints: `{}`, strategy `{}`, backends `{}` (K = {} object + 4 end-effector)\n\nEpisodes on the {}; {}. Affordance/features/tracker backends as named; `oracle` = ground truth (upper bound). Mask IoU only for `afford2act` (the affordance mask). The affordance stage looked {}.\n\n",
        r.task,
        r.strategy,
        r.pipeline,
        r.k_object,
        r.seeds,
        r.provenance.line(),
        if r.full_frame { "at the whole frame (`--full-frame`)" } else { "inside the projection of the task's workspace" }
    );
    md += "| split | episodes | mask IoU | on affordance | same part | canonical err (median) | track err median px | p90 px | kept | steps | first frame ms | tracking ms/step |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
    for s in &r.splits {
        md += &format!(
            "| {} | {} | {:.3} | {:.1}% | {:.1}% | {:.3} | {:.2} | {:.2} | {:.1}% | {} | {:.1} | {:.3} |\n",
            s.split.name(),
            s.episodes,
            s.mask_iou_mean,
            100.0 * s.on_affordance,
            100.0 * s.same_part,
            s.canonical_error_median,
            s.track_error_median_px,
            s.track_error_p90_px,
            100.0 * s.track_kept,
            s.steps,
            s.first_frame_ms_median,
            s.tracking_ms_per_step_median
        );
    }
    let mp = dir.join(format!("{name}.md"));
    std::fs::write(&mp, md).map_err(|e| Error::io(&mp, e))
}
