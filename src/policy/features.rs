//! From the keypoint pipeline's output to the policy's input: one `KeypointFrame` per step
//! (pixels normalised to [-1, 1], so a checkpoint is independent of the image size), token
//! features over a short history, and the standardisation statistics stored with the policy.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::keypoints::Keypoints;
use crate::math::Iso;
use crate::policy::PolicyConfig;
use crate::policy::model::{CLOCK_CLIP, PROPRIO_DIM};
use crate::types::Observation;

/// One step's keypoints as the policy sees them, plus the commanded gripper state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeypointFrame {
    /// `(u, v)` mapped from pixels to [-1, 1].
    pub points: Vec<[f32; 2]>,
    pub confidence: Vec<f32>,
    pub visible: Vec<bool>,
    pub gripper: f32,
    /// The TCP pose (base frame) as `PolicyConfig::proprio` reads it: position, then the
    /// rotation's first two columns. Absent in frames recorded before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tcp: Option<[f32; PROPRIO_DIM]>,
    /// Each keypoint's metric depth along the optical axis (m), where the frame had a depth
    /// image (`PolicyConfig::depth` reads it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<Vec<f32>>,
    /// Each keypoint in the base frame (m): object points back-projected at `depth` through the
    /// frame's camera, end-effector points from forward kinematics (`PolicyConfig::xyz` reads
    /// it). Present where `depth` is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xyz: Option<Vec<[f32; 3]>>,
}

impl KeypointFrame {
    pub fn new(kp: &Keypoints, width: u32, height: u32, gripper: f64, tcp: &Iso) -> Self {
        let (t, r) = (tcp.translation.vector, tcp.rotation.to_rotation_matrix());
        let r = r.matrix();
        KeypointFrame {
            points: kp.points.iter().map(|p| [2.0 * p[0] / width as f32 - 1.0, 2.0 * p[1] / height as f32 - 1.0]).collect(),
            confidence: kp.confidence.clone(),
            visible: kp.visible.clone(),
            gripper: gripper as f32,
            tcp: Some([t.x, t.y, t.z, r[(0, 0)], r[(1, 0)], r[(2, 0)], r[(0, 1)], r[(1, 1)], r[(2, 1)]].map(|v| v as f32)),
            depth: None,
            xyz: None,
        }
    }

    /// The frame of `kp` in `obs`, with the keypoints' depth when the frame has a depth image.
    pub fn observed(kp: &Keypoints, obs: &Observation) -> Self {
        let mut f = Self::new(kp, obs.frame.width, obs.frame.height, obs.gripper, &obs.tcp);
        if !obs.frame.depth.is_empty() {
            let d = keypoint_depth(kp, obs);
            f.xyz = Some(keypoint_xyz(kp, obs, &d));
            f.depth = Some(d);
        }
        f
    }
}

/// The gripper's turn about the base z axis from `start`'s TCP to `now`'s (radians, in
/// (-π, π]): the twist about z of `R_now · R_startᵀ`, `2 atan2(M₁₀ − M₀₁, 1 + tr M)`, which a
/// tilt about any horizontal axis leaves alone (pour's). An error for frames recorded without
/// the TCP pose.
pub fn heading(start: &KeypointFrame, now: &KeypointFrame) -> Result<f32> {
    let rot = |f: &KeypointFrame| {
        let t = f.tcp.ok_or_else(|| Error::Runtime("a heading-frame policy needs the TCP pose in every keypoint frame; these frames were recorded without it".into()))?;
        let (x, y) = (nalgebra::Vector3::new(t[3], t[4], t[5]).cast::<f64>(), nalgebra::Vector3::new(t[6], t[7], t[8]).cast::<f64>());
        Ok::<_, Error>(nalgebra::Matrix3::from_columns(&[x, y, x.cross(&y)]))
    };
    let m = rot(now)? * rot(start)?.transpose();
    Ok((2.0 * (m[(1, 0)] - m[(0, 1)]).atan2(1.0 + m.trace())) as f32)
}

