//! The robot's side camera: a `FrameSource` gives RGB frames (and, from the simulator alone,
//! ground truth), and a calibration file gives the pinhole model in the robot base, the same
//! `render::Camera` the simulator renders with, so the end-effector keypoints are projected
//! exactly as in simulation.
//!
//! Sources: `replay:<dir>` (the PNG files of a directory in name order, for tests and offline
//! runs; with `<name>.depth.png` beside a frame, its aligned depth), `sim` (the emulated
//! scene's renderer, `real::sim_robot`), `v4l2:<device>` (a live camera, `real::v4l2`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::{Check, load_toml};
use crate::real::depth::{DepthCalibration, check_intrinsics, check_pose, pose};
use crate::types::GroundTruth;
use crate::error::{Error, Result};
use crate::types::frame::read_depth_png;
use crate::types::{Camera, Frame, Intrinsics};

/// What a colour-only camera answers a policy that reads depth.
pub fn colour_only(camera: &str) -> Error {
    Error::Runtime(format!("camera {camera} gives colour only, and the policy reads its keypoints' depth (a `depth` policy, the default): use a depth camera, or a policy trained with `--no-depth`"))
}

pub trait FrameSource: Send {
    /// The next frame; `truth` asks for ground truth, which only a simulated camera has, and
    /// `depth` for a depth image beside the colour one (`Frame::depth`).
    fn grab(&mut self, truth: bool, depth: bool) -> Result<(Frame, Option<GroundTruth>)>;
    fn name(&self) -> String;
}

/// A calibration file: the camera pose in the robot base (OpenCV axes) and, in its
/// `[intrinsics]` table, the pinhole model (`width, height, fx, fy, cx, cy` in pixels); for a
/// live depth camera, a `[depth]` table (`real::depth::DepthCalibration`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Camera origin in the base frame (m).
    pub translation: [f64; 3],
    /// Camera orientation in the base frame as a unit quaternion (w, x, y, z).
    pub rotation_wxyz: [f64; 4],
    #[serde(default = "near")]
    pub near: f64,
    #[serde(default = "far")]
    pub far: f64,
    pub intrinsics: Intrinsics,
    /// A depth sensor beside the colour camera (`v4l2:<colour>+<depth>`), registered to it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<DepthCalibration>,
}

fn near() -> f64 {
    0.05
}

fn far() -> f64 {
    10.0
}

impl Calibration {
    pub fn from_camera(c: &Camera) -> Self {
        let q = c.pose.rotation;
        let t = c.pose.translation.vector;
        Calibration { translation: [t.x, t.y, t.z], rotation_wxyz: [q.w, q.i, q.j, q.k], near: c.near, far: c.far, intrinsics: c.intrinsics, depth: None }
    }

    pub fn load(path: &Path) -> Result<Self> {
        let c: Calibration = load_toml(path)?;
        let ck = Check { path };
        check_intrinsics(path, "", &c.intrinsics)?;
        ck.positive("near", c.near)?;
        ck.positive("far", c.far)?;
        check_pose(path, "", &c.translation, &c.rotation_wxyz)?;
        if let Some(d) = &c.depth {
            d.check(path)?;
        }
        if c.far <= c.near {
            return Err(Error::invalid(path, "far", "must exceed near"));
        }
        Ok(c)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let text = toml::to_string(self).map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
        std::fs::write(path, format!("# afford2act camera calibration: intrinsics (px) and camera pose in the robot base (OpenCV axes)\n{text}")).map_err(|e| Error::io(path, e))
    }

    pub fn camera(&self) -> Camera {
        Camera { intrinsics: self.intrinsics, pose: pose(&self.translation, &self.rotation_wxyz), near: self.near, far: self.far }
    }
}

/// The PNG images of a directory, in file-name order; the last one repeats once they run out
/// (a still scene), unless `strict`. A frame `X.png` may have its depth beside it in
/// `X.depth.png`: 16-bit grayscale in millimetres along the optical axis, 0 where the sensor
/// has no reading, registered to the colour image pixel for pixel (what a RealSense's
/// depth-aligned-to-colour stream gives, and ROS's `aligned_depth_to_color` images saved as
/// PNG). A policy that reads depth needs it for every frame it replays.
pub struct ReplaySource {
    files: Vec<PathBuf>,
    next: usize,
    pub strict: bool,
}

