//! The rapier world: table, the position-controlled UR3e, a force-limited parallel gripper and
//! dynamic objects.
//!
//! The arm is driven like the real robot: joint targets are tracked by a velocity- and
//! acceleration-limited servo at the physics rate and its links are kinematic bodies, so they
//! push objects but are never pushed back (a UR3e's position loop is far stiffer than anything
//! on the table). The fingers are dynamic bodies on prismatic joints whose motors are capped at
//! the gripper's force limit: a grasp holds only through pad friction, and slips when the
//! friction or the force is too low for the load.

use std::sync::Arc;

use nalgebra::Vector3;
use rapier3d::prelude::*;

use crate::config::scene::{ObjectConfig, SceneConfig};
use crate::types::Action;
use crate::error::{Error, Result};
use crate::math::{Iso, apply_delta, clamp_norm, from_rapier, iso_from_xyz_rpy, to_rapier};
use crate::sim::kinematics::{IkParams, IkSolution};
use crate::sim::objects::{BodyKind, ObjectSpec, Prim, prim_volume};
use crate::sim::robot::Robot;
use crate::sim::urdf::{Geom, JointKind};

mod contacts;

const ROBOT: Group = Group::GROUP_1;
const TABLE: Group = Group::GROUP_2;
const OBJECTS: Group = Group::GROUP_3;

/// Finger drive, as on the 2F-85 (move to a position at a set speed, grip with a set force):
/// the joint's upper limit is the commanded travel, ramped at the speed limit, and the motor
/// always aims `FINGER_OVERSHOOT` beyond it, capped at the force limit. A free finger rests on
/// the limit; a finger blocked by an object pushes with the force limit whatever the object's
/// width. (A plain position servo squeezes with a force proportional to its error, because
/// rapier's motor stiffness saturates near m/dt^2, so thin handles would get almost no grip.)
const FINGER_STIFFNESS: f32 = 20000.0;
const FINGER_DAMPING: f32 = 100.0;
const FINGER_OVERSHOOT: f64 = 1.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ObjectId(pub usize);

struct Finger {
    link: usize,
    body: RigidBodyHandle,
    joint: ImpulseJointHandle,
    multiplier: f64,
    offset: f64,
    pads: Vec<ColliderHandle>,
}

struct Object {
    name: String,
    spec: Arc<ObjectSpec>,
    body: RigidBodyHandle,
    /// Colliders with the index of the part each belongs to.
    colliders: Vec<(ColliderHandle, usize)>,
    /// Whether the robot touched it during the last control step (any physics substep).
    touched: bool,
    /// Left out of rendered frames (`set_hidden`).
    hidden: bool,
}

pub struct World {
    /// The scene this world was built from (after per-episode variation).
    scene: SceneConfig,
    /// Episode seed (drives the distractor's motion); 0 outside episodes.
    seed: u64,
    pw: PhysicsWorld,
    robot: Arc<Robot>,
    arm_bodies: Vec<(usize, RigidBodyHandle)>,
    gripper_bodies: Vec<(usize, RigidBodyHandle)>,
    fingers: Vec<Finger>,
    objects: Vec<Object>,
    q: Vec<f64>,
    qd: Vec<f64>,
    q_target: Vec<f64>,
    vmax: Vec<f64>,
    amax: Vec<f64>,
    grip_cmd: f64,
    finger_setpoint: f64,
    pad_friction: f32,
    dt: f64,
    steps: u64,
}

fn urdf_collider(g: &Geom) -> ColliderBuilder {
    prim_collider(&g.shape.into(), &g.origin).expect("URDF shapes all have colliders")
}

