//! The Afford2Act keypoint pipeline (paper, section 3.A). On the first frame of an episode:
//! affordance heatmap per prompt → quantile mask → dense features → the reference anchors
//! matched inside the mask. Every step: the tracker follows the object points, and the 4
//! end-effector points come from forward kinematics through the camera model (K = 15 + 4).
//!
//! The pipeline sees only `Observation`s; the oracle backend alone reads their ground truth.

pub mod anchors;
pub mod bert;
pub mod draw;
pub mod grounding;
pub mod hand;
pub mod learned;
pub mod mask;
pub mod onnx;
pub mod oracle;
pub mod redetect;
pub mod registry;
pub mod roi;
pub mod strategy;
pub mod text;
pub mod tracker;

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::types::Observation;
use crate::error::{Error, Result};
pub use anchors::{Anchor, FeatureMap, Match, match_anchors, select_anchors};
pub use mask::{Heatmap, Instance, Mask, quantile_mask};
pub use roi::{Roi, Workspace};
pub use strategy::Strategy;
pub use tracker::{LkParams, LucasKanade, PointTracker, TrackState};

/// Prompt → affordance heatmap in [0, 1] on a frame, computed inside `roi` and 0 outside.
pub trait Affordance: Send {
    fn predict(&mut self, obs: &Observation, prompt: &str, roi: Roi) -> Result<Heatmap>;
    /// One heatmap per prompt (a backend may run them as one batch).
    fn predict_all(&mut self, obs: &Observation, prompts: &[String], roi: Roi) -> Result<Vec<Heatmap>> {
        prompts.iter().map(|p| self.predict(obs, p, roi)).collect()
    }
    fn name(&self) -> &'static str;
    /// The labels a closed-vocabulary backend can light (a learned net: those it was trained
    /// on, every other prompt grounding to one of them); `None` for an open vocabulary.
    fn labels(&self) -> Option<Vec<String>> {
        None
    }
}

/// Frame → L2-normalised per-pixel descriptors, computed inside `roi` and zero outside.
pub trait DenseFeatures: Send {
    fn compute(&mut self, obs: &Observation, roi: Roi) -> Result<FeatureMap>;
    fn name(&self) -> &'static str;
}

pub use crate::types::normalize_prompt;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PipelineConfig {
    /// Mask quantile q: the mask keeps heatmap values ≥ the q-quantile.
    pub quantile: f32,
    /// The threshold is at least this share of the heatmap's peak.
    pub floor: f32,
    /// Box-blur radius (pixels) applied before thresholding. Off by default: at 224 px a
    /// knife's blade or a mug's handle is 1–5 px wide, and even a 3 × 3 blur (or median)
    /// erodes it below the threshold (cut's unseen mask IoU 0.71 without, 0.54 with radius 1,
    /// 0.58 with a 3 × 3 median; the oracle's own masks 1.00 against 0.58).
    pub smooth: usize,
    /// Object keypoints, split across the task's prompts (the first prompts get the remainder).
    pub k_object: usize,
    /// Weight of pixel position against the descriptor when clustering anchors.
    pub spatial: f32,
    pub strategy: Strategy,
    /// Look for the affordance in the whole frame rather than the task's workspace (the
    /// ablation of that prior; older policies, stored without it, have no workspace either).
    #[serde(default)]
    pub full_frame: bool,
    /// The observability diagnostic's privileged learner: after the tracked keypoints, the
    /// projections of what the task's expert reads (`GroundTruth::state`: poses, sweep's
    /// crumbs) join the object tokens, exact and confident. Simulation only; never a
    /// benchmark row. Left out of the file when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub privileged: bool,
    /// With `privileged`, only part of the expert's state points (the diagnostic's split of
    /// what the privileged learner needs); `None`, all of them. Left out of the file when
    /// `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub privileged_subset: Option<PrivilegedSubset>,
    /// Keypoints on each of the task's target prompts (`Prompts::targets`: what the tool acts
    /// on), after the `k_object` on its canonical prompts; they are tracked and tokenised like
    /// the others. 0 (the default) is the paper's pipeline: no targets. Left out of the file
    /// when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub k_target: usize,
    /// Which instances of each object prompt's mask the keypoints come from: one connected
    /// component and the props the reference frame's mask covered (`Instance::Referenced`,
    /// the default since stop 51; `Nearest` at stop 50) or all of it (the paper).
    /// Left out of the file when all, and read as all when absent: every file written before
    /// the rule existed made its keypoints from the whole mask.
    #[serde(default, skip_serializing_if = "Instance::is_all")]
    pub instance: Instance,
}

