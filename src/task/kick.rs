//! # Kick (prompt `kick`)
//!
//! **Task description.** Strike the object's `kick` part (a ball) with the closed gripper so
//! that it rolls into the goal zone. No grasp sub-goal.
//!
//! **Randomizations.** Instance (per split); ball position uniform in `init.xy_min..xy_max`;
//! goal `params.goal_distance` away in direction `params.nominal_direction` + uniform
//! ±`params.goal_angle`; the expert's speed, approach height and noise.
//!
//! **Success conditions.** `contact` (the robot touches the ball) → `goal` (the ball at rest,
//! slower than `rubric.rest_speed`, with its centre inside the zone) = success. Diagnostic:
//! `reach_behind` (TCP within `rubric.reach_dist` of the point behind the ball, low), the
//! scripted expert's waypoint, which a policy need not visit.

use std::sync::Arc;

use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::task::TaskConfig;
use crate::types::Action;
use crate::error::Result;
use crate::math::Iso;
use crate::sim::objects::{ObjectSpec, Prim};
use crate::sim::World;
use crate::task::expert::{Style, grasp_rotation, toward};
use crate::task::{TaskSpec, TaskState, prop, sample_xy};

/// How far behind the strike point the gripper comes down (m).
const STAGING: f64 = 0.0;

pub struct Kick {
    cfg: TaskConfig,
}

/// The scripted expert's per-episode state.
pub struct Expert {
    style: Style,
    phase: u8,
    /// Ball radius (from the collision geometry's height).
    radius: f64,
    zone_half: f64,
    direction: Vector3<f64>,
    /// Where the pads stay once the ball is in (fixed then): low across the goal's mouth, so
    /// a ball rebounding off the back wall is caught.
    guard: Option<Vector3<f64>>,
}

/// Half the height of an object's collision geometry: the radius of a ball or a lying can.
fn rolling_radius(spec: &ObjectSpec) -> f64 {
    let top = spec
        .parts
        .iter()
        .flat_map(|p| &p.geoms)
        .filter(|g| g.collide)
        .flat_map(|g| crate::sim::objects::prim_mesh(&g.prim).transformed(&g.pose).vertices.into_iter().map(|v| v.pos[2] as f64))
        .fold(f64::MIN, f64::max);
    (top - spec.bottom_z()) / 2.0
}

fn zone_half(spec: &ObjectSpec) -> f64 {
    match spec.parts[0].geoms[0].prim {
        Prim::Box { half } => half[0].min(half[1]),
        _ => 0.05,
    }
}

impl Kick {
    pub fn new(cfg: TaskConfig) -> Result<Self> {
        cfg.require_keys(&["reach_dist", "rest_speed"], &["goal_distance", "nominal_direction", "goal_angle"])?;
        prop(&cfg, "goal")?;
        Ok(Kick { cfg })
    }

    fn behind(&self, ball: Vector3<f64>, ex: &Expert, goal: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let mut u = goal - ball;
        u.z = 0.0;
        let u = if u.norm() > 1e-6 { u.normalize() } else { ex.direction };
        // Pads are 10 mm thick each: the closed pair's face sits 10 mm in front of the TCP.
        (ball - u * (ex.radius + 0.02), u)
    }
}

impl TaskSpec for Kick {
    type Expert = Expert;

    fn config(&self) -> &TaskConfig {
        &self.cfg
    }

