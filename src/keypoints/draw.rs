//! The `keypoints` picture: the frame, each prompt's mask outline, the heatmap as an inset,
//! and the numbered keypoints coloured by confidence (red 0 → green 1), end-effector points
//! as white rings.

use crate::keypoints::{Heatmap, Keypoints, Mask};

/// 3×5 digit glyphs, one row per 3 bits (MSB left).
const DIGITS: [[u8; 5]; 10] = [
    [7, 5, 5, 5, 7],
    [2, 6, 2, 2, 7],
    [7, 1, 7, 4, 7],
    [7, 1, 7, 1, 7],
    [5, 5, 7, 1, 1],
    [7, 4, 7, 1, 7],
    [7, 4, 7, 5, 7],
    [7, 1, 1, 1, 1],
    [7, 5, 7, 5, 7],
    [7, 5, 7, 1, 7],
];

pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Canvas {
    pub fn new(width: u32, height: u32, rgb: Vec<u8>) -> Self {
        Canvas { width, height, rgb }
    }

    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = 3 * (y as usize * self.width as usize + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    pub fn disc(&mut self, cx: f32, cy: f32, r: f32, c: [u8; 3], ring: bool) {
        let (x0, y0) = (cx.floor() as i64, cy.floor() as i64);
        let ri = r.ceil() as i64 + 1;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let d = ((dx as f32 + 0.5 + x0 as f32 - cx).powi(2) + (dy as f32 + 0.5 + y0 as f32 - cy).powi(2)).sqrt();
                if d <= r && (!ring || d >= r - 1.2) {
                    self.put(x0 + dx, y0 + dy, c);
                }
            }
        }
    }

    /// A number in the 3×5 font, top-left at (x, y), with a dark shadow for contrast.
    pub fn number(&mut self, x: i64, y: i64, n: usize, c: [u8; 3]) {
        for (k, ch) in n.to_string().bytes().enumerate() {
            let g = DIGITS[(ch - b'0') as usize];
            for (row, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits >> (2 - col) & 1 == 1 {
                        let (px, py) = (x + 4 * k as i64 + col, y + row as i64);
                        self.put(px + 1, py + 1, [0, 0, 0]);
                        self.put(px, py, c);
                    }
                }
            }
        }
    }
}

fn confidence_colour(c: f32) -> [u8; 3] {
    let c = c.clamp(0.0, 1.0);
    [(255.0 * (1.0 - c)) as u8, (255.0 * c) as u8, 40]
}

const OUTLINES: [[u8; 3]; 3] = [[255, 230, 0], [0, 220, 255], [255, 0, 200]];

/// Draws the picture of one frame on a copy of `rgb` scaled up by `scale`.
pub fn picture(width: u32, height: u32, rgb: &[u8], heatmaps: &[Heatmap], masks: &[Mask], kp: &Keypoints, scale: u32) -> Canvas {
    let (w, h) = (width * scale, height * scale);
    let mut up = vec![0u8; (3 * w * h) as usize];
    for y in 0..h {
        for x in 0..w {
            let s = 3 * ((y / scale) * width + x / scale) as usize;
            let d = 3 * (y * w + x) as usize;
            up[d..d + 3].copy_from_slice(&rgb[s..s + 3]);
        }
    }
    let mut c = Canvas::new(w, h, up);
    for (k, m) in masks.iter().enumerate() {
        for (x, y) in m.outline() {
            for d in 0..scale as i64 {
                c.put((x * scale) as i64 + d, (y * scale) as i64, OUTLINES[k % 3]);
                c.put((x * scale) as i64, (y * scale) as i64 + d, OUTLINES[k % 3]);
            }
        }
    }
    // Heatmap inset, a quarter of the width, top-left, inferno-ish ramp.
    if let Some(hm) = heatmaps.first() {
        let iw = w / 4;
        let ih = iw * hm.height / hm.width.max(1);
        for y in 0..ih {
            for x in 0..iw {
                let v = hm.at(x * hm.width / iw, y * hm.height / ih).clamp(0.0, 1.0);
                c.put(x as i64, y as i64, [(255.0 * v.sqrt()) as u8, (255.0 * v * v) as u8, (120.0 * (1.0 - v)) as u8]);
            }
        }
    }
    let s = scale as f32;
    for (i, p) in kp.points.iter().enumerate() {
        if !p[0].is_finite() {
            continue;
        }
        let (x, y) = (p[0] * s, p[1] * s);
        if i < kp.n_object {
            let col = confidence_colour(kp.confidence[i]);
            c.disc(x, y, 1.2 * s, col, false);
            if !kp.visible[i] {
                c.disc(x, y, 2.2 * s, [90, 90, 90], true);
            }
            c.number(x as i64 + 3, y as i64 - 7, i, col);
        } else {
            c.disc(x, y, 1.8 * s, [255, 255, 255], true);
        }
    }
    c
}
