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
use crate::types::Action;
use crate::error::Result;
use crate::sim::objects::{ObjectSpec, Prim, families};
use crate::sim::{ObjectId, World};
use crate::task::expert::{Style, ToolGrasp, grasped, move_held, pose_placing, tool_grasp_point};
use crate::task::{TaskSpec, TaskState, prop, required_part, sample_xy};

pub struct Sweep {
    cfg: TaskConfig,
}

/// The scripted expert's per-episode state.
pub struct Expert {
    tool: ToolGrasp,
    head_local: Point3<f64>,
    head_half: [f64; 3],
    /// Sweep direction (unit, horizontal) and where the pile started.
    dir: Vector3<f64>,
    pile: Vector3<f64>,
    crumbs: Vec<ObjectId>,
    crumb_start: Vec<Vector3<f64>>,
    zone_half: f64,
    /// The current stroke (head-centre start and end, direction) and how many were planned.
    stroke: Option<Stroke>,
    strokes: usize,
    /// Control steps without either pad on the handle.
    lost: usize,
}

#[derive(Clone, Copy)]
struct Stroke {
    start: Vector3<f64>,
    end: Vector3<f64>,
    dir: Vector3<f64>,
}

/// Most strokes the expert makes before it gives up on stray crumbs.
const MAX_STROKES: usize = 4;

impl Expert {
    /// Whether a crumb at world position `p` lies inside the zone whose pose is `zone`.
    fn in_zone(&self, zone: &crate::math::Iso, p: &Vector3<f64>, margin: f64) -> bool {
        let l = zone.inverse_transform_point(&(*p).into());
        l.x.abs() <= self.zone_half - margin && l.y.abs() <= self.zone_half - margin && l.z.abs() < 0.03
    }

    /// Where the crumbs are now (world frame).
    fn crumbs_at(&self, world: &World) -> Vec<Vector3<f64>> {
        self.crumbs.iter().map(|&c| world.object_pose(c).translation.vector).collect()
    }

    /// How many of the crumbs at `at` lie inside the zone: what `swept` counts.
    fn inside(&self, zone: &crate::math::Iso, at: &[Vector3<f64>]) -> usize {
        at.iter().filter(|p| self.in_zone(zone, p, 0.0)).count()
    }

    /// A stroke that pushes the crumbs still outside the zone into it: aimed from the stray
    /// crumb farthest from the zone straight through the zone's centre, starting behind it and
    /// every other stray within the bristles' width of that line. `None` when all are in.
    fn plan(&self, world: &World, zone: &crate::math::Iso, pile_radius: f64) -> Option<Stroke> {
        let zc = zone.translation.vector;
        let flat = |p: Vector3<f64>| Vector3::new(p.x, p.y, 0.0);
        let out: Vec<Vector3<f64>> = self
            .crumbs_at(world)
            .into_iter()
            .filter(|p| !self.in_zone(zone, p, 0.004))
            .map(flat)
            .collect();
        let far = *out.iter().max_by(|a, b| (*a - flat(zc)).norm().total_cmp(&(*b - flat(zc)).norm()))?;
        let mut dir = flat(zc) - far;
        if dir.norm() < 1e-3 {
            dir = self.dir;
        }
        let dir = dir.normalize();
        let side = Vector3::new(-dir.y, dir.x, 0.0);
        let back = out
            .iter()
            .filter(|p| (*p - far).dot(&side).abs() < 0.7 * self.head_half[1])
            .map(|p| (p - far).dot(&dir))
            .fold(0.0f64, f64::min)
            - pile_radius.min(0.01);
        let start = far + dir * (back - self.head_half[0] - 0.02);
        let end = zc + dir * (0.3 * self.zone_half - self.head_half[0]);
        Some(Stroke { start: Vector3::new(start.x, start.y, 0.0), end: Vector3::new(end.x, end.y, 0.0), dir })
    }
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

impl TaskSpec for Sweep {
    type Expert = Expert;

    fn config(&self) -> &TaskConfig {
        &self.cfg
    }

