//! `keypoints`: the pipeline on simulated episodes — the picture of one reset, and `--eval`:
//! mask IoU against the ground-truth affordance parts, cross-instance correspondence (same
//! part as the reference anchor, canonical-coordinate error), tracking error over whole expert
//! episodes, and stage timings (the table is `eval::keypoints`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use indicatif::ProgressBar;

use crate::config::SceneConfig;
use crate::config::task::Split;
use crate::eval::protocol::{TEST_KEYPOINTS, VALIDATION};
use crate::error::{Error, Result};
use crate::eval::keypoints::{KeypointReport, SplitMetrics, median, pct};
use crate::jobs::Setup;
use crate::keypoints::oracle::{OracleAffordance, OracleTracker};
use crate::keypoints::{FirstFrame, Mask, PerceptionSpec, Pipeline, PointTracker, Reference, Strategy, Workspace, draw, normalize_prompt};
use crate::render::{Backend, Renderer};
use crate::sim::Robot;
use crate::sim::view::{SceneView, observe};
use crate::task::{ExpertAgent, SimEnv, Task, episode};
use crate::types::{Decision, Hooks, Needs, Observation, PartTruth, RolloutOptions, Step, rollout};

/// Demonstration seeds start at 0: the reference frame is the first frame of seen demo 0.
pub const REFERENCE_SEED: u64 = 0;

/// Renders the first frame of an episode with ground truth.
fn first_obs(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, split: Split, index: usize, seed: u64, renderer: &mut Renderer) -> Result<Observation> {
    let (world, _, _) = episode::reset(task, scene, robot, split, index, seed)?;
    let mut view = SceneView::new(renderer, &world);
    observe(renderer, &mut view, &world, true, false)
}

/// Where the task's objects stand: the union of the boxes round every object the task's reset
/// puts in the world (its instance and props; no clutter or scene variation), over every
/// seen instance and `WORKSPACE_SEEDS` placements each (training seeds), grown by
/// `WORKSPACE_MARGIN`, with the centre of the task's own object's boxes as its focus and each
/// prop's box (for `Instance::Objects`). This is
/// the physical set-up (where objects go on the table), measured from the task's own
/// placement rather than declared, so a task file added later gets one too.
pub fn workspace(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>) -> Result<Workspace> {
    let mut plain = scene.clone();
    plain.variation = Default::default();
    let empty = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let grow = |b: &mut ([f64; 3], [f64; 3]), p: &nalgebra::Point3<f64>| {
        for k in 0..3 {
            (b.0[k], b.1[k]) = (b.0[k].min(p[k]), b.1[k].max(p[k]));
        }
    };
    // The task's own object's box, then each prop's, by its place among the other objects in
    // the world's order (the same at every reset of a task).
    let (mut main, mut props) = (empty, Vec::new());
    // Seen instances only: the workspace may not be fitted on the instances the tables test.
    let split = Split::Seen;
    for i in 0..task.config().objects.get(split).len() {
        for seed in 0..WORKSPACE_SEEDS {
            let (world, ep, _) = episode::reset(task, &plain, robot, split, i, 1000 + seed)?;
            let mut prop = 0;
            for (id, spec) in world.objects() {
                let b = if id == ep.state().main {
                    &mut main
                } else {
                    if props.len() == prop {
                        props.push(empty);
                    }
                    prop += 1;
                    &mut props[prop - 1]
                };
                let pose = world.object_pose(id);
                for part in 0..spec.parts.len() {
                    let (c, h) = spec.part_box(part);
                    for corner in crate::keypoints::roi::box_corners([c.x - h[0], c.y - h[1], c.z - h[2]], [c.x + h[0], c.y + h[1], c.z + h[2]]) {
                        grow(b, &(pose * corner));
                    }
                }
            }
        }
    }
    let finite = |b: &([f64; 3], [f64; 3])| b.0.iter().chain(&b.1).all(|v| v.is_finite());
    let props: Vec<[[f64; 3]; 2]> = props.into_iter().filter(finite).map(|(lo, hi)| [lo, hi]).collect();
    let mut all = main;
    for &[plo, phi] in &props {
        grow(&mut all, &plo.into());
        grow(&mut all, &phi.into());
    }
    let (lo, hi) = all;
    if !finite(&all) {
        return Err(Error::invalid(&task.config().source, "objects", "the task's reset put no object with geometry in the world"));
    }
    let focus = finite(&main).then(|| std::array::from_fn(|k| 0.5 * (main.0[k] + main.1[k])));
    Ok(Workspace { min: lo.map(|v| v - WORKSPACE_MARGIN), max: hi.map(|v| v + WORKSPACE_MARGIN), focus, props })
}