impl ReplaySource {
    pub fn open(dir: &Path) -> Result<Self> {
        let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
        let mut files: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")) && !is_depth_image(p)).collect();
        files.sort();
        if files.is_empty() {
            return Err(Error::Runtime(format!("{}: no .png frames to replay", dir.display())));
        }
        Ok(ReplaySource { files, next: 0, strict: false })
    }

    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

/// Whether `path` is a depth image (`X.depth.png`, read with its frame `X.png`), not a frame.
fn is_depth_image(path: &Path) -> bool {
    path.file_stem().and_then(|s| s.to_str()).is_some_and(|s| s.to_ascii_lowercase().ends_with(".depth"))
}

/// Reads an 8-bit RGB or RGBA PNG as a frame without buffers.
pub fn read_png(path: &Path) -> Result<Frame> {
    let bad = |m: String| Error::Parse { path: path.to_path_buf(), message: m };
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().map_err(|e| bad(format!("not a readable PNG ({e})")))?;
    let mut buf = vec![0u8; reader.output_buffer_size().ok_or_else(|| bad("image too large".into()))?];
    let info = reader.next_frame(&mut buf).map_err(|e| bad(format!("not a readable PNG ({e})")))?;
    let (w, h) = (info.width, info.height);
    let px = (w * h) as usize;
    let rgb = match info.color_type {
        png::ColorType::Rgb => buf[..3 * px].to_vec(),
        png::ColorType::Rgba => buf[..4 * px].chunks(4).flat_map(|c| [c[0], c[1], c[2]]).collect(),
        png::ColorType::Grayscale => buf[..px].iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf[..2 * px].chunks(2).flat_map(|c| [c[0], c[0], c[0]]).collect(),
        other => return Err(bad(format!("colour type {other:?} is not supported"))),
    };
    Ok(Frame { width: w, height: h, rgb, depth: Vec::new(), instance_id: Vec::new(), part_id: Vec::new(), surface_coord: Vec::new() })
}

impl FrameSource for ReplaySource {
    fn grab(&mut self, _truth: bool, depth: bool) -> Result<(Frame, Option<GroundTruth>)> {
        if self.next >= self.files.len() {
            if self.strict {
                return Err(Error::Runtime(format!("replay: the {} frames ran out", self.files.len())));
            }
            self.next = self.files.len() - 1;
        }
        let path = &self.files[self.next];
        let mut f = read_png(path)?;
        if depth {
            let d = path.with_extension("depth.png");
            if !d.exists() {
                return Err(Error::Runtime(format!("{}: the policy reads its keypoints' depth (a `depth` policy, the default) and this frame has no depth image beside it ({}, 16-bit millimetres registered to the colour image); record one, or use a policy trained with `--no-depth`", path.display(), d.display())));
            }
            f.depth = read_depth_png(&d, f.width, f.height)?;
        }
        self.next += 1;
        Ok((f, None))
    }

