//! # Cut (prompt `cut_with`)
//!
//! **Task description.** Pick up a knife by its handle, bring the blade over the food, set it
//! in the seam and press through. The food is two halves glued face to face; the glue breaks
//! when the blade presses into the seam with at least `rubric.cut_force`.
//!
//! **Randomizations.** Instance (per split); food position uniform in `init.xy_min..xy_max`,
//! heading uniform in `init.yaw`; the knife lying `params.knife_offset` to the food's right;
//! the expert's speed, approach height and noise.
//!
//! **Success conditions.** `grasp` (gripper closing, both pads on the `hold` part) → `lift`
//! (centre of mass up ≥ `rubric.lift_height`) → `above_food` (the blade's edge over the food,
//! its plane within `rubric.seam_tolerance` of the seam) → `contact` (the blade touches the
//! food) → `cut` (the bond broken by the held blade, and the halves' seam faces at least
//! `rubric.apart` apart, the knife still held) = success. The scripted expert pushes the cut
//! half aside with the flat of the blade.

use std::sync::Arc;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::ImpulseJointHandle;

use crate::config::task::TaskConfig;
use crate::types::{Action, AffordanceRegion};
use crate::error::Result;
use crate::math::Iso;
use crate::sim::objects::ObjectSpec;
use crate::sim::{ObjectId, World};
use crate::task::expert::{Style, ToolGrasp, grasped, move_held, pose_placing, tool_grasp_point};
use crate::task::{TaskSpec, TaskState, prop, required_part, sample_xy};

/// The seam band's width as a share of a food half's length across the seam (about 8 mm, two to
/// three pixels of the default camera).
const SEAM_BAND: f32 = 0.8;

pub struct Cut {
    cfg: TaskConfig,
}

/// The scripted expert's per-episode state.
pub struct Expert {
    tool: ToolGrasp,
    blade_part: usize,
    /// Blade centre and half extents (object frame); the edge is its bottom.
    blade_local: Point3<f64>,
    blade_half: [f64; 3],
    halves: [ObjectId; 2],
    food_top: f64,
    food_half_y: f64,
    glue: Option<ImpulseJointHandle>,
    stroke: f64,
    /// Where the blade is lifted to first (fixed when the lift starts).
    hover: Option<Point3<f64>>,
    /// Whether the knife was held when the bond broke (a dropped knife cuts nothing).
    broken_held: bool,
    /// Where the blade pushes the cut half to (fixed when the bond breaks).
    push: Option<Point3<f64>>,
    /// The blade edge's horizontal distance to the seam's centre it must beat by
    /// `RESYNC_TRAVEL` for `resync` to skip the hover (fixed at the hover's first step).
    lift_from: Option<f64>,
}

/// How much nearer the food than the hover point (or than where it was when the hover began)
/// a carried blade must be for `resync` to read it as travelling: far past the hover's 15 mm
/// tolerance, so the expert's own hover never trips it.
const RESYNC_TRAVEL: f64 = 0.04;


impl Cut {
    pub fn new(cfg: TaskConfig) -> Result<Self> {
        cfg.require_keys(&["lift_height", "seam_tolerance", "cut_force", "apart"], &["knife_offset"])?;
        prop(&cfg, "food")?;
        Ok(Cut { cfg })
    }

    /// The blade's plane offset from the seam, and whether its edge is over the food.
    fn blade_vs_seam(&self, world: &World, st: &TaskState, ex: &Expert) -> (f64, bool, Point3<f64>) {
        let knife = world.object_pose(st.main);
        let seam = world.object_pose(ex.halves[0]);
        let edge = knife * Point3::new(ex.blade_local.x, ex.blade_local.y, ex.blade_local.z - ex.blade_half[2]);
        let local = seam.inverse_transform_point(&edge);
        (local.x, local.y.abs() < ex.food_half_y, edge)
    }
}

impl TaskSpec for Cut {
    type Expert = Expert;

    fn config(&self) -> &TaskConfig {
        &self.cfg
    }

