//! Stages 2 and 3: reference keypoints (anchors) clustered from the dense features inside the
//! mask, and their cross-instance correspondence — for each anchor the pixel of a new frame's
//! mask whose descriptor has the highest cosine similarity.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::keypoints::mask::Mask;

/// Dense per-pixel descriptors, L2-normalised, row-major (`dim` floats per pixel).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMap {
    pub width: u32,
    pub height: u32,
    pub dim: usize,
    pub data: Vec<f32>,
}

impl FeatureMap {
    /// Builds the map and normalises every descriptor (all-zero ones stay zero).
    pub fn new(width: u32, height: u32, dim: usize, mut data: Vec<f32>) -> Result<Self> {
        if dim == 0 || data.len() != width as usize * height as usize * dim {
            return Err(Error::Runtime(format!("feature map {width}x{height}x{dim} got {} values", data.len())));
        }
        for d in data.chunks_mut(dim) {
            let n = d.iter().map(|v| v * v).sum::<f32>().sqrt();
            if n > 1e-12 {
                d.iter_mut().for_each(|v| *v /= n);
            }
        }
        Ok(FeatureMap { width, height, dim, data })
    }

    pub fn at(&self, x: u32, y: u32) -> &[f32] {
        let i = (y * self.width + x) as usize * self.dim;
        &self.data[i..i + self.dim]
    }
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// A reference keypoint: a pixel of the reference mask and its descriptor, for one prompt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Anchor {
    pub prompt: String,
    pub pixel: [f32; 2],
    pub descriptor: Vec<f32>,
}

/// Where an anchor landed in a new frame, and the cosine similarity there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    pub pixel: [f32; 2],
    pub confidence: f32,
}

/// Clusters the masked pixels into `k` groups (k-means on descriptor ⊕ `spatial` × normalised
/// position, so that anchors spread over the part rather than piling on one texture) and
/// returns, per cluster, the mask pixel nearest its centre. Deterministic: farthest-point
/// seeding from the pixel nearest the mask's centroid, then a fixed number of Lloyd steps.
pub fn select_anchors(features: &FeatureMap, mask: &Mask, prompt: &str, k: usize, spatial: f32) -> Result<Vec<Anchor>> {
    let px = mask.pixels();
    if px.len() < k {
        return Err(Error::Runtime(format!("the mask for prompt '{prompt}' has {} pixels, fewer than the {k} keypoints asked for", px.len())));
    }
    if k == 0 {
        return Ok(Vec::new());
    }
    let scale = spatial / features.width.max(features.height) as f32;
    let dim = features.dim + 2;
    let points: Vec<Vec<f32>> = px
        .iter()
        .map(|&(x, y)| {
            let mut v = features.at(x, y).to_vec();
            v.extend([(x as f32 + 0.5) * scale, (y as f32 + 0.5) * scale]);
            v
        })
        .collect();
    let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>();
    let mean: Vec<f32> = (0..dim).map(|j| points.iter().map(|p| p[j]).sum::<f32>() / points.len() as f32).collect();
    let first = (0..points.len()).min_by(|&a, &b| dist(&points[a], &mean).total_cmp(&dist(&points[b], &mean))).expect("non-empty");
    let mut centres = vec![points[first].clone()];
    let mut nearest: Vec<f32> = points.iter().map(|p| dist(p, &centres[0])).collect();
    while centres.len() < k {
        let far = (0..points.len()).max_by(|&a, &b| nearest[a].total_cmp(&nearest[b]).then(b.cmp(&a))).expect("non-empty");
        centres.push(points[far].clone());
        for (n, p) in nearest.iter_mut().zip(&points) {
            *n = n.min(dist(p, &centres[centres.len() - 1]));
        }
    }
    let mut assign = vec![0usize; points.len()];
    for _ in 0..10 {
        for (a, p) in assign.iter_mut().zip(&points) {
            *a = (0..k).min_by(|&i, &j| dist(p, &centres[i]).total_cmp(&dist(p, &centres[j]))).expect("k > 0");
        }
        for (c, centre) in centres.iter_mut().enumerate() {
            let members: Vec<&Vec<f32>> = points.iter().zip(&assign).filter(|(_, a)| **a == c).map(|(p, _)| p).collect();
            if !members.is_empty() {
                *centre = (0..dim).map(|j| members.iter().map(|p| p[j]).sum::<f32>() / members.len() as f32).collect();
            }
        }
    }
    let mut used = vec![false; points.len()];
    let mut anchors = Vec::with_capacity(k);
    for centre in &centres {
        let best = (0..points.len()).filter(|&i| !used[i]).min_by(|&a, &b| dist(&points[a], centre).total_cmp(&dist(&points[b], centre))).expect("k ≤ pixels");
        used[best] = true;
        let (x, y) = px[best];
        anchors.push(Anchor { prompt: prompt.to_string(), pixel: [x as f32 + 0.5, y as f32 + 0.5], descriptor: features.at(x, y).to_vec() });
    }
    Ok(anchors)
}