fn prim_collider(p: &Prim, pose: &Iso) -> Option<ColliderBuilder> {
    let b = match *p {
        Prim::Box { half } => ColliderBuilder::cuboid(half[0] as f32, half[1] as f32, half[2] as f32),
        Prim::Cylinder { radius, length } => {
            let up = iso_from_xyz_rpy([0.0; 3], [std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
            return Some(ColliderBuilder::cylinder(length as f32 / 2.0, radius as f32).position(to_rapier(&(pose * up))));
        }
        Prim::Capsule { radius, length } => ColliderBuilder::capsule_z(length as f32 / 2.0, radius as f32),
        Prim::Sphere { radius } => ColliderBuilder::ball(radius as f32),
        Prim::Torus { .. } => return None,
    };
    Some(b.position(to_rapier(pose)))
}

impl World {
    /// Builds the world of a scene file: its robot, table and objects.
    pub fn from_scene(scene: &SceneConfig) -> Result<Self> {
        let robot = Arc::new(Robot::load(&scene.robot_path())?);
        Self::new(scene, robot)
    }

    pub fn new(scene: &SceneConfig, robot: Arc<Robot>) -> Result<Self> {
        let cfg = &robot.config;
        let mut pw = PhysicsWorld::new();
        let g = scene.physics.gravity;
        pw.gravity = Vector::new(g[0] as f32, g[1] as f32, g[2] as f32);
        let dt = 1.0 / cfg.control.physics_hz;
        pw.integration_parameters.dt = dt as f32;
        pw.integration_parameters.num_solver_iterations = scene.physics.solver_iterations;
        pw.integration_parameters.num_internal_pgs_iterations = scene.physics.pgs_iterations;
        pw.integration_parameters.length_unit = scene.physics.length_unit as f32;
        // One Coulomb cone per contact point: rapier's default "simplified" model (one cone per
        // four points plus a twist term) lets an object held off its centre of mass (a mug by
        // its handle) twist out of a firm grasp.
        pw.integration_parameters.friction_model = FrictionModel::Coulomb;
        // Contacts stiffer than rapier's default (30 Hz): the grip force passes through the pad
        // contact, and a soft contact lets a pinched thin handle sink into the pad and slip.
        pw.integration_parameters.contact_softness = SpringCoefficients::new(scene.physics.contact_hz as f32, 10.0);

        let t = &scene.table;
        let table_body = pw.bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(
            t.center[0] as f32,
            t.center[1] as f32,
            (t.top_z - t.size[2] / 2.0) as f32,
        )));
        let table = ColliderBuilder::cuboid(t.size[0] as f32 / 2.0, t.size[1] as f32 / 2.0, t.size[2] as f32 / 2.0)
            .friction(t.friction as f32)
            .collision_groups(InteractionGroups::new(TABLE, Group::ALL, InteractionTestMode::And));
        pw.colliders.insert_with_parent(table, table_body, &mut pw.bodies);

        let q = robot.home().to_vec();
        let scale = cfg.limits.joint_speed_scale;
        let vmax = robot.chain.velocity.iter().map(|v| v * scale).collect();
        let amax = cfg.limits.joint_acceleration.clone();
        let (arm_poses, grip_poses) = robot.link_poses(&q, 0.0);

        let arm_groups = InteractionGroups::new(ROBOT, OBJECTS, InteractionTestMode::And);
        let mut arm_bodies = Vec::new();
        for (l, link) in robot.arm.links.iter().enumerate() {
            if link.collisions.is_empty() {
                continue;
            }
            let body = pw.bodies.insert(RigidBodyBuilder::kinematic_position_based().pose(to_rapier(&arm_poses[l])));
            for geom in &link.collisions {
                pw.colliders.insert_with_parent(urdf_collider(geom).collision_groups(arm_groups), body, &mut pw.bodies);
            }
            arm_bodies.push((l, body));
        }

        // Gripper: links moved by the finger joint (or its mimics) are dynamic fingers; the rest
        // is bolted to the flange and moves kinematically with it.
        let gm = &robot.gripper;
        let mut gripper_bodies = Vec::new();
        let mut link_body = vec![None; gm.links.len()];
        let finger_of = |l: usize| gm.parent_joint[l].filter(|&j| gm.joints[j].kind != JointKind::Fixed);
        for (l, link) in gm.links.iter().enumerate() {
            if finger_of(l).is_some() {
                continue;
            }
            let body = pw.bodies.insert(RigidBodyBuilder::kinematic_position_based().pose(to_rapier(&grip_poses[l])));
            for geom in &link.collisions {
                pw.colliders.insert_with_parent(urdf_collider(geom).collision_groups(arm_groups), body, &mut pw.bodies);
            }
            link_body[l] = Some(body);
            gripper_bodies.push((l, body));
        }
        let pad_friction = cfg.gripper.pad_friction as f32;
        let finger_groups = InteractionGroups::new(ROBOT, OBJECTS | TABLE, InteractionTestMode::And);
        let mut fingers = Vec::new();
        for (l, link) in gm.links.iter().enumerate() {
            let Some(j) = finger_of(l) else { continue };
            let jm = &gm.joints[j];
            let parent_body = link_body[jm.parent].ok_or_else(|| {
                Error::invalid(&gm.path, format!("joint '{}'.parent", jm.name), "a finger must hang from a link bolted to the flange")
            })?;
            if jm.origin.rotation.angle() > 1e-9 {
                return Err(Error::invalid(&gm.path, format!("joint '{}'.origin.rpy", jm.name), "finger joints must have rpy = 0 0 0"));
            }
            let vol: f64 = link.collisions.iter().map(|g| prim_volume(&g.shape.into())).sum();
            if vol <= 0.0 || link.mass <= 0.0 {
                return Err(Error::invalid(&gm.path, format!("link '{}'", link.name), "a finger needs collision geometry and mass"));
            }
            let density = (link.mass / vol) as f32;
            let body = pw.bodies.insert(RigidBodyBuilder::dynamic().pose(to_rapier(&grip_poses[l])).can_sleep(false));
            let pads = link
                .collisions
                .iter()
                .map(|geom| {
                    let c = urdf_collider(geom)
                        .density(density)
                        .friction(pad_friction)
                        .friction_combine_rule(CoefficientCombineRule::Multiply)
                        .collision_groups(finger_groups);
                    pw.colliders.insert_with_parent(c, body, &mut pw.bodies)
                })
                .collect();
            let axis = jm.axis.into_inner().cast::<f32>();
            let anchor = jm.origin.translation.vector.cast::<f32>();
            let joint = PrismaticJointBuilder::new(Vector::new(axis.x, axis.y, axis.z))
                .local_anchor1(Vector::new(anchor.x, anchor.y, anchor.z))
                .local_anchor2(Vector::ZERO)
                .limits([jm.lower as f32, jm.upper as f32])
                .motor_model(MotorModel::ForceBased)
                .motor_position(0.0, FINGER_STIFFNESS, FINGER_DAMPING)
                .motor_max_force(cfg.gripper.max_force as f32)
                .contacts_enabled(false);
            let joint = pw.impulse_joints.insert(parent_body, body, joint, true);
            let (multiplier, offset) = jm.mimic.as_ref().map_or((1.0, 0.0), |m| (m.multiplier, m.offset));
            fingers.push(Finger { link: l, body, joint, multiplier, offset, pads });
        }

        let n = robot.dof();
        let mut world = World {
            scene: scene.clone(),
            seed: 0,
            pw,
            robot,
            arm_bodies,
            gripper_bodies,
            fingers,
            objects: Vec::new(),
            q_target: q.clone(),
            q,
            qd: vec![0.0; n],
            vmax,
            amax,
            grip_cmd: 0.0,
            finger_setpoint: 0.0,
            pad_friction,
            dt,
            steps: 0,
        };
        for o in &scene.objects {
            world.add_object(o, scene.table.top_z)?;
        }
        Ok(world)
    }

    /// Places a scene-file primitive resting on the plane z = `surface_z`.
    pub fn add_object(&mut self, o: &ObjectConfig, surface_z: f64) -> Result<ObjectId> {
        let pose = iso_from_xyz_rpy([o.xy[0], o.xy[1], surface_z + o.shape.rest_height()], [0.0, 0.0, o.yaw]);
        self.add_spec(Arc::new(ObjectSpec::from_config(o)), &pose)
    }

    /// Places an object resting on the plane z = `surface_z` at (x, y) with heading `yaw`.
    pub fn add_resting(&mut self, spec: Arc<ObjectSpec>, x: f64, y: f64, yaw: f64, surface_z: f64) -> Result<ObjectId> {
        let pose = resting_pose(&spec, x, y, yaw, surface_z);
        self.insert_spec(spec, &pose, false)
    }

    /// Adds an object of named parts at `pose`: one rigid body, one collider per collision
    /// primitive, each with its part's density.
    pub fn add_spec(&mut self, spec: Arc<ObjectSpec>, pose: &Iso) -> Result<ObjectId> {
        self.insert_spec(spec, pose, false)
    }

    /// Adds `spec` resting on the surface at `surface_z` as scenery the camera sees and nothing
    /// touches: a fixed body whose colliders are sensors in no interaction group. It renders
    /// (colour and depth) like any object, so a diagnostic can put clutter in view without
    /// putting it in the arm's way.
    pub fn add_ghost_resting(&mut self, spec: Arc<ObjectSpec>, x: f64, y: f64, yaw: f64, surface_z: f64) -> Result<ObjectId> {
        let pose = resting_pose(&spec, x, y, yaw, surface_z);
        self.insert_spec(spec, &pose, true)
    }

    fn insert_spec(&mut self, spec: Arc<ObjectSpec>, pose: &Iso, ghost: bool) -> Result<ObjectId> {
        if self.object_id(&spec.name).is_some() {
            return Err(Error::Runtime(format!("an object named '{}' already exists", spec.name)));
        }
        let builder = match spec.kind {
            _ if ghost => RigidBodyBuilder::fixed(),
            // Damping stands in for rolling resistance, which rapier does not model: without it
            // a ball pushed once rolls forever.
            BodyKind::Dynamic => RigidBodyBuilder::dynamic().can_sleep(false).angular_damping(0.6).linear_damping(0.05),
            BodyKind::Fixed => RigidBodyBuilder::fixed(),
        };
        let body = self.pw.bodies.insert(builder.pose(to_rapier(pose)));
        let groups = if ghost { InteractionGroups::none() } else { InteractionGroups::new(OBJECTS, Group::ALL, InteractionTestMode::And) };
        let mut colliders = Vec::new();
        for (k, part) in spec.parts.iter().enumerate() {
            for g in part.geoms.iter().filter(|g| g.collide) {
                let Some(c) = prim_collider(&g.prim, &g.pose) else { continue };
                let c = c.density(part.density as f32).friction(spec.friction as f32).collision_groups(groups).sensor(ghost);
                colliders.push((self.pw.colliders.insert_with_parent(c, body, &mut self.pw.bodies), k));
            }
        }
        self.objects.push(Object { name: spec.name.clone(), spec, body, colliders, touched: false, hidden: false });
        Ok(ObjectId(self.objects.len() - 1))
    }

    /// Glues two objects together where they are now (a fixed joint): a breakable bond, e.g. the
    /// two halves of a loaf until a blade cuts through.
    pub fn glue(&mut self, a: ObjectId, b: ObjectId) -> ImpulseJointHandle {
        let (ba, bb) = (self.objects[a.0].body, self.objects[b.0].body);
        let rel = to_rapier(&(self.object_pose(a).inverse() * self.object_pose(b)));
        let joint = FixedJointBuilder::new().local_frame1(rel).local_frame2(Pose::IDENTITY);
        self.pw.impulse_joints.insert(ba, bb, joint, true)
    }

    /// Breaks a bond made by `glue`.
    pub fn unglue(&mut self, joint: ImpulseJointHandle) {
        self.pw.impulse_joints.remove(joint, true);
    }

    /// Removes every object (for a new episode in the same world).
    pub fn clear_objects(&mut self) {
        for o in self.objects.drain(..) {
            self.pw.bodies.remove(
                o.body,
                &mut self.pw.islands,
                &mut self.pw.colliders,
                &mut self.pw.impulse_joints,
                &mut self.pw.multibody_joints,
                &mut self.pw.soft_bodies,
                true,
            );
        }
    }

    pub fn scene(&self) -> &SceneConfig {
        &self.scene
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }

    pub fn robot(&self) -> &Arc<Robot> {
        &self.robot
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn time(&self) -> f64 {
        self.steps as f64 * self.dt
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Physics steps per control step.
    pub fn substeps(&self) -> usize {
        (self.robot.config.control.physics_hz / self.robot.config.control.rate_hz).round().max(1.0) as usize
    }

    pub fn q(&self) -> &[f64] {
        &self.q
    }

    pub fn qd(&self) -> &[f64] {
        &self.qd
    }

    pub fn q_target(&self) -> &[f64] {
        &self.q_target
    }

    pub fn tcp_pose(&self) -> Iso {
        self.robot.tcp(&self.q)
    }

    pub fn gripper_command(&self) -> f64 {
        self.grip_cmd
    }

    /// Measured travel of each finger from open (m).
    pub fn finger_travel(&self) -> Vec<f64> {
        let gm = &self.robot.gripper;
        self.fingers
            .iter()
            .map(|f| {
                let j = &gm.joints[gm.parent_joint[f.link].expect("finger has a joint")];
                let base = self.gripper_base_pose();
                let rest = base * j.origin;
                let now = from_rapier(self.pw.bodies[f.body].position());
                (rest.inverse() * now).translation.vector.dot(&j.axis)
            })
            .collect()
    }

    /// Distance between the pad faces (m): 0.085 when open for the 2F-85.
    pub fn gripper_opening(&self) -> f64 {
        let j = &self.robot.gripper.joints[self.robot.finger_joint];
        let stroke = 2.0 * (j.upper - j.lower);
        stroke - self.finger_travel().iter().sum::<f64>()
    }

    fn gripper_base_pose(&self) -> Iso {
        let (_, grip) = self.robot.link_poses(&self.q, 0.0);
        grip[self.robot.gripper.root]
    }

    pub fn object_id(&self, name: &str) -> Option<ObjectId> {
        self.objects.iter().position(|o| o.name == name).map(ObjectId)
    }

    pub fn object_names(&self) -> Vec<&str> {
        self.objects.iter().map(|o| o.name.as_str()).collect()
    }

    pub fn object_pose(&self, id: ObjectId) -> Iso {
        from_rapier(self.pw.bodies[self.objects[id.0].body].position())
    }

    /// Hides an object from the camera (rendering and ground truth) or shows it again; its
    /// physics is untouched. Late clutter (`ClutterKnob::late`) is hidden until the first action.
    pub fn set_hidden(&mut self, id: ObjectId, hidden: bool) {
        self.objects[id.0].hidden = hidden;
    }

    pub fn hidden(&self, id: ObjectId) -> bool {
        self.objects[id.0].hidden
    }

    /// Shows every hidden object.
    pub fn reveal_all(&mut self) {
        self.objects.iter_mut().for_each(|o| o.hidden = false);
    }

    pub fn set_object_pose(&mut self, id: ObjectId, pose: &Iso) {
        let b = &mut self.pw.bodies[self.objects[id.0].body];
        b.set_position(to_rapier(pose), true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(Vector::ZERO, true);
    }

    /// Changes the pad friction of both fingers (e.g. to study slip).
    pub fn set_pad_friction(&mut self, mu: f64) {
        self.pad_friction = mu as f32;
        for f in &self.fingers {
            for &p in &f.pads {
                self.pw.colliders[p].set_friction(mu as f32);
            }
        }
    }

    pub fn pad_friction(&self) -> f64 {
        self.pad_friction as f64
    }

    /// Poses of every body, robot links first (name, pose) — what a renderer draws.
    pub fn body_poses(&self) -> Vec<(String, Iso)> {
        let gm = &self.robot.gripper;
        let mut out = Vec::new();
        for &(l, h) in &self.arm_bodies {
            out.push((self.robot.arm.links[l].name.clone(), from_rapier(self.pw.bodies[h].position())));
        }
        for &(l, h) in &self.gripper_bodies {
            out.push((gm.links[l].name.clone(), from_rapier(self.pw.bodies[h].position())));
        }
        for f in &self.fingers {
            out.push((gm.links[f.link].name.clone(), from_rapier(self.pw.bodies[f.body].position())));
        }
        for o in &self.objects {
            out.push((o.name.clone(), from_rapier(self.pw.bodies[o.body].position())));
        }
        out
    }

    /// Poses of every arm link and every gripper link as simulated (the fingers where their
    /// dynamic bodies are, not where their joints were commanded).
    pub fn robot_link_poses(&self) -> (Vec<Iso>, Vec<Iso>) {
        let (arm, mut grip) = self.robot.link_poses(&self.q, 0.0);
        for f in &self.fingers {
            grip[f.link] = from_rapier(self.pw.bodies[f.body].position());
        }
        (arm, grip)
    }

    /// Objects with their specs, in insertion order.
    pub fn objects(&self) -> impl Iterator<Item = (ObjectId, &Arc<ObjectSpec>)> {
        self.objects.iter().enumerate().map(|(i, o)| (ObjectId(i), &o.spec))
    }

    pub fn object_spec(&self, id: ObjectId) -> &Arc<ObjectSpec> {
        &self.objects[id.0].spec
    }

    /// World position of an object's centre of mass (m).
    pub fn object_com(&self, id: ObjectId) -> Vector3<f64> {
        let c = self.pw.bodies[self.objects[id.0].body].center_of_mass();
        Vector3::new(c.x as f64, c.y as f64, c.z as f64)
    }

    /// Linear velocity of an object's body (m/s).
    pub fn object_velocity(&self, id: ObjectId) -> Vector3<f64> {
        let v = self.pw.bodies[self.objects[id.0].body].linvel();
        Vector3::new(v.x as f64, v.y as f64, v.z as f64)
    }

    /// Sets an object's linear velocity (m/s), e.g. to start it rolling.
    pub fn set_object_velocity(&mut self, id: ObjectId, v: Vector3<f64>) {
        self.pw.bodies[self.objects[id.0].body].set_linvel(Vector::new(v.x as _, v.y as _, v.z as _), true);
    }

    /// Sets new joint targets for the servo, clamped to the joint limits.
    pub fn set_joint_targets(&mut self, q: &[f64]) -> Result<()> {
        if q.len() != self.q.len() || q.iter().any(|x| !x.is_finite()) {
            return Err(Error::Runtime(format!("joint targets must be {} finite values, got {q:?}", self.q.len())));
        }
        self.q_target.copy_from_slice(q);
        self.robot.chain.clamp(&mut self.q_target);
        Ok(())
    }

    /// Gripper command: 0 open, 1 closed. Values outside [0, 1] are clamped.
    pub fn set_gripper(&mut self, g: f64) -> Result<()> {
        if !g.is_finite() {
            return Err(Error::Runtime(format!("gripper command must be finite, got {g}")));
        }
        self.grip_cmd = g.clamp(0.0, 1.0);
        Ok(())
    }

    /// Teleports the arm (for resets): joints, targets and finger bodies jump, velocities zero.
    pub fn reset_arm(&mut self, q: &[f64], gripper: f64) -> Result<()> {
        self.set_joint_targets(q)?;
        self.set_gripper(gripper)?;
        self.q.copy_from_slice(&self.q_target);
        self.qd.iter_mut().for_each(|v| *v = 0.0);
        self.finger_setpoint = self.robot.finger_travel(self.grip_cmd);
        let (arm, grip) = self.robot.link_poses(&self.q, self.finger_setpoint);
        let bodies = self.arm_bodies.iter().map(|&(l, h)| (h, arm[l]));
        let bodies = bodies.chain(self.gripper_bodies.iter().map(|&(l, h)| (h, grip[l])));
        let bodies: Vec<_> = bodies.chain(self.fingers.iter().map(|f| (f.body, grip[f.link]))).collect();
        for (h, pose) in bodies {
            let b = &mut self.pw.bodies[h];
            b.set_position(to_rapier(&pose), true);
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
        }
        self.drive_fingers();
        Ok(())
    }

    /// Time-optimal-ish servo per joint: velocity toward the target limited by the gain, the
    /// velocity limit and the braking distance, with acceleration limited each step.
    fn servo(&mut self) {
        let gain = self.robot.config.control.servo_gain;
        let dt = self.dt;
        for k in 0..self.q.len() {
            let e = self.q_target[k] - self.q[k];
            let brake = (2.0 * self.amax[k] * e.abs()).sqrt();
            let v_des = (gain * e).clamp(-self.vmax[k], self.vmax[k]).clamp(-brake, brake);
            let dv = (v_des - self.qd[k]).clamp(-self.amax[k] * dt, self.amax[k] * dt);
            self.qd[k] += dv;
            self.q[k] += self.qd[k] * dt;
        }
        self.robot.chain.clamp(&mut self.q);
    }

    fn drive_fingers(&mut self) {
        let gm = &self.robot.gripper;
        for f in &self.fingers {
            let jm = &gm.joints[gm.parent_joint[f.link].expect("finger has a joint")];
            let limit = (f.multiplier * self.finger_setpoint + f.offset).clamp(jm.lower, jm.upper);
            if let Some(j) = self.pw.impulse_joints.get_mut(f.joint, false) {
                j.data.set_limits(JointAxis::LinX, [jm.lower as f32, limit as f32]);
                j.data.set_motor_position(JointAxis::LinX, (limit + FINGER_OVERSHOOT) as f32, FINGER_STIFFNESS, FINGER_DAMPING);
            }
        }
    }

    /// One physics step.
    pub fn step(&mut self) {
        self.servo();
        let target = self.robot.finger_travel(self.grip_cmd);
        let max = self.robot.config.gripper.max_speed * self.dt;
        let prev = self.finger_setpoint;
        self.finger_setpoint += (target - self.finger_setpoint).clamp(-max, max);
        if self.finger_setpoint != prev {
            self.drive_fingers();
        }
        let (arm, grip) = self.robot.link_poses(&self.q, 0.0);
        for &(l, h) in &self.arm_bodies {
            self.pw.bodies[h].set_next_kinematic_position(to_rapier(&arm[l]));
        }
        for &(l, h) in &self.gripper_bodies {
            self.pw.bodies[h].set_next_kinematic_position(to_rapier(&grip[l]));
        }
        self.pw.step();
        self.steps += 1;
    }

    pub fn step_for(&mut self, seconds: f64) {
        let n = (seconds / self.dt).round() as usize;
        for _ in 0..n {
            self.step();
        }
    }

    /// Turns a policy action into servo and gripper targets: the TCP delta is limited to the
    /// configured TCP speeds over one control period, the target is clipped into the workspace
    /// box, and IK (seeded at the current joints) gives joint targets. Non-finite actions are
    /// refused before anything moves.
    pub fn command_action(&mut self, action: &Action) -> Result<IkSolution> {
        action.validate()?;
        let lim = &self.robot.config.limits;
        let period = 1.0 / self.robot.config.control.rate_hz;
        let d = action.ee_delta.map(|x| x as f64);
        let dp = clamp_norm(Vector3::new(d[0], d[1], d[2]), lim.max_tcp_speed * period);
        let dr = clamp_norm(Vector3::new(d[3], d[4], d[5]), lim.max_tcp_rot_speed * period);
        let mut target = apply_delta(&self.tcp_pose(), dp, dr);
        for i in 0..3 {
            target.translation.vector[i] = target.translation.vector[i].clamp(lim.workspace_min[i], lim.workspace_max[i]);
        }
        let sol = self.robot.chain.ik(&target, &self.q, &IkParams::default())?;
        // An unreachable target gives IK's best effort, which may put the tool outside the
        // workspace box (through the table): then the arm holds its targets instead.
        let reached = self.robot.tcp(&sol.q).translation.vector;
        let inside = (0..3).all(|i| reached[i] >= lim.workspace_min[i] - 0.01 && reached[i] <= lim.workspace_max[i] + 0.01);
        if sol.converged || inside {
            self.set_joint_targets(&sol.q)?;
        }
        self.set_gripper(action.gripper as f64)?;
        Ok(sol)
    }

    /// Applies an action and advances one control period.
    pub fn control_step(&mut self, action: &Action) -> Result<IkSolution> {
        let sol = self.command_action(action)?;
        self.objects.iter_mut().for_each(|o| o.touched = false);
        for _ in 0..self.substeps() {
            self.step();
            for i in 0..self.objects.len() {
                if !self.objects[i].touched && self.robot_touches(ObjectId(i)) {
                    self.objects[i].touched = true;
                }
            }
        }
        Ok(sol)
    }
}

/// The pose of `spec` resting on the plane z = `surface_z` at (x, y) with heading `yaw` (a
/// tenth of a millimetre above it, so it starts out of contact).
fn resting_pose(spec: &ObjectSpec, x: f64, y: f64, yaw: f64, surface_z: f64) -> Iso {
    iso_from_xyz_rpy([x, y, surface_z - spec.bottom_z() + 1e-4], [0.0, 0.0, yaw])
}
