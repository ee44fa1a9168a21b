//! Stage 1 after the heatmap: a robust quantile threshold turns the affordance heatmap into a
//! mask, `M = [blur(H) ≥ τ_q]`, as the paper's section 3.A describes.

use serde::{Deserialize, Serialize};

use super::roi::Roi;
use crate::error::{Error, Result};

/// One value per pixel, row-major, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub data: Vec<bool>,
}

impl Heatmap {
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Result<Self> {
        if data.len() != (width * height) as usize {
            return Err(Error::Runtime(format!("heatmap of {width}x{height} needs {} values, got {}", width * height, data.len())));
        }
        Ok(Heatmap { width, height, data })
    }

    pub fn at(&self, x: u32, y: u32) -> f32 {
        self.data[(y * self.width + x) as usize]
    }

    /// Separable box blur of radius `r` (clamped at the borders): the paper's "mild
    /// smoothing" against single-pixel speckle, off by default (`PipelineConfig::smooth`:
    /// at this resolution it erodes thin parts more than speckle costs).
    pub fn blurred(&self, r: usize) -> Heatmap {
        if r == 0 {
            return self.clone();
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let pass = |src: &[f32], stride: usize, step: usize, n: usize, lines: usize| {
            let mut out = vec![0.0f32; src.len()];
            for l in 0..lines {
                let base = l * stride;
                for i in 0..n {
                    let (a, b) = (i.saturating_sub(r), (i + r).min(n - 1));
                    let s: f32 = (a..=b).map(|j| src[base + j * step]).sum();
                    out[base + i * step] = s / (b - a + 1) as f32;
                }
            }
            out
        };
        let rows = pass(&self.data, w, 1, w, h);
        let cols = pass(&rows, 1, w, h, w);
        Heatmap { width: self.width, height: self.height, data: cols }
    }
}

/// The `q`-quantile of the values (q in [0, 1]), by selection rather than a full sort.
pub fn quantile(values: &[f32], q: f32) -> f32 {
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 0.0;
    }
    let k = ((q.clamp(0.0, 1.0) * (v.len() - 1) as f32).round() as usize).min(v.len() - 1);
    *v.select_nth_unstable_by(k, f32::total_cmp).1
}

/// `M = [blur_r(H) ≥ max(τ_q, floor · max H)]`, and never where the heatmap is 0: about a
/// `1 - q` share of the pixels for a flat-topped continuous heatmap; the relative floor keeps
/// a peaked or sparse one (most pixels exactly 0, as the oracle's) on its support instead of
/// spilling into the blur's fringe or the whole image.
pub fn quantile_mask(h: &Heatmap, q: f32, floor: f32, smooth: usize) -> Mask {
    let b = h.blurred(smooth);
    let peak = b.data.iter().copied().fold(0.0f32, f32::max);
    let tau = quantile(&b.data, q).max(floor * peak);
    Mask { width: h.width, height: h.height, data: b.data.iter().map(|&v| v >= tau && v > 1e-6).collect() }
}

impl Mask {
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&m| m).count()
    }

    pub fn at(&self, x: u32, y: u32) -> bool {
        x < self.width && y < self.height && self.data[(y * self.width + x) as usize]
    }

    /// Pixel coordinates (x, y) of the mask's pixels, in row-major order.
    pub fn pixels(&self) -> Vec<(u32, u32)> {
        (0..self.height).flat_map(|y| (0..self.width).map(move |x| (x, y))).filter(|&(x, y)| self.at(x, y)).collect()
    }

    /// Mask pixels with a 4-neighbour outside the mask (for drawing the outline).
    pub fn outline(&self) -> Vec<(u32, u32)> {
        self.pixels()
            .into_iter()
            .filter(|&(x, y)| x == 0 || y == 0 || !self.at(x - 1, y) || !self.at(x + 1, y) || !self.at(x, y - 1) || !self.at(x, y + 1))
            .collect()
    }

    /// Intersection over union (1 when both are empty).
    pub fn iou(&self, other: &Mask) -> f64 {
        let (mut i, mut u) = (0usize, 0usize);
        for (a, b) in self.data.iter().zip(&other.data) {
            i += (*a && *b) as usize;
            u += (*a || *b) as usize;
        }
        if u == 0 { 1.0 } else { i as f64 / u as f64 }
    }

    pub fn union(&self, other: &Mask) -> Mask {
        Mask { width: self.width, height: self.height, data: self.data.iter().zip(&other.data).map(|(a, b)| *a || *b).collect() }
    }
}