/// `p_i = argmax_{(x,y) ∈ M} cos(f_i, F(x,y))`, `c_i` = that maximum; only mask pixels are
/// searched, so a better-looking match elsewhere in the image is ignored.
pub fn match_anchors(anchors: &[Anchor], features: &FeatureMap, mask: &Mask) -> Result<Vec<Match>> {
    let px = mask.pixels();
    if px.is_empty() {
        return Err(Error::Runtime("the affordance mask of this frame is empty: nothing to match the keypoints to".into()));
    }
    anchors
        .iter()
        .map(|a| {
            if a.descriptor.len() != features.dim {
                return Err(Error::Runtime(format!("anchor descriptors have {} dims, the feature backend gives {}", a.descriptor.len(), features.dim)));
            }
            let (best, c) = px.iter().map(|&(x, y)| ((x, y), dot(&a.descriptor, features.at(x, y)))).fold(((0, 0), f32::NEG_INFINITY), |acc, v| if v.1 > acc.1 { v } else { acc });
            Ok(Match { pixel: [best.0 as f32 + 0.5, best.1 as f32 + 0.5], confidence: c })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(w: u32, h: u32, f: impl Fn(u32, u32) -> [f32; 3]) -> FeatureMap {
        FeatureMap::new(w, h, 3, (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).flat_map(|(x, y)| f(x, y)).collect()).unwrap()
    }

    #[test]
    fn matching_ignores_a_better_match_outside_the_mask() {
        let f = map(16, 16, |x, y| if (x, y) == (2, 2) { [1.0, 0.0, 0.0] } else if (x, y) == (10, 10) { [0.9, 0.1, 0.0] } else { [0.0, 0.0, 1.0] });
        let anchor = Anchor { prompt: "hold".into(), pixel: [0.0, 0.0], descriptor: vec![1.0, 0.0, 0.0] };
        let mut mask = Mask { width: 16, height: 16, data: vec![false; 256] };
        for y in 8..14 {
            for x in 8..14 {
                mask.data[y * 16 + x] = true;
            }
        }
        let m = match_anchors(&[anchor], &f, &mask).unwrap();
        assert_eq!(m[0].pixel, [10.5, 10.5], "the planted exact match at (2, 2) lies outside the mask");
        assert!(m[0].confidence < 1.0 && m[0].confidence > 0.9);
    }

    #[test]
    fn anchors_are_distinct_mask_pixels_and_deterministic() {
        let f = map(32, 32, |x, y| [x as f32 / 32.0, y as f32 / 32.0, 1.0]);
        let mask = Mask { width: 32, height: 32, data: (0..1024).map(|i| (i % 32) > 8 && (i / 32) > 4 && (i / 32) < 20).collect() };
        let a = select_anchors(&f, &mask, "hold", 7, 1.0).unwrap();
        let b = select_anchors(&f, &mask, "hold", 7, 1.0).unwrap();
        assert_eq!(a, b);
        let mut px: Vec<[u32; 2]> = a.iter().map(|k| [k.pixel[0] as u32, k.pixel[1] as u32]).collect();
        assert!(px.iter().all(|p| mask.at(p[0], p[1])));
        px.sort();
        px.dedup();
        assert_eq!(px.len(), 7);
        assert!(select_anchors(&f, &Mask { width: 32, height: 32, data: vec![false; 1024] }, "pour", 3, 1.0).is_err());
    }
}