/// A part of the expert's state points (`TaskSpec::expert_reads`): the task's object's pose
/// (the first two points, its centre and a point along its x axis) or everything else (the
/// props' poses and what a task adds, such as sweep's crumbs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PrivilegedSubset {
    Object,
    Others,
}

impl PrivilegedSubset {
    /// The points of `state` this subset keeps.
    pub fn select<T>(self, state: &[T]) -> &[T] {
        let split = state.len().min(2);
        match self {
            PrivilegedSubset::Object => &state[..split],
            PrivilegedSubset::Others => &state[split..],
        }
    }
}

impl std::str::FromStr for PrivilegedSubset {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "object" => Ok(PrivilegedSubset::Object),
            "others" => Ok(PrivilegedSubset::Others),
            _ => Err(format!("unknown privileged subset {s:?} (expected \"object\" or \"others\")")),
        }
    }
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig { quantile: 0.9, floor: 0.5, smooth: 0, k_object: 15, spatial: 1.0, strategy: Strategy::Afford2act, full_frame: false, privileged: false, privileged_subset: None, k_target: 0, instance: Instance::Referenced }
    }
}

impl PipelineConfig {
    /// The object anchors a reference made with `targets` target prompts holds.
    pub fn anchors(&self, targets: usize) -> usize {
        self.k_object + self.k_target * targets
    }
}

/// Which backends and settings a pipeline runs: what `--perception`, `--tracker` and the
/// pipeline flags choose, stored with a policy so evaluation perceives as training did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PerceptionSpec {
    /// `oracle` (ground truth) or `learned` (the affordance net in `models/`).
    pub perception: String,
    /// `lk` (Lucas–Kanade on the frames) or `oracle` (exact tracks).
    pub tracker: String,
    pub config: PipelineConfig,
}

/// Context (pixels) the dense features get round the masks they are matched in.
pub const FEATURE_MARGIN: u32 = 16;

pub use registry::{AFFORDANCE_MODEL, DESCRIPTOR_MODEL};

impl PerceptionSpec {
    /// The pipeline with the backends the spec names (`registry`).
    pub fn build(&self) -> Result<Pipeline> {
        let (affordance, features, tracker) = registry::backends(&self.perception, &self.tracker)?;
        Ok(Pipeline::new(self.config, affordance, features, tracker))
    }

    /// Whether these backends read the simulator's ground truth anywhere (oracle stages, or
    /// the embedded detector and segmenter): such a policy cannot run on a real camera.
    pub fn reads_truth(&self) -> bool {
        let stages = registry::PERCEPTION.iter().find(|(n, _, _)| *n == self.perception);
        let oracle_stage = stages.is_none_or(|(_, a, f)| *a == "oracle" || *f == "oracle");
        let ground_truth_strategy = matches!(self.config.strategy, Strategy::DetectorFeatures | Strategy::DetectorGrid | Strategy::SegmenterFeatures);
        oracle_stage || self.tracker == "oracle" || ground_truth_strategy || self.config.privileged
    }
}

