//! Stage 4: following the keypoints over the episode. `LucasKanade` is the embedded tracker:
//! pyramidal Lucas–Kanade on grey images with a forward–backward check, and a rigid-group
//! prior that carries a lost point with its group's median motion (the gripper occludes
//! points as it closes on them); groups the gripper holds move with the gripper (`hand.rs`).

use crate::error::{Error, Result};
use crate::keypoints::hand::Hand;

/// A grey image in [0, 1], row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Gray {
    /// Rec. 601 luma of packed RGB8.
    pub fn from_rgb(width: u32, height: u32, rgb: &[u8]) -> Result<Self> {
        if rgb.len() != 3 * (width * height) as usize {
            return Err(Error::Runtime(format!("an RGB image of {width}x{height} needs {} bytes, got {}", 3 * width * height, rgb.len())));
        }
        let data = rgb.chunks(3).map(|p| (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32) / 255.0).collect();
        Ok(Gray { width: width as usize, height: height as usize, data })
    }

    fn px(&self, x: isize, y: isize) -> f32 {
        let x = x.clamp(0, self.width as isize - 1) as usize;
        let y = y.clamp(0, self.height as isize - 1) as usize;
        self.data[y * self.width + x]
    }

    /// Bilinear sample at continuous coordinates where pixel (i, j) has its centre at (i, j).
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let (x0, y0) = (x.floor(), y.floor());
        let (ax, ay) = (x - x0, y - y0);
        let (xi, yi) = (x0 as isize, y0 as isize);
        let top = self.px(xi, yi) * (1.0 - ax) + self.px(xi + 1, yi) * ax;
        let bot = self.px(xi, yi + 1) * (1.0 - ax) + self.px(xi + 1, yi + 1) * ax;
        top * (1.0 - ay) + bot * ay
    }

    /// Bilinear samples of the (2r+1)² window centred at (x, y), row-major, into `out`. The
    /// sub-pixel weights are shared by the whole window, so they are computed once.
    fn window(&self, x: f32, y: f32, r: isize, out: &mut Vec<f32>) {
        out.clear();
        let (x0, y0) = (x.floor(), y.floor());
        let (ax, ay) = (x - x0, y - y0);
        let (w00, w10, w01, w11) = ((1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay);
        let (xi, yi) = (x0 as isize, y0 as isize);
        let inside = xi - r >= 0 && yi - r >= 0 && xi + r + 1 < self.width as isize && yi + r + 1 < self.height as isize;
        for dy in -r..=r {
            for dx in -r..=r {
                let (px, py) = (xi + dx, yi + dy);
                let v = if inside {
                    let i = py as usize * self.width + px as usize;
                    w00 * self.data[i] + w10 * self.data[i + 1] + w01 * self.data[i + self.width] + w11 * self.data[i + self.width + 1]
                } else {
                    w00 * self.px(px, py) + w10 * self.px(px + 1, py) + w01 * self.px(px, py + 1) + w11 * self.px(px + 1, py + 1)
                };
                out.push(v);
            }
        }
    }

    /// Central-difference gradients (x, y).
    fn gradients(&self) -> (Gray, Gray) {
        let (w, h) = (self.width, self.height);
        let mut gx = vec![0.0; w * h];
        let mut gy = vec![0.0; w * h];
        let d = &self.data;
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                // Clamped at the borders, direct inside (the common case, kept branch-light).
                let (l, r) = (if x > 0 { i - 1 } else { i }, if x + 1 < w { i + 1 } else { i });
                let (u, b) = (if y > 0 { i - w } else { i }, if y + 1 < h { i + w } else { i });
                gx[i] = 0.5 * (d[r] - d[l]);
                gy[i] = 0.5 * (d[b] - d[u]);
            }
        }
        (Gray { width: w, height: h, data: gx }, Gray { width: w, height: h, data: gy })
    }

    /// Half resolution after a [1 2 1]/4 blur in each direction.
    fn down(&self) -> Gray {
        let (w, h) = (self.width.div_ceil(2), self.height.div_ceil(2));
        // Separable: blur the rows at the kept columns, then the columns at the kept rows.
        let (sw, sh) = (self.width as isize, self.height as isize);
        let mut rows = vec![0.0f32; w * self.height];
        for y in 0..sh {
            let line = &self.data[y as usize * self.width..(y as usize + 1) * self.width];
            for x in 0..w {
                let c = 2 * x as isize;
                let at = |i: isize| line[i.clamp(0, sw - 1) as usize];
                rows[y as usize * w + x] = 0.25 * at(c - 1) + 0.5 * at(c) + 0.25 * at(c + 1);
            }
        }
        let mut data = vec![0.0f32; w * h];
        for y in 0..h {
            let c = 2 * y as isize;
            let row = |i: isize| i.clamp(0, sh - 1) as usize * w;
            let (a, b, e) = (row(c - 1), row(c), row(c + 1));
            for x in 0..w {
                data[y * w + x] = 0.25 * rows[a + x] + 0.5 * rows[b + x] + 0.25 * rows[e + x];
            }
        }
        Gray { width: w, height: h, data }
    }
}

