//! Regions of interest for the first-frame stages. The learned nets cost time in proportion
//! to the pixels they see (two full-frame U-Net passes per prompt take 0.3 s on one core), and
//! the task's objects stand in a known part of the table, so the affordance stage looks only
//! at the projection of the task's object workspace, and the dense features only round the
//! masks they are matched in. Backends fill the region and leave the rest of the map zero.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::keypoints::mask::Mask;
use crate::types::Camera;

/// A pixel rectangle `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Roi {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl Roi {
    pub const EMPTY: Roi = Roi { x0: 0, y0: 0, x1: 0, y1: 0 };

    pub fn full(width: u32, height: u32) -> Self {
        Roi { x0: 0, y0: 0, x1: width, y1: height }
    }

    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> u32 {
        self.y1 - self.y0
    }

    pub fn is_empty(&self) -> bool {
        self.x1 <= self.x0 || self.y1 <= self.y0
    }

    pub fn contains(&self, x: u32, y: u32) -> bool {
        (self.x0..self.x1).contains(&x) && (self.y0..self.y1).contains(&y)
    }

    /// The smallest rectangle holding both (an empty one adds nothing).
    pub fn union(self, o: Roi) -> Roi {
        if self.is_empty() {
            return o;
        }
        if o.is_empty() {
            return self;
        }
        Roi { x0: self.x0.min(o.x0), y0: self.y0.min(o.y0), x1: self.x1.max(o.x1), y1: self.y1.max(o.y1) }
    }

    /// Grown by `margin` pixels on every side, clipped to a `width × height` image (an empty
    /// region stays empty).
    pub fn grown(self, margin: u32, width: u32, height: u32) -> Roi {
        if self.is_empty() {
            return Roi::EMPTY;
        }
        Roi { x0: self.x0.saturating_sub(margin), y0: self.y0.saturating_sub(margin), x1: (self.x1 + margin).min(width), y1: (self.y1 + margin).min(height) }
    }

    /// The bounding box of a mask's pixels (empty for an empty mask).
    pub fn of_mask(m: &Mask) -> Roi {
        crate::keypoints::strategy::bbox(m).map_or(Roi::EMPTY, |[x0, y0, x1, y1]| Roi { x0, y0, x1, y1 })
    }

    /// Pixels within `radius` of any of `points` (off-image parts clipped).
    pub fn around(points: &[[f32; 2]], radius: u32, width: u32, height: u32) -> Roi {
        let clampi = |v: f32, n: u32| (v.floor().max(0.0) as u32).min(n);
        points.iter().fold(Roi::EMPTY, |r, p| {
            let (x, y) = (clampi(p[0], width.saturating_sub(1)), clampi(p[1], height.saturating_sub(1)));
            r.union(Roi { x0: x, y0: y, x1: x + 1, y1: y + 1 }.grown(radius, width, height))
        })
    }

    /// Widened (towards whichever side has room) until both sides are multiples of `stride`,
    /// or the image's whole side: a net that needs such sizes then sees real pixels, not
    /// padding.
    pub fn aligned(self, stride: u32, width: u32, height: u32) -> Roi {
        let fit = |a: u32, b: u32, n: u32| -> (u32, u32) {
            let want = (b - a).div_ceil(stride) * stride;
            if want >= n {
                return (0, n);
            }
            let b2 = (a + want).min(n);
            (b2 - want, b2)
        };
        let (x0, x1) = fit(self.x0, self.x1, width);
        let (y0, y1) = fit(self.y0, self.y1, height);
        Roi { x0, y0, x1, y1 }
    }

    /// The region's part of a row-major `full_width`-wide buffer with `per_pixel` values each.
    pub fn crop<T: Copy>(&self, full_width: u32, data: &[T], per_pixel: usize) -> Vec<T> {
        let mut out = Vec::with_capacity(self.width() as usize * self.height() as usize * per_pixel);
        for y in self.y0..self.y1 {
            let row = (y * full_width + self.x0) as usize * per_pixel;
            out.extend_from_slice(&data[row..row + self.width() as usize * per_pixel]);
        }
        out
    }

    /// A full `width × height` buffer holding `data` (the region's values) inside the region
    /// and `fill` elsewhere.
    pub fn paste<T: Copy>(&self, width: u32, height: u32, data: &[T], per_pixel: usize, fill: T) -> Vec<T> {
        let mut out = vec![fill; width as usize * height as usize * per_pixel];
        let rw = self.width() as usize * per_pixel;
        for (i, y) in (self.y0..self.y1).enumerate() {
            let row = (y * width + self.x0) as usize * per_pixel;
            out[row..row + rw].copy_from_slice(&data[i * rw..(i + 1) * rw]);
        }
        out
    }

    /// Sets everything outside the region to `fill`.
    pub fn keep<T: Copy>(&self, width: u32, height: u32, data: &[T], per_pixel: usize, fill: T) -> Vec<T> {
        self.paste(width, height, &self.crop(width, data, per_pixel), per_pixel, fill)
    }
}

/// Where a task's objects stand: an axis-aligned box in the robot's base frame (the table
/// region the objects are placed in, grown by the objects' reach and height). Stored with the
/// reference so that a policy's evaluation and deployment look where its training looked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    pub min: [f64; 3],
    pub max: [f64; 3],
    /// Where the task's own object stands (the centre of its boxes over the same placements),
    /// for the one-instance mask rule `Instance::Nearest`; absent in references made before
    /// it existed (the box's centre stands in) and left out of the file then.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus: Option<[f64; 3]>,
    /// Where each of the task's other objects (its props) stands: the box round its boxes over
    /// the same placements, `[min, max]`, for `Instance::Objects`; absent in references made
    /// before it existed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub props: Vec<[[f64; 3]; 2]>,
}

