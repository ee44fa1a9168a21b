//! Drives the keypoint pipeline through simulated episodes: the `keypoints` picture of one
//! reset, and `keypoints --eval` — mask IoU against the ground-truth affordance parts,
//! cross-instance correspondence (same part as the reference anchor, canonical-coordinate
//! error), tracking error over whole expert episodes, and stage timings.

use std::path::Path;
use std::sync::Arc;

use indicatif::ProgressBar;
use serde::Serialize;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::env::{Observation, observe};
use crate::error::{Error, Result};
use crate::keypoints::oracle::{OracleAffordance, OracleTracker};
use crate::keypoints::{FirstFrame, Mask, Pipeline, PointTracker, Reference, Strategy, Workspace, draw, normalize_prompt};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::sim::view::SceneView;
use crate::task::{Task, episode};

/// Demonstration seeds start at 0: the reference frame is the first frame of seen demo 0.
pub const REFERENCE_SEED: u64 = 0;

/// Renders the first frame of an episode with ground truth.
fn first_obs(task: &dyn Task, scene: &SceneConfig, robot: &Arc<Robot>, split: Split, index: usize, seed: u64, renderer: &mut Renderer) -> Result<Observation> {
    let (world, _, _) = episode::reset(task, scene, robot, split, index, seed)?;
    let mut view = SceneView::new(renderer, &world);
    observe(renderer, &mut view, &world, true)
}

/// Where the task's objects stand: the union of the boxes round every object the task's reset
/// puts in the world (its instance and props; no clutter or scene variation), over every
/// instance of every split and `WORKSPACE_SEEDS` placements each, grown by
/// `WORKSPACE_MARGIN`. This is the physical set-up (where objects go on the table), measured
/// from the task's own placement rather than declared, so a task file added later gets one too.
pub fn workspace(task: &dyn Task, scene: &SceneConfig, robot: &Arc<Robot>) -> Result<Workspace> {
    let mut plain = scene.clone();
    plain.variation = Default::default();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for split in Split::ALL {
        for i in 0..task.config().objects.get(split).len() {
            for seed in 0..WORKSPACE_SEEDS {
                let (world, _, _) = episode::reset(task, &plain, robot, split, i, 1000 + seed)?;
                for (id, spec) in world.objects() {
                    let pose = world.object_pose(id);
                    for part in 0..spec.parts.len() {
                        let (c, h) = spec.part_box(part);
                        for corner in crate::keypoints::roi::box_corners([c.x - h[0], c.y - h[1], c.z - h[2]], [c.x + h[0], c.y + h[1], c.z + h[2]]) {
                            let p = pose * corner;
                            for k in 0..3 {
                                (lo[k], hi[k]) = (lo[k].min(p[k]), hi[k].max(p[k]));
                            }
                        }
                    }
                }
            }
        }
    }
    if !lo.iter().chain(&hi).all(|v| v.is_finite()) {
        return Err(Error::invalid(&task.config().source, "objects", "the task's reset put no object with geometry in the world"));
    }
    Ok(Workspace { min: lo.map(|v| v - WORKSPACE_MARGIN), max: hi.map(|v| v + WORKSPACE_MARGIN) })
}

/// Placements sampled per instance for the workspace.
pub const WORKSPACE_SEEDS: u64 = 4;
/// Slack (m) round the sampled boxes: placements not sampled, objects that roll a little.
pub const WORKSPACE_MARGIN: f64 = 0.03;

/// The task's reference keypoints: the first frame of the first seen demonstration, with the
/// task's workspace unless the pipeline is configured `full_frame`.
pub fn reference(task: &dyn Task, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut Pipeline, renderer: &mut Renderer) -> Result<(Reference, Observation)> {
    let obs = first_obs(task, scene, robot, Split::Seen, 0, REFERENCE_SEED, renderer)?;
    // The detector's and segmenter's vocabulary: the category of the demonstrations.
    let category = &task.config().objects.seen.first().ok_or_else(|| Error::invalid(&task.config().source, "objects.seen", "needs an instance"))?.family;
    let ws = if pipe.config.full_frame { None } else { Some(workspace(task, scene, robot)?) };
    Ok((pipe.reference(&obs, &task.config().prompts.canonical, category, ws)?, obs))
}