/// Placements sampled per instance for the workspace.
pub const WORKSPACE_SEEDS: u64 = 4;
/// Slack (m) round the sampled boxes: placements not sampled, objects that roll a little.
pub const WORKSPACE_MARGIN: f64 = 0.03;

/// The task's reference keypoints: the first frame of the first seen demonstration, with the
/// task's workspace unless the pipeline is configured `full_frame`, and the task's target
/// prompts when the pipeline asks for target keypoints (`PipelineConfig::k_target`).
pub fn reference(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut Pipeline, renderer: &mut Renderer) -> Result<(Reference, Observation)> {
    let obs = first_obs(task, scene, robot, Split::Seen, 0, REFERENCE_SEED, renderer)?;
    // The detector's and segmenter's vocabulary: the category of the demonstrations.
    let category = &task.config().objects.seen.first().ok_or_else(|| Error::invalid(&task.config().source, "objects.seen", "needs an instance"))?.family;
    let ws = if pipe.config.full_frame { None } else { Some(workspace(task, scene, robot)?) };
    let p = &task.config().prompts;
    Ok((pipe.reference(&obs, &p.canonical, &p.targets, category, ws)?, obs))
}

/// Draws the keypoints of one reset to `out` (PNG); returns the first-frame result.
#[allow(clippy::too_many_arguments)]
pub fn picture(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut Pipeline, split: Split, index: usize, seed: u64, out: &Path) -> Result<FirstFrame> {
    let mut renderer = Renderer::new(Backend::Auto)?;
    let (reference, _) = reference(task, scene, robot, pipe, &mut renderer)?;
    let obs = first_obs(task, scene, robot, split, index, seed, &mut renderer)?;
    let first = pipe.start(&obs, &reference)?;
    let c = draw::picture(obs.frame.width, obs.frame.height, &obs.frame.rgb, &first.heatmaps, &first.masks, &first.keypoints, 3);
    crate::render::frame::write_png(out, c.width, c.height, png::ColorType::Rgb, &c.rgb)?;
    Ok(first)
}

/// What a keypoint landed on: the part (its object's family, its name and labels) and the
/// canonical coordinate there (ground truth).
struct Landing {
    truth: PartTruth,
    coord: [f32; 3],
}

impl Landing {
    /// Whether `prompt` holds here: a label of the whole part, or of the band of its surface
    /// the point is on (cut's seam).
    fn affords(&self, prompt: &str) -> bool {
        self.truth.affords(&normalize_prompt(prompt), Some(self.coord))
    }
}

/// The same functional part: a part of the same name, or, on an object of another category
/// (a novel instance names its parts its own way: a can's body, a ball), a part carrying the
/// anchor's prompt.
fn same_part(anchor: &Landing, prompt: &str, m: &Landing) -> bool {
    anchor.truth.part == m.truth.part || (anchor.truth.family != m.truth.family && m.affords(prompt))
}

fn landing(obs: &Observation, p: [f32; 2]) -> Option<Landing> {
    let f = &obs.frame;
    if !(p[0] >= 0.0 && p[1] >= 0.0 && p[0] < f.width as f32 && p[1] < f.height as f32) {
        return None;
    }
    let i = f.index(p[0] as u32, p[1] as u32);
    let t = obs.truth.as_ref()?.part(f.instance_id[i], f.part_id[i])?;
    Some(Landing { truth: t.clone(), coord: f.surface_coord[i] })
}

/// What one split's episodes measured.
#[derive(Default)]
struct Tally {
    ious: Vec<f64>,
    same: usize,
    canon: Vec<f64>,
    errs: Vec<f64>,
    first_ms: Vec<f64>,
    track_ms: Vec<f64>,
    total: usize,
    kept: usize,
    pairs: usize,
    steps: usize,
    on_aff: usize,
}

/// Runs the pipeline on the frames of an expert episode and scores it against ground truth.
struct Probe<'a> {
    pipe: &'a mut Pipeline,
    reference: &'a Reference,
    anchor_parts: &'a [Option<Landing>],
    prompts: &'a [String],
    truth: OracleTracker,
    tally: &'a mut Tally,
}