/// Per-point result of one tracking step, in pixel coordinates (pixel centres at +0.5).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackState {
    pub points: Vec<[f32; 2]>,
    pub visible: Vec<bool>,
    /// In [0, 1]: 1 for a confident track, falling with the forward–backward error; 0 lost.
    pub confidence: Vec<f32>,
}

/// The tracking interface every backend implements.
pub trait PointTracker: Send {
    /// Starts tracking `points` on `frame`; `groups[i]` names the rigid group of point i.
    fn init(&mut self, frame: &crate::types::Observation, points: &[[f32; 2]], groups: &[usize]) -> Result<()>;
    /// `init` given the dense features the first frame already computed round the masks, and
    /// the name of the backend that computed them, for a tracker that keeps each point's
    /// descriptor.
    fn init_with_features(&mut self, frame: &crate::types::Observation, points: &[[f32; 2]], groups: &[usize], _features: &crate::keypoints::FeatureMap, _backend: &str) -> Result<()> {
        self.init(frame, points, groups)
    }
    /// Follows the points into `frame`.
    fn track(&mut self, frame: &crate::types::Observation) -> Result<TrackState>;
    fn name(&self) -> &'static str;
}

#[derive(Debug, Clone, Copy)]
pub struct LkParams {
    pub levels: usize,
    /// Window half-size (pixels at each level).
    pub radius: isize,
    pub iterations: usize,
    /// A point whose backward track misses its start by more than this (px) is lost.
    pub fb_threshold: f32,
    /// A group comes into the hand when, while the gripper holds something, one of its points
    /// is within this distance (px) of a gripper keypoint; 0 turns the in-hand prior off.
    pub hand_radius: f32,
    /// In hand, a track farther than this (px) from where the hand puts the point followed the
    /// background, and the hand's placement is kept.
    pub hand_tolerance: f32,
    /// With a depth image: a point not in hand whose track lands on a surface nearer the
    /// camera than where it was last confirmed by more than this (m) is occluded (an arm or a
    /// tool passing over it) and is not moved onto the occluder; 0 turns the check off.
    pub occlusion_depth: f32,
}

impl Default for LkParams {
    fn default() -> Self {
        LkParams { levels: 3, radius: 5, iterations: 12, fb_threshold: 1.0, hand_radius: 24.0, hand_tolerance: 1.0, occlusion_depth: 0.0 }
    }
}

/// The depth (m) of the frame's surface under `p`, `None` off the frame or off every surface.
fn depth_at(depth: &[f32], width: usize, height: usize, p: [f32; 2]) -> Option<f32> {
    let (x, y) = (p[0].floor(), p[1].floor());
    if x < 0.0 || y < 0.0 || x as usize >= width || y as usize >= height {
        return None;
    }
    depth.get(y as usize * width + x as usize).copied().filter(|&d| d > 0.0)
}