/// Which instances of a prompt's mask the keypoints are drawn from and matched in. The
/// paper's mask is every pixel that affords the prompt; where a second object affording it
/// stands in view (a clutter mug's handle beside the task's mug) the K keypoints split across
/// the two. The other rules keep one 8-connected component of the mask. The enum's own default
/// is the paper's (what a file without the field means); `PipelineConfig::default` picks
/// `Referenced`, the rule chosen on validation seeds (stop 51; `Nearest` at stop 50).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Instance {
    /// The whole mask (the paper).
    #[default]
    All,
    /// The component with a pixel nearest the task object's expected place (`Workspace::focus`
    /// projected; the frame's centre without a workspace).
    Nearest,
    /// The component with the most heatmap mass.
    Largest,
    /// One component per task object: `Nearest`'s, and for each prop the component nearest
    /// the prop's expected place among those with a pixel in its expected rectangle
    /// (`Workspace::props`), so a prop that affords the prompt too (stir's bowl rim) keeps
    /// its keypoints. Clutter standing inside a prop's rectangle is kept as well, which cost
    /// it under clutter on validation seeds (stop 50), so it is not the default.
    Objects,
    /// `Objects` with two changes: a prop's component is kept only for the prompts whose
    /// reference-frame mask covered that prop (stir's bowl affords `stir`; kick's ball affords
    /// no `hold`, so clutter beside it stays out), and components are joined across gaps of up
    /// to `GAP - 1` pixels (a knife's 1–2 px blade comes out of the quantile in pieces).
    Referenced,
}

impl Instance {
    pub fn is_all(&self) -> bool {
        *self == Instance::All
    }

    pub fn name(&self) -> &'static str {
        match self {
            Instance::All => "all",
            Instance::Nearest => "nearest",
            Instance::Largest => "largest",
            Instance::Objects => "objects",
            Instance::Referenced => "referenced",
        }
    }
}

/// Components of fewer pixels than this lose to any larger one (speckle of a learned
/// heatmap); they are kept only when every component is that small.
const SPECKLE: usize = 4;

/// `Instance::Referenced` joins pixels up to this far apart (a one-pixel gap).
const GAP: i64 = 2;

impl Mask {
    /// 8-connected components, as lists of pixel indices in the order of their first pixel
    /// (row-major), each list in breadth-first order. A flood fill over a bool grid: a crate
    /// for image processing (`imageproc`) would bring a font and codec stack for these lines.
    pub fn components(&self) -> Vec<Vec<usize>> {
        self.linked(1)
    }

    /// `components` with pixels up to `reach` apart (Chebyshev) in one component: 1 is
    /// 8-connectivity, 2 also bridges a one-pixel gap.
    pub fn linked(&self, reach: i64) -> Vec<Vec<usize>> {
        let (w, h) = (self.width as i64, self.height as i64);
        let mut seen = vec![false; self.data.len()];
        let mut out = Vec::new();
        for start in 0..self.data.len() {
            if !self.data[start] || seen[start] {
                continue;
            }
            seen[start] = true;
            let mut comp = vec![start];
            let mut head = 0;
            while head < comp.len() {
                let i = comp[head];
                head += 1;
                let (x, y) = (i as i64 % w, i as i64 / w);
                for (dx, dy) in (-reach..=reach).flat_map(|dy| (-reach..=reach).map(move |dx| (dx, dy))) {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w || ny >= h {
                        continue;
                    }
                    let j = (ny * w + nx) as usize;
                    if self.data[j] && !seen[j] {
                        seen[j] = true;
                        comp.push(j);
                    }
                }
            }
            out.push(comp);
        }
        out
    }

