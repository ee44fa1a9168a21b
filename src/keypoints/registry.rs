//! The perception backends by name: what `--perception` and `--tracker` choose. A new backend
//! is its file (an `Affordance`, `DenseFeatures` or `PointTracker`) and one line here.

use std::path::PathBuf;

use crate::error::{Error, Result};
use crate::keypoints::tracker::{LkParams, LucasKanade, PointTracker};
use crate::keypoints::{Affordance, DenseFeatures, learned, onnx, oracle, redetect, text};

/// Where `train-perception` writes and `--perception learned` reads the affordance net.
pub const AFFORDANCE_MODEL: &str = "models/affordance.safetensors";
/// Where `train-perception` writes and `--perception learned` reads the descriptor net.
pub const DESCRIPTOR_MODEL: &str = "models/descriptors.safetensors";

type MakeAffordance = fn() -> Result<Box<dyn Affordance>>;
type MakeFeatures = fn() -> Result<Box<dyn DenseFeatures>>;
/// A tracker, given the features backend's name (a learned tracker re-detects by descriptor).
type MakeTracker = fn(features: &str) -> Result<Box<dyn PointTracker>>;

/// Affordance backends: prompt + frame → heatmap.
pub const AFFORDANCES: &[(&str, MakeAffordance)] = &[
    ("oracle", || Ok(Box::new(oracle::OracleAffordance))),
    ("learned", || Ok(Box::new(learned::LearnedAffordance::load(&model(AFFORDANCE_MODEL)?, text::TextEncoder::installed()?)?))),
    ("onnx", || Ok(Box::new(onnx::OnnxAffordance::load(&onnx_model(onnx::AFFORDANCE_ONNX)?, text::TextEncoder::installed()?)?))),
];

/// Dense feature backends: frame → per-pixel descriptors.
pub const FEATURES: &[(&str, MakeFeatures)] = &[
    ("oracle", || Ok(Box::new(oracle::OracleFeatures::default()))),
    ("learned", || Ok(Box::new(learned::descriptors::LearnedFeatures { net: learned::descriptors::DescriptorNet::load(&model(DESCRIPTOR_MODEL)?)? }))),
    ("onnx", || Ok(Box::new(onnx::OnnxFeatures::load(&onnx_model(onnx::FEATURES_ONNX)?)?))),
];

/// Point trackers.
pub const TRACKERS: &[(&str, MakeTracker)] = &[
    ("oracle", |_| Ok(Box::new(oracle::OracleTracker::default()))),
    ("lk", |features| lucas_kanade(features, LkParams::default())),
    // The ablation of the in-hand prior.
    ("lk-nohand", |features| lucas_kanade(features, LkParams { hand_radius: 0.0, ..LkParams::default() })),
    // Occlusion by depth: a free point does not follow a surface that comes nearer the camera
    // than it by more than 1 cm (needs the depth image; without one it is "lk").
    ("lk-depth", |features| lucas_kanade(features, LkParams { occlusion_depth: 0.01, ..LkParams::default() })),
];

/// `--perception` names: which affordance and which feature backend each runs. The
/// `learned-*` rows swap in one learned stage alone (stage ablations; the label says so).
pub const PERCEPTION: &[(&str, &str, &str)] = &[
    ("oracle", "oracle", "oracle"),
    ("learned", "learned", "learned"),
    ("learned-affordance", "learned", "oracle"),
    ("learned-features", "oracle", "learned"),
    // The same nets (or a researcher's own, `AFFORD2ACT_AFFORDANCE_ONNX` /
    // `AFFORD2ACT_FEATURES_ONNX`) on onnxruntime.
    ("onnx", "onnx", "onnx"),
    ("onnx-affordance", "onnx", "oracle"),
    ("onnx-features", "oracle", "onnx"),
];

/// An ONNX stage's model: the environment variable's file when set, else `default`.
fn onnx_model(default: &str) -> Result<PathBuf> {
    let var = if default == onnx::AFFORDANCE_ONNX { "AFFORD2ACT_AFFORDANCE_ONNX" } else { "AFFORD2ACT_FEATURES_ONNX" };
    let path = std::env::var(var).map(PathBuf::from).unwrap_or_else(|_| PathBuf::from(default));
    if !path.exists() {
        return Err(Error::Runtime(format!("{}: no ONNX model; export ours with `python3 scripts/export_onnx.py --perception models` or set {var}", path.display())));
    }
    Ok(path)
}