    fn subgoals(&self) -> &'static [&'static str] {
        &["contact", "goal"]
    }

    fn diagnostics(&self) -> &'static [&'static str] {
        &["reach_behind"]
    }

    fn reset(&self, world: &mut World, main: Arc<ObjectSpec>, rng: &mut ChaCha8Rng) -> Result<(TaskState, Expert)> {
        let i = &self.cfg.init;
        let (x, y) = sample_xy(&self.cfg, rng);
        let yaw = rng.random_range(i.yaw[0]..=i.yaw[1]);
        let phi = self.cfg.param("nominal_direction") + rng.random_range(-self.cfg.param("goal_angle")..=self.cfg.param("goal_angle"));
        let direction = Vector3::new(phi.cos(), phi.sin(), 0.0);
        let d = self.cfg.param("goal_distance");
        let radius = rolling_radius(&main);
        let ball = world.add_resting(main, x, y, yaw, 0.0)?;
        let goal_spec = prop(&self.cfg, "goal")?;
        let zone_half = zone_half(&goal_spec);
        let goal = world.add_resting(goal_spec, x + d * direction.x, y + d * direction.y, phi, 0.0)?;
        world.step_for(0.25);
        let style = Style::sample(&self.cfg.expert, rng);
        Ok((TaskState {
            main: ball,
            props: vec![("goal".into(), goal)],
            initial: vec![world.object_pose(ball)],
            timers: vec![],
        }, Expert { style, phase: 0, radius, zone_half, direction, guard: None }))
    }

    fn expert(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Result<Action> {
        Ok(self.act(world, st, ex, rng))
    }

    fn evaluate(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Result<Vec<bool>> {
        Ok(self.conditions(world, st, ex))
    }
}

impl Kick {
    fn act(&self, world: &World, st: &mut TaskState, ex: &mut Expert, rng: &mut ChaCha8Rng) -> Action {
        let goal = world.object_pose(st.prop("goal")).translation.vector;
        let ball = world.object_pose(st.main).translation.vector;
        let (behind, u) = self.behind(ball, ex, goal);
        let low = ex.radius + 0.005;
        let rot = grasp_rotation(world, u);
        let at = |x: f64, y: f64, z: f64| Iso::from_parts(nalgebra::Translation3::new(x, y, z), rot);
        match ex.phase {
            0 => {
                // Travel with the pads (20 mm below the TCP) clear of the top of the ball.
                let high = 2.0 * ex.radius + 0.02 + ex.style.approach;
                let stage = behind - u * STAGING;
                let (a, done) = toward(world, &at(stage.x, stage.y, high), 1.0, &ex.style, 0.003, rng);
                if done {
                    ex.phase = 1;
                }
                a
            }
            1 => {
                // Come down a little further back than the strike point: the arm's path is not
                // perfectly straight, and landing on the ball pushes it into the table.
                let stage = behind - u * STAGING;
                let (a, done) = toward(world, &at(stage.x, stage.y, low), 1.0, &ex.style, 0.004, rng);
                if done {
                    ex.phase = 2;
                }
                a
            }
            2 => {
                // Keep the pads just behind the ball, re-aimed at the goal every step, until
                // the ball reaches the middle of the zone.
                let lead = behind + u * 0.03;
                if (goal - ball).xy().norm() < 0.5 * ex.zone_half {
                    ex.phase = 3;
                }
                // A steady push rather than a strike, so the ball stops near the goal.
                let push = Style { speed: ex.style.speed * 0.6, ..ex.style };
                toward(world, &at(lead.x, lead.y, low), 1.0, &push, 0.0, rng).0
            }
            _ => {
                let p = *ex.guard.get_or_insert(world.tcp_pose().translation.vector);
                toward(world, &at(p.x, p.y, low), 1.0, &ex.style, 0.0, rng).0
            }
        }
    }

    fn conditions(&self, world: &World, st: &mut TaskState, ex: &Expert) -> Vec<bool> {
        let goal_pose = world.object_pose(st.prop("goal"));
        let ball = world.object_pose(st.main).translation.vector;
        let (behind, _) = self.behind(st.initial[0].translation.vector, ex, goal_pose.translation.vector);
        let tcp = world.tcp_pose().translation.vector;
        let low = ex.radius + 0.005;
        let reach = (tcp - Vector3::new(behind.x, behind.y, low)).norm() <= self.cfg.rubric("reach_dist");
        let contact = world.robot_touched(st.main) || world.robot_touches(st.main);
        let local = goal_pose.inverse_transform_point(&ball.into());
        let inside = local.x.abs() <= ex.zone_half && local.y.abs() <= ex.zone_half;
        let at_rest = world.object_velocity(st.main).norm() < self.cfg.rubric("rest_speed");
        vec![contact, inside && at_rest, reach]
    }
}