    /// The mask cut down to one instance by `rule` (`Instance::All`: unchanged). `heat` is the
    /// heatmap the mask came from (for `Largest`), `focus` the pixel `Nearest` measures from,
    /// `props` each prop's rectangle and pixel (for `Objects`). Ties go to the component found
    /// first, so the choice is deterministic.
    /// For `Referenced` the caller passes only the props the reference frame's mask covered
    /// (`covered_props`).
    pub fn one_instance(&self, rule: Instance, heat: &[f32], focus: [f32; 2], props: &[(Roi, [f32; 2])]) -> Mask {
        if rule == Instance::All {
            return self.clone();
        }
        let comps = self.linked(if rule == Instance::Referenced { GAP } else { 1 });
        let pick = Picker::new(&comps, self.width as usize);
        let mut kept: Vec<&Vec<usize>> = Vec::new();
        match rule {
            // Negated mass: the smallest score wins.
            Instance::Largest => kept.extend(pick.best(&|c| -c.iter().map(|&i| heat.get(i).copied().unwrap_or(0.0) as f64).sum::<f64>(), &|_| true)),
            _ => kept.extend(pick.nearest(focus, &|_| true)),
        }
        if matches!(rule, Instance::Objects | Instance::Referenced) {
            for (roi, f) in props {
                kept.extend(pick.nearest(*f, &|c| pick.touches(c, roi)));
            }
        }
        let mut data = vec![false; self.data.len()];
        for &i in kept.into_iter().flatten() {
            data[i] = true;
        }
        Mask { width: self.width, height: self.height, data }
    }

    /// The props (indices into `props`) whose rectangle holds a component of this mask other
    /// than the task object's (`Referenced`'s nearest to `focus`): what a reference frame's
    /// whole mask says each prop affords.
    pub fn covered_props(&self, focus: [f32; 2], props: &[(Roi, [f32; 2])]) -> Vec<usize> {
        let comps = self.linked(GAP);
        let pick = Picker::new(&comps, self.width as usize);
        let own = pick.nearest(focus, &|_| true);
        (0..props.len()).filter(|&j| pick.pool.iter().any(|&c| Some(c) != own && pick.touches(c, &props[j].0))).collect()
    }
}

/// Chooses among a mask's components, ignoring speckle unless nothing else is there.
struct Picker<'a> {
    pool: Vec<&'a Vec<usize>>,
    width: usize,
}

impl<'a> Picker<'a> {
    fn new(comps: &'a [Vec<usize>], width: usize) -> Self {
        let big: Vec<&Vec<usize>> = comps.iter().filter(|c| c.len() >= SPECKLE).collect();
        Picker { pool: if big.is_empty() { comps.iter().collect() } else { big }, width }
    }

