//! A live V4L2/UVC camera (`--camera v4l2:/dev/video0`) through the `linuxvideo` crate: the
//! device is asked for the calibration's size in RGB3, else BGR3 or YUYV (converted here,
//! BT.601), and each `grab` dequeues the newest buffer as an RGB frame.
//!
//! A depth camera's depth node (`--camera v4l2:/dev/video4+/dev/video2`: a RealSense's or a
//! UVC time-of-flight camera's `Z16 ` stream, 16-bit little-endian units, 0 for no reading)
//! is read beside it at the size of the calibration's `[depth]` table and registered to the
//! colour image (`real::depth`). The two nodes are not hardware-synchronised: each `grab`
//! takes the next buffer of each.

use std::path::{Path, PathBuf};

use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, Device};

use crate::types::GroundTruth;
use crate::error::{Error, Result};
use crate::real::camera::FrameSource;
use crate::real::depth::DepthCalibration;
use crate::types::{Frame, Intrinsics};

pub struct V4l2Source {
    path: PathBuf,
    stream: ReadStream,
    format: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    depth: Option<DepthStream>,
}

struct DepthStream {
    path: PathBuf,
    stream: ReadStream,
    stride: usize,
    calibration: DepthCalibration,
    colour: Intrinsics,
}

/// V4L2's fourcc for 16-bit depth (`V4L2_PIX_FMT_Z16`).
const Z16: PixelFormat = PixelFormat::from_fourcc(*b"Z16 ");

/// Opens `path` for capture in one of `wanted` (the first it offers) at `width` x `height`:
/// the stream, the format and the bytes per row.
fn open_capture(path: &Path, wanted: &[PixelFormat], width: u32, height: u32) -> Result<(ReadStream, PixelFormat, usize)> {
    let e = |what: &str, err: std::io::Error| Error::Runtime(format!("camera {}: {what}: {err}", path.display()));
    let dev = Device::open(path).map_err(|x| e("cannot open", x))?;
    let formats: Vec<PixelFormat> = dev.formats(BufType::VIDEO_CAPTURE).map(|f| f.map(|f| f.pixel_format())).collect::<std::io::Result<_>>().map_err(|x| e("cannot list formats", x))?;
    let format = wanted
        .iter()
        .copied()
        .find(|f| formats.contains(f))
        .ok_or_else(|| Error::Runtime(format!("camera {}: none of {wanted:?} among its formats {formats:?}", path.display())))?;
    let capture = dev.video_capture(PixFormat::new(width, height, format)).map_err(|x| e("cannot set the format", x))?;
    let got = capture.format();
    if (got.width(), got.height()) != (width, height) {
        return Err(Error::Runtime(format!("camera {}: asked for {width}x{height}, the device gives {}x{}: calibrate at a size it supports", path.display(), got.width(), got.height())));
    }
    let stride = got.bytes_per_line() as usize;
    let stream = capture.into_stream().map_err(|x| e("cannot start streaming", x))?;
    Ok((stream, format, stride))
}

impl V4l2Source {
    pub fn open(path: &Path, width: u32, height: u32) -> Result<Self> {
        let (stream, format, stride) = open_capture(path, &[PixelFormat::RGB3, PixelFormat::BGR3, PixelFormat::YUYV], width, height)?;
        Ok(V4l2Source { path: path.to_path_buf(), stream, format, width, height, stride, depth: None })
    }

    /// Also reads the depth node `path` (Z16 at `calibration`'s size), registered to this
    /// camera's colour image of pinhole model `colour`.
    pub fn with_depth(mut self, path: &Path, calibration: DepthCalibration, colour: Intrinsics) -> Result<Self> {
        let k = &calibration.intrinsics;
        let (stream, _, stride) = open_capture(path, &[Z16], k.width, k.height)?;
        self.depth = Some(DepthStream { path: path.to_path_buf(), stream, stride, calibration, colour });
        Ok(self)
    }
}

/// A Z16 image (`stride` bytes per row, little-endian) as `w` x `h` raw depth units.
fn z16(w: usize, h: usize, stride: usize, data: &[u8]) -> Option<Vec<u16>> {
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = data.get(y * stride..y * stride + 2 * w)?;
        out.extend(row.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])));
    }
    Some(out)
}

impl DepthStream {
    /// The next depth image, registered to the colour image when `register` (else dropped,
    /// empty).
    fn grab(&mut self, register: bool) -> Result<Vec<f32>> {
        let k = &self.calibration.intrinsics;
        let (w, h, stride) = (k.width as usize, k.height as usize, self.stride);
        let raw = self
            .stream
            .dequeue(|buf| Ok(z16(w, h, stride, &buf)))
            .map_err(|e| Error::Runtime(format!("depth camera {}: no frame: {e}", self.path.display())))?
            .ok_or_else(|| Error::Runtime(format!("depth camera {}: a frame shorter than {w}x{h}", self.path.display())))?;
        if !register {
            return Ok(Vec::new());
        }
        self.calibration.register(&raw, &self.colour)
    }
}

