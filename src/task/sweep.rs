//! # Sweep (prompts `hold` + `sweep`)
//!
//! **Task description.** Pick up a brush by its handle, put its bristles on the table behind a
//! pile of debris and sweep the debris into the target zone.
//!
//! **Randomizations.** Instance (per split); debris pile centre uniform in
//! `init.xy_min..xy_max` (crumbs scattered within `params.pile_radius`); sweep direction
//! `params.nominal_direction` + uniform ±`params.direction_range`, zone `params.zone_distance`
//! ahead; the brush lying beside the pile; the expert's speed, approach height and noise.
//!
//! **Success conditions.** `grasp` (gripper closing, both pads on the `hold` part) →
//! `bristles_down` (the `sweep` part within 1 cm of the table, behind the pile) → `debris_moved`
//! (the crumbs' mean displacement ≥ `rubric.moved`) → `swept` (≥ `rubric.swept_fraction` of
//! the crumbs inside the zone) = success.

use std::sync::Arc;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::task::TaskConfig;
use crate::env::Action;
use crate::error::Result;
use crate::sim::objects::{ObjectSpec, Prim, families};
use crate::sim::{ObjectId, World};
use crate::task::expert::{Style, grasp_phases, tool_grasp_point, grasp_rotation, grasped, move_held, pose_placing};
use crate::task::{Task, TaskState, prop, required_part, sample_xy};

pub struct Sweep {
    cfg: TaskConfig,
}

struct Expert {
    style: Style,
    phase: u8,
    wait: usize,
    grasp_local: Point3<f64>,
    hold_part: usize,
    head_local: Point3<f64>,
    head_half: [f64; 3],
    /// Sweep direction (unit, horizontal) and where the pile started.
    dir: Vector3<f64>,
    pile: Vector3<f64>,
    crumbs: Vec<ObjectId>,
    crumb_start: Vec<Vector3<f64>>,
    zone_half: f64,
}


impl Sweep {
    pub fn new(cfg: TaskConfig) -> Result<Self> {
        cfg.require_keys(
            &["moved", "swept_fraction"],
            &["nominal_direction", "direction_range", "zone_distance", "pile_radius", "crumbs"],
        )?;
        prop(&cfg, "zone")?;
        Ok(Sweep { cfg })
    }
}

impl Task for Sweep {
    fn config(&self) -> &TaskConfig {
        &self.cfg
    }

