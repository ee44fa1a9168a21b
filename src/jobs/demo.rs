//! `demo`: a scripted pick-and-hold of every object in a scene (no task, no policy), on the
//! real physics, reporting what happened: the quickest check that the simulator grasps.

use std::path::Path;
use std::time::Instant;

use nalgebra::Translation3;
use serde::Serialize;

use crate::config::SceneConfig;
use crate::error::Result;
use crate::math::Iso;
use crate::render::{Backend, Renderer};
use crate::sim::view::SceneView;
use crate::sim::{World, motion};

#[derive(Debug, Clone, Serialize)]
pub struct PickReport {
    pub object: String,
    pub start_xy: [f64; 2],
    pub reached: bool,
    pub grasped: bool,
    pub lift_m: f64,
    pub held_after_2s: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct DemoReport {
    pub scene: String,
    pub seed: u64,
    pub picks: Vec<PickReport>,
    pub sim_seconds: f64,
    pub physics_steps: u64,
    pub wall_seconds: f64,
    /// Camera frames written (empty without `frames`).
    pub frames: Vec<String>,
}

/// Jitters each object by up to ±3 cm (seeded), then picks each in turn: above, down, close,
/// lift 10 cm, hold 2 s, put it back down and open.
///
/// With `frames`, the camera view before and after is written there as PNGs.
pub fn pick_demo(scene: &SceneConfig, seed: u64, frames: Option<&Path>) -> Result<DemoReport> {
    let start = Instant::now();
    let scene = scene.with_object_jitter(seed, 0.03);
    let mut w = World::from_scene(&scene)?;
    let mut camera = match frames {
        Some(dir) => {
            let mut r = Renderer::new(Backend::Auto)?;
            let view = SceneView::new(&mut r, &w);
            Some((r, view, dir.to_path_buf()))
        }
        None => None,
    };
    let mut written = Vec::new();
    let mut snap = |w: &World, name: &str, written: &mut Vec<String>| -> Result<()> {
        if let Some((r, view, dir)) = camera.as_mut() {
            let f = r.render(&view.render_scene(w), &w.scene().camera.camera(), false)?;
            let p = dir.join(name);
            f.save_rgb(&p)?;
            written.push(p.display().to_string());
        }
        Ok(())
    };
    snap(&w, "start.png", &mut written)?;
    let down = w.tcp_pose().rotation;
    let at = |x: f64, y: f64, z: f64| Iso::from_parts(Translation3::new(x, y, z), down);
    let mut picks = Vec::new();
    for o in &scene.objects {
        let id = w.object_id(&o.name).expect("scene objects are in the world");
        let c = w.object_pose(id).translation.vector;
        let grasp_z = c.z.max(0.02);
        let reached = motion::move_tcp(&mut w, &at(c.x, c.y, grasp_z + 0.1), 0.0, 0.003, 80)?
            && motion::move_tcp(&mut w, &at(c.x, c.y, grasp_z), 0.0, 0.003, 80)?;
        motion::hold(&mut w, 1.0, 1.0)?;
        let grasped = w.pad_contacts(id).iter().all(|&c| c);
        motion::move_tcp(&mut w, &at(c.x, c.y, grasp_z + 0.12), 1.0, 0.003, 80)?;
        let lift_m = w.object_pose(id).translation.z - c.z;
        motion::hold(&mut w, 1.0, 2.0)?;
        let held_after_2s = w.object_pose(id).translation.z - c.z >= 0.1;
        snap(&w, &format!("{}_held.png", o.name), &mut written)?;
        motion::move_tcp(&mut w, &at(c.x, c.y, grasp_z + 0.005), 1.0, 0.003, 80)?;
        motion::hold(&mut w, 0.0, 0.8)?;
        motion::move_tcp(&mut w, &at(c.x, c.y, grasp_z + 0.1), 0.0, 0.003, 80)?;
        picks.push(PickReport { object: o.name.clone(), start_xy: [c.x, c.y], reached, grasped, lift_m, held_after_2s });
    }
    Ok(DemoReport {
        scene: scene.name.clone(),
        seed,
        picks,
        sim_seconds: w.time(),
        physics_steps: w.steps(),
        wall_seconds: start.elapsed().as_secs_f64(),
        frames: written,
    })
}

/// `demo`: runs `pick_demo` and prints it (and writes it as JSON to `json`).
pub fn run(scene: &Path, seed: u64, json: Option<&Path>, frames: Option<&Path>) -> Result<()> {
    let scene = SceneConfig::load(scene)?;
    let report = pick_demo(&scene, seed, frames)?;
    for p in &report.picks {
        println!(
            "{:<12} at ({:+.3}, {:+.3}): reached {}, grasped {}, lifted {:.3} m, held after 2 s: {}",
            p.object, p.start_xy[0], p.start_xy[1], p.reached, p.grasped, p.lift_m, p.held_after_2s
        );
    }
    println!(
        "simulated {:.1} s ({} physics steps at {:.0} Hz) in {:.2} s wall",
        report.sim_seconds,
        report.physics_steps,
        report.physics_steps as f64 / report.sim_seconds.max(1e-9),
        report.wall_seconds
    );
    for f in &report.frames {
        println!("camera frame: {f}");
    }
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&report).map_err(|e| crate::Error::Runtime(e.to_string()))?;
        std::fs::write(path, text + "\n").map_err(|e| crate::Error::io(path, e))?;
        println!("report: {}", path.display());
    }
    Ok(())
}