    /// The component with the smallest score among those `keep` admits; `min_by` keeps the
    /// first of equal minima, so the choice is deterministic.
    fn best(&self, score: &dyn Fn(&Vec<usize>) -> f64, keep: &dyn Fn(&Vec<usize>) -> bool) -> Option<&'a Vec<usize>> {
        self.pool.iter().copied().filter(|c| keep(c)).map(|c| (score(c), c)).min_by(|a, b| a.0.total_cmp(&b.0)).map(|(_, c)| c)
    }

    /// The admitted component with a pixel nearest `f`.
    fn nearest(&self, f: [f32; 2], keep: &dyn Fn(&Vec<usize>) -> bool) -> Option<&'a Vec<usize>> {
        let w = self.width;
        self.best(&|c| c.iter().map(|&i| ((i % w) as f64 + 0.5 - f[0] as f64).hypot((i / w) as f64 + 0.5 - f[1] as f64)).fold(f64::INFINITY, f64::min), keep)
    }

    fn touches(&self, c: &[usize], roi: &Roi) -> bool {
        c.iter().any(|&i| roi.contains((i % self.width) as u32, (i / self.width) as u32))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_mask_keeps_the_top_share_of_a_ramp() {
        // A horizontal ramp: column x has value x / (w - 1); q = 0.75 keeps the last quarter.
        let (w, h) = (64u32, 32u32);
        let data = (0..h).flat_map(|_| (0..w).map(|x| x as f32 / (w - 1) as f32)).collect();
        let m = quantile_mask(&Heatmap::new(w, h, data).unwrap(), 0.75, 0.0, 0);
        let share = m.count() as f64 / (w * h) as f64;
        assert!((share - 0.25).abs() < 0.02, "kept {share}");
        assert!(m.at(w - 1, 5) && !m.at(w / 2, 5));
    }

    #[test]
    fn a_sparse_heatmap_gives_its_support_not_the_image() {
        let (w, h) = (20u32, 20u32);
        let mut data = vec![0.0; 400];
        for y in 5..10 {
            for x in 5..10 {
                data[y * 20 + x] = 1.0;
            }
        }
        let hm = Heatmap::new(w, h, data).unwrap();
        assert_eq!(quantile_mask(&hm, 0.5, 0.0, 0).count(), 25);
        // Blurred, the 0.5 floor keeps the square (rounded corners), not the blur's fringe.
        let m = quantile_mask(&hm, 0.5, 0.5, 1);
        assert!((21..=25).contains(&m.count()), "{}", m.count());
    }

    fn mask_of(w: u32, h: u32, on: &[(u32, u32)]) -> Mask {
        let mut m = Mask { width: w, height: h, data: vec![false; (w * h) as usize] };
        for &(x, y) in on {
            m.data[(y * w + x) as usize] = true;
        }
        m
    }

    #[test]
    fn components_join_diagonal_neighbours_and_split_gaps() {
        // Two diagonal pixels are one component; a pixel two columns away is another.
        let m = mask_of(6, 4, &[(0, 0), (1, 1), (2, 2), (4, 0), (5, 0)]);
        let c = m.components();
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].len(), 3);
        assert_eq!(c[1], vec![4, 5]);
        assert!(mask_of(3, 3, &[]).components().is_empty());
    }

    /// A 20x10 mask: a 3x3 block at the left (9 px), a 2x5 bar at the right (10 px) and a
    /// speckle pixel at (10, 8).
    fn block_bar_speckle() -> Mask {
        let mut on: Vec<(u32, u32)> = (0..3).flat_map(|x| (0..3).map(move |y| (x, y))).collect();
        on.extend((0..2).flat_map(|x| (0..5).map(move |y| (17 + x, y))));
        on.push((10, 8));
        mask_of(20, 10, &on)
    }

    #[test]
    fn one_instance_keeps_the_nearest_or_the_heaviest_component() {
        let m = block_bar_speckle();
        let heat: Vec<f32> = m.data.iter().enumerate().map(|(i, &v)| if !v { 0.0 } else if i % 20 < 5 { 1.0 } else { 0.5 }).collect();
        assert_eq!(m.one_instance(Instance::All, &heat, [0.0, 0.0], &[]), m);
        // Nearest the focus at (12, 8): the bar (its pixel (17, 4) is 6.4 px away, the block's
        // (2, 2) 11.7), not the speckle at 2 px, which only a lone speckle would win.
        let near = m.one_instance(Instance::Nearest, &heat, [12.5, 8.5], &[]);
        assert_eq!((near.count(), near.at(17, 0), near.at(10, 8)), (10, true, false));
        let near_left = m.one_instance(Instance::Nearest, &heat, [4.5, 1.5], &[]);
        assert_eq!((near_left.count(), near_left.at(0, 0)), (9, true));
        // Largest by heat mass: the block (9 x 1.0) outweighs the bar (10 x 0.5).
        let heavy = m.one_instance(Instance::Largest, &heat, [0.0, 0.0], &[]);
        assert_eq!((heavy.count(), heavy.at(1, 1)), (9, true));
        let speck = mask_of(20, 10, &[(10, 8)]);
        assert_eq!(speck.one_instance(Instance::Nearest, &heat, [0.0, 0.0], &[]).count(), 1);
        assert_eq!(mask_of(4, 4, &[]).one_instance(Instance::Largest, &[0.0; 16], [0.0, 0.0], &[]).count(), 0);
    }

    #[test]
    fn one_component_per_object_adds_each_props_own_component() {
        // The object's focus by the bar.
        let m = block_bar_speckle();
        let heat = vec![1.0; 200];
        let focus = [12.5, 8.5];
        // Without props it is `Nearest`; with a prop over the block, the block joins the bar.
        assert_eq!(m.one_instance(Instance::Objects, &heat, focus, &[]), m.one_instance(Instance::Nearest, &heat, focus, &[]));
        let bowl = (Roi { x0: 0, y0: 0, x1: 4, y1: 4 }, [1.5, 1.5]);
        let both = m.one_instance(Instance::Objects, &heat, focus, &[bowl]);
        assert_eq!((both.count(), both.at(0, 0), both.at(18, 4), both.at(10, 8)), (19, true, true, false));
        // A prop whose rectangle holds no component (or only the speckle) adds nothing, however
        // near its pixel is to one: clutter outside every object's place stays out.
        let empty = (Roi { x0: 5, y0: 0, x1: 9, y1: 4 }, [4.5, 1.5]);
        let speckled = (Roi { x0: 9, y0: 7, x1: 12, y1: 10 }, [10.5, 8.5]);
        assert_eq!(m.one_instance(Instance::Objects, &heat, focus, &[empty, speckled]).count(), 10);
    }

    #[test]
    fn linked_components_bridge_a_one_pixel_gap_and_no_wider() {
        // A thin blade in three pieces: columns 0–3, 5–7 (one-pixel gap) and 10–12 (two).
        let blade = mask_of(14, 3, &[(0, 1), (1, 1), (2, 1), (3, 1), (5, 1), (6, 1), (7, 1), (10, 1), (11, 1), (12, 1)]);
        assert_eq!(blade.components().len(), 3);
        let sizes: Vec<usize> = blade.linked(2).iter().map(Vec::len).collect();
        assert_eq!(sizes, vec![7, 3]);
        assert_eq!(blade.linked(3).len(), 1);
        // `Referenced` keeps both bridged pieces where `Nearest` keeps one.
        let heat = vec![1.0; 42];
        assert_eq!(blade.one_instance(Instance::Nearest, &heat, [0.5, 1.5], &[]).count(), 4);
        assert_eq!(blade.one_instance(Instance::Referenced, &heat, [0.5, 1.5], &[]).count(), 7);
    }

    #[test]
    fn a_reference_mask_names_the_props_it_covers_and_only_those_join() {
        // The object's component is the bar (focus beside it); a prop over the block is
        // covered, a prop over empty ground or the bar itself is not.
        let m = block_bar_speckle();
        let focus = [12.5, 8.5];
        let bowl = (Roi { x0: 0, y0: 0, x1: 4, y1: 4 }, [1.5, 1.5]);
        let empty = (Roi { x0: 5, y0: 0, x1: 9, y1: 4 }, [6.5, 1.5]);
        let under_bar = (Roi { x0: 15, y0: 0, x1: 20, y1: 6 }, [17.5, 2.5]);
        assert_eq!(m.covered_props(focus, &[empty, bowl, under_bar]), vec![1]);
        // Given the covered prop, `Referenced` keeps the block and the bar, as `Objects` does;
        // given none (a prompt that covered no prop), only the bar, whatever stands by a prop.
        let heat = vec![1.0; 200];
        assert_eq!(m.one_instance(Instance::Referenced, &heat, focus, &[bowl]), m.one_instance(Instance::Objects, &heat, focus, &[bowl]));
        assert_eq!(m.one_instance(Instance::Referenced, &heat, focus, &[]).count(), 10);
    }
}