    fn subgoals(&self) -> &'static [&'static str] {
        &["grasp", "bristles_down", "debris_moved", "swept"]
    }

    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<TaskState> {
        let i = &self.cfg.init;
        let (px, py) = sample_xy(&self.cfg, rng);
        let pile = Vector3::new(px, py, 0.0);
        let phi = self.cfg.param("nominal_direction") + rng.random_range(-self.cfg.param("direction_range")..=self.cfg.param("direction_range"));
        let dir = Vector3::new(phi.cos(), phi.sin(), 0.0);
        let hold_part = required_part(&self.cfg, &main, "hold")?;
        let head = required_part(&self.cfg, &main, "sweep")?;
        let grasp_local = tool_grasp_point(&main, hold_part);
        let (head_local, head_half) = main.part_box(head);
        // The brush lies 13 cm to the right of the sweep direction (towards the robot when
        // sweeping away from the camera), so that its handle stays within reach.
        let side = Vector3::new(-dir.y, dir.x, 0.0);
        let at = pile - side * 0.13 - dir * 0.05;
        let yaw = (-dir.y).atan2(-dir.x) + rng.random_range(i.yaw[0]..=i.yaw[1]);
        let brush = world.add_resting(main, at.x, at.y, yaw, 0.0)?;
        let zone_spec = prop(&self.cfg, "zone")?;
        let zone_half = match zone_spec.parts[0].geoms[0].prim {
            Prim::Box { half } => half[0].min(half[1]),
            _ => 0.06,
        };
        let zc = pile + dir * self.cfg.param("zone_distance");
        let zone = world.add_resting(zone_spec, zc.x, zc.y, phi, 0.0)?;
        let r = self.cfg.param("pile_radius");
        let mut crumbs = Vec::new();
        for k in 0..self.cfg.param("crumbs") as usize {
            let mut spec = families::build("debris", k as u64 + 100 * (rng.random_range(0..1000u64))).expect("debris family");
            spec.name = format!("crumb_{k}");
            let (a, d) = (rng.random_range(0.0..std::f64::consts::TAU), r * rng.random_range(0.0f64..1.0).sqrt());
            crumbs.push(world.add_resting(Arc::new(spec), pile.x + d * a.cos(), pile.y + d * a.sin(), a, 0.0)?);
        }
        world.step_for(0.25);
        let crumb_start = crumbs.iter().map(|&c| world.object_pose(c).translation.vector).collect();
        let style = Style::sample(&self.cfg.expert, rng);
        Ok(TaskState {
            main: brush,
            props: vec![("zone".into(), zone)],
            initial: vec![world.object_pose(brush)],
            expert: Box::new(Expert { style, phase: 0, wait: 0, grasp_local, hold_part, head_local, head_half, dir, pile, crumbs, crumb_start, zone_half }),
            timers: vec![],
        })
    }

    fn expert(&self, world: &World, st: &mut TaskState, rng: &mut ChaCha8Rng) -> Action {
        let zone = world.object_pose(st.prop("zone")).translation.vector;
        let ex: &mut Expert = st.expert.downcast_mut().expect("sweep expert state");
        let obj = world.object_pose(st.main);
        let rot = grasp_rotation(world, obj.rotation * Vector3::y());
        let grasp = obj * ex.grasp_local;
        if ex.phase < 3 {
            return grasp_phases(world, &mut ex.phase, &mut ex.wait, grasp, rot, 0.0, &ex.style, rng);
        }
        match ex.phase {
            _ => {
                // The brush's head leads along the sweep direction (its -x points along `dir`),
                // bristles flat on the table; the TCP follows through the current grasp.
                let heading = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (-ex.dir.y).atan2(-ex.dir.x));
                let low = ex.head_half[2] + 0.002;
                let behind = ex.pile - ex.dir * (ex.head_half[0] + self.cfg.param("pile_radius") + 0.025);
                let end = zone + ex.dir * (0.3 * ex.zone_half) - ex.dir * ex.head_half[0];
                let (head_target, tol) = match ex.phase {
                    3 => (Point3::new(behind.x, behind.y, low + 0.05), 0.01),
                    4 => (Point3::new(behind.x, behind.y, low), 0.005),
                    5 => (Point3::new(end.x, end.y, low), 0.01),
                    _ => (Point3::new(end.x, end.y, low + 0.06), 0.01),
                };
                let (a, done) = move_held(world, st.main, &pose_placing(heading, &ex.head_local, &head_target), &ex.style, 0.6, tol, rng);
                if done && ex.phase < 6 {
                    ex.phase += 1;
                }
                a
            }
        }
    }

    fn evaluate(&self, world: &World, st: &mut TaskState) -> Vec<bool> {
        let zone = world.object_pose(st.prop("zone"));
        let ex: &Expert = st.expert.downcast_ref().expect("sweep expert state");
        let obj = world.object_pose(st.main);
        let grasp = grasped(world, st.main, ex.hold_part);
        let head = obj * ex.head_local;
        let behind_pile = (head.coords - ex.pile).dot(&ex.dir) < 0.0;
        // Bristles put down by the robot: only while held (the brush starts lying on the table).
        let down = grasp && head.z - ex.head_half[2] < 0.01 && behind_pile;
        let n = ex.crumbs.len() as f64;
        let moved = ex.crumbs.iter().zip(&ex.crumb_start).map(|(&c, p0)| (world.object_pose(c).translation.vector - p0).norm()).sum::<f64>() / n;
        let inside = ex
            .crumbs
            .iter()
            .filter(|&&c| {
                let l = zone.inverse_transform_point(&world.object_pose(c).translation.vector.into());
                l.x.abs() <= ex.zone_half && l.y.abs() <= ex.zone_half && l.z.abs() < 0.03
            })
            .count() as f64;
        vec![grasp, down, moved >= self.cfg.rubric("moved"), inside >= self.cfg.rubric("swept_fraction") * n]
    }
}