/// Draws the keypoints of one reset to `out` (PNG); returns the first-frame result.
#[allow(clippy::too_many_arguments)]
pub fn picture(task: &dyn Task, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut Pipeline, split: Split, index: usize, seed: u64, out: &Path) -> Result<FirstFrame> {
    let mut renderer = Renderer::new(Backend::Auto)?;
    let (reference, _) = reference(task, scene, robot, pipe, &mut renderer)?;
    let obs = first_obs(task, scene, robot, split, index, seed, &mut renderer)?;
    let first = pipe.start(&obs, &reference)?;
    let c = draw::picture(obs.frame.width, obs.frame.height, &obs.frame.rgb, &first.heatmaps, &first.masks, &first.keypoints, 3);
    crate::render::frame::write_png(out, c.width, c.height, png::ColorType::Rgb, &c.rgb)?;
    Ok(first)
}

/// What a keypoint landed on: the object family, the part and its labels, and the canonical
/// coordinate there (ground truth).
struct Landing {
    family: String,
    part: String,
    affordances: Vec<String>,
    coord: [f32; 3],
}

/// The same functional part: a part of the same name, or, on an object of another category
/// (a novel instance names its parts its own way: a can's body, a ball), a part carrying the
/// anchor's prompt.
fn same_part(anchor: &Landing, prompt: &str, m: &Landing) -> bool {
    anchor.part == m.part || (anchor.family != m.family && m.affordances.iter().any(|a| normalize_prompt(a) == normalize_prompt(prompt)))
}

fn landing(obs: &Observation, p: [f32; 2]) -> Option<Landing> {
    let f = &obs.frame;
    if !(p[0] >= 0.0 && p[1] >= 0.0 && p[0] < f.width as f32 && p[1] < f.height as f32) {
        return None;
    }
    let i = f.index(p[0] as u32, p[1] as u32);
    let t = obs.truth.as_ref()?.part(f.instance_id[i], f.part_id[i])?;
    Some(Landing { family: t.family.clone(), part: t.part.clone(), affordances: t.affordances.clone(), coord: f.surface_coord[i] })
}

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
    pub splits: Vec<SplitMetrics>,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Runs `episodes` expert episodes per split (seeds from `seed0`) for `steps` control steps
