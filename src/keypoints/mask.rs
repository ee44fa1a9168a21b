//! Stage 1 after the heatmap: a robust quantile threshold turns the affordance heatmap into a
//! mask, `M = [blur(H) ≥ τ_q]`, as the paper's section 3.A describes.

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
}
