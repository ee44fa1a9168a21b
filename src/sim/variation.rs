//! Applies a scene's variation knobs for one episode: materials, lighting, camera pose,
//! clutter placement, and the moving distractor's motion. Each knob draws from its own
//! generator (knob seed mixed with the episode seed).

use std::f64::consts::PI;
use std::sync::Arc;

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::SceneConfig;
use crate::config::variation::DistractorKnob;
use crate::error::Result;
use crate::math::Iso;
use crate::sim::objects::{ObjectSpec, Prim, families, prim_mesh};
use crate::sim::{ObjectId, World};

fn knob_rng(knob_seed: u64, episode_seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(knob_seed ^ episode_seed.wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// The scene as this episode sees it: background, table, lighting and camera varied.
pub fn apply(scene: &SceneConfig, episode_seed: u64) -> SceneConfig {
    let mut s = scene.clone();
    let v = &scene.variation;
    if let Some(k) = &v.background {
        let mut r = knob_rng(k.seed, episode_seed);
        s.background.wall = k.choices[r.random_range(0..k.choices.len())];
    }
    if let Some(k) = &v.table {
        let mut r = knob_rng(k.seed, episode_seed);
        s.table.material = k.choices[r.random_range(0..k.choices.len())];
    }
    if let Some(k) = &v.lighting {
        let mut r = knob_rng(k.seed, episode_seed);
        let preset = &k.presets[r.random_range(0..k.presets.len())];
        s.lighting.ambient = preset.ambient;
        let scale = r.random_range(k.intensity_scale[0]..=k.intensity_scale[1]);
        s.lighting.lights = preset
            .lights
            .iter()
            .map(|l| {
                let mut l = *l;
                for d in &mut l.direction {
                    *d += r.random_range(-1.0..=1.0) * k.direction_jitter;
                }
                l.intensity *= scale;
                l
            })
            .collect();
    }
    if let Some(k) = &v.camera {
        let mut r = knob_rng(k.seed, episode_seed);
        for e in &mut s.camera.eye {
            *e += r.random_range(-1.0..=1.0) * k.eye_jitter;
        }
        for t in &mut s.camera.target {
            *t += r.random_range(-1.0..=1.0) * k.target_jitter;
        }
    }
    s
}

/// Radius of an object's footprint around its origin (collision geometry, x-y).
fn footprint(spec: &ObjectSpec) -> f64 {
    spec.parts
        .iter()
        .flat_map(|p| &p.geoms)
        .filter(|g| g.collide)
        .flat_map(|g| prim_mesh(&g.prim).transformed(&g.pose).vertices.into_iter().map(|v| (v.pos[0] as f64).hypot(v.pos[1] as f64)))
        .fold(0.0, f64::max)
}

/// The shape seeds clutter instances are drawn from (far from any task file's instances;
/// `task::hygiene` refuses an unseen or novel instance in this range of a clutter family).
pub const CLUTTER_SEEDS: std::ops::Range<u64> = 50_000..60_000;

/// Places the scene's clutter around the objects already in the world, none overlapping
/// another or closer than the knob's clearance to an existing object or a `keep_out` disc
/// (`[x, y, radius]`: table the task's arm will work over). Positions that cannot be found in
/// 200 tries are skipped (deterministically).
pub fn place_clutter(world: &mut World, scene: &SceneConfig, episode_seed: u64, keep_out: &[[f64; 3]]) -> Result<Vec<ObjectId>> {
    let Some(k) = &scene.variation.clutter else { return Ok(vec![]) };
    let mut r = knob_rng(k.seed, episode_seed);
    let n = r.random_range(k.count[0]..=k.count[1]);
    let mut taken: Vec<(f64, f64, f64, bool)> = world
        .objects()
        .map(|(id, spec)| {
            let p = world.object_pose(id).translation.vector;
            (p.x, p.y, footprint(spec), true)
        })
        .chain(keep_out.iter().map(|d| (d[0], d[1], d[2], true)))
        .collect();
    let mut ids = Vec::new();
    for i in 0..n {
        let family = &k.families[r.random_range(0..k.families.len())];
        let mut spec = families::build(family, CLUTTER_SEEDS.start + r.random_range(0..CLUTTER_SEEDS.end - CLUTTER_SEEDS.start)).expect("families validated at load");
        spec.name = format!("clutter_{i}_{}", spec.name);
        let rad = footprint(&spec);
        for _ in 0..200 {
            let x = r.random_range(k.region_min[0]..=k.region_max[0]);
            let y = r.random_range(k.region_min[1]..=k.region_max[1]);
            let free = taken.iter().all(|&(ox, oy, orad, task)| {
                let gap = if task { k.clearance } else { 0.01 };
                (x - ox).hypot(y - oy) >= rad + orad + gap
            });
            if free {
                let yaw = r.random_range(-PI..PI);
                let spec = Arc::new(spec);
                let id = if k.ghost { world.add_ghost_resting(spec, x, y, yaw, scene.table.top_z)? } else { world.add_resting(spec, x, y, yaw, scene.table.top_z)? };
                world.set_hidden(id, k.late);
                ids.push(id);
                taken.push((x, y, rad, false));
                break;
            }
        }
    }
    Ok(ids)
}

/// The distractor's motion for one episode.
#[derive(Debug, Clone)]
pub struct Distractor {
    start: Vector3<f64>,
    end: Vector3<f64>,
    speed: f64,
    height: f64,
    phase: f64,
}

impl Distractor {
    pub fn sample(k: &DistractorKnob, table_top: f64, episode_seed: u64) -> Self {
        let mut r = knob_rng(k.seed, episode_seed);
        let z = table_top - k.floor_z;
        Distractor {
            start: Vector3::new(k.path_start[0], k.path_start[1], z),
            end: Vector3::new(k.path_end[0], k.path_end[1], z),
            speed: r.random_range(k.speed[0]..=k.speed[1]),
            height: r.random_range(k.height[0]..=k.height[1]),
            phase: r.random_range(0.0..1.0),
        }
    }

    /// Capsules (radius, length, pose) of the figure at time `t`: walking back and forth along
    /// its path, legs swinging, one arm waving.
    pub fn limbs(&self, t: f64) -> Vec<(Prim, Iso)> {
        let path = self.end - self.start;
        let len = path.norm().max(1e-6);
        let period = 2.0 * len / self.speed;
        let u = ((t / period + self.phase) % 1.0) * 2.0;
        let (s, dir) = if u < 1.0 { (u, path / len) } else { (2.0 - u, -path / len) };
        let feet = self.start + path * s;
        let heading = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), dir.y.atan2(dir.x));
        let h = self.height;
        let stride = (2.0 * PI * self.speed / 0.8 * t).sin() * 0.45;
        let wave = (2.0 * PI * 0.7 * t).sin() * 0.9;
        let body = Iso::from_parts(Translation3::from(feet), heading);
        let limb = |x: f64, y: f64, z: f64, pitch: f64, roll: f64, r: f64, l: f64| {
            // A limb hangs from its joint at (x, y, z), swung by `pitch` (about the body's y)
            // and `roll` (about its x).
            let rot = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
            let joint = Iso::translation(x, y, z);
            let offset = Iso::translation(0.0, 0.0, -l / 2.0 - r);
            (Prim::Capsule { radius: r, length: l }, body * joint * Iso::from_parts(Translation3::identity(), rot) * offset)
        };
        let hip = 0.5 * h;
        let shoulder = 0.8 * h;
        vec![
            (Prim::Capsule { radius: 0.13 * h / 1.7, length: 0.22 * h }, body * Iso::translation(0.0, 0.0, 0.65 * h)),
            (Prim::Sphere { radius: 0.1 * h / 1.7 }, body * Iso::translation(0.0, 0.0, 0.92 * h)),
            limb(0.0, 0.09, hip, stride, 0.0, 0.06, 0.38 * h),
            limb(0.0, -0.09, hip, -stride, 0.0, 0.06, 0.38 * h),
            limb(0.0, 0.2, shoulder, -stride * 0.6, 0.0, 0.045, 0.28 * h),
            limb(0.0, -0.2, shoulder, 0.0, -1.2 - 0.6 * wave.abs(), 0.045, 0.28 * h),
        ]
    }
}