/// The reference keypoints of a task, stored with the policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    pub prompts: Vec<String>,
    pub strategy: Strategy,
    /// The target's category for the detector and segmenter strategies.
    pub category: String,
    /// Keypoint groups (prompts, or one region); `Anchor::prompt` names each anchor's group.
    pub groups: Vec<String>,
    /// For `detector+grid`, `pixel` holds box-normalised coordinates and descriptors are empty.
    pub anchors: Vec<Anchor>,
    pub backend: String,
    /// Where the task's objects stand (base frame), bounding the affordance stage; absent in
    /// references made before it existed, which look at the whole frame.
    #[serde(default)]
    pub workspace: Option<Workspace>,
    /// The target prompts among `prompts` (its last entries, `PipelineConfig::k_target`
    /// anchors each); left out of the file when there are none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub targets: Vec<String>,
    /// Per object prompt, the workspace's props its mask covered in the reference frame
    /// (`Instance::Referenced`); left out of the file when the rule is another.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub covered: Vec<Vec<usize>>,
}

/// The keypoints of one step: K object points then the end-effector points, in pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Keypoints {
    pub points: Vec<[f32; 2]>,
    pub confidence: Vec<f32>,
    pub visible: Vec<bool>,
    /// Number of object points (the rest are end-effector points).
    pub n_object: usize,
}

/// Milliseconds spent in each stage (first-frame stages are 0 on later steps).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageTimes {
    pub affordance_ms: f64,
    pub features_ms: f64,
    pub matching_ms: f64,
    pub tracking_ms: f64,
    pub ee_ms: f64,
}

/// What the first frame produced, for drawing and metrics.
#[derive(Debug, Clone)]
pub struct FirstFrame {
    pub heatmaps: Vec<Heatmap>,
    pub masks: Vec<Mask>,
    pub matches: Vec<Match>,
    pub keypoints: Keypoints,
    pub times: StageTimes,
}

pub struct Pipeline {
    pub config: PipelineConfig,
    pub affordance: Box<dyn Affordance>,
    pub features: Box<dyn DenseFeatures>,
    pub tracker: Box<dyn PointTracker>,
    groups: Vec<usize>,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// How many of `k` keypoints prompt `i` of `n` gets.
pub fn share(k: usize, n: usize, i: usize) -> usize {
    k / n + usize::from(i < k % n)
}

impl Pipeline {
    pub fn new(config: PipelineConfig, affordance: Box<dyn Affordance>, features: Box<dyn DenseFeatures>, tracker: Box<dyn PointTracker>) -> Self {
        Pipeline { config, affordance, features, tracker, groups: Vec::new() }
    }

    /// The embedded ground-truth pipeline: oracle affordance and features, and `tracker`
    /// (`oracle` or `lk`).
    pub fn oracle(config: PipelineConfig, tracker: &str) -> Result<Self> {
        PerceptionSpec { perception: "oracle".into(), tracker: tracker.into(), config }.build()
    }

    /// Whether a later (tracking) step reads ground truth: only the exact-track oracle does.
    /// (The first frame always renders it: the oracle backends and the embedded detector and
    /// segmenter read it there.)
    pub fn tracking_needs_truth(&self) -> bool {
        self.tracker.name() == "oracle" || self.config.privileged
    }

    /// Later frames are read for their depth and ground truth alone (the exact-track oracle;
    /// privileged points are projected from the truth): no colour image, ids or surface
    /// coordinates need rendering after the first frame.
    pub fn tracking_reads_depth_only(&self) -> bool {
        self.tracker.name() == "oracle"
    }

    /// `affordance+features+tracker`, e.g. `oracle+oracle+lucas-kanade`.
    pub fn label(&self) -> String {
        format!("{}+{}+{}", self.affordance.name(), self.features.name(), self.tracker.name())
    }

    /// Heatmap and mask per prompt, looked for inside `roi` (the quantile is the region's).
    pub fn masks(&mut self, obs: &Observation, prompts: &[String], roi: Roi) -> Result<(Vec<Heatmap>, Vec<Mask>)> {
        let (w, h) = (obs.frame.width, obs.frame.height);
        let hs = self.affordance.predict_all(obs, prompts, roi)?;
        let mut ms_ = Vec::new();
        for hm in &hs {
            let m = if roi.is_empty() {
                Mask { width: w, height: h, data: vec![false; (w * h) as usize] }
            } else {
                let inside = Heatmap::new(roi.width(), roi.height(), roi.crop(w, &hm.data, 1))?;
                let m = quantile_mask(&inside, self.config.quantile, self.config.floor, self.config.smooth);
                Mask { width: w, height: h, data: roi.paste(w, h, &m.data, 1, false) }
            };
            ms_.push(m);
        }
        Ok((hs, ms_))
    }