/// The 8 corners of the axis-aligned box `[lo, hi]`.
pub fn box_corners(lo: [f64; 3], hi: [f64; 3]) -> [Point3<f64>; 8] {
    std::array::from_fn(|i| {
        let c = |axis: usize| if i >> axis & 1 == 0 { lo[axis] } else { hi[axis] };
        Point3::new(c(0), c(1), c(2))
    })
}

/// The image rectangle holding the projection of the box `[lo, hi]` (the whole image when a
/// corner lies behind the camera, where the projection is unbounded).
fn box_roi(lo: [f64; 3], hi: [f64; 3], camera: &Camera, width: u32, height: u32) -> Roi {
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for corner in box_corners(lo, hi) {
        let Some(p) = camera.project(&corner) else { return Roi::full(width, height) };
        (u0, v0, u1, v1) = (u0.min(p.u), v0.min(p.v), u1.max(p.u), v1.max(p.v));
    }
    let clip = |v: f64, n: u32| v.clamp(0.0, n as f64);
    let r = Roi { x0: clip(u0.floor(), width) as u32, y0: clip(v0.floor(), height) as u32, x1: clip(u1.ceil(), width) as u32, y1: clip(v1.ceil(), height) as u32 };
    if r.is_empty() { Roi::EMPTY } else { r }
}

impl Workspace {
    /// The image rectangle holding the box's projection (`box_roi`).
    pub fn roi(&self, camera: &Camera, width: u32, height: u32) -> Roi {
        box_roi(self.min, self.max, camera, width, height)
    }

    /// Each prop's rectangle (its box projected) and pixel (the box's centre projected), for
    /// `Instance::Objects`; a prop whose centre is behind the camera is left out.
    pub fn prop_regions(&self, camera: &Camera, width: u32, height: u32) -> Vec<(Roi, [f32; 2])> {
        self.props
            .iter()
            .filter_map(|&[lo, hi]| {
                let c = camera.project(&Point3::new(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])))?;
                Some((box_roi(lo, hi, camera, width, height), [c.u as f32, c.v as f32]))
            })
            .collect()
    }

    /// The pixel the task's object is expected at: `focus` (or the box's centre) projected;
    /// `None` behind the camera.
    pub fn focus_pixel(&self, camera: &Camera) -> Option<[f32; 2]> {
        let c = self.focus.unwrap_or(std::array::from_fn(|k| 0.5 * (self.min[k] + self.max[k])));
        camera.project(&Point3::new(c[0], c[1], c[2])).map(|p| [p.u as f32, p.v as f32])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Intrinsics;

    #[test]
    fn crop_and_paste_round_trip_and_alignment_stays_inside() {
        let (w, h) = (10u32, 6u32);
        let data: Vec<u32> = (0..w * h * 2).collect();
        let r = Roi { x0: 2, y0: 1, x1: 5, y1: 4 };
        let c = r.crop(w, &data, 2);
        assert_eq!(c.len(), 3 * 3 * 2);
        assert_eq!(&c[..2], &[(w + 2) * 2, (w + 2) * 2 + 1]);
        let back = r.keep(w, h, &data, 2, 0);
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 2) as usize;
                assert_eq!(back[i], if r.contains(x, y) { data[i] } else { 0 });
            }
        }
        // 3 wide → 8 wide: shifted left at the right border; 3 tall in a 6-tall image → all of it.
        let a = Roi { x0: 6, y0: 1, x1: 9, y1: 4 }.aligned(8, w, h);
        assert_eq!(a, Roi { x0: 2, y0: 0, x1: 10, y1: 6 });
        assert_eq!(Roi::around(&[[3.5, 2.5]], 1, w, h), Roi { x0: 2, y0: 1, x1: 5, y1: 4 });
    }

    #[test]
    fn a_workspace_box_projects_to_the_rectangle_of_its_corners() {
        // Camera at the origin looking along +z (OpenCV axes): u = f x / z + c.
        let k = Intrinsics { width: 100, height: 80, fx: 50.0, fy: 50.0, cx: 50.0, cy: 40.0 };
        let cam = Camera { pose: crate::math::Iso::identity(), intrinsics: k, near: 0.01, far: 10.0 };
        let ws = Workspace { min: [-0.2, -0.1, 1.0], max: [0.2, 0.1, 2.0], focus: None, props: vec![] };
        // Extremes at the near face: u = 50 ± 10, v = 40 ± 5.
        assert_eq!(ws.roi(&cam, 100, 80), Roi { x0: 40, y0: 35, x1: 60, y1: 45 });
        let behind = Workspace { min: [-0.2, -0.1, -1.0], max: [0.2, 0.1, 2.0], focus: None, props: vec![] };
        assert_eq!(behind.roi(&cam, 100, 80), Roi::full(100, 80));
        // The focus (or the box's centre, (0, 0, 1.5)) projects by u = 50 + 50 x / z.
        assert_eq!(ws.focus_pixel(&cam), Some([50.0, 40.0]));
        let aimed = Workspace { focus: Some([0.3, 0.0, 1.5]), ..ws.clone() };
        assert_eq!(aimed.focus_pixel(&cam), Some([60.0, 40.0]));
        // A prop's box [0.1, 0.3] x [-0.1, 0.1] at z = 1: u in [55, 65], v in [35, 45], centre
        // (60, 40); one behind the camera is left out.
        let with_props = Workspace { props: vec![[[0.1, -0.1, 1.0], [0.3, 0.1, 1.0]], [[0.0, 0.0, -1.0], [0.1, 0.1, -1.0]]], ..ws };
        assert_eq!(with_props.prop_regions(&cam, 100, 80), vec![(Roi { x0: 55, y0: 35, x1: 65, y1: 45 }, [60.0, 40.0])]);
    }
}
