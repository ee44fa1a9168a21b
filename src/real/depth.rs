//! A depth sensor beside the colour camera (a RealSense's stereo pair, a time-of-flight
//! camera): its own pinhole model and its pose in the colour camera's frame, from a calibration
//! file's `[depth]` table, and the registration of its raw images to the colour image pixel for
//! pixel, which is what the policy's depth tokens read (`Frame::depth`, metres along the colour
//! camera's optical axis, 0 for no reading).
//!
//! Registration splats each depth pixel over the colour pixels its footprint covers (the box
//! of its four corners' projections, a corner's depth shared with the neighbours on the same
//! surface), keeping the nearest surface, so a colour image finer than the depth image gets no
//! holes, a sloped surface none between its pixels, and an occluded surface does not show
//! through.

use std::path::Path;

use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::config::Check;
use crate::error::{Error, Result};
use crate::math::Iso;
use crate::types::Intrinsics;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthCalibration {
    /// The depth image's pinhole model (pixels), which may differ from the colour camera's.
    pub intrinsics: Intrinsics,
    /// The depth sensor's origin in the colour camera's frame (m, OpenCV axes): a RealSense's
    /// depth-to-colour extrinsics.
    pub translation: [f64; 3],
    /// Its orientation in the colour camera's frame, a unit quaternion (w, x, y, z).
    pub rotation_wxyz: [f64; 4],
    /// Metres per raw unit (a RealSense's `depth_units`, 0.001 unless changed).
    #[serde(default = "millimetre")]
    pub scale: f64,
}

fn millimetre() -> f64 {
    0.001
}

/// Checks a pinhole model read from `path`, naming fields under `prefix` (e.g. `depth.`).
pub(crate) fn check_intrinsics(path: &Path, prefix: &str, k: &Intrinsics) -> Result<()> {
    let ck = Check { path };
    ck.positive(&format!("{prefix}intrinsics.fx"), k.fx)?;
    ck.positive(&format!("{prefix}intrinsics.fy"), k.fy)?;
    if k.width == 0 || k.height == 0 {
        return Err(Error::invalid(path, format!("{prefix}intrinsics.width"), "image size must be positive"));
    }
    ck.finite(&format!("{prefix}intrinsics.cx"), &[k.cx, k.cy])
}

/// Checks a pose (translation and unit quaternion) read from `path`.
pub(crate) fn check_pose(path: &Path, prefix: &str, translation: &[f64; 3], rotation_wxyz: &[f64; 4]) -> Result<()> {
    let ck = Check { path };
    ck.finite(&format!("{prefix}translation"), translation)?;
    ck.finite(&format!("{prefix}rotation_wxyz"), rotation_wxyz)?;
    let n = rotation_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (n - 1.0).abs() > 1e-3 {
        return Err(Error::invalid(path, format!("{prefix}rotation_wxyz"), format!("must be a unit quaternion, its norm is {n:.4}")));
    }
    Ok(())
}

