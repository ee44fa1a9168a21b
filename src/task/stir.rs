//! # Stir (prompts `hold` + `stir`)
//!
//! **Task description.** Pick up a stirring tool by its handle, dip its `stir` part into the
//! bowl below the rim and move it round the bowl at least once.
//!
//! **Randomizations.** Instance (per split); tool position uniform in `init.xy_min..xy_max`,
//! heading `params.nominal_yaw` + uniform `init.yaw`; the bowl `params.bowl_distance` away
//! along +y; the expert's speed, approach height and noise.
//!
//! **Success conditions.** `grasp` (gripper closing, both pads on the `hold` part) → `lift`
//! (centre of mass up ≥ `rubric.lift_height`) → `in_bowl` (the held head inside the bowl,
//! below its rim) → `revolution` (the held head has gone round the bowl's centre by ≥
//! `rubric.turns` turns while inside, counted only at ≥ `rubric.min_radius` from the centre)
//! = success.

use std::f64::consts::TAU;
use std::sync::Arc;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::task::TaskConfig;
use crate::types::Action;
use crate::error::Result;
use crate::math::Iso;
use crate::sim::objects::ObjectSpec;
use crate::sim::World;
use crate::task::expert::{Style, ToolGrasp, grasped, move_held, pose_placing, tool_grasp_point};
use crate::task::{TaskSpec, TaskState, required_part, sample_xy, vessel_prop};

pub struct Stir {
    cfg: TaskConfig,
}

/// The scripted expert's per-episode state.
pub struct Expert {
    tool: ToolGrasp,
    head_local: Point3<f64>,
    bowl_radius: f64,
    bowl_height: f64,
    /// Half the head's larger horizontal extent: the circle keeps it off the bowl's wall.
    head_radius: f64,
    /// Height of the head's centre while stirring: low enough to be under the rim, high
    /// enough that the dipped head clears the bowl's floor.
    stir_z: f64,
    /// Angle of the head around the bowl centre on the expert's circle.
    circle: f64,
}

impl Stir {
    pub fn new(cfg: TaskConfig) -> Result<Self> {
        cfg.require_keys(&["lift_height", "turns", "min_radius"], &["nominal_yaw", "bowl_distance", "dip_deg"])?;
        vessel_prop(&cfg, "bowl")?;
        Ok(Stir { cfg })
    }
}

impl TaskSpec for Stir {
    type Expert = Expert;

    fn config(&self) -> &TaskConfig {
        &self.cfg
    }