    /// `masks` in the workspace's region (`affordance_roi`), the first `object_prompts` masks
    /// (the task object's parts) then cut down to one instance by `config.instance`
    /// (`Nearest` measures from the workspace's focus, or the frame's centre without a
    /// workspace; `Objects` adds the workspace's props). Target prompts' masks stay whole:
    /// they are props' regions, and one of them is many pieces (sweep's crumbs).
    ///
    /// `Referenced` keeps, per object prompt, the props listed in `covered` (the reference's);
    /// with `None` (making the reference) it finds them in this frame's whole masks. The lists
    /// used come back third.
    fn masks_in(&mut self, obs: &Observation, prompts: &[String], object_prompts: usize, workspace: Option<&Workspace>, covered: Option<&[Vec<usize>]>) -> Result<(Vec<Heatmap>, Vec<Mask>, Vec<Vec<usize>>)> {
        let (hs, ms_) = self.masks(obs, prompts, Self::affordance_roi(obs, workspace))?;
        let rule = self.config.instance;
        if rule.is_all() {
            return Ok((hs, ms_, Vec::new()));
        }
        let (w, h) = (obs.frame.width, obs.frame.height);
        let focus = workspace.and_then(|ws| ws.focus_pixel(&obs.camera)).unwrap_or([w as f32 / 2.0, h as f32 / 2.0]);
        let props = workspace.map_or(Vec::new(), |ws| ws.prop_regions(&obs.camera, w, h));
        let covered: Vec<Vec<usize>> = match (rule, covered) {
            (Instance::Referenced, Some(c)) => c.to_vec(),
            (Instance::Referenced, None) => ms_.iter().take(object_prompts).map(|m| m.covered_props(focus, &props)).collect(),
            _ => Vec::new(),
        };
        let props_for = |i: usize| -> Vec<(Roi, [f32; 2])> {
            match rule {
                Instance::Referenced => covered.get(i).map_or(Vec::new(), |js| js.iter().filter_map(|&j| props.get(j).copied()).collect()),
                _ => props.clone(),
            }
        };
        let ms_ = ms_.into_iter().zip(&hs).enumerate().map(|(i, (m, hm))| if i < object_prompts { m.one_instance(rule, &hm.data, focus, &props_for(i)) } else { m }).collect();
        Ok((hs, ms_, covered))
    }

    /// Where the affordance stage looks: the projection of the reference's workspace, or the
    /// whole frame.
    fn affordance_roi(obs: &Observation, workspace: Option<&Workspace>) -> Roi {
        let (w, h) = (obs.frame.width, obs.frame.height);
        workspace.map_or(Roi::full(w, h), |ws| ws.roi(&obs.camera, w, h))
    }

    /// Where the features are needed: round the masks they are matched in (the whole frame
    /// for `dino-only`'s full mask).
    fn feature_roi(masks: &[&Mask], w: u32, h: u32) -> Roi {
        masks.iter().fold(Roi::EMPTY, |r, m| r.union(Roi::of_mask(m))).grown(FEATURE_MARGIN, w, h)
    }

    /// The label, e.g. `afford2act` or `detector+grid`, with the backends.
    pub fn strategy_label(&self) -> String {
        format!("{} ({})", self.config.strategy.name(), self.label())
    }