impl Probe<'_> {
    fn first(&mut self, obs: &Observation) -> Result<()> {
        let first = self.pipe.start(obs, self.reference)?;
        let t = &first.times;
        self.tally.first_ms.push(t.affordance_ms + t.features_ms + t.matching_ms + t.tracking_ms + t.ee_ms);
        // Mask IoU is the affordance mask's; other strategies search other regions.
        if self.pipe.config.strategy == Strategy::Afford2act {
            for (p, m) in self.prompts.iter().zip(&first.masks) {
                let gt = OracleAffordance::region(obs, p)?;
                let gt = Mask { width: gt.width, height: gt.height, data: gt.data.iter().map(|&v| v > 0.5).collect() };
                self.tally.ious.push(m.iou(&gt));
            }
        }
        for (k, m) in first.matches.iter().enumerate() {
            self.tally.total += 1;
            let l = landing(obs, m.pixel);
            if m.confidence > 0.0 && l.as_ref().is_some_and(|l| self.prompts.iter().any(|p| l.affords(p))) {
                self.tally.on_aff += 1;
            }
            if let (Some(a), Some(l)) = (&self.anchor_parts[k], l) {
                if same_part(a, &self.reference.anchors[k].prompt, &l) {
                    self.tally.same += 1;
                    self.tally.canon.push(a.coord.iter().zip(&l.coord).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>().sqrt());
                }
            }
        }
        self.truth.init(obs, &first.keypoints.points[..first.keypoints.n_object], &[])
    }

    fn track(&mut self, obs: &Observation) -> Result<()> {
        let (kp, t) = self.pipe.step(obs)?;
        self.tally.track_ms.push(t.tracking_ms);
        self.tally.steps += 1;
        for k in 0..kp.n_object {
            let (gt, vis) = self.truth.locate(obs, k)?;
            if !vis {
                continue;
            }
            self.tally.pairs += 1;
            self.tally.kept += kp.visible[k] as usize;
            // Every point the frame shows counts, kept or not: the policy gets them all.
            self.tally.errs.push((((kp.points[k][0] - gt[0]).powi(2) + (kp.points[k][1] - gt[1]).powi(2)) as f64).sqrt());
        }
        Ok(())
    }
}

impl<A: ?Sized> Hooks<SimEnv<'_>, A> for Probe<'_> {
    fn reset(&mut self, _: &SimEnv<'_>, step: &Step) -> Result<()> {
        self.first(&step.observation)
    }

    fn stepped(&mut self, _: &SimEnv<'_>, step: &Step, _: &Decision) -> Result<()> {
        self.track(&step.observation)
    }
}

/// Runs `episodes` expert episodes per split (seeds from `seed0`) for `steps` control steps
/// each, with the pipeline's tracker compared against exact tracks.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(task: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, pipe: &mut Pipeline, episodes: usize, steps: usize, seed0: u64, bar: &ProgressBar) -> Result<KeypointReport> {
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
    let every_frame = Needs { frames: true, truth_first: true, truth_tracking: true, ..Needs::default() };
    let mut splits = Vec::new();
    for split in Split::ALL {
        let n_inst = task.config().objects.get(split).len();
        let mut tally = Tally::default();
        for e in 0..episodes {
            let mut env = SimEnv::new(task.clone(), scene, robot.clone(), Some(&mut renderer));
            let mut probe = Probe { pipe: &mut *pipe, reference: &reference, anchor_parts: &anchor_parts, prompts, truth: OracleTracker::default(), tally: &mut tally };
            // The whole `steps`, past success: tracking is measured over the motion.
            let opts = RolloutOptions { max_steps: Some(steps.min(task.config().horizon)), past_termination: true, ..RolloutOptions::new(split, e % n_inst.max(1), seed0 + e as u64) };
            rollout(&mut env, &mut ExpertAgent::observing(every_frame), &opts, &mut probe)?;
            bar.inc(1);
        }
        let t = &mut tally;
        splits.push(SplitMetrics {
            split,
            episodes,
            mask_iou_mean: if t.ious.is_empty() { f64::NAN } else { t.ious.iter().sum::<f64>() / t.ious.len() as f64 },
            same_part: t.same as f64 / t.total.max(1) as f64,
            on_affordance: t.on_aff as f64 / t.total.max(1) as f64,
            canonical_error_median: median(&mut t.canon),
            track_error_median_px: median(&mut t.errs.clone()),
            track_error_p90_px: pct(&mut t.errs, 0.9),
            track_kept: t.kept as f64 / t.pairs.max(1) as f64,
            steps: t.steps,
            first_frame_ms_median: median(&mut t.first_ms),
            tracking_ms_per_step_median: median(&mut t.track_ms),
        });
    }
    let seeds = match crate::eval::protocol::ALL.iter().find(|r| r.contains(seed0)) {
        Some(r) => format!("{} from {seed0}", r.label()),
        None => format!("seeds from {seed0}"),
    };
    Ok(KeypointReport {
        task: task.config().name.clone(),
        strategy: pipe.config.strategy.name().into(),
        pipeline: pipe.label(),
        k_object: pipe.config.k_object,
        full_frame: pipe.config.full_frame,
        seeds,
        splits,
        provenance: crate::eval::provenance::current(Some(renderer.adapter_and_driver())),
    })
}