/// each, with the pipeline's tracker compared against exact tracks.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(task: &dyn Task, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut Pipeline, episodes: usize, steps: usize, seed0: u64, bar: &ProgressBar) -> Result<KeypointReport> {
    let mut renderer = Renderer::new(Backend::Auto)?;
    let (reference, ref_obs) = reference(task, scene, robot, pipe, &mut renderer)?;
    // Where each anchor sits on the reference frame (a grid anchor holds box coordinates).
    let ref_box = crate::keypoints::strategy::detect(&ref_obs, &reference.category)?.1;
    let anchor_px = |a: &crate::keypoints::Anchor| match (reference.strategy, ref_box) {
        (Strategy::DetectorGrid, Some([x0, y0, x1, y1])) => [x0 as f32 + a.pixel[0] * (x1 - x0) as f32, y0 as f32 + a.pixel[1] * (y1 - y0) as f32],
        _ => a.pixel,
    };
    let anchor_parts: Vec<Option<Landing>> = reference.anchors.iter().map(|a| landing(&ref_obs, anchor_px(a))).collect();
    let prompts = &task.config().prompts.canonical;
    let mut splits = Vec::new();
    for split in Split::ALL {
        let n_inst = task.config().objects.get(split).len();
        let (mut ious, mut same, mut canon, mut errs, mut first_ms, mut track_ms) = (Vec::new(), 0usize, Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut total, mut kept, mut pairs, mut n_steps, mut on_aff) = (0usize, 0usize, 0usize, 0usize, 0usize);
        for e in 0..episodes {
            let seed = seed0 + e as u64;
            let (mut world, mut st, mut rng) = episode::reset(task, scene, robot, split, e % n_inst, seed)?;
            let mut view = SceneView::new(&mut renderer, &world);
            let obs = observe(&mut renderer, &mut view, &world, true)?;
            let first = pipe.start(&obs, &reference)?;
            first_ms.push(first.times.affordance_ms + first.times.features_ms + first.times.matching_ms + first.times.tracking_ms + first.times.ee_ms);
            // Mask IoU is the affordance mask's; other strategies search other regions.
            if pipe.config.strategy == Strategy::Afford2act {
                for (p, m) in prompts.iter().zip(&first.masks) {
                    let gt = OracleAffordance::region(&obs, p)?;
                    let gt = Mask { width: gt.width, height: gt.height, data: gt.data.iter().map(|&v| v > 0.5).collect() };
                    ious.push(m.iou(&gt));
                }
            }
            for (k, m) in first.matches.iter().enumerate() {
                total += 1;
                let l = landing(&obs, m.pixel);
                if m.confidence > 0.0 && l.as_ref().is_some_and(|l| l.affordances.iter().any(|a| prompts.iter().any(|p| normalize_prompt(a) == normalize_prompt(p)))) {
                    on_aff += 1;
                }
                if let (Some(a), Some(l)) = (&anchor_parts[k], l) {
                    if same_part(a, &reference.anchors[k].prompt, &l) {
                        same += 1;
                        canon.push(a.coord.iter().zip(&l.coord).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>().sqrt());
                    }
                }
            }
            let mut truth = OracleTracker::default();
            truth.init(&obs, &first.keypoints.points[..first.keypoints.n_object], &[])?;
            for _ in 0..steps.min(task.config().horizon) {
                let a = task.expert(&world, &mut st, &mut rng);
                world.control_step(&a)?;
                task.after_step(&mut world, &mut st);
                let obs = observe(&mut renderer, &mut view, &world, true)?;
                let (kp, t) = pipe.step(&obs)?;
                track_ms.push(t.tracking_ms);
                n_steps += 1;
                for k in 0..kp.n_object {
                    let (gt, vis) = truth.locate(&obs, k)?;
                    if !vis {
                        continue;
                    }
                    pairs += 1;
                    kept += kp.visible[k] as usize;
                    // Every point the frame shows counts, kept or not: the policy gets them all.
                    errs.push((((kp.points[k][0] - gt[0]).powi(2) + (kp.points[k][1] - gt[1]).powi(2)) as f64).sqrt());
                }
            }
            bar.inc(1);
        }
        splits.push(SplitMetrics {
            split,
            episodes,
            mask_iou_mean: if ious.is_empty() { f64::NAN } else { ious.iter().sum::<f64>() / ious.len() as f64 },
            same_part: same as f64 / total.max(1) as f64,
            on_affordance: on_aff as f64 / total.max(1) as f64,
            canonical_error_median: median(&mut canon),
            track_error_median_px: median(&mut errs.clone()),
            track_error_p90_px: pct(&mut errs, 0.9),
            track_kept: kept as f64 / pairs.max(1) as f64,
            steps: n_steps,
            first_frame_ms_median: median(&mut first_ms),
            tracking_ms_per_step_median: median(&mut track_ms),
        });
    }
    Ok(KeypointReport { task: task.config().name.clone(), strategy: pipe.config.strategy.name().into(), pipeline: pipe.label(), k_object: pipe.config.k_object, full_frame: pipe.config.full_frame, splits })
}

/// Writes `<dir>/<task>_<pipeline>.{json,md}`.
pub fn write(dir: &Path, r: &KeypointReport) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = format!("{}_{}_{}{}", r.task, r.strategy.replace('+', "_"), r.pipeline.replace('+', "_"), if r.full_frame { "_fullframe" } else { "" });
    let jp = dir.join(format!("{name}.json"));
    std::fs::write(&jp, serde_json::to_string_pretty(r).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))?;
    let m = crate::bench::machine();
    let mut md = format!(
        "# Keypoints: `{}`, strategy `{}`, backends `{}` (K = {} object + 4 end-effector)\n\nMachine {} ({} cores). Affordance/features/tracker backends as named; `oracle` = ground truth (upper bound). Mask IoU only for `afford2act` (the affordance mask). The affordance stage looked {}.\n\n",
        r.task,
        r.strategy,
        r.pipeline,
        r.k_object,
        m.cpu,
        m.cores,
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