    /// Reference anchors from the reference frame (first frame of the first seen demo);
    /// `category` is the target's family for the detector and segmenter strategies;
    /// `workspace`, where the task's objects stand, bounds the affordance stage (None: the
    /// whole frame). `targets` (the task's target prompts) get `config.k_target` anchors each
    /// after the `config.k_object` on `prompts`; with `k_target` 0 they are ignored.
    pub fn reference(&mut self, obs: &Observation, prompts: &[String], targets: &[String], category: &str, workspace: Option<Workspace>) -> Result<Reference> {
        if prompts.is_empty() {
            return Err(Error::Runtime("a task needs at least one prompt".into()));
        }
        let st = self.config.strategy;
        let targets: &[String] = if self.config.k_target == 0 { &[] } else { targets };
        if !targets.is_empty() && st != Strategy::Afford2act {
            return Err(Error::Runtime(format!("target prompts ({}) need the afford2act strategy, not {}", targets.join(", "), st.name())));
        }
        // A closed vocabulary would ground a target to one of its own labels, a part of the
        // tool: refused, not guessed.
        if let Some(labels) = self.affordance.labels() {
            if let Some(t) = targets.iter().find(|t| !labels.contains(&normalize_prompt(t))) {
                return Err(Error::Runtime(format!("target prompt '{t}' is not a label of the {} affordance backend (it knows {}); target keypoints need a backend that lights it (the oracle)", self.affordance.name(), labels.join(", "))));
            }
        }
        let n_prompts = prompts.len();
        let all: Vec<String> = prompts.iter().chain(targets).cloned().collect();
        let prompts = &all[..];
        let (w, h) = (obs.frame.width, obs.frame.height);
        let mut covered = Vec::new();
        let groups: Vec<(String, Mask)> = match st {
            Strategy::Afford2act | Strategy::HandPicked => {
                let (_, ms_, c) = self.masks_in(obs, prompts, n_prompts, workspace.as_ref(), None)?;
                covered = c;
                prompts.iter().cloned().zip(ms_).collect()
            }
            Strategy::DinoOnly => vec![("image".into(), strategy::full(w, h))],
            Strategy::DetectorFeatures | Strategy::DetectorGrid => vec![(category.to_string(), strategy::detect(obs, category)?.0)],
            Strategy::SegmenterFeatures => vec![(category.to_string(), strategy::segment(obs, category)?)],
        };
        let k = self.config.k_object;
        let anchors = if st == Strategy::DetectorGrid {
            if strategy::bbox(&groups[0].1).is_none() {
                return Err(Error::Runtime(format!("the reference frame has no '{category}' for the detector")));
            }
            strategy::grid(k).into_iter().map(|uv| Anchor { prompt: category.to_string(), pixel: uv, descriptor: Vec::new() }).collect()
        } else {
            let f = self.features.compute(obs, Self::feature_roi(&groups.iter().map(|g| &g.1).collect::<Vec<_>>(), w, h))?;
            let mut anchors = Vec::new();
            for (i, (g, m)) in groups.iter().enumerate() {
                let n = if i < n_prompts { share(k, groups.len().min(n_prompts), i) } else { self.config.k_target };
                anchors.extend(select_anchors(&f, m, g, n, self.config.spatial)?);
            }
            anchors
        };
        Ok(Reference {
            prompts: prompts.to_vec(),
            strategy: st,
            category: category.to_string(),
            groups: groups.into_iter().map(|(g, _)| g).collect(),
            anchors,
            backend: format!("{}+{}", self.affordance.name(), self.features.name()),
            workspace,
            targets: targets.to_vec(),
            covered,
        })
    }

