//! Re-detection by descriptor: Lucas–Kanade loses a point the gripper covers, and the
//! rigid-group prior only carries it along; once a point has been lost for `after` steps, its
//! first-frame descriptor is searched for in a window round where the group prior put it, and
//! a match (cosine ≥ `min_cos`) makes it a tracked point again at that pixel. The dense
//! features are computed only on steps where some point needs it.

use crate::types::Observation;
use crate::error::Result;
use crate::keypoints::tracker::{LucasKanade, PointTracker, TrackState};
use crate::keypoints::{DenseFeatures, FEATURE_MARGIN, FeatureMap, Roi};

pub struct Redetecting {
    pub lk: LucasKanade,
    features: Box<dyn DenseFeatures>,
    reference: Vec<Vec<f32>>,
    lost_for: Vec<usize>,
    /// Search radius (px) round the predicted position.
    pub radius: i32,
    /// Steps a point stays lost before a search.
    pub after: usize,
    pub min_cos: f32,
}

impl Redetecting {
    pub fn new(lk: LucasKanade, features: Box<dyn DenseFeatures>) -> Self {
        Redetecting { lk, features, reference: Vec::new(), lost_for: Vec::new(), radius: 12, after: 2, min_cos: 0.85 }
    }
}

/// The best match of `d` within `radius` of `p`: (pixel centre, cosine).
fn search(f: &FeatureMap, d: &[f32], p: [f32; 2], radius: i32) -> Option<([f32; 2], f32)> {
    let (cx, cy) = (p[0].floor() as i32, p[1].floor() as i32);
    let mut best: Option<([f32; 2], f32)> = None;
    for y in (cy - radius).max(0)..=(cy + radius).min(f.height as i32 - 1) {
        for x in (cx - radius).max(0)..=(cx + radius).min(f.width as i32 - 1) {
            let c: f32 = f.at(x as u32, y as u32).iter().zip(d).map(|(a, b)| a * b).sum();
            if best.is_none_or(|b| c > b.1) {
                best = Some(([x as f32 + 0.5, y as f32 + 0.5], c));
            }
        }
    }
    best
}

impl PointTracker for Redetecting {
    fn init(&mut self, obs: &Observation, points: &[[f32; 2]], groups: &[usize]) -> Result<()> {
        let (w, h) = (obs.frame.width, obs.frame.height);
        let f = self.features.compute(obs, Roi::around(points, FEATURE_MARGIN, w, h))?;
        let name = self.features.name();
        self.init_with_features(obs, points, groups, &f, name)
    }

    /// Takes each point's descriptor from `f` when the same backend as this tracker's made it
    /// (the pipeline's features round the masks the points were matched in: no second pass).
    fn init_with_features(&mut self, obs: &Observation, points: &[[f32; 2]], groups: &[usize], f: &FeatureMap, backend: &str) -> Result<()> {
        if backend != self.features.name() {
            return self.init(obs, points, groups);
        }
        self.lk.init(obs, points, groups)?;
        self.reference = points.iter().map(|p| f.at((p[0].max(0.0) as u32).min(f.width - 1), (p[1].max(0.0) as u32).min(f.height - 1)).to_vec()).collect();
        self.lost_for = vec![0; points.len()];
        Ok(())
    }

    fn track(&mut self, obs: &Observation) -> Result<TrackState> {
        let mut st = self.lk.track(obs)?;
        for (i, v) in st.visible.iter().enumerate() {
            self.lost_for[i] = if *v { 0 } else { self.lost_for[i] + 1 };
        }
        if self.lost_for.iter().any(|&n| n >= self.after) {
            let lost: Vec<[f32; 2]> = st.points.iter().zip(&self.lost_for).filter(|(_, n)| **n >= self.after).map(|(p, _)| *p).collect();
            let roi = Roi::around(&lost, self.radius as u32 + FEATURE_MARGIN, obs.frame.width, obs.frame.height);
            let f = self.features.compute(obs, roi)?;
            for i in 0..st.points.len() {
                if self.lost_for[i] < self.after {
                    continue;
                }
                if let Some((p, c)) = search(&f, &self.reference[i], st.points[i], self.radius)
                    && c >= self.min_cos
                {
                    self.lk.relocate(i, p, c);
                    st.points[i] = p;
                    st.visible[i] = true;
                    st.confidence[i] = c;
                    self.lost_for[i] = 0;
                }
            }
        }
        Ok(st)
    }

    fn name(&self) -> &'static str {
        if self.lk.params.hand_radius > 0.0 { "lucas-kanade+redetect" } else { "lucas-kanade-nohand+redetect" }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keypoints::tracker::LkParams;
    use crate::types::{Camera, Frame, Intrinsics};

    /// Descriptors that single out the one pure-red pixel of a frame.
    struct Beacon;
    impl DenseFeatures for Beacon {
        fn compute(&mut self, obs: &Observation, _roi: Roi) -> Result<FeatureMap> {
            let data = obs.frame.rgb.chunks(3).flat_map(|c| if c == [255, 0, 0] { [1.0, 0.0] } else { [0.0, 1.0] }).collect();
            FeatureMap::new(obs.frame.width, obs.frame.height, 2, data)
        }
        fn name(&self) -> &'static str {
            "beacon"
        }
    }

    fn obs(rgb: Vec<u8>, w: u32, h: u32) -> Observation {
        let frame = Frame { width: w, height: h, rgb, depth: vec![], instance_id: vec![], part_id: vec![], surface_coord: vec![] };
        let camera = Camera { intrinsics: Intrinsics::from_vfov(w, h, 50.0), pose: crate::math::Iso::identity(), near: 0.05, far: 5.0 };
        Observation { frame, camera, q: vec![], tcp: crate::math::Iso::identity(), gripper: 0.0, gripper_position: 0.0, ee_points: vec![], t: 0.0, truth: None }
    }

    #[test]
    fn a_lost_point_is_found_again_by_its_descriptor() {
        let (w, h) = (48u32, 48u32);
        let textured = |red: (u32, u32)| -> Vec<u8> {
            (0..w * h).flat_map(|i| if (i % w, i / w) == red { [255, 0, 0] } else { let v = (128.0 + 60.0 * ((i % w) as f32 * 0.4).sin() * ((i / w) as f32 * 0.3).cos()) as u8; [v, v, v] }).collect()
        };
        // A flat frame: nothing for Lucas–Kanade to hold on to, except the beacon moved away.
        let flat = |red: (u32, u32)| -> Vec<u8> { (0..w * h).flat_map(|i| if (i % w, i / w) == red { [255, 0, 0] } else { [90, 90, 90] }).collect() };
        let mut t = Redetecting::new(LucasKanade::new(LkParams::default()), Box::new(Beacon));
        t.init(&obs(textured((20, 20)), w, h), &[[20.5, 20.5]], &[0]).unwrap();
        let s1 = t.track(&obs(flat((26, 23)), w, h)).unwrap();
        assert!(!s1.visible[0], "lost on a flat frame");
        let s2 = t.track(&obs(flat((26, 23)), w, h)).unwrap();
        assert!(s2.visible[0] && s2.points[0] == [26.5, 23.5], "{s2:?}");
        // Out of the search window it stays lost.
        let mut t = Redetecting::new(LucasKanade::new(LkParams::default()), Box::new(Beacon));
        t.init(&obs(textured((5, 5)), w, h), &[[5.5, 5.5]], &[0]).unwrap();
        t.track(&obs(flat((40, 40)), w, h)).unwrap();
        assert!(!t.track(&obs(flat((40, 40)), w, h)).unwrap().visible[0]);
    }
}