pub(crate) fn pose(translation: &[f64; 3], rotation_wxyz: &[f64; 4]) -> Iso {
    let [w, x, y, z] = *rotation_wxyz;
    let [tx, ty, tz] = *translation;
    Iso::from_parts(Translation3::new(tx, ty, tz), UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
}

impl DepthCalibration {
    pub fn from_pose(intrinsics: Intrinsics, depth_in_colour: &Iso, scale: f64) -> Self {
        let q = depth_in_colour.rotation;
        let t = depth_in_colour.translation.vector;
        DepthCalibration { intrinsics, translation: [t.x, t.y, t.z], rotation_wxyz: [q.w, q.i, q.j, q.k], scale }
    }

    /// Checks the table as read from `path` (its fields named `depth.…`).
    pub fn check(&self, path: &Path) -> Result<()> {
        check_intrinsics(path, "depth.", &self.intrinsics)?;
        check_pose(path, "depth.", &self.translation, &self.rotation_wxyz)?;
        Check { path }.positive("depth.scale", self.scale)
    }

    /// The depth sensor's frame in the colour camera's frame (T_colour_depth).
    pub fn pose(&self) -> Iso {
        pose(&self.translation, &self.rotation_wxyz)
    }

    /// The raw depth image (row-major, `intrinsics` size, 0 = no reading) registered to a colour
    /// image of pinhole model `colour`: metres along the colour camera's axis, 0 where no depth
    /// pixel lands.
    pub fn register(&self, raw: &[u16], colour: &Intrinsics) -> Result<Vec<f32>> {
        let k = &self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        if raw.len() != w * h {
            return Err(Error::Runtime(format!("a depth image of {} pixels, and the calibration's depth intrinsics say {w}x{h}", raw.len())));
        }
        let t = self.pose();
        let (cw, ch) = (colour.width as usize, colour.height as usize);
        let mut out = vec![0f32; cw * ch];
        // A point of the depth image (continuous pixel coordinates, depth z) in the colour image.
        let to_colour = |u: f64, v: f64, z: f64| {
            let p = t * Point3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z);
            (p.z > 1e-6).then(|| (colour.fx * p.x / p.z + colour.cx, colour.fy * p.y / p.z + colour.cy, p.z))
        };
        let depth_at = |u: usize, v: usize| raw[v * w + u] as f64 * self.scale;
        // A pixel corner's depth on the surface: the mean of the pixels that meet there and lie
        // on one surface with `z` (within 5 %). Neighbours on a sloped surface then share their
        // corners, so their footprints tile the colour image with no sliver between them; a
        // pixel at a depth step keeps its own depth at that corner.
        let corner_depth = |cu: usize, cv: usize, z: f64| {
            let (mut sum, mut n) = (0.0, 0);
            for (pu, pv) in [(cu.wrapping_sub(1), cv.wrapping_sub(1)), (cu, cv.wrapping_sub(1)), (cu.wrapping_sub(1), cv), (cu, cv)] {
                if pu < w && pv < h {
                    let d = depth_at(pu, pv);
                    if d > 0.0 && (d - z).abs() < 0.05 * z {
                        sum += d;
                        n += 1;
                    }
                }
            }
            // The pixel itself always counts; the guard keeps a corner off the sensor's origin.
            if n == 0 { z } else { sum / n as f64 }
        };
        for v in 0..h {
            for u in 0..w {
                let z = depth_at(u, v);
                if z <= 0.0 {
                    continue;
                }
                let Some(c) = to_colour(u as f64 + 0.5, v as f64 + 0.5, z) else { continue };
                // The footprint's box over its four corners (a rotated or keystoned pixel is no
                // longer axis-aligned).
                let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
                for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let (cu, cv) = (u + du, v + dv);
                    if let Some(p) = to_colour(cu as f64, cv as f64, corner_depth(cu, cv, z)) {
                        (lo, hi) = ((lo.0.min(p.0), lo.1.min(p.1)), (hi.0.max(p.0), hi.1.max(p.1)));
                    }
                }
                // The colour pixels whose centres lie in the box (pixel i covers [i, i+1)).
                let span = |lo: f64, hi: f64, n: usize| {
                    let first = (lo - 0.5).ceil().max(0.0);
                    let last = (hi - 0.5).floor().min(n as f64 - 1.0);
                    (first <= last).then(|| (first as usize, last as usize))
                };
                let (Some((x0, x1)), Some((y0, y1))) = (span(lo.0, hi.0, cw), span(lo.1, hi.1, ch)) else { continue };
                let d = c.2 as f32;
                for y in y0..=y1 {
                    for cell in &mut out[y * cw + x0..=y * cw + x1] {
                        if *cell == 0.0 || d < *cell {
                            *cell = d;
                        }
                    }
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k(w: u32, h: u32, f: f64) -> Intrinsics {
        Intrinsics { width: w, height: h, fx: f, fy: f, cx: w as f64 / 2.0, cy: h as f64 / 2.0 }
    }

    #[test]
    fn a_coincident_sensor_gives_its_own_depth_in_metres() {
        let cal = DepthCalibration::from_pose(k(8, 6, 10.0), &Iso::identity(), 0.001);
        let raw: Vec<u16> = (0..48).map(|i| if i == 7 { 0 } else { 500 + i as u16 }).collect();
        let out = cal.register(&raw, &k(8, 6, 10.0)).unwrap();
        for (i, (&got, &r)) in out.iter().zip(&raw).enumerate() {
            assert!((got - r as f32 * 0.001).abs() < 1e-6, "pixel {i}: {got} from {r}");
        }
        assert!(cal.register(&raw[..40], &k(8, 6, 10.0)).unwrap_err().to_string().contains("8x6"));
    }

    /// A wall 1 m ahead, the depth sensor 5 cm to the colour camera's left (its -x) with the same
    /// field of view: in the colour image the wall is still 1 m away, and the sensor's view ends
    /// f · b / z = 80 · 0.05 / 1 = 4 colour pixels short of the right edge. The colour image has
    /// twice the depth image's resolution and no holes elsewhere.
    #[test]
    fn a_wall_seen_from_a_shifted_sensor_lands_shifted_without_holes() {
        let depth_in_colour = Iso::translation(-0.05, 0.0, 0.0);
        let cal = DepthCalibration::from_pose(k(40, 30, 40.0), &depth_in_colour, 0.001);
        let out = cal.register(&vec![1000u16; 1200], &k(80, 60, 80.0)).unwrap();
        for y in 0..60 {
            for x in 0..80 {
                let d = out[y * 80 + x];
                if x < 76 {
                    assert!((d - 1.0).abs() < 1e-6, "({x}, {y}) = {d}");
                } else {
                    assert_eq!(d, 0.0, "({x}, {y}) lies past the sensor's right edge");
                }
            }
        }
    }

    #[test]
    fn the_nearer_surface_wins_where_two_land_on_one_pixel() {
        // Two depth pixels, 0.5 m and 1 m, whose footprints both cover the one pixel of a coarser
        // colour image: the nearer is kept, whatever the order.
        let cal = DepthCalibration::from_pose(k(2, 1, 1.0), &Iso::identity(), 0.001);
        let out = cal.register(&[500, 1000], &k(1, 1, 0.5)).unwrap();
        assert!((out[0] - 0.5).abs() < 1e-6, "{out:?}");
        let out = cal.register(&[1000, 500], &k(1, 1, 0.5)).unwrap();
        assert!((out[0] - 0.5).abs() < 1e-6, "{out:?}");
    }
}
