//! Shared pieces of the scripted experts: per-episode style (speed, noise, approach height)
//! and a waypoint follower that emits the same `Action`s a policy would.

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::config::task::ExpertConfig;
use crate::types::Action;
use crate::math::{Iso, pose_error};
use crate::sim::World;

/// Drawn once per episode so that demonstrations differ in how, not only where.
#[derive(Debug, Clone, Copy)]
pub struct Style {
    pub speed: f64,
    pub noise: f64,
    pub approach: f64,
}

impl Style {
    pub fn sample(cfg: &ExpertConfig, rng: &mut ChaCha8Rng) -> Self {
        Style {
            speed: rng.random_range(cfg.speed[0]..=cfg.speed[1]),
            noise: cfg.noise,
            approach: rng.random_range(cfg.approach_height[0]..=cfg.approach_height[1]),
        }
    }
}

/// Action toward `target` at the style's speed, with translation noise; and whether the TCP
/// is already within `tol` of it.
pub fn toward(world: &World, target: &Iso, gripper: f64, style: &Style, tol: f64, rng: &mut ChaCha8Rng) -> (Action, bool) {
    let lim = &world.robot().config.limits;
    let period = 1.0 / world.robot().config.control.rate_hz;
    let (mut dp, mut dr) = pose_error(&world.tcp_pose(), target);
    let reached = dp.norm() <= tol && dr.norm() <= 0.05;
    let max_p = lim.max_tcp_speed * period * style.speed;
    if dp.norm() > max_p {
        dp *= max_p / dp.norm();
    }
    let max_r = lim.max_tcp_rot_speed * period * style.speed;
    if dr.norm() > max_r {
        dr *= max_r / dr.norm();
    }
    if style.noise > 0.0 {
        let n = Normal::new(0.0, style.noise).expect("noise std is finite");
        dp += Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng));
    }
    let a = Action { ee_delta: [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z].map(|v| v as f32), gripper: gripper as f32 };
    (a, reached)
}

/// The tool-down orientation of the home pose turned about world z so that the fingers close
/// along `close_dir` (a parallel jaw is symmetric, so the smaller of the two turns is used).
pub fn grasp_rotation(world: &World, close_dir: Vector3<f64>) -> UnitQuaternion<f64> {
    let home = world.robot().tcp(world.robot().home()).rotation;
    let y = home * Vector3::y();
    let (a, b) = (Vector3::new(y.x, y.y, 0.0).normalize(), Vector3::new(close_dir.x, close_dir.y, 0.0).normalize());
    let theta = crate::math::wrap_half_turn(a.cross(&b).z.atan2(a.dot(&b)));
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta) * home
}

/// The grasp every tool task starts with, as phases 0–2 of its expert: above the grasp point
/// (gripper at `pregrasp`), down onto it, then close and wait 0.8 s. Advances `phase` to 3 when
/// the gripper has closed.
#[allow(clippy::too_many_arguments)]
pub fn grasp_phases(
    world: &World,
    phase: &mut u8,
    wait: &mut usize,
    grasp: Point3<f64>,
    rot: UnitQuaternion<f64>,
    pregrasp: f64,
    style: &Style,
    rng: &mut ChaCha8Rng,
) -> Action {
    let at = |p: Point3<f64>| Iso::from_parts(p.coords.into(), rot);
    match *phase {
        0 => {
            let (a, done) = toward(world, &at(grasp + Vector3::z() * style.approach), pregrasp, style, 0.008, rng);
            *phase += done as u8;
            a
        }
        1 => {
            let (a, done) = toward(world, &at(grasp), pregrasp, style, 0.003, rng);
            *phase += done as u8;
            a
        }
        _ => {
            *wait += 1;
            if *wait >= 8 {
                *phase = 3;
            }
            toward(world, &at(grasp), 1.0, style, 0.0, rng).0
        }
    }
}