    fn subgoals(&self) -> &'static [&'static str] {
        &["grasp", "lift", "in_bowl", "revolution"]
    }

    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<(TaskState, Expert)> {
        let i = &self.cfg.init;
        let (x, y) = sample_xy(&self.cfg, rng);
        let yaw = self.cfg.param("nominal_yaw") + rng.random_range(i.yaw[0]..=i.yaw[1]);
        let hold_part = required_part(&self.cfg, &main, "hold")?;
        let head = required_part(&self.cfg, &main, "stir")?;
        let grasp_local = tool_grasp_point(&main, hold_part);
        let (head_local, head_half) = main.part_box(head);
        let head_radius = head_half[0].max(head_half[1]);
        let dip = self.cfg.param("dip_deg").to_radians();
        let reach_down = head_radius * dip.sin() + head_half[2] * dip.cos();
        let tool = world.add_resting(main, x, y, yaw, 0.0)?;
        let (bowl_spec, bowl_radius, bowl_height) = vessel_prop(&self.cfg, "bowl")?;
        let stir_z = (0.008 + 0.008 + reach_down).max(0.7 * bowl_height).min(bowl_height - 0.004);
        let bowl = world.add_resting(bowl_spec, x, y + self.cfg.param("bowl_distance"), 0.0, 0.0)?;
        world.step_for(0.25);
        let style = Style::sample(&self.cfg.expert, rng);
        let com_z = world.object_com(tool).z;
        Ok((TaskState {
            main: tool,
            props: vec![("bowl".into(), bowl)],
            initial: vec![world.object_pose(tool)],
            // Lifted-from height; the head's last angle round the bowl; turns accumulated.
            timers: vec![com_z, f64::NAN, 0.0],
        }, Expert { tool: ToolGrasp::new(style, grasp_local, hold_part), head_local, bowl_radius, bowl_height, head_radius, stir_z, circle: 0.0 }))
    }

    fn expert(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Result<Action> {
        Ok(self.act(world, st, ex, rng))
    }

    fn evaluate(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Result<Vec<bool>> {
        Ok(self.conditions(world, st, ex))
    }
}

impl Stir {
    fn act(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Action {
        let bowl = world.object_pose(st.prop("bowl")).translation.vector;
        let obj = world.object_pose(st.main);
        let up: Vector3<f64> = Vector3::z();
        if let Some(a) = ex.tool.pick(world, st.main, &obj, rng) {
            return a;
        }
        // Desired tool pose: its heading kept, head dipped by `dip_deg` about the tool's
        // y, head at a point of a circle inside the bowl. TCP follows through the
        // current grasp (closed loop on how the tool sits in the hand).
        let x = obj.rotation * Vector3::x();
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), x.y.atan2(x.x));
        // Ry(-a) lifts the +x end (the handle) and lowers the head.
        let dip = yaw * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -self.cfg.param("dip_deg").to_radians());
        let r = (ex.bowl_radius - ex.head_radius - 0.012).clamp(0.005, 0.45 * ex.bowl_radius);
        if ex.tool.phase == 3 {
            // Lift straight up first, clear of the table and the bowl.
            let lift = Iso::from_parts((obj.translation.vector + up * 0.15).into(), obj.rotation);
            let (a, done) = move_held(world, st.main, &lift, &ex.tool.style, 0.6, 0.01, rng);
            if done || world.object_com(st.main).z - st.timers[0] > 0.1 {
                ex.tool.phase = 4;
            }
            return a;
        }
        let (head_target, tol) = match ex.tool.phase {
            4 => (Point3::new(bowl.x + r * ex.circle.cos(), bowl.y + r * ex.circle.sin(), bowl.z + ex.bowl_height + 0.06), 0.01),
            5 => (Point3::new(bowl.x + r * ex.circle.cos(), bowl.y + r * ex.circle.sin(), bowl.z + ex.stir_z), 0.008),
            _ => {
                ex.circle += 0.15;
                (Point3::new(bowl.x + r * ex.circle.cos(), bowl.y + r * ex.circle.sin(), bowl.z + ex.stir_z), 0.0)
            }
        };
        let (a, done) = move_held(world, st.main, &pose_placing(dip, &ex.head_local, &head_target), &ex.tool.style, 0.6, tol, rng);
        if done && ex.tool.phase < 6 {
            ex.tool.phase += 1;
        }
        a
    }

    fn conditions(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Vec<bool> {
        let bowl = world.object_pose(st.prop("bowl")).translation.vector;
        let obj = world.object_pose(st.main);
        let grasp = grasped(world, st.main, ex.tool.hold_part);
        let lift = world.object_com(st.main).z - st.timers[0] >= self.cfg.rubric("lift_height");
        let head = obj * ex.head_local;
        let d = head.coords.xy() - bowl.xy();
        let inside = grasp && d.norm() < ex.bowl_radius && head.z < bowl.z + ex.bowl_height && head.z > bowl.z;
        // Accumulate the held head's angle round the bowl centre while it is inside, at least
        // `min_radius` from the centre (a wiggle on the spot turns no circle).
        let angle = d.y.atan2(d.x);
        if inside && d.norm() >= self.cfg.rubric("min_radius") {
            if st.timers[1].is_finite() {
                let mut step = angle - st.timers[1];
                step -= TAU * (step / TAU).round();
                st.timers[2] += step;
            }
            st.timers[1] = angle;
        } else {
            st.timers[1] = f64::NAN;
        }
        let revolution = st.timers[2].abs() >= self.cfg.rubric("turns") * TAU;
        vec![grasp, lift, inside, revolution]
    }
}
