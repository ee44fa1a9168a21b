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
//! The embedded detector and segmenter are ground truth filtered by a category vocabulary: they
//! find only objects of the named family (the task's seen category), so a teapot is not found
//! by a detector asked for "mug" — the failure the paper reports for them on novel categories.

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

/// The embedded segmenter: pixels of every object whose family is `category` (ground truth
/// filtered by the vocabulary; empty when no such object is in view).
pub fn segment(obs: &Observation, category: &str) -> Result<Mask> {
    let gt = obs.truth.as_ref().ok_or_else(|| Error::Runtime("the embedded detector/segmenter reads ground truth: render with buffers".into()))?;
    let f = &obs.frame;
    let data = f.instance_id.iter().zip(&f.part_id).map(|(&i, &p)| gt.part(i, p).is_some_and(|t| t.family == category)).collect();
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