/// What every tool expert starts with: its style, the phase counter its later phases carry
/// on, and where on which part it pinches the tool.
pub struct ToolGrasp {
    pub style: Style,
    pub phase: u8,
    pub wait: usize,
    /// Grasp point in the tool's frame.
    pub grasp_local: Point3<f64>,
    pub hold_part: usize,
}

impl ToolGrasp {
    pub fn new(style: Style, grasp_local: Point3<f64>, hold_part: usize) -> Self {
        ToolGrasp { style, phase: 0, wait: 0, grasp_local, hold_part }
    }

    /// Where the TCP is from the grasp point, in the tool's frame (along the handle, across
    /// it, above it): how far a grasp that closed on nothing missed.
    pub fn tcp_offset(&self, world: &World, tool: &Iso) -> Vector3<f64> {
        tool.inverse_transform_point(&Point3::from(world.tcp_pose().translation.vector)) - self.grasp_local
    }

    /// The turn about world z from the tool's closing axis (its y, across the hold part) to
    /// the gripper's (the TCP's y), wrapped to ±π/2 (a parallel jaw has no front): how
    /// obliquely the pads meet the handle.
    pub fn grip_yaw(world: &World, tool: &Iso) -> f64 {
        let (t, g) = (tool.rotation * Vector3::y(), world.tcp_pose().rotation * Vector3::y());
        crate::math::wrap_half_turn((t.x * g.y - t.y * g.x).atan2(t.x * g.x + t.y * g.y))
    }

    /// Phases 0–2 (`grasp_phases`, closing along the tool's y) for the tool at `obj`; `None`
    /// once the gripper has closed on it (phase ≥ 3).
    /// `id` is the tool: closed on its hold part already while the expert still approaches
    /// (only another agent driving the scene, as in DAgger, can do that: the expert's own
    /// gripper is open then), the expert goes on from the grasp instead of labelling a
    /// release.
    pub fn pick(&mut self, world: &World, id: crate::sim::ObjectId, obj: &Iso, rng: &mut ChaCha8Rng) -> Option<Action> {
        if self.phase < 2 && grasped(world, id, self.hold_part) {
            self.phase = 3;
        }
        if self.phase >= 3 {
            return None;
        }
        let rot = grasp_rotation(world, obj.rotation * Vector3::y());
        Some(grasp_phases(world, &mut self.phase, &mut self.wait, obj * self.grasp_local, rot, 0.0, &self.style, rng))
    }
}

/// A grasp for the rubric: the gripper closing with both pads on part `part` of `id` (pads
/// brushing the part on the way down do not count).
pub fn grasped(world: &World, id: crate::sim::ObjectId, part: usize) -> bool {
    world.gripper_command() >= 0.9 && world.pad_contacts_part(id, Some(part)).iter().all(|&c| c)
}

/// The pose with rotation `rot` that puts the object-frame point `local` at `at`.
pub fn pose_placing(rot: UnitQuaternion<f64>, local: &Point3<f64>, at: &Point3<f64>) -> Iso {
    Iso::from_parts((at.coords - rot * local.coords).into(), rot)
}

/// Moves a held object toward `target` (its world pose), gripper closed, at `speed_scale` of
/// the style's speed: the TCP goes where it sits relative to the object now, which closes the
/// loop on however the object has shifted in the hand.
pub fn move_held(
    world: &World,
    held: crate::sim::ObjectId,
    target: &Iso,
    style: &Style,
    speed_scale: f64,
    tol: f64,
    rng: &mut ChaCha8Rng,
) -> (Action, bool) {
    let rel = world.object_pose(held).inverse() * world.tcp_pose();
    let slow = Style { speed: style.speed * speed_scale, ..*style };
    toward(world, &(target * rel), 1.0, &slow, tol, rng)
}

/// Where to pinch a tool lying on the table: the middle of its `hold` part, but with the TCP at
/// least 21 mm up, since the pads reach 20 mm below it and must stop at the table.
pub fn tool_grasp_point(spec: &crate::sim::objects::ObjectSpec, hold_part: usize) -> Point3<f64> {
    let (mut p, _) = spec.part_box(hold_part);
    p.z = p.z.max(0.021);
    p
}
