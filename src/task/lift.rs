//! # Lift (prompt `hold`)
//!
//! **Task description.** Grasp the object by its `hold` part (a mug's or a teapot's handle)
//! and lift it off the table.
//!
//! **Randomizations.** Instance (per split); position uniform in `init.xy_min..xy_max`;
//! heading `params.nominal_yaw` + uniform `init.yaw`; the expert's speed, approach height and
//! command noise.
//!
//! **Success conditions.** Sub-goals, each latched on its own: `reach` (TCP within
//! `rubric.reach_dist` of the handle's grasp point) → `grasp` (gripper closing, both pads on the `hold`
//! part) → `lift` (centre of mass raised ≥ `rubric.lift_height`) → `held` (lifted and grasped for
//! `rubric.hold_seconds` without interruption) = success.

use std::sync::Arc;

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::task::TaskConfig;
use crate::types::Action;
use crate::error::Result;
use crate::math::Iso;
use crate::sim::objects::{ObjectSpec, Prim};
use crate::sim::World;
use crate::task::expert::{Style, grasp_phases, grasp_rotation, grasped, toward};
use crate::task::{TaskSpec, TaskState, required_part, sample_xy};

pub struct Lift {
    cfg: TaskConfig,
}

/// The scripted expert's per-episode state.
pub struct Expert {
    style: Style,
    phase: u8,
    wait: usize,
    grasp_local: Point3<f64>,
    /// Gripper command while approaching: open.
    pregrasp: f64,
    hold_part: usize,
    lift_target: Option<Iso>,
}

/// Where the pads close on a handle, in the object frame, and the bar's thickness: the outer
/// bar of the `hold` part at its mid-height, pinched from both sides of the handle's plane.
/// From the part's collision geometry, so it works for any instance of any family with a side
/// handle on +x.
pub fn grasp_point(spec: &ObjectSpec, part: usize) -> (Point3<f64>, f64) {
    let (p, tube, _) = handle_bar(spec, part);
    (p, tube)
}

/// Height of the gripper's palm above the TCP (the 2F-85 body's lowest point is 40 mm above
/// the pad centres): the grasp must keep the palm above the vessel's rim.
const PALM_CLEARANCE: f64 = 0.04;

/// The handle's outer-bar midpoint, its thickness and its top height (object frame).
fn handle_bar(spec: &ObjectSpec, part: usize) -> (Point3<f64>, f64, f64) {
    let (c, h) = spec.part_box(part);
    // The outer bar: the part's box farthest out along x (a square bar or a deeper strap).
    let bar_x = spec.parts[part]
        .geoms
        .iter()
        .filter(|g| g.collide)
        .filter_map(|g| match g.prim {
            Prim::Box { .. } => Some(g.pose.translation.x),
            _ => None,
        })
        .fold(f64::NEG_INFINITY, f64::max);
    let x = if bar_x.is_finite() { bar_x } else { c.x + h[0] - h[1] };
    (Point3::new(x, c.y, c.z), 2.0 * h[1], c.z + h[2])
}

/// The grasp point: the bar's middle, raised if needed so the palm clears the rim, but never
/// so high that the pads (40 mm tall) leave the bar's upper half.
pub(crate) fn grasp_for(spec: &ObjectSpec, part: usize) -> Point3<f64> {
    let (mut p, _, bar_top) = handle_bar(spec, part);
    let top = spec.z_range().1;
    p.z = p.z.max(top + 0.006 - PALM_CLEARANCE).min(bar_top - 0.004);
    p
}

impl Lift {
    pub fn new(cfg: TaskConfig) -> Result<Self> {
        cfg.require_keys(&["reach_dist", "lift_height", "hold_seconds"], &["nominal_yaw"])?;
        Ok(Lift { cfg })
    }
}

impl TaskSpec for Lift {
    type Expert = Expert;

    fn config(&self) -> &TaskConfig {
        &self.cfg
    }

    fn subgoals(&self) -> &'static [&'static str] {
        &["reach", "grasp", "lift", "held"]
    }

    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<(TaskState, Expert)> {
        let i = &self.cfg.init;
        let (x, y) = sample_xy(&self.cfg, rng);
        let yaw = self.cfg.param("nominal_yaw") + rng.random_range(i.yaw[0]..=i.yaw[1]);
        let hold_part = required_part(&self.cfg, &main, "hold")?;
        let grasp_local = grasp_for(&main, hold_part);
        let pregrasp = 0.0;
        let id = world.add_resting(main, x, y, yaw, 0.0)?;
        world.step_for(0.25);
        let com_z = world.object_com(id).z;
        let style = Style::sample(&self.cfg.expert, rng);
        Ok((TaskState {
            main: id,
            props: vec![],
            initial: vec![world.object_pose(id)],
            timers: vec![0.0, com_z],
        }, Expert { style, phase: 0, wait: 0, grasp_local, pregrasp, hold_part, lift_target: None }))
    }

    fn expert(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Result<Action> {
        Ok(self.act(world, st, ex, rng))
    }

    fn evaluate(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Result<Vec<bool>> {
        Ok(self.conditions(world, st, ex))
    }
}

impl Lift {
    fn act(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Action {
        let obj = world.object_pose(st.main);
        let grasp = obj * ex.grasp_local;
        let rot = grasp_rotation(world, obj.rotation * Vector3::y());
        let up: Vector3<f64> = Vector3::z();
        // Closed on the handle while still approaching: another agent drives (DAgger), and
        // the expert goes on from the grasp (its own gripper is open in phases 0 and 1).
        if ex.phase < 2 && grasped(world, st.main, ex.hold_part) {
            ex.phase = 3;
        }
        if ex.phase < 3 {
            return grasp_phases(world, &mut ex.phase, &mut ex.wait, grasp, rot, ex.pregrasp, &ex.style, rng);
        }
        match ex.phase {
            _ => {
                // High enough that the centre of mass clears the threshold even when the object
                // swings under the handle.
                let lift = self.cfg.rubric("lift_height") + 0.1;
                let target = *ex.lift_target.get_or_insert_with(|| Iso::from_parts((world.tcp_pose().translation.vector + up * lift).into(), rot));
                // Lift gently: a hanging mug swings, and a fast start can twist it out.
                let gentle = Style { speed: ex.style.speed * 0.4, ..ex.style };
                toward(world, &target, 1.0, &gentle, 0.0, rng).0
            }
        }
    }

    fn conditions(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Vec<bool> {
        let obj = world.object_pose(st.main);
        let reach = (world.tcp_pose().translation.vector - (obj * ex.grasp_local).coords).norm() <= self.cfg.rubric("reach_dist");
        // A grasp is a closing gripper with both pads on the handle (pads brushing the handle on
        // the way down do not count).
        let grasp = grasped(world, st.main, ex.hold_part);
        // Centre of mass, not the body origin: a mug held by its handle hangs tilted.
        let lift = world.object_com(st.main).z - st.timers[1] >= self.cfg.rubric("lift_height");
        let period = 1.0 / world.robot().config.control.rate_hz;
        st.timers[0] = if lift && grasp { st.timers[0] + period } else { 0.0 };
        let held = st.timers[0] >= self.cfg.rubric("hold_seconds") - 1e-9;
        vec![reach, grasp, lift, held]
    }
}