    /// First frame of an episode: the strategy's search regions, the reference anchors matched
    /// in their group's region, and the tracker started on them. A region that comes out empty
    /// (no affordance found, no object detected) leaves its keypoints at the image centre with
    /// confidence 0 rather than failing the episode.
    pub fn start(&mut self, obs: &Observation, reference: &Reference) -> Result<FirstFrame> {
        if reference.strategy != self.config.strategy {
            return Err(Error::Runtime(format!("the reference was made with {}, the pipeline runs {}", reference.strategy.name(), self.config.strategy.name())));
        }
        if reference.strategy == Strategy::Afford2act && reference.prompts.len() != reference.groups.len() {
            return Err(Error::Runtime(format!("the reference has {} prompts for its {} keypoint groups", reference.prompts.len(), reference.groups.len())));
        }
        let mut times = StageTimes::default();
        let (w, h) = (obs.frame.width, obs.frame.height);
        let t = Instant::now();
        let (heatmaps, masks): (Vec<Heatmap>, Vec<Mask>) = match reference.strategy {
            Strategy::Afford2act => {
                let (hs, ms_, _) = self.masks_in(obs, &reference.prompts, reference.prompts.len().saturating_sub(reference.targets.len()), reference.workspace.as_ref(), Some(&reference.covered))?;
                (hs, ms_)
            }
            Strategy::HandPicked => (Vec::new(), reference.groups.iter().map(|_| strategy::full(w, h)).collect()),
            Strategy::DinoOnly => (Vec::new(), vec![strategy::full(w, h)]),
            Strategy::DetectorFeatures | Strategy::DetectorGrid => (Vec::new(), vec![strategy::detect(obs, &reference.category)?.0]),
            Strategy::SegmenterFeatures => (Vec::new(), vec![strategy::segment(obs, &reference.category)?]),
        };
        times.affordance_ms = ms(t);
        let centre = Match { pixel: [w as f32 / 2.0, h as f32 / 2.0], confidence: 0.0 };
        let mut matches = Vec::new();
        self.groups.clear();
        let mut features = None;
        if reference.strategy == Strategy::DetectorGrid {
            let t = Instant::now();
            let b = strategy::bbox(&masks[0]);
            for a in &reference.anchors {
                matches.push(match b {
                    Some([x0, y0, x1, y1]) => Match { pixel: [x0 as f32 + a.pixel[0] * (x1 - x0) as f32, y0 as f32 + a.pixel[1] * (y1 - y0) as f32], confidence: 1.0 },
                    None => centre,
                });
            }
            self.groups = vec![0; matches.len()];
            times.matching_ms = ms(t);
        } else {
            let t = Instant::now();
            let f = self.features.compute(obs, Self::feature_roi(&masks.iter().collect::<Vec<_>>(), w, h))?;
            times.features_ms = ms(t);
            let t = Instant::now();
            for (i, (g, m)) in reference.groups.iter().zip(&masks).enumerate() {
                let group: Vec<Anchor> = reference.anchors.iter().filter(|a| &a.prompt == g).cloned().collect();
                if m.count() == 0 {
                    matches.extend(std::iter::repeat_n(centre, group.len()));
                } else {
                    matches.extend(match_anchors(&group, &f, m)?);
                }
                self.groups.extend(std::iter::repeat_n(i, group.len()));
            }
            times.matching_ms = ms(t);
            features = Some(f);
        }
        let t = Instant::now();
        let pts: Vec<[f32; 2]> = matches.iter().map(|m| m.pixel).collect();
        match &features {
            Some(f) => self.tracker.init_with_features(obs, &pts, &self.groups, f, self.features.name())?,
            None => self.tracker.init(obs, &pts, &self.groups)?,
        }
        times.tracking_ms = ms(t);
        let state = TrackState { points: pts, visible: matches.iter().map(|m| m.confidence > 0.0).collect(), confidence: matches.iter().map(|m| m.confidence.clamp(0.0, 1.0)).collect() };
        let state = self.with_privileged(obs, state)?;
        let (keypoints, ee_ms) = with_ee(obs, state);
        times.ee_ms = ee_ms;
        Ok(FirstFrame { heatmaps, masks, matches, keypoints, times })
    }

    /// A later step: track the object points, add the end-effector points.
    pub fn step(&mut self, obs: &Observation) -> Result<(Keypoints, StageTimes)> {
        let t = Instant::now();
        let tracked = self.tracker.track(obs)?;
        let state = self.with_privileged(obs, tracked)?;
        let tracking_ms = ms(t);
        let (k, ee_ms) = with_ee(obs, state);
        Ok((k, StageTimes { tracking_ms, ee_ms, ..StageTimes::default() }))
    }

