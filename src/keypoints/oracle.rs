//! The `oracle` backend: ground truth from the renderer. The affordance mask is the pixels of
//! every part labelled with the prompt, the dense features are the parts' canonical surface
//! coordinates, and the tracks follow the exact surface points. It is the upper bound, and
//! every output that uses it says "oracle".

use nalgebra::Point3;

use crate::types::{GroundTruth, Observation};
use crate::error::{Error, Result};
use crate::keypoints::anchors::FeatureMap;
use crate::keypoints::mask::Heatmap;
use crate::keypoints::tracker::{PointTracker, TrackState};
use crate::keypoints::{Affordance, DenseFeatures, Roi, normalize_prompt};

fn truth(obs: &Observation) -> Result<&GroundTruth> {
    obs.truth.as_ref().ok_or_else(|| Error::Runtime("the oracle perception backend needs ground truth: render the observation with buffers".into()))
}

pub struct OracleAffordance;

impl OracleAffordance {
    /// The ground-truth affordance region of `prompt` (the labelled parts in view).
    pub fn region(obs: &Observation, prompt: &str) -> Result<Heatmap> {
        let gt = truth(obs)?;
        let label = normalize_prompt(prompt);
        if !gt.parts.iter().any(|p| p.names(&label)) {
            return Err(Error::Runtime(format!("prompt '{prompt}': no object part in the scene is labelled '{label}'")));
        }
        let f = &obs.frame;
        if f.part_id.is_empty() {
            return Err(Error::Runtime("the oracle perception backend needs the part-id buffer".into()));
        }
        let data = f
            .instance_id
            .iter()
            .zip(&f.part_id)
            .enumerate()
            .map(|(k, (&i, &p))| gt.part(i, p).is_some_and(|t| t.affords(&label, f.surface_coord.get(k).copied())) as u8 as f32)
            .collect();
        Heatmap::new(f.width, f.height, data)
    }
}

impl Affordance for OracleAffordance {
    fn predict(&mut self, obs: &Observation, prompt: &str, roi: Roi) -> Result<Heatmap> {
        let h = Self::region(obs, prompt)?;
        Heatmap::new(h.width, h.height, roi.keep(h.width, h.height, &h.data, 1, 0.0))
    }

    fn name(&self) -> &'static str {
        "oracle"
    }
}

/// A multi-scale sinusoidal code of the canonical coordinate, per axis `[cos ωs, sin ωs]` for
/// each ω of `freqs`, so that the cosine similarity of two codes is Σ cos(ω Δs) — largest,
/// exactly, where the coordinates agree (the lowest ω keeps it unique on [0, 1]) — and a
/// block that keeps matches on a part of the same name.
pub struct OracleFeatures {
    freqs: Vec<f32>,
}

const PART_BLOCK: usize = 8;

impl OracleFeatures {
    pub fn new(freqs: Vec<f32>) -> Self {
        OracleFeatures { freqs }
    }

    pub fn dim(&self) -> usize {
        PART_BLOCK + 6 * self.freqs.len()
    }
}

impl Default for OracleFeatures {
    fn default() -> Self {
        OracleFeatures::new(vec![1.5, 3.0, 6.0])
    }
}

fn part_slot(name: &str) -> usize {
    name.bytes().fold(7usize, |h, b| h.wrapping_mul(31).wrapping_add(b as usize)) % PART_BLOCK
}

impl DenseFeatures for OracleFeatures {
    fn compute(&mut self, obs: &Observation, roi: Roi) -> Result<FeatureMap> {
        let gt = truth(obs)?;
        let f = &obs.frame;
        if f.surface_coord.is_empty() {
            return Err(Error::Runtime("the oracle perception backend needs the surface-coordinate buffer".into()));
        }
        let dim = self.dim();
        let scale = (1.0 / (3 * self.freqs.len()) as f32).sqrt();
        let mut data = vec![0.0f32; f.surface_coord.len() * dim];
        for (i, d) in data.chunks_mut(dim).enumerate() {
            if !roi.contains(i as u32 % f.width, i as u32 / f.width) {
                continue;
            }
            let Some(part) = gt.part(f.instance_id[i], f.part_id[i]) else { continue };
            // The part block carries as much weight as the coordinate block.
            d[part_slot(&part.part)] = 1.0;
            let s = f.surface_coord[i];
            for (k, w) in self.freqs.iter().enumerate() {
                for (axis, v) in s.iter().enumerate() {
                    let j = PART_BLOCK + 6 * k + 2 * axis;
                    d[j] = (w * v).cos() * scale;
                    d[j + 1] = (w * v).sin() * scale;
                }
            }
        }
        FeatureMap::new(f.width, f.height, dim, data)
    }

    fn name(&self) -> &'static str {
        "oracle"
    }
}

/// Exact tracks: each point is lifted to 3-D on the first frame (depth buffer), attached to the
/// object under it, and re-projected with that object's pose; visible where the depth buffer
/// agrees with the projected depth.
#[derive(Default)]
pub struct OracleTracker {
    attached: Vec<(Option<u16>, Point3<f64>)>,
}

impl OracleTracker {
    fn lift(obs: &Observation, p: [f32; 2]) -> Result<(Option<u16>, Point3<f64>)> {
        let gt = truth(obs)?;
        let f = &obs.frame;
        let (x, y) = ((p[0].max(0.0) as u32).min(f.width - 1), (p[1].max(0.0) as u32).min(f.height - 1));
        let i = f.index(x, y);
        let depth = *f.depth.get(i).ok_or_else(|| Error::Runtime("the oracle tracker needs the depth buffer".into()))? as f64;
        let world = obs.camera.unproject(p[0] as f64, p[1] as f64, depth.max(1e-3));
        Ok(match gt.object_pose(f.instance_id[i]) {
            Some(pose) => (Some(f.instance_id[i]), pose.inverse_transform_point(&world)),
            None => (None, world),
        })
    }

    /// Where the point attached at init is now (pixel), and whether the camera sees it.
    pub fn locate(&self, obs: &Observation, k: usize) -> Result<([f32; 2], bool)> {
        let gt = truth(obs)?;
        let (inst, local) = self.attached[k];
        let p = match inst.and_then(|i| gt.object_pose(i)) {
            Some(pose) => pose * local,
            None => local,
        };
        let f = &obs.frame;
        let Some(pr) = obs.camera.project(&p) else { return Ok(([f32::NAN; 2], false)) };
        let uv = [pr.u as f32, pr.v as f32];
        let visible = pr.pixel(f.width, f.height).is_some_and(|(x, y)| {
            let d = f.depth[f.index(x, y)] as f64;
            d > 0.0 && (d - pr.depth).abs() < 0.015
        });
        Ok((uv, visible))
    }
}

impl PointTracker for OracleTracker {
    fn init(&mut self, obs: &Observation, points: &[[f32; 2]], _groups: &[usize]) -> Result<()> {
        self.attached = points.iter().map(|&p| Self::lift(obs, p)).collect::<Result<_>>()?;
        Ok(())
    }

    fn track(&mut self, obs: &Observation) -> Result<TrackState> {
        let mut s = TrackState { points: Vec::new(), visible: Vec::new(), confidence: Vec::new() };
        for k in 0..self.attached.len() {
            let (p, v) = self.locate(obs, k)?;
            s.points.push(p);
            s.visible.push(v);
            s.confidence.push(v as u8 as f32);
        }
        Ok(s)
    }

    fn name(&self) -> &'static str {
        "oracle"
    }
}
