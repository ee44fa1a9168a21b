//! Keypoint-selection strategies: the paper's method and its E1 baselines, all giving K object
//! keypoints through the same pipeline. They differ in the region anchors are drawn from on the
//! reference frame and searched in on a new frame, and in how points correspond:
//!
//! | strategy | reference region | search region | correspondence |
//! |---|---|---|---|
//! | `afford2act` | affordance mask per prompt | that prompt's mask | cosine, in mask |
//! | `dino-only` | whole image | whole image | cosine |
//! | `detector+features` | box of the detected object | its box | cosine, in box |
//! | `detector+grid` | box of the detected object | its box | same grid cell |
//! | `segmenter+features` | instance mask of the object | its mask | cosine, in mask |
//! | `hand-picked` | the functional parts (as a person clicks them) | whole image | cosine (P3PO) |
//!
//! The embedded detector and segmenter emulate fixed-vocabulary models (a COCO-like class
//! list, `VOCABULARY`): asked for the task object's class, they find every object of that class
//! in view, wherever it is (a knife in the clutter as well as the task's cleaver), and nothing
//! of a class they do not know (a teapot, a broom) — the failure the paper reports for them on
//! novel categories. The boxes and masks are exact: only the vocabulary limits them.

use serde::{Deserialize, Serialize};

use crate::types::Observation;
use crate::error::{Error, Result};
use crate::keypoints::mask::Mask;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum Strategy {
    #[value(name = "afford2act")]
    Afford2act,
    #[value(name = "dino-only")]
    DinoOnly,
    #[value(name = "detector+features")]
    DetectorFeatures,
    #[value(name = "detector+grid")]
    DetectorGrid,
    #[value(name = "segmenter+features")]
    SegmenterFeatures,
    #[value(name = "hand-picked")]
    HandPicked,
}

impl Strategy {
    pub const ALL: [Strategy; 6] =
        [Strategy::Afford2act, Strategy::DinoOnly, Strategy::DetectorFeatures, Strategy::DetectorGrid, Strategy::SegmenterFeatures, Strategy::HandPicked];

    pub fn name(&self) -> &'static str {
        match self {
            Strategy::Afford2act => "afford2act",
            Strategy::DinoOnly => "dino-only",
            Strategy::DetectorFeatures => "detector+features",
            Strategy::DetectorGrid => "detector+grid",
            Strategy::SegmenterFeatures => "segmenter+features",
            Strategy::HandPicked => "hand-picked",
        }
    }

    /// Whether the strategy reads the prompt-conditioned affordance on the reference frame.
    pub fn uses_affordance_at_reference(&self) -> bool {
        matches!(self, Strategy::Afford2act | Strategy::HandPicked)
    }
}

pub fn full(width: u32, height: u32) -> Mask {
    Mask { width, height, data: vec![true; (width * height) as usize] }
}

/// The emulated detector's classes: object family → the COCO class such a detector reports
/// for it. Families absent here are outside its vocabulary (COCO has no teapot, spatula,
/// broom or goal).
pub const VOCABULARY: &[(&str, &str)] = &[
    ("mug", "cup"),
    ("pitcher", "vase"),
    ("jug", "vase"),
    ("bowl", "bowl"),
    ("ball", "sports ball"),
    ("can", "bottle"),
    ("knife", "knife"),
    ("cleaver", "knife"),
    ("spoon", "spoon"),
    ("ladle", "spoon"),
    ("brush", "toothbrush"),
    ("food", "cake"),
];

/// The class the detector reports for `family`, if it knows one.
pub fn class_of(family: &str) -> Option<&'static str> {
    VOCABULARY.iter().find(|(f, _)| *f == family).map(|(_, c)| *c)
}

/// The embedded segmenter asked for the class of `category` (the task object's family): pixels
/// of every object of that class (empty when none is in view). A family outside the
/// vocabulary has no class to ask for: an error.
pub fn segment(obs: &Observation, category: &str) -> Result<Mask> {
    let gt = obs.truth.as_ref().ok_or_else(|| Error::Runtime("the embedded detector/segmenter reads ground truth: render with buffers".into()))?;
    let class = class_of(category).ok_or_else(|| Error::Runtime(format!("the detector's vocabulary has no class for '{category}'")))?;
    let f = &obs.frame;
    let data = f.instance_id.iter().zip(&f.part_id).map(|(&i, &p)| gt.part(i, p).is_some_and(|t| class_of(&t.family) == Some(class))).collect();
    Ok(Mask { width: f.width, height: f.height, data })
}

/// Pixel box `[x0, y0, x1, y1)` of a mask; `None` when empty.
pub fn bbox(m: &Mask) -> Option<[u32; 4]> {
    let px = m.pixels();
    if px.is_empty() {
        return None;
    }
    let (mut b, mut e) = ([u32::MAX; 2], [0u32; 2]);
    for (x, y) in px {
        b = [b[0].min(x), b[1].min(y)];
        e = [e[0].max(x + 1), e[1].max(y + 1)];
    }
    Some([b[0], b[1], e[0], e[1]])
}

/// The embedded detector: the box of the category's pixels, as a mask.
pub fn detect(obs: &Observation, category: &str) -> Result<(Mask, Option<[u32; 4]>)> {
    let seg = segment(obs, category)?;
    let b = bbox(&seg);
    let mut m = Mask { width: seg.width, height: seg.height, data: vec![false; seg.data.len()] };
    if let Some([x0, y0, x1, y1]) = b {
        for y in y0..y1 {
            for x in x0..x1 {
                m.data[(y * m.width + x) as usize] = true;
            }
        }
    }
    Ok((m, b))
}

/// `k` cell centres of a near-square grid, in box-normalised coordinates (0..1)².
pub fn grid(k: usize) -> Vec<[f32; 2]> {
    let cols = (k as f32).sqrt().ceil() as usize;
    let rows = k.div_ceil(cols.max(1));
    (0..k).map(|i| [((i % cols) as f32 + 0.5) / cols as f32, ((i / cols) as f32 + 0.5) / rows as f32]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vocabulary_knows_classes_not_families() {
        // A cleaver is a knife to a COCO detector, a teapot nothing it knows.
        assert_eq!(class_of("cleaver"), class_of("knife"));
        assert_eq!(class_of("ladle"), Some("spoon"));
        assert_eq!(class_of("teapot"), None);
        assert_eq!(class_of("broom"), None);
        assert_ne!(class_of("mug"), class_of("pitcher"));
    }

    #[test]
    fn grid_and_box() {
        let g = grid(15);
        assert_eq!(g.len(), 15);
        assert!(g.iter().all(|p| p[0] > 0.0 && p[0] < 1.0 && p[1] > 0.0 && p[1] < 1.0));
        let mut m = Mask { width: 10, height: 10, data: vec![false; 100] };
        m.data[3 * 10 + 2] = true;
        m.data[7 * 10 + 5] = true;
        assert_eq!(bbox(&m), Some([2, 3, 6, 8]));
        assert_eq!(bbox(&Mask { width: 2, height: 2, data: vec![false; 4] }), None);
    }
}