    fn subgoals(&self) -> &'static [&'static str] {
        &["grasp", "bristles_down", "debris_moved", "swept"]
    }

    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<(TaskState, Expert)> {
        let i = &self.cfg.init;
        let (px, py) = sample_xy(&self.cfg, rng);
        let pile = Vector3::new(px, py, 0.0);
        let phi = self.cfg.param("nominal_direction") + rng.random_range(-self.cfg.param("direction_range")..=self.cfg.param("direction_range"));
        let dir = Vector3::new(phi.cos(), phi.sin(), 0.0);
        let hold_part = required_part(&self.cfg, &main, "hold")?;
        let head = required_part(&self.cfg, &main, "sweep")?;
        // Pinched a quarter of the handle from the head rather than in its middle: a shorter
        // lever for the bristles' drag, and a long broom's TCP stays within the arm's reach.
        let mut grasp_local = tool_grasp_point(&main, hold_part);
        // (the pads, 2 cm wide, keep 3.5 cm off the taller bristle block).
        let half_len = main.part_box(hold_part).1[0];
        grasp_local.x -= (0.5 * half_len).min(half_len - 0.045).max(0.0);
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
        // Crumbs apart from each other at reset: a crumb dropped onto another wedges under the
        // bristles and the solver flings the pile.
        let mut placed: Vec<(f64, f64)> = Vec::new();
        for k in 0..self.cfg.param("crumbs") as usize {
            let mut spec = families::build("debris", k as u64 + 100 * (rng.random_range(0..1000u64))).expect("debris family");
            spec.name = format!("crumb_{k}");
            let mut xy = (pile.x, pile.y);
            for _ in 0..100 {
                let (a, d) = (rng.random_range(0.0..std::f64::consts::TAU), r * rng.random_range(0.0f64..1.0).sqrt());
                xy = (pile.x + d * a.cos(), pile.y + d * a.sin());
                if placed.iter().all(|p| (p.0 - xy.0).hypot(p.1 - xy.1) > 0.021) {
                    break;
                }
            }
            placed.push(xy);
            let yaw = rng.random_range(0.0..std::f64::consts::TAU);
            crumbs.push(world.add_resting(Arc::new(spec), xy.0, xy.1, yaw, 0.0)?);
        }
        world.step_for(0.25);
        let crumb_start = crumbs.iter().map(|&c| world.object_pose(c).translation.vector).collect();
        let style = Style::sample(&self.cfg.expert, rng);
        Ok((TaskState {
            main: brush,
            props: vec![("zone".into(), zone)],
            initial: vec![world.object_pose(brush)],
            timers: vec![],
        }, Expert {
                tool: ToolGrasp::new(style, grasp_local, hold_part),
                head_local,
                head_half,
                dir,
                pile,
                crumbs,
                crumb_start,
                zone_half,
                stroke: None,
                strokes: 0,
                lost: 0,
            }))
    }

    fn expert(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Result<Action> {
        Ok(self.act(world, st, ex, rng))
    }

    /// The poses, the crumbs' centroid now and where the pile started: the strokes are
    /// planned from the crumbs, which no keypoint sits on.
    fn expert_reads(&self, world: &World, st: &TaskState, ex: &Expert) -> Vec<Point3<f64>> {
        let mut points = crate::task::pose_points(world, st);
        let n = ex.crumbs.len().max(1) as f64;
        let centroid = ex.crumbs_at(world).iter().sum::<Vector3<f64>>() / n;
        points.extend([Point3::from(centroid), Point3::from(ex.pile)]);
        points
    }

    /// The corridor the hand follows: the grasp sits beside the head (the handle trails), so
    /// while the bristles travel from behind the pile to the zone the hand sweeps a parallel
    /// strip that the brush's and the zone's own footprints do not cover.
    fn keep_out(&self, world: &World, st: &TaskState, ex: &Expert) -> Vec<[f64; 3]> {
        let zone = world.object_pose(st.prop("zone")).translation.vector;
        let heading = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (-ex.dir.y).atan2(-ex.dir.x));
        let offset = heading * (ex.tool.grasp_local - ex.head_local);
        let start = ex.pile - ex.dir * (self.cfg.param("pile_radius") + 0.05);
        let end = Vector3::new(zone.x, zone.y, 0.0);
        let grasp = (world.object_pose(st.main) * ex.tool.grasp_local).coords;
        let grasp = Vector3::new(grasp.x, grasp.y, 0.0);
        // From the pick-up to the first stroke's start, then along the stroke.
        let segments = [(grasp, start + offset), (start + offset, end + offset)];
        segments
            .iter()
            .flat_map(|&(a, b)| {
                let n = ((b - a).norm() / 0.04).ceil().max(1.0) as usize;
                (0..=n).map(move |i| {
                    let p = a + (b - a) * (i as f64 / n as f64);
                    [p.x, p.y, 0.06]
                })
            })
            .collect()
    }

