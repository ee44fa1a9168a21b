//! What one render returns: colour plus the ground-truth buffers the oracle perception backend
//! and the learned models' training read. Row-major, row 0 at the top.

use std::path::Path;

use crate::error::{Error, Result};

/// `instance_id` 0 and `part_id` 0 mean "nothing drawn here" (background).
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    /// Metric depth along the optical axis (m); 0 where nothing was drawn.
    pub depth: Vec<f32>,
    pub instance_id: Vec<u16>,
    pub part_id: Vec<u16>,
    /// Point coordinates in its part's canonical frame, normalised to [0, 1]^3.
    pub surface_coord: Vec<[f32; 3]>,
}

impl Frame {
    /// A 0 × 0 frame: what an observation holds when nothing was rendered.
    pub fn empty() -> Self {
        Frame { width: 0, height: 0, rgb: Vec::new(), depth: Vec::new(), instance_id: Vec::new(), part_id: Vec::new(), surface_coord: Vec::new() }
    }

    pub fn index(&self, x: u32, y: u32) -> usize {
        (y * self.width + x) as usize
    }

    pub fn rgb_at(&self, x: u32, y: u32) -> [u8; 3] {
        let i = 3 * self.index(x, y);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    pub fn has_buffers(&self) -> bool {
        !self.depth.is_empty()
    }

    pub fn save_rgb(&self, path: &Path) -> Result<()> {
        write_png(path, self.width, self.height, png::ColorType::Rgb, &self.rgb)
    }

    /// Depth as grey (near = bright), instance and part ids as distinct colours, for viewing;
    /// and the metric depth as `<stem>.depth.png` (16-bit millimetres), the replay format.
    pub fn save_buffers(&self, stem: &Path) -> Result<Vec<std::path::PathBuf>> {
        if !self.has_buffers() {
            return Err(Error::Runtime("frame was rendered without buffers".into()));
        }
        let (lo, hi) = self.depth.iter().filter(|d| **d > 0.0).fold((f32::MAX, 0.0f32), |(a, b), &d| (a.min(d), b.max(d)));
        let depth: Vec<u8> = self
            .depth
            .iter()
            .map(|&d| if d <= 0.0 { 0 } else { (255.0 * (1.0 - (d - lo) / (hi - lo).max(1e-6)) * 0.85 + 38.0) as u8 })
            .collect();
        let ids = |v: &[u16]| -> Vec<u8> { v.iter().flat_map(|&i| id_colour(i)).collect() };
        let surf: Vec<u8> = self.surface_coord.iter().flat_map(|c| c.map(|x| (x.clamp(0.0, 1.0) * 255.0) as u8)).collect();
        let mut out = Vec::new();
        for (suffix, kind, data) in [
            ("depth", png::ColorType::Grayscale, depth),
            ("instance", png::ColorType::Rgb, ids(&self.instance_id)),
            ("part", png::ColorType::Rgb, ids(&self.part_id)),
            ("surface", png::ColorType::Rgb, surf),
        ] {
            let name = format!("{}_{suffix}.png", stem.file_stem().and_then(|s| s.to_str()).unwrap_or("frame"));
            let p = stem.with_file_name(name);
            write_png(&p, self.width, self.height, kind, &data)?;
            out.push(p);
        }
        // The metric depth as a replayed camera reads it (`real::camera::ReplaySource`).
        let p = stem.with_extension("depth.png");
        write_depth_png(&p, self.width, self.height, &self.depth)?;
        out.push(p);
        Ok(out)
    }
}

/// A stable, well-spread colour per id (0 = black).
pub fn id_colour(id: u16) -> [u8; 3] {
    if id == 0 {
        return [0, 0, 0];
    }
    let h = (id as u32).wrapping_mul(2_654_435_761);
    [(h >> 24) as u8 | 0x40, (h >> 16) as u8 | 0x40, (h >> 8) as u8 | 0x40]
}

pub fn write_png(path: &Path, width: u32, height: u32, color: png::ColorType, data: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(color);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
    w.write_image_data(data).map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))?;
    Ok(())
}

/// Reads a 16-bit grayscale depth PNG in millimetres as metres, checking it against the
/// colour frame's size.
pub fn read_depth_png(path: &Path, width: u32, height: u32) -> Result<Vec<f32>> {
    let bad = |m: String| Error::Parse { path: path.to_path_buf(), message: m };
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = png::Decoder::new(std::io::BufReader::new(file)).read_info().map_err(|e| bad(format!("not a readable PNG ({e})")))?;
    let (ct, bits) = reader.output_color_type();
    if ct != png::ColorType::Grayscale || bits != png::BitDepth::Sixteen {
        return Err(bad(format!("a depth image must be 16-bit grayscale in millimetres, this one is {bits:?}-bit {ct:?}")));
    }
    let mut buf = vec![0u8; reader.output_buffer_size().ok_or_else(|| bad("image too large".into()))?];
    let info = reader.next_frame(&mut buf).map_err(|e| bad(format!("not a readable PNG ({e})")))?;
    if (info.width, info.height) != (width, height) {
        return Err(bad(format!("the depth image is {}x{} and its colour frame {width}x{height}: it must be registered to the colour image", info.width, info.height)));
    }
    // PNG stores 16-bit samples big-endian.
    Ok(buf[..2 * (width * height) as usize].chunks(2).map(|c| u16::from_be_bytes([c[0], c[1]]) as f32 * 1e-3).collect())
}

/// Writes `depth` (m, 0 for no reading) as a 16-bit millimetre PNG, as `ReplaySource` reads it
/// (depths past 65.535 m are clipped).
pub fn write_depth_png(path: &Path, width: u32, height: u32, depth: &[f32]) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    let data: Vec<u8> = depth.iter().flat_map(|&d| ((d.max(0.0) * 1000.0).round().min(65535.0) as u16).to_be_bytes()).collect();
    let fail = |e: png::EncodingError| Error::Runtime(format!("{}: {e}", path.display()));
    enc.write_header().map_err(fail)?.write_image_data(&data).map_err(fail)
}