    /// With `config.privileged`, the expert's state points appended to the object points.
    fn with_privileged(&self, obs: &Observation, mut s: TrackState) -> Result<TrackState> {
        if !self.config.privileged {
            return Ok(s);
        }
        let truth = obs.truth.as_ref().ok_or_else(|| Error::Runtime("privileged perception needs the simulator's ground truth with every frame".into()))?;
        let points = match self.config.privileged_subset {
            Some(part) => part.select(&truth.state),
            None => &truth.state[..],
        };
        if points.is_empty() {
            return Err(Error::Runtime(format!("privileged perception: the environment gave no task state points{}", self.config.privileged_subset.map(|p| format!(" in the {p:?} subset")).unwrap_or_default())));
        }
        push_projected(obs, points, &mut s);
        Ok(s)
    }
}

/// Projects base-frame points through the camera model onto `s` (behind the camera: at the
/// origin, invisible and unconfident; beyond the frame: kept, invisible).
fn push_projected(obs: &Observation, points: &[nalgebra::Point3<f64>], s: &mut TrackState) {
    let (w, h) = (obs.frame.width, obs.frame.height);
    for p in points {
        match obs.camera.project(p) {
            Some(pr) => {
                s.points.push([pr.u as f32, pr.v as f32]);
                let v = pr.pixel(w, h).is_some();
                s.visible.push(v);
                s.confidence.push(v as u8 as f32);
            }
            None => {
                s.points.push([0.0, 0.0]);
                s.visible.push(false);
                s.confidence.push(0.0);
            }
        }
    }
}

/// Appends the end-effector points projected through the camera model (off-screen points are
/// kept, marked invisible).
fn with_ee(obs: &Observation, mut s: TrackState) -> (Keypoints, f64) {
    let t = Instant::now();
    let n_object = s.points.len();
    push_projected(obs, &obs.ee_points, &mut s);
    (Keypoints { points: s.points, confidence: s.confidence, visible: s.visible, n_object }, ms(t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::{Camera, Frame, Intrinsics};

    /// A heatmap with a bright blob at (4..8, 4..8) and a dimmer one at (20..24, 20..24),
    /// whatever the region (a backend is trusted to zero the outside; this one does not).
    struct TwoBlobs;
    impl Affordance for TwoBlobs {
        fn predict(&mut self, obs: &Observation, _: &str, _: Roi) -> Result<Heatmap> {
            let w = obs.frame.width;
            let data = (0..w * obs.frame.height)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    if (4..8).contains(&x) && (4..8).contains(&y) { 1.0 } else if (20..24).contains(&x) && (20..24).contains(&y) { 0.4 } else { 0.0 }
                })
                .collect();
            Heatmap::new(w, obs.frame.height, data)
        }
        fn name(&self) -> &'static str {
            "two-blobs"
        }
    }

    /// A black `w × h` frame with no buffers, camera at the origin.
    fn blank(w: u32, h: u32) -> Observation {
        let frame = Frame { width: w, height: h, rgb: vec![0; (3 * w * h) as usize], depth: vec![], instance_id: vec![], part_id: vec![], surface_coord: vec![] };
        let camera = Camera { intrinsics: Intrinsics::from_vfov(w, h, 50.0), pose: crate::math::Iso::identity(), near: 0.05, far: 5.0 };
        Observation { frame, camera, q: vec![], tcp: crate::math::Iso::identity(), gripper: 0.0, gripper_position: 0.0, ee_points: vec![], t: 0.0, truth: None }
    }