    fn name(&self) -> String {
        format!("replay of {} frames", self.files.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Iso;

    #[test]
    fn calibration_round_trips_and_bad_fields_are_named() {
        let cam = Camera { intrinsics: Intrinsics::from_vfov(224, 224, 50.0), pose: crate::types::look_at(nalgebra::Point3::new(0.6, -0.9, 0.7), nalgebra::Point3::new(0.0, -0.3, 0.05), nalgebra::Vector3::z()), near: 0.05, far: 5.0 };
        let scratch = crate::testing::scratch();
        let dir = scratch.path().to_path_buf();
        let p = dir.join("cam.toml");
        Calibration::from_camera(&cam).save(&p).unwrap();
        let back = Calibration::load(&p).unwrap().camera();
        let x = nalgebra::Point3::new(0.1, -0.35, 0.02);
        let (a, b) = (cam.project(&x).unwrap(), back.project(&x).unwrap());
        assert!((a.u - b.u).abs() < 1e-9 && (a.v - b.v).abs() < 1e-9, "{a:?} {b:?}");
        let text = std::fs::read_to_string(&p).unwrap().replace("fx = ", "fx = -");
        std::fs::write(&p, text).unwrap();
        let e = Calibration::load(&p).unwrap_err().to_string();
        assert!(e.contains("cam.toml") && e.contains("fx"), "{e}");
        std::fs::write(&p, "translation = [0.0, 0.0, 1.0]\nrotation_wxyz = [1.0, 0.0, 0.0, 0.0]\n[intrinsics]\nwidth = 224\n").unwrap();
        let e = Calibration::load(&p).unwrap_err().to_string();
        assert!(e.contains("cam.toml") && e.contains("height"), "{e}");
        // A depth sensor's table round-trips, and its bad fields are named under `depth.`.
        let mut with = Calibration::from_camera(&cam);
        let beside = Iso::from_parts(nalgebra::Translation3::new(-0.015, 0.0, 0.001), nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.01, 0.0));
        with.depth = Some(DepthCalibration::from_pose(Intrinsics::from_vfov(160, 120, 58.0), &beside, 0.001));
        with.save(&p).unwrap();
        assert_eq!(Calibration::load(&p).unwrap(), with);
        let good = std::fs::read_to_string(&p).unwrap();
        for (from, to, field) in [("scale = 0.001", "scale = 0.0", "depth.scale"), ("rotation_wxyz = [0.99", "rotation_wxyz = [0.5", "depth.rotation_wxyz"), ("width = 160", "width = 0", "depth.intrinsics.width")] {
            assert!(good.contains(from), "{good}");
            std::fs::write(&p, good.replacen(from, to, 1)).unwrap();
            let e = Calibration::load(&p).unwrap_err().to_string();
            assert!(e.contains("cam.toml") && e.contains(field), "{field}: {e}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn replayed_frames_carry_their_depth_images_and_bad_ones_are_named() {
        let scratch = crate::testing::scratch();
        let dir = scratch.path().to_path_buf();
        crate::types::frame::write_png(&dir.join("f0.png"), 4, 3, png::ColorType::Rgb, &[90u8; 3 * 12]).unwrap();
        crate::types::frame::write_png(&dir.join("f1.png"), 4, 3, png::ColorType::Rgb, &[60u8; 3 * 12]).unwrap();
        // Depth in metres, with no reading (0) at one pixel; a millimetre apart per pixel.
        let depth: Vec<f32> = (0..12).map(|i| if i == 5 { 0.0 } else { 0.6 + 0.001 * i as f32 }).collect();
        crate::types::frame::write_depth_png(&dir.join("f0.depth.png"), 4, 3, &depth).unwrap();
        let mut src = ReplaySource::open(&dir).unwrap();
        assert_eq!(src.len(), 2, "a depth image is not a frame of its own");
        let (f, _) = src.grab(false, true).unwrap();
        assert_eq!(f.depth.len(), 12);
        for (got, want) in f.depth.iter().zip(&depth) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        // The second frame has none: named, with the file it looked for.
        let e = src.grab(false, true).unwrap_err().to_string();
        assert!(e.contains("f1.png") && e.contains("f1.depth.png") && e.contains("--no-depth"), "{e}");
        // A colour-only request never reads depth.
        let mut src = ReplaySource::open(&dir).unwrap();
        assert!(src.grab(false, false).unwrap().0.depth.is_empty());
        // An 8-bit depth image, and one of another size, are refused naming the file.
        crate::types::frame::write_png(&dir.join("f1.depth.png"), 4, 3, png::ColorType::Grayscale, &[9u8; 12]).unwrap();
        let e = read_depth_png(&dir.join("f1.depth.png"), 4, 3).unwrap_err().to_string();
        assert!(e.contains("f1.depth.png") && e.contains("16-bit"), "{e}");
        crate::types::frame::write_depth_png(&dir.join("f1.depth.png"), 3, 4, &depth).unwrap();
        let e = read_depth_png(&dir.join("f1.depth.png"), 4, 3).unwrap_err().to_string();
        assert!(e.contains("f1.depth.png") && e.contains("3x4") && e.contains("registered"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
