//! Scene variation as data, one knob per factor (as THE COLOSSEUM does): each knob has its own
//! seed, mixed with the episode seed, so factors vary independently and reproducibly.

use serde::{Deserialize, Serialize};

use crate::types::appearance::{Light, Material};

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariationConfig {
    pub background: Option<MaterialKnob>,
    pub table: Option<MaterialKnob>,
    pub lighting: Option<LightingKnob>,
    pub camera: Option<CameraKnob>,
    pub clutter: Option<ClutterKnob>,
    pub distractor: Option<DistractorKnob>,
}

/// One of `choices` per episode.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialKnob {
    pub seed: u64,
    pub choices: Vec<Material>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingPreset {
    pub name: String,
    pub ambient: [f32; 3],
    pub lights: Vec<Light>,
}

/// One preset per episode, then its lights' directions jittered by up to `direction_jitter`
/// (unit-vector components) and intensities scaled by a factor in `intensity_scale`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingKnob {
    pub seed: u64,
    pub presets: Vec<LightingPreset>,
    #[serde(default)]
    pub direction_jitter: f32,
    #[serde(default = "unit_range")]
    pub intensity_scale: [f32; 2],
}

fn unit_range() -> [f32; 2] {
    [1.0, 1.0]
}

/// Camera eye and target moved uniformly by up to these amounts per axis (m).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraKnob {
    pub seed: u64,
    pub eye_jitter: f64,
    pub target_jitter: f64,
}

/// `count` objects (a range, inclusive) from `families`, placed in the region without
/// overlapping each other and at least `clearance` from every task object at reset.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClutterKnob {
    pub seed: u64,
    pub count: [usize; 2],
    pub families: Vec<String>,
    pub region_min: [f64; 2],
    pub region_max: [f64; 2],
    pub clearance: f64,
    /// Render-only clutter (a diagnostic): each object is fixed where it is placed and touches
    /// nothing (`World::add_ghost_resting`), so it occludes and shows in the depth image but
    /// no arm or object can hit it. Left out of the file when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub ghost: bool,
    /// With `ghost`: the objects are hidden from the camera until the first action, so the
    /// first frame (where the keypoints are picked) shows the scene without them and every
    /// later frame with them (a diagnostic of what clutter does to the first frame's
    /// keypoints; `World::set_hidden`). Left out of the file when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub late: bool,
}

/// A person-like figure of capsules beside the table that walks along a line in view and
/// waves; render-only (it occludes the camera, it does not push objects).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistractorKnob {
    pub seed: u64,
    /// Walk between these two floor points (x, y) in the base frame.
    pub path_start: [f64; 2],
    pub path_end: [f64; 2],
    /// Walking speed range (m/s) and figure height range (m).
    pub speed: [f64; 2],
    pub height: [f64; 2],
    /// Floor height (m) below the table top.
    pub floor_z: f64,
}