fn model(p: &str) -> Result<PathBuf> {
    let path = PathBuf::from(p);
    if !path.exists() {
        return Err(Error::Runtime(format!("{}: no learned perception model; train them with `afford2act train-perception`", path.display())));
    }
    Ok(path)
}

/// Lucas–Kanade on the frames; with learned features it re-detects lost points by descriptor.
fn lucas_kanade(features: &str, params: LkParams) -> Result<Box<dyn PointTracker>> {
    let lk = LucasKanade::new(params);
    if features == "learned" || features == "onnx" {
        let f = (lookup(FEATURES, "features", features)?)()?;
        return Ok(Box::new(redetect::Redetecting::new(lk, f)));
    }
    Ok(Box::new(lk))
}

fn names<T>(list: &[(&str, T)]) -> String {
    list.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
}

/// Whether `TRACKERS` has `name`; the error is the list of the known ones (for a file's
/// field to name).
pub fn check_tracker(name: &str) -> std::result::Result<(), String> {
    lookup(TRACKERS, "tracker", name).map(|_| ()).map_err(|_| names(TRACKERS))
}

fn lookup<T: Copy>(list: &[(&str, T)], what: &str, name: &str) -> Result<T> {
    list.iter().find(|(n, _)| *n == name).map(|(_, f)| *f).ok_or_else(|| Error::Runtime(format!("unknown {what} '{name}' (expected {})", names(list))))
}

/// The affordance backend `name` (`AFFORDANCES`).
pub fn affordance(name: &str) -> Result<Box<dyn Affordance>> {
    (lookup(AFFORDANCES, "affordance backend", name)?)()
}

/// The dense-features backend `name` (`FEATURES`).
pub fn features(name: &str) -> Result<Box<dyn DenseFeatures>> {
    (lookup(FEATURES, "features backend", name)?)()
}

/// The backends `perception` and `tracker` name.
pub fn backends(perception: &str, tracker: &str) -> Result<(Box<dyn Affordance>, Box<dyn DenseFeatures>, Box<dyn PointTracker>)> {
    let &(_, aff, feat) = PERCEPTION.iter().find(|(n, _, _)| *n == perception).ok_or_else(|| {
        let known: Vec<&str> = PERCEPTION.iter().map(|(n, _, _)| *n).collect();
        Error::Runtime(format!("perception '{perception}': expected {}", known.join(", ")))
    })?;
    let make_tracker = lookup(TRACKERS, "tracker", tracker)?;
    Ok(((lookup(AFFORDANCES, "affordance", aff)?)()?, (lookup(FEATURES, "features", feat)?)()?, make_tracker(feat)?))
}

/// Whether `perception`'s affordance stage lights any part label, target prompts included (the
/// oracle's); the learned and ONNX nets know only their training labels.
pub fn lights_targets(perception: &str) -> bool {
    PERCEPTION.iter().any(|&(n, aff, _)| n == perception && aff == "oracle")
}

/// The affordance model file `perception`'s affordance stage reads (learned or ONNX; none for
/// the oracle): where its vocabulary is read from for grounding (`keypoints::grounding`).
pub fn affordance_weights(perception: &str) -> Option<PathBuf> {
    let &(_, aff, _) = PERCEPTION.iter().find(|(n, _, _)| *n == perception)?;
    match aff {
        "learned" => Some(PathBuf::from(AFFORDANCE_MODEL)),
        "onnx" => onnx_model(onnx::AFFORDANCE_ONNX).ok(),
        _ => None,
    }
}

/// The weights files of the learned stages `perception` runs (none for the oracle): what a
/// policy trained on that perception was, in part, trained with (`task::hygiene`).
pub fn learned_models(perception: &str) -> Vec<&'static str> {
    let Some(&(_, aff, feat)) = PERCEPTION.iter().find(|(n, _, _)| *n == perception) else { return Vec::new() };
    // The shipped ONNX models are exports of the learned nets: their training records are the
    // nets'. (A researcher's own model brings no record the split check could read.)
    [(aff, AFFORDANCE_MODEL), (feat, DESCRIPTOR_MODEL)].into_iter().filter(|(b, _)| *b == "learned" || *b == "onnx").map(|(_, m)| m).collect()
}