    fn subgoals(&self) -> &'static [&'static str] {
        &["grasp", "lift", "above_food", "contact", "cut"]
    }

    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<(TaskState, Expert)> {
        let i = &self.cfg.init;
        let (x, y) = sample_xy(&self.cfg, rng);
        let yaw = rng.random_range(i.yaw[0]..=i.yaw[1]);
        let hold_part = required_part(&self.cfg, &main, "hold")?;
        let blade_part = required_part(&self.cfg, &main, "cut_with")?;
        let grasp_local = tool_grasp_point(&main, hold_part);
        let (blade_local, blade_half) = main.part_box(blade_part);
        // Food: two mirrored halves meeting at the seam (the first half's +x face).
        let food_spec = prop(&self.cfg, "food")?;
        let (_, fh) = food_spec.part_box(0);
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        let mut a = (*food_spec).clone();
        a.name = "food_a".into();
        // Where to cut, for the oracle's target prompt: the band of the first half's surface
        // along the seam (its +x face, canonical x = 1), on the top and the sides. On one half only: the halves are mirror
        // copies whose canonical coordinates coincide, so points on both would match either.
        for part in &mut a.parts {
            part.regions.push(AffordanceRegion { label: "seam".into(), axis: 0, from: SEAM_BAND, to: 1.0 });
        }
        let mut b = (*food_spec).clone();
        b.name = "food_b".into();
        let ha = world.add_resting(Arc::new(a), x, y, yaw, 0.0)?;
        let hb = world.add_resting(Arc::new(b), x, y, yaw + std::f64::consts::PI, 0.0)?;
        let glue = world.glue(ha, hb);
        // The knife lies beside the food, blade towards it, parallel to the seam... turned later.
        let off = rot * Vector3::new(0.0, -self.cfg.param("knife_offset"), 0.0);
        let knife = world.add_resting(main, x + off.x, y + off.y, yaw + std::f64::consts::FRAC_PI_2, 0.0)?;
        world.step_for(0.25);
        let style = Style::sample(&self.cfg.expert, rng);
        let com_z = world.object_com(knife).z;
        Ok((TaskState {
            main: knife,
            props: vec![("food_a".into(), ha), ("food_b".into(), hb)],
            initial: vec![world.object_pose(knife)],
            timers: vec![com_z],
        }, Expert {
                tool: ToolGrasp::new(style, grasp_local, hold_part),
                blade_part,
                blade_local,
                blade_half,
                halves: [ha, hb],
                food_top: 2.0 * fh[2],
                food_half_y: fh[1],
                glue: Some(glue),
                stroke: 0.0,
                hover: None,
                broken_held: false,
                push: None,
                lift_from: None,
            }))
    }

    fn expert(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Result<Action> {
        Ok(self.act(world, st, ex, rng))
    }

    /// The strip along the seam where the held knife comes down (its handle and the hand
    /// reach along the seam on either side of the food), kept clear of clutter.
    fn keep_out(&self, world: &World, _st: &TaskState, ex: &Expert) -> Vec<[f64; 3]> {
        let seam = world.object_pose(ex.halves[0]);
        let along = seam.rotation * Vector3::y();
        let c = seam.translation.vector;
        [-0.18, -0.12, -0.06, 0.06, 0.12, 0.18].iter().map(|d| [c.x + d * along.x, c.y + d * along.y, 0.03]).collect()
    }

    fn after_step(&self, world: &mut World, st: &mut TaskState, ex: &mut Expert) {
        let (in_seam, force) = self.seam_force(world, st, ex);
        // The bond gives way to a blade pressed into the seam hard enough.
        if in_seam && force >= self.cfg.rubric("cut_force") {
            if let Some(j) = ex.glue.take() {
                ex.broken_held = grasped(world, st.main, ex.tool.hold_part);
                world.unglue(j);
            }
        }
    }

    fn evaluate(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Result<Vec<bool>> {
        Ok(self.conditions(world, st, ex))
    }

    /// What `above_food` thresholds: the edge's offset across the seam (within
    /// `rubric.seam_tolerance`) and along it (within the food's half length), its height over
    /// the food's top, and the blade's heading against the seam's (wrapped to ±π/2: the
    /// blade's plane has no front); and where the TCP is from the expert's grasp point on the
    /// handle, in the knife's frame (`ToolGrasp::tcp_offset`), and how obliquely the pads meet it
    /// (`ToolGrasp::grip_yaw`), and the distance between the pads.
    fn measures(&self, world: &World, st: &TaskState, ex: &Expert) -> Vec<(&'static str, f64)> {
        let (offset, _, edge) = self.blade_vs_seam(world, st, ex);
        let (knife, seam) = (world.object_pose(st.main), world.object_pose(ex.halves[0]));
        let (blade, along) = (knife.rotation * Vector3::x(), seam.rotation * Vector3::y());
        let yaw = crate::math::wrap_half_turn((blade.x * along.y - blade.y * along.x).atan2(blade.x * along.x + blade.y * along.y));
        let grasp = ex.tool.tcp_offset(world, &knife);
        vec![
            ("seam_offset", offset),
            ("along_seam", seam.inverse_transform_point(&edge).y),
            ("edge_over_food_top", edge.z - ex.food_top),
            ("blade_yaw", yaw),
            ("tcp_along_handle", grasp.x),
            ("tcp_across_handle", grasp.y),
            ("tcp_over_grasp", grasp.z),
            ("grip_yaw", ToolGrasp::grip_yaw(world, &knife)),
            ("jaw_opening", world.gripper_opening()),
        ]
    }
}

impl Cut {
    /// Whether the blade's plane is in the seam over the food, and its contact force on it.
    fn seam_force(&self, world: &World, st: &TaskState, ex: &Expert) -> (bool, f64) {
        let (offset, over, _) = self.blade_vs_seam(world, st, ex);
        let force = ex.halves.iter().map(|&h| world.contact_force(st.main, ex.blade_part, h)).sum();
        (offset.abs() <= self.cfg.rubric("seam_tolerance") && over, force)
    }
}

impl Cut {
    fn act(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Action {
        let obj = world.object_pose(st.main);
        if let Some(a) = ex.tool.pick(world, st.main, &obj, rng) {
            return a;
        }
        self.resync(world, st, ex, &obj);
        // The knife's x axis along the seam (blade plane = seam plane), edge down.
        let seam = world.object_pose(ex.halves[0]);
        let along = seam.rotation * Vector3::y();
        let heading = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), along.y.atan2(along.x));
        let centre = seam.translation.vector;
        let edge_z = |z: f64| z + ex.blade_half[2];
        let (edge_target, tol) = match ex.tool.phase {
            3 => (*ex.hover.get_or_insert(Point3::new(obj.translation.x, obj.translation.y, ex.food_top + 0.1)), 0.015),
            // Travel high (a hanging blade must not sweep the food away), then come down.
            4 => (Point3::new(centre.x, centre.y, ex.food_top + 0.1), 0.008),
            5 => (Point3::new(centre.x, centre.y, ex.food_top + 0.02), 0.005),
            6 => (Point3::new(centre.x, centre.y, ex.food_top + 0.002), 0.004),
            // Cut through: push the first half (on the seam's +x side) aside with the flat of
            // the blade, low, to a point fixed when the bond broke.
            7 if ex.glue.is_none() => {
                let normal = seam.rotation * Vector3::x();
                (*ex.push.get_or_insert(Point3::new(centre.x + 0.025 * normal.x, centre.y + 0.025 * normal.y, 0.006)), 0.0)
            }
            _ => {
                // Press down while stroking back and forth along the blade.
                ex.stroke += 0.6;
                let s = along * (0.012 * ex.stroke.sin());
                (Point3::new(centre.x + s.x, centre.y + s.y, 0.004), 0.0)
            }
        };
        let blade_target = Point3::new(edge_target.x, edge_target.y, edge_z(edge_target.z));
        let (a, done) = move_held(world, st.main, &pose_placing(heading, &ex.blade_local, &blade_target), &ex.tool.style, 0.6, tol, rng);
        if done && ex.tool.phase < 7 {
            ex.tool.phase += 1;
        }
        a
    }

    /// Reads the phase after the grasp from where the blade is, for episodes another agent
    /// drives (DAgger's labels): a waypoint phase ends only when its own target is reached,
    /// and a policy that carries the knife straight to the food, or lower than the expert
    /// would, never reaches it, so the expert would label
    /// "back to my waypoint" for the rest of the episode. Each rule fires only well past where
    /// its phase ends on the expert's own path (the tolerances bound the TCP, and the blade's
    /// edge, 10–15 cm away, also moves with the 0.05 rad rotation tolerance), so expert-driven
    /// episodes, and with them every demonstration and table, are unchanged: checked on 270
    /// of them, byte for byte. No rule reads the blade's offset from the seam: the expert's
    /// own descent starts up to 18 mm off it and corrects on the way down.
    fn resync(&self, world: &World, st: &TaskState, ex: &mut Expert, obj: &Iso) {
        let (_, _, edge) = self.blade_vs_seam(world, st, ex);
        let centre = world.object_pose(ex.halves[0]).translation.vector.xy();
        let from_seam = (edge.coords.xy() - centre).norm();
        let travel = ex.food_top + 0.1;
        ex.tool.phase = match ex.tool.phase {
            // Carried toward the food without the hover: travel on.
            3 => {
                let hover = *ex.hover.get_or_insert(Point3::new(obj.translation.x, obj.translation.y, travel));
                let from = *ex.lift_from.get_or_insert(from_seam.min((hover.coords.xy() - centre).norm()));
                if from_seam < from - RESYNC_TRAVEL { 4 } else { 3 }
            }
            // Already low near the seam: come down from here instead of climbing back.
            4 if from_seam < 0.02 && edge.z < travel - 0.03 => 5,
            5 if from_seam < 0.008 && edge.z < ex.food_top + 0.008 => 6,
            p => p,
        };
    }

    fn conditions(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Vec<bool> {
        let grasp = grasped(world, st.main, ex.tool.hold_part);
        let lift = world.object_com(st.main).z - st.timers[0] >= self.cfg.rubric("lift_height");
        let (_, over, edge) = self.blade_vs_seam(world, st, ex);
        let (in_seam, force) = self.seam_force(world, st, ex);
        let above = in_seam && over && edge.z > ex.food_top;
        let gap = (world.object_pose(ex.halves[0]).translation.vector - world.object_pose(ex.halves[1]).translation.vector).xy().norm();
        let cut = ex.glue.is_none() && ex.broken_held && grasp && gap >= self.cfg.rubric("apart");
        vec![grasp, lift, above, force > 0.0, cut]
    }
}