    #[test]
    fn a_privileged_subset_keeps_the_objects_pose_or_the_rest() {
        let state = [0, 1, 2, 3, 4, 5];
        assert_eq!(PrivilegedSubset::Object.select(&state), &[0, 1]);
        assert_eq!(PrivilegedSubset::Others.select(&state), &[2, 3, 4, 5]);
        assert!(PrivilegedSubset::Others.select(&state[..2]).is_empty());
        assert_eq!("others".parse::<PrivilegedSubset>(), Ok(PrivilegedSubset::Others));
        assert!("knife".parse::<PrivilegedSubset>().unwrap_err().contains("\"knife\""));
        // Off, the field is not written, so the checkpoints and cache keys made before it read
        // as they did; on, it round-trips.
        assert!(!serde_json::to_string(&PipelineConfig::default()).unwrap().contains("subset"));
        let c = PipelineConfig { privileged: true, privileged_subset: Some(PrivilegedSubset::Object), ..Default::default() };
        let back: PipelineConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.privileged_subset, Some(PrivilegedSubset::Object));
    }

    #[test]
    fn a_config_without_the_mask_rule_reads_as_the_whole_mask_and_the_default_writes_its_rule() {
        // A checkpoint written before the rule existed made its keypoints from the whole mask,
        // so it must keep doing so; the default (referenced) is written out, the paper's is not.
        let mut old = serde_json::to_value(PipelineConfig::default()).unwrap();
        assert_eq!(old["instance"], "referenced");
        old.as_object_mut().unwrap().remove("instance");
        let read: PipelineConfig = serde_json::from_value(old).unwrap();
        assert_eq!(read.instance, Instance::All);
        assert!(!serde_json::to_string(&read).unwrap().contains("instance"));
        assert_eq!(PipelineConfig { instance: read.instance, ..Default::default() }, read);
    }

    #[test]
    fn the_mask_is_looked_for_inside_the_region_only() {
        let (w, h) = (32u32, 32u32);
        let obs = blank(w, h);
        let mut pipe = Pipeline::oracle(PipelineConfig { smooth: 0, ..Default::default() }, "lk").unwrap();
        pipe.affordance = Box::new(TwoBlobs);
        // Whole frame: the bright blob alone passes the 0.5 · peak floor.
        let (_, m) = pipe.masks(&obs, &["x".into()], Roi::full(w, h)).unwrap();
        assert_eq!((m[0].count(), m[0].at(5, 5), m[0].at(21, 21)), (16, true, false));
        // In a region round the dim blob, the dim blob is the mask; the brighter one is ignored.
        let (_, m) = pipe.masks(&obs, &["x".into()], Roi { x0: 16, y0: 16, x1: 32, y1: 32 }).unwrap();
        assert_eq!((m[0].count(), m[0].at(5, 5), m[0].at(21, 21)), (16, false, true));
        let (_, m) = pipe.masks(&obs, &["x".into()], Roi::EMPTY).unwrap();
        assert_eq!(m[0].count(), 0);
    }

    #[test]
    fn one_instance_cuts_the_object_prompts_masks_and_leaves_the_targets_whole() {
        let (w, h) = (32u32, 32u32);
        let obs = blank(w, h);
        // No floor: both blobs are mask; without a workspace `Nearest` measures from the
        // frame's centre (16, 16), nearer the dim blob at (20..24)².
        let mut pipe = Pipeline::oracle(PipelineConfig { floor: 0.0, instance: Instance::Nearest, ..Default::default() }, "lk").unwrap();
        pipe.affordance = Box::new(TwoBlobs);
        let (_, m, _) = pipe.masks_in(&obs, &["part".into(), "target".into()], 1, None, None).unwrap();
        assert_eq!((m[0].count(), m[0].at(21, 21), m[0].at(5, 5)), (16, true, false));
        assert_eq!(m[1].count(), 32);
        pipe.config.instance = Instance::Largest;
        let (_, m, _) = pipe.masks_in(&obs, &["part".into()], 1, None, None).unwrap();
        assert_eq!((m[0].count(), m[0].at(5, 5)), (16, true));
        pipe.config.instance = Instance::All;
        assert_eq!(pipe.masks_in(&obs, &["part".into()], 1, None, None).unwrap().1[0].count(), 32);
    }

    #[test]
    fn prompts_normalise_and_keypoints_split_across_prompts() {
        assert_eq!(normalize_prompt(" Cut With"), "cut_with");
        assert_eq!(normalize_prompt("brush__with"), "brush_with");
        assert_eq!((0..2).map(|i| share(15, 2, i)).collect::<Vec<_>>(), vec![8, 7]);
        assert_eq!((0..3).map(|i| share(15, 3, i)).sum::<usize>(), 15);
    }
}