/// `a`'s translation and rotation vector turned by `angle` about the base z axis: from the
/// heading frame to the base frame with the heading, back with its negative.
pub fn turn(a: &[f32; 6], angle: f32) -> [f32; 6] {
    let (s, c) = (angle as f64).sin_cos();
    let r = |x: f32, y: f32| ((c * x as f64 - s * y as f64) as f32, (s * x as f64 + c * y as f64) as f32);
    let ((x, y), (rx, ry)) = (r(a[0], a[1]), r(a[3], a[4]));
    [x, y, a[2], rx, ry, a[5]]
}

/// Each keypoint of `kp` in the base frame, given its `depth`: an object point back-projected
/// through `obs.camera`, an end-effector point at its forward-kinematics position (the same
/// sources `keypoint_depth` reads, so the two agree on every point).
fn keypoint_xyz(kp: &Keypoints, obs: &Observation, depth: &[f32]) -> Vec<[f32; 3]> {
    let n = kp.n_object.min(kp.points.len());
    kp.points
        .iter()
        .zip(depth)
        .enumerate()
        .map(|(i, (p, d))| {
            let q = match i.checked_sub(n).and_then(|e| obs.ee_points.get(e)) {
                Some(q) => *q,
                None => obs.camera.unproject(p[0] as f64, p[1] as f64, *d as f64),
            };
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect()
}

/// Depth (m) of each keypoint in `obs`: an object point's from the depth image (the nearest
/// pixel with a surface within two pixels; a point off every surface gets the mean of those
/// found), an end-effector point's from its forward-kinematics position.
fn keypoint_depth(kp: &Keypoints, obs: &Observation) -> Vec<f32> {
    let (w, h) = (obs.frame.width as i64, obs.frame.height as i64);
    let at = |p: [f32; 2]| -> Option<f32> {
        let (cu, cv) = (p[0].floor() as i64, p[1].floor() as i64);
        let mut best: Option<(i64, f32)> = None;
        for dv in -2..=2i64 {
            for du in -2..=2i64 {
                let (u, v) = (cu + du, cv + dv);
                if u < 0 || v < 0 || u >= w || v >= h {
                    continue;
                }
                let d = obs.frame.depth[(v * w + u) as usize];
                let r = du * du + dv * dv;
                if d > 0.0 && best.is_none_or(|(b, _)| r < b) {
                    best = Some((r, d));
                }
            }
        }
        best.map(|(_, d)| d)
    };
    let n = kp.n_object.min(kp.points.len());
    let found: Vec<Option<f32>> = kp.points[..n].iter().map(|p| at(*p)).collect();
    let valid: Vec<f32> = found.iter().flatten().copied().collect();
    let ee: Vec<f32> = obs.ee_points.iter().map(|p| obs.camera.project(p).map(|q| q.depth as f32).unwrap_or(0.0)).collect();
    let fallback = if valid.is_empty() { ee.iter().sum::<f32>() / ee.len().max(1) as f32 } else { valid.iter().sum::<f32>() / valid.len() as f32 };
    let mut out: Vec<f32> = found.into_iter().map(|d| d.unwrap_or(fallback)).collect();
    out.extend(ee.iter().copied().take(kp.points.len() - n));
    out.resize(kp.points.len(), fallback);
    out
}

/// The head's global input for `frame`, the episode's control step `step` (0 at its first
/// decision): the commanded gripper state, then with `config.proprio` the TCP pose, then with
/// `config.clock` the step (un-normalised; `Normalizer::global` standardises all but the
/// gripper).
pub fn global_features(config: &PolicyConfig, frame: &KeypointFrame, step: usize) -> Result<Vec<f32>> {
    let mut g = vec![frame.gripper];
    if !config.proprio.is_off() {
        let tcp = frame.tcp.ok_or_else(|| Error::Runtime("the policy reads the TCP pose (proprio) and this keypoint frame has none: re-record the demonstrations".into()))?;
        g.extend(&tcp[PROPRIO_DIM - config.proprio.dim()..]);
    }
    if config.clock {
        g.push(step as f32);
    }
    Ok(g)
}

/// The head's global input for `frame` at `step` as the network reads it: `global_features`
/// standardised, the clock clipped at `CLOCK_CLIP`, and the proprioceptive part zeroed (the
/// training mean) while the gripper is commanded open when `config.proprio_held`, or while it
/// is commanded closed when `config.proprio_open`.
pub fn standard_global(config: &PolicyConfig, norm: &Normalizer, frame: &KeypointFrame, step: usize) -> Result<Vec<f32>> {
    let mut g = global_features(config, frame, step)?;
    norm.global(&mut g);
    if config.clock {
        if let Some(c) = g.last_mut() {
            *c = c.min(CLOCK_CLIP);
        }
    }
    if (config.proprio_held && frame.gripper < 0.5) || (config.proprio_open && frame.gripper >= 0.5) {
        g[1..1 + config.proprio.dim()].fill(0.0);
    }
    Ok(g)
}

/// Token features `[N · F]` for the newest frame of `hist` (oldest first; a history shorter
/// than `config.history` repeats its oldest frame, as at an episode's start): the point, its
/// displacement over each earlier history step, optionally its displacement since `start`
/// (the episode's first frame), the point relative to the end-effector centroid and the
/// confidence/visibility, then with `config.depth` the depth features. The point is the image
/// position, or with `config.xyz` the base-frame one (every displacement then in metres).
pub fn token_features(config: &PolicyConfig, start: &KeypointFrame, hist: &[&KeypointFrame]) -> Result<Vec<f32>> {
    let n = config.tokens();
    let cur = *hist.last().ok_or_else(|| Error::Runtime("policy input needs at least one keypoint frame".into()))?;
    for f in hist.iter().copied().chain([start]) {
        if f.points.len() != n || f.confidence.len() != n || f.visible.len() != n {
            return Err(Error::Runtime(format!("the policy was built for K = {} + {} keypoints, the pipeline gave {}", config.k_object, config.n_ee, f.points.len())));
        }
    }
    let depth = match (config.depth, &cur.depth) {
        (false, _) => None,
        (true, Some(d)) if d.len() == n => Some(d.as_slice()),
        (true, _) => return Err(Error::Runtime("the policy reads its keypoints' depth (`depth`) and this keypoint frame has none: the camera gave no depth image".into())),
    };
    let back = |h: usize| hist[hist.len().saturating_sub(1 + h)];
    // The points the token's geometry is made of: image coordinates, or base-frame metres.
    let pts = |f: &KeypointFrame| -> Result<Vec<f32>> {
        if !config.xyz {
            return Ok(f.points.iter().flatten().copied().collect());
        }
        match &f.xyz {
            Some(x) if x.len() == n => Ok(x.iter().flatten().copied().collect()),
            _ => Err(Error::Runtime("the policy reads its keypoints in the base frame (`xyz`) and this keypoint frame has none: the camera gave no depth image, or the demonstrations were recorded before the option existed (re-record them)".into())),
        }
    };
    let p = config.point_dim();
    let now = pts(cur)?;
    let past: Vec<Vec<f32>> = (1..config.history.max(1)).map(|h| pts(back(h))).collect::<Result<_>>()?;
    let first = if config.since_start { Some(pts(start)?) } else { None };
    let ee = &now[config.k_object * p..];
    let n_ee = ee.len() / p;
    let c: Vec<f32> = (0..p).map(|k| if n_ee == 0 { 0.0 } else { ee.iter().skip(k).step_by(p).sum::<f32>() / n_ee as f32 }).collect();
    let mut out = Vec::with_capacity(n * config.token_dim());
    for i in 0..n {
        let x = &now[i * p..(i + 1) * p];
        out.extend(x);
        for q in &past {
            out.extend(x.iter().zip(&q[i * p..(i + 1) * p]).map(|(a, b)| a - b));
        }
        if let Some(q) = &first {
            out.extend(x.iter().zip(&q[i * p..(i + 1) * p]).map(|(a, b)| a - b));
        }
        if config.relative {
            out.extend(x.iter().zip(&c).map(|(a, b)| a - b));
        }
        if config.confidence {
            out.extend([cur.confidence[i], cur.visible[i] as u8 as f32]);
        }
        if let Some(d) = depth {
            let ee = &d[config.k_object..];
            let c = if ee.is_empty() { 0.0 } else { ee.iter().sum::<f32>() / ee.len() as f32 };
            out.extend([d[i], d[i] - c]);
        }
    }
    Ok(out)
}

/// Per-feature mean and std of the inputs (over all tokens) and of the 6 action deltas.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub feature_mean: Vec<f32>,
    pub feature_std: Vec<f32>,
    pub action_mean: [f32; 6],
    pub action_std: [f32; 6],
    /// Mean and std of the global features after the gripper command: the proprioception
    /// (`PolicyConfig::proprio`), then the clock (`PolicyConfig::clock`); empty without them
    /// (the gripper command, already in [0, 1], is read as it is).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub proprio_mean: Vec<f32>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub proprio_std: Vec<f32>,
}

fn mean_std(rows: impl Iterator<Item = Vec<f32>>, dim: usize, floor: f32) -> (Vec<f32>, Vec<f32>) {
    let (mut s, mut s2, mut n) = (vec![0.0f64; dim], vec![0.0f64; dim], 0usize);
    for r in rows {
        for (k, v) in r.iter().enumerate() {
            s[k] += *v as f64;
            s2[k] += (*v as f64).powi(2);
        }
        n += 1;
    }
    let n = n.max(1) as f64;
    let mean: Vec<f32> = s.iter().map(|v| (v / n) as f32).collect();
    let std = s2.iter().zip(&s).map(|(q, m)| (((q / n) - (m / n).powi(2)).max(0.0).sqrt() as f32).max(floor)).collect();
    (mean, std)
}

impl Normalizer {
    /// From token feature rows `[N · F]`, global rows and actions; stds are floored so a
    /// constant feature (a confidence that is always 1) does not blow up.
    pub fn fit(config: &PolicyConfig, features: &[Vec<f32>], globals: &[Vec<f32>], actions: &[[f32; 7]]) -> Self {
        let f = config.token_dim();
        let (feature_mean, feature_std) = mean_std(features.iter().flat_map(|r| r.chunks(f).map(|c| c.to_vec())), f, 1e-3);
        let (am, asd) = mean_std(actions.iter().map(|a| a[..6].to_vec()), 6, 1e-4);
        let rest = config.global_dim() - 1;
        let (proprio_mean, proprio_std) = if rest > 0 { mean_std(globals.iter().map(|g| g[1..].to_vec()), rest, 1e-3) } else { (Vec::new(), Vec::new()) };
        Normalizer { feature_mean, feature_std, action_mean: std::array::from_fn(|k| am[k]), action_std: std::array::from_fn(|k| asd[k]), proprio_mean, proprio_std }
    }

    /// Standardises a global row's part after the gripper in place (nothing without one).
    pub fn global(&self, row: &mut [f32]) {
        for ((v, m), s) in row.iter_mut().skip(1).zip(&self.proprio_mean).zip(&self.proprio_std) {
            *v = (*v - m) / s;
        }
    }

    pub fn features(&self, row: &mut [f32]) {
        let f = self.feature_mean.len();
        for (k, v) in row.iter_mut().enumerate() {
            *v = (*v - self.feature_mean[k % f]) / self.feature_std[k % f];
        }
    }

    pub fn action(&self, a: &[f32]) -> [f32; 6] {
        std::array::from_fn(|k| (a[k] - self.action_mean[k]) / self.action_std[k])
    }

    pub fn denorm_action(&self, a: &[f32]) -> [f32; 6] {
        std::array::from_fn(|k| a[k] * self.action_std[k] + self.action_mean[k])
    }
}

#[cfg(test)]
mod tests {
    use super::{KeypointFrame, token_features};
    use crate::policy::PolicyConfig;

    fn frame(points: Vec<[f32; 2]>) -> KeypointFrame {
        let n = points.len();
        KeypointFrame { points, confidence: vec![0.5; n], visible: vec![true; n], gripper: 0.0, tcp: None, depth: None, xyz: None }
    }

    #[test]
    fn proprioception_is_the_tcp_position_and_two_rotation_columns_after_the_gripper() {
        use crate::keypoints::Keypoints;
        use crate::policy::features::{Normalizer, global_features};
        use crate::policy::model::Proprio;
        use nalgebra::{Translation3, UnitQuaternion, Vector3};
        let kp = Keypoints { points: vec![[112.0, 56.0]], confidence: vec![1.0], visible: vec![true], n_object: 1 };
        // A quarter turn about z: x goes to y, y to -x.
        let tcp = crate::math::Iso::from_parts(Translation3::new(0.1, -0.2, 0.3), UnitQuaternion::from_scaled_axis(Vector3::z() * std::f64::consts::FRAC_PI_2));
        let f = KeypointFrame::new(&kp, 224, 224, 1.0, &tcp);
        assert_eq!(f.points, vec![[0.0, -0.5]]);
        let c = PolicyConfig { proprio: Proprio::Pose, ..PolicyConfig::default() };
        let g = global_features(&c, &f, 0).unwrap();
        let want = [1.0, 0.1, -0.2, 0.3, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0];
        assert!(g.len() == c.global_dim() && g.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6), "{g:?}");
        assert_eq!(global_features(&PolicyConfig::default(), &f, 0).unwrap(), vec![1.0]);
        let rot = PolicyConfig { proprio: Proprio::Rotation, ..PolicyConfig::default() };
        assert!(global_features(&rot, &f, 0).unwrap().iter().zip([1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0]).all(|(a, b)| (a - b).abs() < 1e-6));
        // A frame recorded without the pose is refused, not read as zeros.
        assert!(global_features(&c, &KeypointFrame { tcp: None, ..f.clone() }, 0).is_err());
        // Standardised with the training rows' statistics, the gripper command left as it is.
        let rows = [g.clone(), g.iter().enumerate().map(|(i, v)| if i == 0 { 0.0 } else { v + 2.0 }).collect()];
        let n = Normalizer::fit(&c, &[vec![0.0; c.token_dim()]], &rows, &[[0.0; 7]]);
        let mut h = rows[1].clone();
        n.global(&mut h);
        assert!(h[0] == 0.0 && h[1..].iter().all(|v| (v - 1.0).abs() < 1e-4), "{h:?}");
        assert!(Normalizer::fit(&PolicyConfig::default(), &[vec![0.0; PolicyConfig::default().token_dim()]], &rows, &[[0.0; 7]]).proprio_mean.is_empty());
    }

    #[test]
    fn held_proprioception_is_the_training_mean_while_the_gripper_is_open() {
        use crate::policy::features::{Normalizer, standard_global};
        use crate::policy::model::Proprio;
        let c = PolicyConfig { proprio: Proprio::Rotation, proprio_held: true, ..PolicyConfig::default() };
        let tcp = |g: f32, v: f32| KeypointFrame { gripper: g, tcp: Some([v; 9]), ..frame(vec![[0.0, 0.0]]) };
        // Training rows at 1 and 3: mean 2, std 1.
        let rows = [vec![0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0], vec![1.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0]];
        let n = Normalizer::fit(&c, &[vec![0.0; c.token_dim()]], &rows, &[[0.0; 7]]);
        assert_eq!(standard_global(&c, &n, &tcp(1.0, 3.0), 0).unwrap(), vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(standard_global(&c, &n, &tcp(0.2, 3.0), 0).unwrap(), vec![0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        // Without the option the open gripper's pose is read.
        let every = PolicyConfig { proprio_held: false, ..c.clone() };
        assert_eq!(standard_global(&every, &n, &tcp(0.2, 3.0), 0).unwrap(), vec![0.2, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        // Its mirror reads the pose while the gripper is open and holds it back once closed.
        let open = PolicyConfig { proprio_held: false, proprio_open: true, ..c.clone() };
        assert_eq!(standard_global(&open, &n, &tcp(0.2, 3.0), 0).unwrap(), vec![0.2, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(standard_global(&open, &n, &tcp(1.0, 3.0), 0).unwrap(), vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn the_clock_is_the_standardised_step_clipped_and_never_held_back() {
        use crate::policy::features::{Normalizer, global_features, standard_global};
        use crate::policy::model::{CLOCK_CLIP, Proprio};
        let c = PolicyConfig { clock: true, ..PolicyConfig::default() };
        let f = frame(vec![[0.0, 0.0]]);
        assert_eq!((c.global_dim(), global_features(&c, &f, 7).unwrap()), (2, vec![0.0, 7.0]));
        // Training steps 10 and 30: mean 20, std 10.
        let rows = [vec![0.0, 10.0], vec![1.0, 30.0]];
        let n = Normalizer::fit(&c, &[vec![0.0; c.token_dim()]], &rows, &[[0.0; 7]]);
        assert_eq!((n.proprio_mean.clone(), n.proprio_std.clone()), (vec![20.0], vec![10.0]));
        assert_eq!(standard_global(&c, &n, &f, 35).unwrap(), vec![0.0, 1.5]);
        // Step 90 is 7 std past the mean: read as the ceiling.
        assert_eq!(standard_global(&c, &n, &f, 90).unwrap(), vec![0.0, CLOCK_CLIP]);
        // After the proprioception, and not zeroed with it while the gripper is open.
        let held = PolicyConfig { proprio: Proprio::Rotation, proprio_held: true, ..c.clone() };
        let fh = KeypointFrame { gripper: 0.0, tcp: Some([1.0; 9]), ..f.clone() };
        let rows = [global_features(&held, &fh, 10).unwrap(), global_features(&held, &KeypointFrame { tcp: Some([3.0; 9]), ..fh.clone() }, 30).unwrap()];
        let n = Normalizer::fit(&held, &[vec![0.0; held.token_dim()]], &rows, &[[0.0; 7]]);
        let g = standard_global(&held, &n, &fh, 30).unwrap();
        assert_eq!((g.len(), g[1..7].iter().all(|v| *v == 0.0), g[7]), (8, true, 1.0), "{g:?}");
    }

    /// An 8 x 8 depth image with surfaces at pixel (2, 3) (0.7 m) and (6, 6) (0.9 m), seen by
    /// a camera at `pose`, the hand's point 0.5 m along its optical axis; four object
    /// keypoints: on the near surface, one pixel off it (the nearest surface within two
    /// pixels), on the far one, off every surface (the mean of those found); then the hand's.
    fn depth_scene(pose: crate::math::Iso) -> (crate::keypoints::Keypoints, crate::types::Observation) {
        use crate::keypoints::Keypoints;
        use crate::types::{Camera, Frame, Intrinsics, Observation};
        use nalgebra::Point3;
        let mut depth = vec![0.0f32; 64];
        depth[3 * 8 + 2] = 0.7;
        depth[6 * 8 + 6] = 0.9;
        let frame = Frame { width: 8, height: 8, rgb: vec![0; 192], depth, ..Frame::empty() };
        let camera = Camera { intrinsics: Intrinsics { width: 8, height: 8, fx: 8.0, fy: 8.0, cx: 4.0, cy: 4.0 }, pose, near: 0.05, far: 5.0 };
        let hand = pose * Point3::new(0.0, 0.0, 0.5);
        let obs = Observation { frame, camera, q: vec![], tcp: crate::math::Iso::identity(), gripper: 0.0, gripper_position: 0.0, ee_points: vec![hand], t: 0.0, truth: None };
        let pts = vec![[2.5, 3.5], [3.9, 3.2], [6.5, 6.5], [0.2, 7.5], [4.0, 4.0]];
        (Keypoints { points: pts, confidence: vec![1.0; 5], visible: vec![true; 5], n_object: 4 }, obs)
    }

    #[test]
    fn depth_tokens_read_the_depth_image_at_each_keypoint_and_forward_kinematics_for_the_hand() {
        use crate::types::{Frame, Observation};
        // The camera at the base origin: its optical axis is the base z.
        let (kp, obs) = depth_scene(crate::math::Iso::identity());
        let f = KeypointFrame::observed(&kp, &obs);
        let d = f.depth.clone().unwrap();
        let want = [0.7, 0.7, 0.9, (0.7 + 0.7 + 0.9) / 3.0, 0.5];
        assert!(d.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6), "{d:?}");
        // The token's last two features: the depth, and the depth from the hand's.
        let c = PolicyConfig { k_object: 4, n_ee: 1, history: 1, depth: true, ..PolicyConfig::default() };
        let row = token_features(&c, &f, &[&f]).unwrap();
        assert_eq!(row.len(), 5 * c.token_dim());
        let tail = |i: usize| &row[(i + 1) * c.token_dim() - 2..(i + 1) * c.token_dim()];
        assert!((tail(2)[0] - 0.9).abs() < 1e-6 && (tail(2)[1] - 0.4).abs() < 1e-6, "{:?}", tail(2));
        assert!(tail(4).iter().zip([0.5, 0.0]).all(|(a, b)| (a - b).abs() < 1e-6));
        // A colour-only frame has no depth, and a depth policy refuses it.
        let rgb = Observation { frame: Frame { depth: Vec::new(), ..obs.frame.clone() }, ..obs.clone() };
        let g = KeypointFrame::observed(&kp, &rgb);
        assert!(g.depth.is_none());
        let e = token_features(&c, &g, &[&g]).unwrap_err().to_string();
        assert!(e.contains("depth"), "{e}");
        // The 2D policy reads the same frame as before.
        let flat = PolicyConfig { depth: false, ..c.clone() };
        assert_eq!(token_features(&flat, &f, &[&f]).unwrap(), token_features(&flat, &g, &[&g]).unwrap());
    }

    #[test]
    fn a_token_carries_its_displacement_since_the_first_frame_when_asked() {
        let c = PolicyConfig { k_object: 1, n_ee: 1, history: 2, since_start: true, depth: false, ..PolicyConfig::default() };
        assert_eq!(c.token_dim(), PolicyConfig { since_start: false, ..c.clone() }.token_dim() + 2);
        let (start, prev, cur) = (frame(vec![[0.1, 0.2], [0.0, 0.0]]), frame(vec![[0.3, 0.2], [0.5, 0.5]]), frame(vec![[0.4, -0.1], [0.5, 0.7]]));
        let row = token_features(&c, &start, &[&prev, &cur]).unwrap();
        assert_eq!(row.len(), 2 * c.token_dim());
        let t0: Vec<f32> = row[..c.token_dim()].to_vec();
        let near = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        // [point, since the previous step, since the start, from the end-effector, confidence, visible]
        assert!(near(&t0, &[0.4, -0.1, 0.1, -0.3, 0.3, -0.3, -0.1, -0.8, 0.5, 1.0]), "{t0:?}");
        let t1 = &row[c.token_dim()..];
        assert!(near(&t1[4..6], &[0.5, 0.7]), "{t1:?}");
        // Without the option the same frames give the paper's token, the start unread.
        let plain = PolicyConfig { since_start: false, ..c.clone() };
        let p = token_features(&plain, &frame(vec![[9.0, 9.0], [9.0, 9.0]]), &[&prev, &cur]).unwrap();
        assert!(near(&p[..plain.token_dim()], &[0.4, -0.1, 0.1, -0.3, -0.1, -0.8, 0.5, 1.0]), "{p:?}");
        // A start frame of another K is refused, not misread.
        assert!(token_features(&c, &frame(vec![[0.0, 0.0]]), &[&prev, &cur]).is_err());
    }
    #[test]
    fn base_frame_tokens_back_project_each_keypoint_through_the_camera() {
        use nalgebra::{Translation3, UnitQuaternion, Vector3};
        // The camera 1 m above the base origin looking straight down (its z is the base -z, its
        // x the base x, its y the base -y), so pixel (u, v) at depth d is the base point
        // ((u - 4) / 8 · d, -(v - 4) / 8 · d, 1 - d).
        let pose = crate::math::Iso::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
        let (kp, obs) = depth_scene(pose);
        let f = KeypointFrame::observed(&kp, &obs);
        let x = f.xyz.clone().unwrap();
        let d_off = (0.7 + 0.7 + 0.9) / 3.0;
        let want = [
            [-1.5 / 8.0 * 0.7, 0.5 / 8.0 * 0.7, 0.3],
            [-0.1 / 8.0 * 0.7, 0.8 / 8.0 * 0.7, 0.3],
            [2.5 / 8.0 * 0.9, -2.5 / 8.0 * 0.9, 0.1],
            [-3.8 / 8.0 * d_off, -3.5 / 8.0 * d_off, 1.0 - d_off],
            // The hand's point from forward kinematics: 0.5 m below the camera.
            [0.0, 0.0, 0.5],
        ];
        for (got, w) in x.iter().zip(want) {
            assert!(got.iter().zip(w).all(|(a, b)| (a - b).abs() < 1e-5), "{got:?} vs {w:?}");
        }
        // The token: the point, its displacement over the history, from the hand, the
        // confidence; every geometric feature in metres.
        let c = PolicyConfig { k_object: 4, n_ee: 1, history: 2, depth: false, xyz: true, ..PolicyConfig::default() };
        assert_eq!(c.token_dim(), 3 + 3 + 3 + 2);
        let mut prev = f.clone();
        prev.xyz.as_mut().unwrap()[2][0] -= 0.02;
        let row = token_features(&c, &f, &[&prev, &f]).unwrap();
        let t2 = &row[2 * c.token_dim()..3 * c.token_dim()];
        let near = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
        assert!(near(t2, &[want[2][0] as f32, want[2][1] as f32, 0.1, 0.02, 0.0, 0.0, want[2][0] as f32, want[2][1] as f32, 0.1 - 0.5, 1.0, 1.0]), "{t2:?}");
        // A frame without a depth image (or recorded before the option) is refused by name.
        let flat = KeypointFrame { xyz: None, ..f.clone() };
        let e = token_features(&c, &flat, &[&flat]).unwrap_err().to_string();
        assert!(e.contains("xyz"), "{e}");
        // With `depth` too, the depth features follow as on image tokens.
        let both = PolicyConfig { depth: true, ..c.clone() };
        let r = token_features(&both, &f, &[&f]).unwrap();
        assert_eq!((both.token_dim(), r[both.token_dim() - 2]), (c.token_dim() + 2, 0.7));
    }

    #[test]
    fn the_heading_is_the_grippers_turn_about_z_whatever_its_tilt() -> crate::error::Result<()> {
        use nalgebra::{UnitQuaternion, Vector3};
        use super::{heading, turn};
        let at = |r: UnitQuaternion<f64>| {
            let mut f = frame(vec![[0.0, 0.0]]);
            let none = crate::keypoints::Keypoints { points: vec![], confidence: vec![], visible: vec![], n_object: 0 };
            f.tcp = KeypointFrame::new(&none, 2, 2, 0.0, &crate::math::Iso::from_parts(Default::default(), r)).tcp;
            f
        };
        // Tool down (the home pose's kind), then turned, then tilted about a horizontal axis.
        let home = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let yaw = |a: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a);
        let tilt = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(0.3, 1.0, 0.0)), 1.1);
        let start = at(home);
        assert!(heading(&start, &start)?.abs() < 1e-6);
        assert!((heading(&start, &at(yaw(0.4) * home))? - 0.4).abs() < 1e-5);
        assert!((heading(&start, &at(tilt * yaw(-1.2) * home))? + 1.2).abs() < 1e-5);
        // From a start already turned, only the turn since counts.
        assert!((heading(&at(yaw(0.5) * home), &at(yaw(0.2) * home))? + 0.3).abs() < 1e-5);
        assert!(heading(&frame(vec![[0.0, 0.0]]), &start).unwrap_err().to_string().contains("TCP pose"));
        // A quarter turn takes +x to +y for the translation and the rotation vector, z stays.
        let q = turn(&[1.0, 0.0, 0.2, 0.0, -1.0, 0.3], std::f32::consts::FRAC_PI_2);
        for (got, want) in q.iter().zip([0.0, 1.0, 0.2, 1.0, 0.0, 0.3]) {
            assert!((got - want).abs() < 1e-6, "{q:?}");
        }
        let a = [0.01, -0.02, 0.003, 0.1, 0.2, -0.3];
        let back = turn(&turn(&a, 0.7), -0.7);
        assert!(a.iter().zip(back).all(|(x, y)| (x - y).abs() < 1e-6));
        Ok(())
    }
}