/// One packed YUYV pair (Y0 U Y1 V) to two RGB pixels (BT.601, limited range).
fn yuyv(y: u8, u: u8, v: u8) -> [u8; 3] {
    let (c, d, e) = (y as f32 - 16.0, u as f32 - 128.0, v as f32 - 128.0);
    let px = |x: f32| x.round().clamp(0.0, 255.0) as u8;
    [px(1.164 * c + 1.596 * e), px(1.164 * c - 0.392 * d - 0.813 * e), px(1.164 * c + 2.017 * d)]
}

fn convert(format: PixelFormat, w: usize, h: usize, stride: usize, data: &[u8]) -> Option<Vec<u8>> {
    let mut rgb = Vec::with_capacity(3 * w * h);
    for y in 0..h {
        let row = data.get(y * stride..y * stride + if format == PixelFormat::YUYV { 2 * w } else { 3 * w })?;
        if format == PixelFormat::YUYV {
            for q in row.chunks_exact(4) {
                rgb.extend(yuyv(q[0], q[1], q[3]));
                rgb.extend(yuyv(q[2], q[1], q[3]));
            }
        } else if format == PixelFormat::BGR3 {
            row.chunks_exact(3).for_each(|p| rgb.extend([p[2], p[1], p[0]]));
        } else {
            rgb.extend_from_slice(row);
        }
    }
    Some(rgb)
}

impl FrameSource for V4l2Source {
    fn grab(&mut self, _truth: bool, depth: bool) -> Result<(Frame, Option<GroundTruth>)> {
        if depth && self.depth.is_none() {
            return Err(Error::Runtime(format!("{} (name its depth node too: --camera v4l2:<colour>+<depth>, with a [depth] table in the calibration)", crate::real::camera::colour_only(&self.path.display().to_string()))));
        }
        let (w, h, stride, format) = (self.width as usize, self.height as usize, self.stride, self.format);
        let rgb = self
            .stream
            .dequeue(|buf| Ok(convert(format, w, h, stride, &buf)))
            .map_err(|e| Error::Runtime(format!("camera {}: no frame: {e}", self.path.display())))?
            .ok_or_else(|| Error::Runtime(format!("camera {}: a frame shorter than {w}x{h}", self.path.display())))?;
        // The depth node is drained on every frame, so its buffers keep pace with the colour's.
        let depth = match &mut self.depth {
            Some(d) => d.grab(depth)?,
            None => Vec::new(),
        };
        Ok((Frame { width: self.width, height: self.height, rgb, depth, instance_id: Vec::new(), part_id: Vec::new(), surface_coord: Vec::new() }, None))
    }

    fn name(&self) -> String {
        match &self.depth {
            Some(d) => format!("V4L2 {} ({}x{}) with depth {}", self.path.display(), self.width, self.height, d.path.display()),
            None => format!("V4L2 {} ({}x{})", self.path.display(), self.width, self.height),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_and_bgr_rows_become_rgb_and_short_buffers_are_refused() {
        // Y = 235 with neutral chroma is white, Y = 16 black; strides may pad rows.
        let data = [235, 128, 16, 128, 0, 0, 16, 128, 235, 128, 9, 9];
        let rgb = convert(PixelFormat::YUYV, 2, 2, 6, &data).unwrap();
        assert_eq!(rgb, vec![255, 255, 255, 0, 0, 0, 0, 0, 0, 255, 255, 255]);
        assert_eq!(convert(PixelFormat::BGR3, 1, 1, 3, &[1, 2, 3]).unwrap(), vec![3, 2, 1]);
        assert!(convert(PixelFormat::RGB3, 2, 2, 6, &[0; 8]).is_none());
    }

    #[test]
    fn z16_rows_are_little_endian_units_and_short_buffers_are_refused() {
        // Two rows of two pixels, each row padded to 6 bytes.
        let data = [0xe8, 0x03, 0x00, 0x00, 7, 7, 0x01, 0x02, 0xff, 0xff, 7, 7];
        assert_eq!(z16(2, 2, 6, &data).unwrap(), vec![1000, 0, 0x0201, 0xffff]);
        assert!(z16(2, 2, 6, &data[..9]).is_none());
    }

    #[test]
    fn a_missing_device_is_an_error_naming_it() {
        let e = V4l2Source::open(Path::new("/dev/video-afford2act-missing"), 224, 224).err().expect("no such device").to_string();
        assert!(e.contains("/dev/video-afford2act-missing"), "{e}");
    }
}
