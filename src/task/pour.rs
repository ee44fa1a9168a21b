//! # Pour (prompt `pour`)
//!
//! **Task description.** Grasp a vessel full of beads by its handle, lift it, bring its lip over
//! the bowl and tilt it so that the beads fall into the bowl.
//!
//! **Randomizations.** Instance (per split); vessel position uniform in `init.xy_min..xy_max`,
//! heading `params.nominal_yaw` + uniform `init.yaw`; the bowl `params.bowl_distance` away
//! across the vessel's pouring side; the expert's speed, approach height and noise.
//!
//! **Success conditions.** `grasp` (gripper closing, both pads on the `hold` part) → `lift`
//! (centre of mass up ≥ `rubric.lift_height`) → `over_bowl` (the lip within the bowl's radius,
//! above its rim) → `tilted` (the held vessel's axis ≥ `rubric.tilt_deg` from upright, lip over
//! the bowl) → `poured` (at least `rubric.poured_fraction` of the beads inside the bowl, the
//! vessel still held) = success. In that order: beads that reach the bowl before the tilt, or
//! a vessel knocked over, do not count.

use std::sync::Arc;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::task::TaskConfig;
use crate::types::Action;
use crate::error::{Error, Result};
use crate::math::Iso;
use crate::sim::objects::{ObjectSpec, families};
use crate::sim::{ObjectId, World};
use crate::task::expert::{Style, ToolGrasp, grasped, move_held, pose_placing};
use crate::task::lift::grasp_for;
use crate::task::{TaskSpec, TaskState, required_part, sample_xy, vessel_prop, vessel_size};

pub struct Pour {
    cfg: TaskConfig,
}

/// The scripted expert's per-episode state.
pub struct Expert {
    tool: ToolGrasp,
    /// Lip of the vessel (object frame): the rim point opposite the handle.
    lip: Point3<f64>,
    height: f64,
    tilt: f64,
    yaw: Option<UnitQuaternion<f64>>,
    beads: Vec<ObjectId>,
    bowl_radius: f64,
    bowl_height: f64,
}

impl Pour {
    pub fn new(cfg: TaskConfig) -> Result<Self> {
        cfg.require_keys(&["lift_height", "tilt_deg", "poured_fraction"], &["nominal_yaw", "bowl_distance", "beads", "tilt_max_deg"])?;
        vessel_prop(&cfg, "bowl")?;
        Ok(Pour { cfg })
    }

    fn beads_in_bowl(&self, world: &World, ex: &Expert, bowl: ObjectId) -> usize {
        let b = world.object_pose(bowl).translation.vector;
        ex.beads
            .iter()
            .filter(|&&id| {
                let p = world.object_pose(id).translation.vector;
                (p.xy() - b.xy()).norm() < ex.bowl_radius && p.z < b.z + ex.bowl_height + 0.01 && p.z > b.z - 0.01
            })
            .count()
    }
}

impl TaskSpec for Pour {
    type Expert = Expert;

    fn config(&self) -> &TaskConfig {
        &self.cfg
    }