pub struct KeypointsArgs {
    pub task: PathBuf,
    pub scene: Option<PathBuf>,
    pub split: Split,
    pub seed: u64,
    pub instance: Option<usize>,
    pub out: PathBuf,
    pub spec: PerceptionSpec,
    pub eval: bool,
    pub episodes: usize,
    pub steps: usize,
    pub results: PathBuf,
    /// Validation seeds instead of test seeds.
    pub validation: bool,
}

/// `keypoints`: the picture of one reset, or with `eval` the metrics table.
pub fn run(a: KeypointsArgs) -> Result<()> {
    let s = Setup::load(&a.task, a.scene.as_deref())?;
    let mut pipe = a.spec.build()?;
    if a.eval {
        let bar = crate::jobs::bar(3 * a.episodes as u64, "keypoint episodes");
        let report = evaluate(&s.task, &s.scene, &s.robot, &mut pipe, a.episodes, a.steps, if a.validation { VALIDATION.start } else { TEST_KEYPOINTS.start }, &bar)?;
        bar.finish_and_clear();
        println!("{}, strategy {}, with {} (oracle = ground truth)", report.task, report.strategy, report.pipeline);
        for r in &report.splits {
            println!(
                "{:<7} mask IoU {:.3}  on affordance {:>5.1}%  same part {:>5.1}%  canon err {:.3}  track err median {:.2} px p90 {:.2} px kept {:.1}%  first frame {:.1} ms  tracking {:.3} ms/step",
                r.split.name(), r.mask_iou_mean, 100.0 * r.on_affordance, 100.0 * r.same_part, r.canonical_error_median, r.track_error_median_px, r.track_error_p90_px, 100.0 * r.track_kept, r.first_frame_ms_median, r.tracking_ms_per_step_median
            );
        }
        crate::eval::keypoints::write(&a.results, &report)?;
        println!("written to {}", a.results.display());
    } else {
        let n = s.task.config().objects.get(a.split).len();
        let first = picture(&s.task, &s.scene, &s.robot, &mut pipe, a.split, a.instance.unwrap_or(a.seed as usize % n.max(1)), a.seed, &a.out)?;
        let tm = first.times;
        println!(
            "{} {} seed {}, {}: {} object + {} end-effector keypoints; regions {:.1} ms, features {:.1} ms, matching {:.1} ms -> {}",
            s.name(), a.split.name(), a.seed, pipe.strategy_label(), first.keypoints.n_object, first.keypoints.points.len() - first.keypoints.n_object, tm.affordance_ms, tm.features_ms, tm.matching_ms, a.out.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{Landing, same_part};
    use crate::types::{AffordanceRegion, PartTruth};

    fn part(family: &str, name: &str, affordances: &[&str], regions: Vec<AffordanceRegion>) -> PartTruth {
        PartTruth { instance_id: 1, part_id: 1, object: family.into(), family: family.into(), part: name.into(), affordances: affordances.iter().map(|a| a.to_string()).collect(), regions, pose: crate::math::Iso::identity() }
    }

    #[test]
    fn a_keypoint_on_a_band_prompt_scores_on_the_band_only() {
        let seam = || vec![AffordanceRegion { label: "seam".into(), axis: 0, from: 0.8, to: 1.0 }];
        let on = Landing { truth: part("food", "body", &["food"], seam()), coord: [0.9, 0.5, 1.0] };
        let off = Landing { truth: part("food", "body", &["food"], seam()), coord: [0.3, 0.5, 1.0] };
        assert!(on.affords("Seam") && !off.affords("seam"));
        assert!(on.affords("food") && off.affords("food"));
        // Across categories the same functional part is the one carrying the prompt, here the band.
        let anchor = Landing { truth: part("bread", "loaf", &[], seam()), coord: [0.9, 0.5, 1.0] };
        assert!(same_part(&anchor, "seam", &on) && !same_part(&anchor, "seam", &off));
    }
}
