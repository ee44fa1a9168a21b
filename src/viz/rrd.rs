//! The rerun implementation of [`super::Recording`] (the `rerun` feature).

use std::path::{Path, PathBuf};

use re_sdk::RecordingStream;
use re_sdk_types::archetypes::{Image, LineStrips2D, LineStrips3D, Points2D, Scalars};
use re_sdk_types::components::Color;
use re_sdk_types::datatypes::{ChannelDatatype, ColorModel};

use super::StepView;
use crate::error::{Error, Result};

pub struct Recording {
    rec: RecordingStream,
    path: PathBuf,
    ee_path: Vec<[f32; 3]>,
}

fn ring(c: [f32; 2], r: f32) -> Vec<[f32; 2]> {
    (0..=24).map(|k| {
        let a = k as f32 / 24.0 * std::f32::consts::TAU;
        [c[0] + r * a.cos(), c[1] + r * a.sin()]
    }).collect()
}

impl Recording {
    pub fn create(path: &Path) -> Result<Self> {
        if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
        }
        let rec = re_sdk::RecordingStreamBuilder::new("afford2act").save(path).map_err(|e| Error::Runtime(format!("{}: cannot write a rerun recording: {e}", path.display())))?;
        Ok(Recording { rec, path: path.to_path_buf(), ee_path: Vec::new() })
    }

    fn err(&self) -> impl Fn(re_sdk::RecordingStreamError) -> Error + '_ {
        move |e| Error::Runtime(format!("{}: {e}", self.path.display()))
    }

    pub fn log_step(&mut self, v: &StepView) -> Result<()> {
        let rec = &self.rec;
        rec.set_time_sequence("step", v.step as i64);
        let f = &v.obs.frame;
        rec.log("camera/image", &Image::from_rgb24(f.rgb.clone(), [f.width, f.height])).map_err(self.err())?;
        if let Some(first) = v.agent.first_frame() {
            for (i, (h, m)) in first.heatmaps.iter().zip(&first.masks).enumerate() {
                let heat: Vec<u8> = h.data.iter().map(|&x| (x.clamp(0.0, 1.0) * 255.0) as u8).collect();
                rec.log(format!("affordance/{i}/heatmap"), &Image::from_color_model_and_bytes(heat, [h.width, h.height], ColorModel::L, ChannelDatatype::U8)).map_err(self.err())?;
                let mask: Vec<u8> = m.data.iter().map(|&b| if b { 255 } else { 0 }).collect();
                rec.log(format!("affordance/{i}/mask"), &Image::from_color_model_and_bytes(mask, [m.width, m.height], ColorModel::L, ChannelDatatype::U8)).map_err(self.err())?;
            }
        }
        if let Some(kp) = v.agent.keypoints() {
            let colours: Vec<Color> = (0..kp.points.len())
                .map(|i| match (i < kp.n_object, kp.visible[i]) {
                    (_, false) => Color::from_rgb(128, 128, 128),
                    (true, true) => Color::from_rgb(40, 200, 80),
                    (false, true) => Color::from_rgb(250, 140, 30),
                })
                .collect();
            let labels: Vec<String> = (0..kp.points.len()).map(|i| i.to_string()).collect();
            rec.log("camera/image/keypoints", &Points2D::new(kp.points.clone()).with_radii([1.5f32]).with_colors(colours).with_labels(labels)).map_err(self.err())?;
            if !v.decision.gate.is_empty() {
                let n = v.decision.gate.len() as f32;
                let rings: Vec<Vec<[f32; 2]>> = kp.points.iter().zip(&v.decision.gate).map(|(p, &w)| ring(*p, 2.0 + 4.0 * n * w)).collect();
                rec.log("camera/image/gate", &LineStrips2D::new(rings).with_colors([Color::from_rgb(230, 60, 60)])).map_err(self.err())?;
            }
        }
        self.ee_path.push(v.tcp.map(|x| x as f32));
        rec.log("world/ee_path", &LineStrips3D::new([self.ee_path.clone()])).map_err(self.err())?;
        let a = &v.decision.action;
        for (k, name) in ["dx", "dy", "dz", "rx", "ry", "rz"].iter().enumerate() {
            rec.log(format!("action/{name}"), &Scalars::new([a.ee_delta[k] as f64])).map_err(self.err())?;
        }
        rec.log("action/gripper", &Scalars::new([a.gripper as f64])).map_err(self.err())?;
        if !v.decision.gate.is_empty() {
            rec.log("policy/k_eff", &Scalars::new([v.decision.k_eff() as f64])).map_err(self.err())?;
        }
        Ok(())
    }

    /// Flushes everything to disk.
    pub fn finish(self) -> Result<()> {
        self.rec.flush_blocking().map_err(|e| Error::Runtime(format!("{}: {e}", self.path.display())))
    }
}