/// One pyramid level: the image and its gradients.
struct Level {
    img: Gray,
    gx: Gray,
    gy: Gray,
}

fn pyramid(img: Gray, levels: usize) -> Vec<Level> {
    let mut imgs = vec![img];
    while imgs.len() < levels && imgs[imgs.len() - 1].width >= 16 && imgs[imgs.len() - 1].height >= 16 {
        let d = imgs[imgs.len() - 1].down();
        imgs.push(d);
    }
    imgs.into_iter()
        .map(|img| {
            let (gx, gy) = img.gradients();
            Level { img, gx, gy }
        })
        .collect()
}

/// Tracks one point from `a` to `b` (pyramids, level 0 full size), starting from `guess` in
/// `b`; `None` when the window's structure tensor is degenerate (a flat patch).
fn lk_point(a: &[Level], b: &[Level], p: [f32; 2], guess: [f32; 2], prm: &LkParams) -> Option<[f32; 2]> {
    let levels = a.len().min(b.len());
    let mut d = [(guess[0] - p[0]) / (1 << (levels - 1)) as f32, (guess[1] - p[1]) / (1 << (levels - 1)) as f32];
    let r = prm.radius;
    let (mut tpl, mut gxs, mut gys, mut cur) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for l in (0..levels).rev() {
        let s = (1 << l) as f32;
        // Pixel centres sit at integer coordinates inside this module.
        let (px, py) = ((p[0] - 0.5) / s, (p[1] - 0.5) / s);
        a[l].img.window(px, py, r, &mut tpl);
        a[l].gx.window(px, py, r, &mut gxs);
        a[l].gy.window(px, py, r, &mut gys);
        let (mut gxx, mut gxy, mut gyy) = (0.0f32, 0.0f32, 0.0f32);
        for (gx, gy) in gxs.iter().zip(&gys) {
            gxx += gx * gx;
            gxy += gx * gy;
            gyy += gy * gy;
        }
        let det = gxx * gyy - gxy * gxy;
        if det < 1e-9 || (gxx + gyy) < 1e-6 {
            return None;
        }
        for _ in 0..prm.iterations {
            b[l].img.window(px + d[0], py + d[1], r, &mut cur);
            let (mut bx, mut by) = (0.0f32, 0.0f32);
            for k in 0..cur.len() {
                let e = cur[k] - tpl[k];
                bx += e * gxs[k];
                by += e * gys[k];
            }
            let step = [-(gyy * bx - gxy * by) / det, -(gxx * by - gxy * bx) / det];
            d[0] += step[0];
            d[1] += step[1];
            if step[0].abs() + step[1].abs() < 0.01 {
                break;
            }
        }
        if l > 0 {
            d = [2.0 * d[0], 2.0 * d[1]];
        }
    }
    let out = [p[0] + d[0], p[1] + d[1]];
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// Confidence of an in-hand point placed by the kinematics alone.
pub const CARRIED_CONFIDENCE: f32 = 0.5;

/// Pyramidal Lucas–Kanade with forward–backward checking, a rigid-group prior, and the
/// in-hand prior (`hand.rs`) for groups the gripper holds.
pub struct LucasKanade {
    pub params: LkParams,
    prev: Vec<Level>,
    state: TrackState,
    groups: Vec<usize>,
    hand: Option<Hand>,
    in_hand: Vec<bool>,
    /// Each in-hand point's place in the TCP frame.
    anchors: Vec<Option<nalgebra::Point3<f64>>>,
    /// Each point's depth where it was last confirmed (`occlusion_depth`; None: unknown, e.g.
    /// while carried).
    confirmed_depth: Vec<Option<f32>>,
}

impl LucasKanade {
    pub fn new(params: LkParams) -> Self {
        LucasKanade { params, prev: Vec::new(), state: TrackState { points: Vec::new(), visible: Vec::new(), confidence: Vec::new() }, groups: Vec::new(), hand: None, in_hand: Vec::new(), anchors: Vec::new(), confirmed_depth: Vec::new() }
    }

    /// One step on grey images (what `track` does after converting the frame), without the
    /// gripper.
    pub fn step(&mut self, next: Gray) -> TrackState {
        self.step_with(next, None)
    }

    /// Which groups the gripper holds now: a group joins when, while the gripper holds
    /// something, one of its points is within `hand_radius` of an end-effector keypoint, and
    /// stays in hand until the gripper is told to open (the fingers' reported position jitters
    /// on a held object, so a moment at full closure does not end the grasp).
    fn update_in_hand(&mut self, hand: &Hand) {
        if hand.command < 0.5 || self.params.hand_radius <= 0.0 {
            self.in_hand.iter_mut().for_each(|g| *g = false);
            self.anchors.iter_mut().for_each(|a| *a = None);
            return;
        }
        if hand.holds() {
            for (p, &g) in self.state.points.iter().zip(&self.groups) {
                if hand.distance(*p) <= self.params.hand_radius {
                    self.in_hand[g] = true;
                }
            }
        }
        // Points join with where they were last seen, in the hand that took them.
        let prev = self.hand.as_ref().unwrap_or(hand);
        for i in 0..self.state.points.len() {
            if self.in_hand[self.groups[i]] && self.anchors[i].is_none() {
                self.anchors[i] = prev.anchor(self.state.points[i]);
            }
        }
    }

    /// One step with the gripper as this frame shows it (None: no in-hand prior).
    pub fn step_with(&mut self, next: Gray, hand: Option<Hand>) -> TrackState {
        self.step_seeing(next, hand, None)
    }

    /// `step_with` given the frame's depth image too (read by the occlusion check).
    fn step_seeing(&mut self, next: Gray, hand: Option<Hand>, depth: Option<&[f32]>) -> TrackState {
        let nb = pyramid(next, self.params.levels);
        let (w, h) = (nb[0].img.width as f32, nb[0].img.height as f32);
        if let Some(hd) = &hand {
            self.update_in_hand(hd);
        }
        let n = self.state.points.len();
        let mut pts = self.state.points.clone();
        let mut vis = vec![false; n];
        let mut conf = vec![0.0; n];
        // Where the hand puts each point of a group in hand.
        let carried: Vec<Option<[f32; 2]>> = (0..n).map(|i| hand.as_ref().zip(self.anchors[i].as_ref()).and_then(|(h, a)| h.place(a))).collect();
        for i in 0..n {
            let p = self.state.points[i];
            let guess = carried[i].unwrap_or(p);
            let Some(fwd) = lk_point(&self.prev, &nb, p, guess, &self.params) else { continue };
            let Some(back) = lk_point(&nb, &self.prev, fwd, p, &self.params) else { continue };
            let fb = ((back[0] - p[0]).powi(2) + (back[1] - p[1]).powi(2)).sqrt();
            let inside = fwd[0] >= 0.0 && fwd[1] >= 0.0 && fwd[0] < w && fwd[1] < h;
            // In hand, a track far from where the hand puts the point followed the background
            // (a blade's window is mostly table), not the object.
            let with_hand = carried[i].is_none_or(|c| (fwd[0] - c[0]).hypot(fwd[1] - c[1]) <= self.params.hand_tolerance);
            // Something came between the camera and a free point: the track followed the
            // occluder's texture, not the point.
            let now = depth.and_then(|d| depth_at(d, nb[0].img.width, nb[0].img.height, fwd));
            let occluded = carried[i].is_none() && self.params.occlusion_depth > 0.0 && matches!((now, self.confirmed_depth.get(i).copied().flatten()), (Some(d), Some(r)) if d < r - self.params.occlusion_depth);
            if occluded {
                continue;
            }
            if fb <= self.params.fb_threshold && inside && with_hand {
                if carried[i].is_none() && now.is_some() && i < self.confirmed_depth.len() {
                    self.confirmed_depth[i] = now;
                }
                pts[i] = fwd;
                vis[i] = true;
                conf[i] = (1.0 - fb / self.params.fb_threshold).clamp(0.05, 1.0);
                // Confirmed by the image: re-anchored there (a slow slip in the grasp).
                if let (Some(h), true) = (&hand, self.anchors[i].is_some()) {
                    self.anchors[i] = h.anchor(fwd);
                }
            }
        }
        // A point in hand the image did not confirm is where the kinematics put it: known, at a
        // lower confidence than a confirmed track.
        for i in 0..n {
            if carried[i].is_some() && i < self.confirmed_depth.len() {
                self.confirmed_depth[i] = None;
            }
            if let (Some(c), false) = (carried[i], vis[i]) {
                pts[i] = c;
                vis[i] = true;
                conf[i] = CARRIED_CONFIDENCE;
            }
        }
        self.hand = hand;
        // Lost points move with the median motion of their group's tracked points.
        for i in (0..n).filter(|&i| !vis[i]) {
            let mut dx: Vec<f32> = Vec::new();
            let mut dy: Vec<f32> = Vec::new();
            for j in (0..n).filter(|&j| vis[j] && self.groups[j] == self.groups[i]) {
                dx.push(pts[j][0] - self.state.points[j][0]);
                dy.push(pts[j][1] - self.state.points[j][1]);
            }
            if !dx.is_empty() {
                let med = |v: &mut Vec<f32>| {
                    v.sort_by(f32::total_cmp);
                    v[v.len() / 2]
                };
                pts[i] = [pts[i][0] + med(&mut dx), pts[i][1] + med(&mut dy)];
            }
        }
        self.prev = nb;
        self.state = TrackState { points: pts, visible: vis, confidence: conf };
        self.state.clone()
    }

    /// Moves point `i` (a re-detection): it is tracked from `p` on, as a confident point.
    pub fn relocate(&mut self, i: usize, p: [f32; 2], confidence: f32) {
        if i < self.state.points.len() {
            self.state.points[i] = p;
            self.state.visible[i] = true;
            self.state.confidence[i] = confidence;
        }
    }

    /// Starts on a grey image.
    pub fn start(&mut self, img: Gray, points: &[[f32; 2]], groups: &[usize]) {
        self.prev = pyramid(img, self.params.levels);
        self.groups = if groups.len() == points.len() { groups.to_vec() } else { vec![0; points.len()] };
        self.in_hand = vec![false; self.groups.iter().max().map_or(0, |g| g + 1)];
        self.anchors = vec![None; points.len()];
        self.hand = None;
        self.confirmed_depth = vec![None; points.len()];
        self.state = TrackState { points: points.to_vec(), visible: vec![true; points.len()], confidence: vec![1.0; points.len()] };
    }
}

impl PointTracker for LucasKanade {
    fn init(&mut self, obs: &crate::types::Observation, points: &[[f32; 2]], groups: &[usize]) -> Result<()> {
        self.start(Gray::from_rgb(obs.frame.width, obs.frame.height, &obs.frame.rgb)?, points, groups);
        self.hand = Some(Hand::of(obs));
        if self.params.occlusion_depth > 0.0 && !obs.frame.depth.is_empty() {
            let (w, h) = (obs.frame.width as usize, obs.frame.height as usize);
            self.confirmed_depth = points.iter().map(|&p| depth_at(&obs.frame.depth, w, h, p)).collect();
        }
        Ok(())
    }

    fn track(&mut self, obs: &crate::types::Observation) -> Result<TrackState> {
        if self.prev.is_empty() {
            return Err(Error::Runtime("tracker used before init".into()));
        }
        let depth = (self.params.occlusion_depth > 0.0 && !obs.frame.depth.is_empty()).then_some(&obs.frame.depth[..]);
        Ok(self.step_seeing(Gray::from_rgb(obs.frame.width, obs.frame.height, &obs.frame.rgb)?, Some(Hand::of(obs)), depth))
    }

    fn name(&self) -> &'static str {
        match (self.params.hand_radius > 0.0, self.params.occlusion_depth > 0.0) {
            (true, false) => "lucas-kanade",
            (false, false) => "lucas-kanade-nohand",
            (true, true) => "lucas-kanade-depth",
            (false, true) => "lucas-kanade-nohand-depth",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random-looking texture, shifted by (sx, sy) pixels.
    fn texture(w: usize, h: usize, sx: f32, sy: f32) -> Gray {
        let f = |x: f32, y: f32| 0.5 + 0.2 * (0.31 * x + 0.17 * y).sin() + 0.15 * (0.23 * x - 0.41 * y).cos() + 0.1 * (0.07 * x * 0.9 + 0.53 * y).sin();
        Gray { width: w, height: h, data: (0..h).flat_map(|y| (0..w).map(move |x| f(x as f32 - sx, y as f32 - sy))).collect() }
    }

    #[test]
    fn tracks_a_translated_texture_to_subpixel_accuracy() {
        let mut lk = LucasKanade::new(LkParams::default());
        let pts: Vec<[f32; 2]> = (0..19).map(|i| [40.0 + 7.0 * (i % 5) as f32, 50.0 + 9.0 * (i / 5) as f32]).collect();
        lk.start(texture(160, 160, 0.0, 0.0), &pts, &[]);
        let (sx, sy) = (3.4f32, -2.7f32);
        let s = lk.step(texture(160, 160, sx, sy));
        for (p, q) in pts.iter().zip(&s.points) {
            let err = ((q[0] - p[0] - sx).powi(2) + (q[1] - p[1] - sy).powi(2)).sqrt();
            assert!(err < 0.1, "error {err} px at {p:?}");
        }
        assert!(s.visible.iter().all(|&v| v));
    }

    #[test]
    fn a_flat_patch_is_lost_and_follows_its_group() {
        let mut img = texture(120, 120, 0.0, 0.0);
        for y in 0..30 {
            for x in 0..30 {
                img.data[y * 120 + x] = 0.5;
            }
        }
        let mut lk = LucasKanade::new(LkParams::default());
        let pts = [[12.0, 12.0], [70.0, 70.0], [80.0, 60.0]];
        lk.start(img.clone(), &pts, &[0, 0, 0]);
        let mut next = texture(120, 120, 2.0, 1.0);
        for y in 0..30 {
            for x in 0..30 {
                next.data[y * 120 + x] = 0.5;
            }
        }
        let s = lk.step(next);
        assert!(!s.visible[0] && s.visible[1] && s.visible[2]);
        assert!((s.points[0][0] - 14.0).abs() < 0.2 && (s.points[0][1] - 13.0).abs() < 0.2, "{:?}", s.points[0]);
    }

    #[test]
    fn a_free_point_does_not_follow_an_occluder_that_the_depth_image_shows_nearer() {
        // A still table at 1 m; from the second frame a textured occluder 10 cm nearer covers
        // the point, then slides 3 px right. Plain Lucas-Kanade follows the occluder's texture;
        // with the depth check the point stays where the table is, reported unseen, and is
        // tracked again once the occluder has gone.
        let (w, h) = (120usize, 120usize);
        let table = texture(w, h, 0.0, 0.0);
        // The frame with the occluder's left edge at x0 (it spans 40 x 40 px round the point).
        let frame = |x0: f32| {
            let occ = texture(w, h, 37.0 + x0, 11.0);
            let mut img = table.clone();
            let mut depth = vec![1.0f32; w * h];
            for y in 40..80 {
                for x in 0..w {
                    if (x as f32) >= x0 && (x as f32) < x0 + 40.0 {
                        img.data[y * w + x] = occ.data[y * w + x];
                        depth[y * w + x] = 0.9;
                    }
                }
            }
            (img, depth)
        };
        let p = [60.0f32, 60.0];
        let run = |occlusion_depth: f32| {
            let mut lk = LucasKanade::new(LkParams { occlusion_depth, ..LkParams::default() });
            lk.start(table.clone(), &[p], &[0]);
            lk.confirmed_depth = vec![Some(1.0)];
            let mut states = Vec::new();
            for (img, depth) in [frame(40.0), frame(43.0), (table.clone(), vec![1.0; w * h]), (table.clone(), vec![1.0; w * h])] {
                states.push(lk.step_seeing(img, None, Some(&depth)));
            }
            states
        };
        let plain = run(0.0);
        assert!(plain[1].points[0][0] - p[0] > 2.0, "plain LK follows the occluder: {:?}", plain[1].points[0]);
        let held = run(0.01);
        for s in &held[..2] {
            assert!(!s.visible[0] && (s.points[0][0] - p[0]).abs() < 1e-6 && (s.points[0][1] - p[1]).abs() < 1e-6, "{s:?}");
        }
        // The frame the occluder leaves in cannot be matched to the one it covered; the next
        // one, table to table, is.
        assert!(held[3].visible[0] && (held[3].points[0][0] - p[0]).abs() < 0.2 && (held[3].points[0][1] - p[1]).abs() < 0.2, "{:?}", held[3]);
    }

    #[test]
    fn a_point_in_hand_follows_the_hand_not_the_background_it_is_drawn_on() {
        use crate::math::Iso;
        use crate::types::{Camera, Intrinsics};
        use nalgebra::{Translation3, UnitQuaternion};
        // A textureless object in front of a still, textured table: the image shows only the
        // table, so Lucas–Kanade alone keeps the point where it was.
        let camera = Camera { intrinsics: Intrinsics::from_vfov(160, 160, 55.0), pose: Iso::identity(), near: 0.05, far: 5.0 };
        let f = camera.intrinsics.fx as f32;
        // The TCP 0.5 m in front of the camera moves 1 cm along x a step: f · 0.01 / 0.5 px.
        let hand = |k: usize, command: f64, position: f64| {
            let tcp = Iso::from_parts(Translation3::new(0.01 * k as f64, 0.0, 0.5), UnitQuaternion::identity());
            let c = camera.project(&tcp.translation.vector.into()).unwrap();
            Hand { tcp, camera, command, position, points: vec![[c.u as f32, c.v as f32]] }
        };
        let p0 = [hand(0, 0.0, 0.0).points[0][0] + 6.0, hand(0, 0.0, 0.0).points[0][1] + 4.0];
        let run = |command: f64, position: f64| {
            let mut lk = LucasKanade::new(LkParams::default());
            lk.start(texture(160, 160, 0.0, 0.0), &[p0], &[0]);
            lk.hand = Some(hand(0, command, position));
            let mut s = None;
            for k in 1..=5 {
                s = Some(lk.step_with(texture(160, 160, 0.0, 0.0), Some(hand(k, command, position))));
            }
            s.unwrap()
        };
        let held = run(1.0, 0.6);
        let step = f * 0.01 / 0.5;
        assert!((held.points[0][0] - (p0[0] + 5.0 * step)).abs() < 0.05 && (held.points[0][1] - p0[1]).abs() < 0.05, "{:?} from {p0:?}", held.points[0]);
        assert!(held.visible[0] && held.confidence[0] == CARRIED_CONFIDENCE);
        // Closed on nothing (the fingers went all the way): no grasp, the point stays.
        let empty = run(1.0, 1.0);
        assert!((empty.points[0][0] - p0[0]).abs() < 0.05, "{:?}", empty.points[0]);
    }
}