    fn evaluate(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Result<Vec<bool>> {
        Ok(self.conditions(world, st, ex))
    }

    /// What `swept` counts and what the strokes depend on: the crumbs inside the zone, the
    /// crumbs' centroid along the sweep direction from the zone's centre and across it, the
    /// farthest crumb's distance from the zone's centre, the bristles' height over the table
    /// and their progress along the sweep direction from the pile, and where the first crumb
    /// still outside the zone lies (along and across, from the zone's centre; 0 when none).
    fn measures(&self, world: &World, st: &TaskState, ex: &Expert) -> Vec<(&'static str, f64)> {
        let zone = world.object_pose(st.prop("zone"));
        let zc = zone.translation.vector;
        let side = Vector3::new(-ex.dir.y, ex.dir.x, 0.0);
        let at = ex.crumbs_at(world);
        let inside = ex.inside(&zone, &at) as f64;
        let n = at.len().max(1) as f64;
        let centroid = at.iter().sum::<Vector3<f64>>() / n;
        let flat = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
        let far = at.iter().map(|p| flat(p - zc).norm()).fold(0.0, f64::max);
        let stray = at.iter().find(|p| !ex.in_zone(&zone, p, 0.0));
        let head = world.object_pose(st.main) * ex.head_local;
        vec![
            ("crumbs_in", inside),
            ("centroid_along", (centroid - zc).dot(&ex.dir)),
            ("centroid_across", (centroid - zc).dot(&side)),
            ("farthest_crumb", far),
            ("bristles_height", head.z - ex.head_half[2]),
            ("head_along", (head.coords - ex.pile).dot(&ex.dir)),
            ("stray_along", stray.map_or(0.0, |p| (p - zc).dot(&ex.dir))),
            ("stray_across", stray.map_or(0.0, |p| (p - zc).dot(&side))),
        ]
    }
}

impl Sweep {
    fn act(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Action {
        let zone = world.object_pose(st.prop("zone"));
        let obj = world.object_pose(st.main);
        if let Some(a) = ex.tool.pick(world, st.main, &obj, rng) {
            return a;
        }
        // A brush knocked out of the hand is picked up again (the strokes resume after).
        if world.pad_contacts_part(st.main, Some(ex.tool.hold_part)).iter().any(|&c| c) {
            ex.lost = 0;
        } else {
            ex.lost += 1;
            if ex.lost > 5 {
                (ex.tool.phase, ex.tool.wait, ex.lost, ex.stroke) = (0, 0, 0, None);
                return Action::default();
            }
        }
        // Strokes until every crumb is in the zone: each lowers the bristles behind the crumbs
        // still outside, pushes them through the zone's centre and lifts again (3 → 6), then
        // plans the next from where the crumbs are now (privileged state, closed loop).
        if ex.tool.phase == 7 || (ex.tool.phase == 3 && ex.stroke.is_none()) {
            ex.stroke = if ex.strokes < MAX_STROKES { ex.plan(world, &zone, self.cfg.param("pile_radius")) } else { None };
            ex.strokes += ex.stroke.is_some() as usize;
            ex.tool.phase = if ex.stroke.is_some() { 3 } else { 8 };
        }
        let Some(s) = ex.stroke else {
            // Done (or out of strokes): hold the brush where it is.
            return Action { gripper: 1.0, ..Action::default() };
        };
        // The brush's head leads along the stroke (its -x along `dir`), bristles flat on the
        // table; the TCP follows through the current grasp.
        let heading = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (-s.dir.y).atan2(-s.dir.x));
        // 4 mm above the table: crumbs are taller, and the pads stay clear of the table top.
        let low = ex.head_half[2] + 0.004;
        let (head_target, tol) = match ex.tool.phase {
            3 => (Point3::new(s.start.x, s.start.y, low + 0.05), 0.01),
            4 => (Point3::new(s.start.x, s.start.y, low), 0.005),
            5 => (Point3::new(s.end.x, s.end.y, low), 0.01),
            _ => (Point3::new(s.end.x, s.end.y, low + 0.05), 0.01),
        };
        let (a, done) = move_held(world, st.main, &pose_placing(heading, &ex.head_local, &head_target), &ex.tool.style, 0.6, tol, rng);
        if done && ex.tool.phase < 7 {
            ex.tool.phase += 1;
        }
        a
    }

    fn conditions(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Vec<bool> {
        let zone = world.object_pose(st.prop("zone"));
        let obj = world.object_pose(st.main);
        let grasp = grasped(world, st.main, ex.tool.hold_part);
        let head = obj * ex.head_local;
        let behind_pile = (head.coords - ex.pile).dot(&ex.dir) < 0.0;
        // Bristles put down by the robot: only while held (the brush starts lying on the table).
        let down = grasp && head.z - ex.head_half[2] < 0.01 && behind_pile;
        let n = ex.crumbs.len() as f64;
        let at = ex.crumbs_at(world);
        let moved = at.iter().zip(&ex.crumb_start).map(|(p, p0)| (p - p0).norm()).sum::<f64>() / n;
        let inside = ex.inside(&zone, &at) as f64;
        vec![grasp, down, moved >= self.cfg.rubric("moved"), inside >= self.cfg.rubric("swept_fraction") * n]
    }
}