    fn subgoals(&self) -> &'static [&'static str] {
        &["grasp", "lift", "over_bowl", "tilted", "poured"]
    }

    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<(TaskState, Expert)> {
        let i = &self.cfg.init;
        let (x, y) = sample_xy(&self.cfg, rng);
        let yaw = self.cfg.param("nominal_yaw") + rng.random_range(i.yaw[0]..=i.yaw[1]);
        let hold_part = required_part(&self.cfg, &main, "hold")?;
        let (inner, height) = vessel_size(&main).ok_or_else(|| Error::invalid(&self.cfg.source, "objects", format!("{} is not an open vessel", main.name)))?;
        let grasp_local = grasp_for(&main, hold_part);
        let vessel = world.add_resting(main, x, y, yaw, 0.0)?;
        // The bowl sits on the pouring side: the vessel's -x (away from the handle).
        let away = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * -Vector3::x();
        let d = self.cfg.param("bowl_distance");
        let (bowl_spec, bowl_radius, bowl_height) = vessel_prop(&self.cfg, "bowl")?;
        let bowl = world.add_resting(bowl_spec, x + d * away.x, y + d * away.y, 0.0, 0.0)?;
        // Beads fill the vessel in layers on a square grid inside its floor.
        let n = self.cfg.param("beads") as usize;
        let pitch = 0.0135;
        let reach = inner - 0.009;
        let cells: Vec<(f64, f64)> = (-4..=4)
            .flat_map(|a| (-4..=4).map(move |b| (a as f64 * pitch, b as f64 * pitch)))
            .filter(|(a, b)| a.hypot(*b) <= reach)
            .collect();
        let pose = world.object_pose(vessel);
        let mut beads = Vec::new();
        for k in 0..n {
            let (a, b) = cells[k % cells.len()];
            let z = 0.012 + 0.0125 * (k / cells.len()) as f64;
            let mut spec = families::build("particle", k as u64).expect("particle family");
            spec.name = format!("bead_{k}");
            let p = pose * Point3::new(a, b, z);
            beads.push(world.add_spec(Arc::new(spec), &Iso::translation(p.x, p.y, p.z))?);
        }
        world.step_for(0.5);
        let style = Style::sample(&self.cfg.expert, rng);
        let com_z = world.object_com(vessel).z;
        Ok((TaskState {
            main: vessel,
            props: vec![("bowl".into(), bowl)],
            initial: vec![world.object_pose(vessel)],
            timers: vec![com_z],
        }, Expert {
                tool: ToolGrasp::new(style, grasp_local, hold_part),
                lip: Point3::new(-inner, 0.0, height),
                height,
                tilt: 0.0,
                yaw: None,
                beads,
                bowl_radius,
                bowl_height,
            }))
    }

    fn expert(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Result<Action> {
        Ok(self.act(world, st, ex, rng))
    }

    fn evaluate(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Result<Vec<bool>> {
        Ok(self.conditions(world, st, ex))
    }
}

impl Pour {
    fn act(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Action {
        let bowl = world.object_pose(st.prop("bowl")).translation.vector;
        let obj = world.object_pose(st.main);
        let up: Vector3<f64> = Vector3::z();
        if let Some(a) = ex.tool.pick(world, st.main, &obj, rng) {
            return a;
        }
        // Where the vessel should be: its heading kept, tilted about its own y by `tilt`,
        // lip over the bowl. The TCP goes where it sits relative to the vessel now (closed
        // loop: a hanging vessel may have swung in the hand).
        // The heading is fixed when the lift starts: once tilted, the vessel's x axis turns
        // vertical and its heading from the current pose would be noise.
        if ex.tool.phase == 3 && ex.yaw.is_none() {
            let x = obj.rotation * Vector3::x();
            ex.yaw = Some(UnitQuaternion::from_axis_angle(&Vector3::z_axis(), x.y.atan2(x.x)));
        }
        let yaw = ex.yaw.expect("heading fixed at the lift");
        let tilted = yaw * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -ex.tilt);
        // Upright, the vessel's bottom clears the bowl's rim by 3 cm; tilted, the lip sinks
        // with the vessel's height so the beads drop only a few centimetres.
        // The beads leave the lip rolling along the pour direction: the lip goes over the
        // near half of the bowl so that they land inside and roll against its far wall.
        let pour_dir = yaw * -Vector3::x();
        let near = bowl - pour_dir * (0.4 * ex.bowl_radius);
        let lip_target = Point3::new(near.x, near.y, bowl.z + ex.bowl_height + 0.02 + ex.height * ex.tilt.cos().max(0.0));
        let target = if ex.tool.phase == 3 {
            // First lift straight up, clear of the table.
            Iso::from_parts((obj.translation.vector + up * 0.15).into(), obj.rotation)
        } else {
            pose_placing(tilted, &ex.lip, &lip_target)
        };
        let (a, done) = move_held(world, st.main, &target, &ex.tool.style, 0.5, 0.01, rng);
        if ex.tool.phase == 3 && (done || world.object_com(st.main).z - st.timers[0] > 0.12) {
            ex.tool.phase = 4;
        } else if ex.tool.phase == 4 && done {
            ex.tool.phase = 5;
        } else if ex.tool.phase == 5 {
            let max = self.cfg.param("tilt_max_deg").to_radians();
            // Slower past 80°, where the beads start to run out, so that they trickle.
            let rate = if ex.tilt > 80f64.to_radians() { 0.015 } else { 0.03 };
            ex.tilt = (ex.tilt + rate).min(max);
        }
        a
    }

    fn conditions(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Vec<bool> {
        let bowl = st.prop("bowl");
        let obj = world.object_pose(st.main);
        let grasp = grasped(world, st.main, ex.tool.hold_part);
        let lift = world.object_com(st.main).z - st.timers[0] >= self.cfg.rubric("lift_height");
        let b = world.object_pose(bowl).translation.vector;
        let lip = obj * ex.lip;
        let over = (lip.coords.xy() - b.xy()).norm() < ex.bowl_radius && lip.z > b.z + ex.bowl_height;
        let tilt = (obj.rotation * Vector3::z()).angle(&Vector3::z());
        // Tilted and poured from the held vessel: a vessel knocked over does not count.
        let tilted = grasp && over && tilt >= self.cfg.rubric("tilt_deg").to_radians();
        let poured = grasp && self.beads_in_bowl(world, ex, bowl) as f64 >= self.cfg.rubric("poured_fraction") * ex.beads.len() as f64;
        vec![grasp, lift, over, tilted, poured]
    }
}
