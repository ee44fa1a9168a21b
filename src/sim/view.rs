//! What the camera sees of a `World`: meshes for the robot (from the URDF visuals), the table,
//! the backdrop and the objects, uploaded once, and a `RenderScene` at the world's current
//! poses. This is the only place where simulator state meets the renderer.

use nalgebra::{Translation3, UnitQuaternion, Vector3};

use crate::error::Result;
use crate::math::Iso;
use crate::render::{Buffers, DrawItem, Material, Mesh, MeshId, RenderScene, Renderer};
use crate::sim::objects::prim_mesh;
use crate::sim::variation::Distractor;
use crate::sim::urdf::{Geom, LinkModel};
use crate::sim::world::World;
use crate::types::{Frame, GroundTruth, Observation, PartTruth};

/// Instance ids in rendered frames. Objects get `FIRST_OBJECT + index` in scene order.
pub const ROBOT_INSTANCE: u16 = 1;
pub const TABLE_INSTANCE: u16 = 2;
pub const BACKGROUND_INSTANCE: u16 = 3;
pub const DISTRACTOR_INSTANCE: u16 = 4;
pub const FIRST_OBJECT: u16 = 16;

pub fn geom_mesh(g: &Geom) -> Mesh {
    prim_mesh(&g.shape.into()).transformed(&g.origin)
}

struct LinkVisual {
    gripper: bool,
    link: usize,
    mesh: MeshId,
    material: Material,
    part: u16,
}

pub struct SceneView {
    robot: Vec<LinkVisual>,
    statics: Vec<DrawItem>,
    /// Per world object: (mesh, material) of each part.
    objects: Vec<Vec<(MeshId, Material)>>,
    distractor: Option<(Distractor, Vec<MeshId>)>,
    pub lights: Vec<crate::render::Light>,
    pub ambient: [f32; 3],
    pub sky: [f32; 3],
    pub show_robot: bool,
}

impl SceneView {
    /// Uploads the meshes of `world` as built from its scene (after variation).
    pub fn new(renderer: &mut Renderer, world: &World) -> Self {
        let scene = world.scene();
        let robot_model = world.robot();
        let mut robot = Vec::new();
        let mut part = 1u16;
        let mut add_links = |links: &[LinkModel], gripper: bool, robot: &mut Vec<LinkVisual>| {
            for (l, link) in links.iter().enumerate() {
                for v in &link.visuals {
                    let c = v.rgba.unwrap_or([0.6, 0.6, 0.6, 1.0]);
                    robot.push(LinkVisual { gripper, link: l, mesh: renderer.add_mesh(&geom_mesh(v)), material: Material::solid([c[0], c[1], c[2]]), part });
                }
                part += 1;
            }
        };
        add_links(&robot_model.arm.links, false, &mut robot);
        add_links(&robot_model.gripper.links, true, &mut robot);

        let t = &scene.table;
        let top = t.top_z;
        let table_pose = Iso::translation(t.center[0], t.center[1], top - t.size[2] / 2.0);
        let table = Mesh::cuboid([t.size[0] as f32 / 2.0, t.size[1] as f32 / 2.0, t.size[2] as f32 / 2.0]);
        let mut statics = vec![DrawItem { mesh: renderer.add_mesh(&table), pose: table_pose, material: t.material, instance_id: TABLE_INSTANCE, part_id: 1 }];

        // Backdrop: a wall facing the camera beyond the table, and a floor 0.75 m below the top.
        let bg = &scene.background;
        let cam = &scene.camera;
        let mut d = Vector3::from(cam.target) - Vector3::from(cam.eye);
        d.z = 0.0;
        let d = if d.norm() > 1e-6 { d.normalize() } else { Vector3::x() };
        let reach = (t.size[0] * d.x.abs() + t.size[1] * d.y.abs()) / 2.0;
        let c = Vector3::new(t.center[0], t.center[1], top) + d * (reach + bg.wall_distance);
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), d.y.atan2(d.x));
        let wall_pose = Iso::from_parts(Translation3::new(c.x, c.y, top + 0.25), yaw);
        let wall = Mesh::cuboid([0.01, 4.0, 2.0]);
        statics.push(DrawItem { mesh: renderer.add_mesh(&wall), pose: wall_pose, material: bg.wall, instance_id: BACKGROUND_INSTANCE, part_id: 1 });
        let floor = Mesh::cuboid([4.0, 4.0, 0.01]);
        let floor_pose = Iso::translation(t.center[0], t.center[1], top - 0.76);
        statics.push(DrawItem { mesh: renderer.add_mesh(&floor), pose: floor_pose, material: bg.floor, instance_id: BACKGROUND_INSTANCE, part_id: 2 });

        let mut view = SceneView {
            robot,
            statics,
            objects: Vec::new(),
            distractor: scene.variation.distractor.as_ref().map(|k| {
                let d = Distractor::sample(k, t.top_z, world.seed());
                let meshes = d.limbs(0.0).iter().map(|(p, _)| renderer.add_mesh(&prim_mesh(p))).collect();
                (d, meshes)
            }),
            lights: scene.lighting.lights.clone(),
            ambient: scene.lighting.ambient,
            sky: bg.sky,
            show_robot: true,
        };
        view.sync_objects(renderer, world);
        view
    }

    /// Uploads meshes for objects added to the world since the last call.
    pub fn sync_objects(&mut self, renderer: &mut Renderer, world: &World) {
        for (_, o) in world.objects().skip(self.objects.len()) {
            let parts = (0..o.parts.len()).map(|k| (renderer.add_mesh(&o.part_mesh(k)), Material::solid(o.parts[k].color))).collect();
            self.objects.push(parts);
        }
    }

    /// The scene at the world's current poses.
    pub fn render_scene(&self, world: &World) -> RenderScene {
        let mut items = self.statics.clone();
        if self.show_robot {
            let (arm, grip) = world.robot_link_poses();
            for v in &self.robot {
                let pose = if v.gripper { grip[v.link] } else { arm[v.link] };
                items.push(DrawItem { mesh: v.mesh, pose, material: v.material, instance_id: ROBOT_INSTANCE, part_id: v.part });
            }
        }
        for ((id, _), parts) in world.objects().zip(&self.objects).filter(|((id, _), _)| !world.hidden(*id)) {
            let pose = world.object_pose(id);
            for (k, (mesh, material)) in parts.iter().enumerate() {
                items.push(DrawItem { mesh: *mesh, pose, material: *material, instance_id: FIRST_OBJECT + id.0 as u16, part_id: k as u16 + 1 });
            }
        }
        if let Some((d, meshes)) = &self.distractor {
            let skin = Material::solid([0.55, 0.42, 0.35]);
            for ((_, pose), mesh) in d.limbs(world.time()).into_iter().zip(meshes) {
                items.push(DrawItem { mesh: *mesh, pose, material: skin, instance_id: DISTRACTOR_INSTANCE, part_id: 1 });
            }
        }
        RenderScene { items, lights: self.lights.clone(), ambient: self.ambient, background: self.sky }
    }
}

/// The robot's own state as an observation, with `frame` (and `truth`) as given.
fn observation(world: &World, frame: Frame, truth: Option<GroundTruth>) -> Observation {
    let robot = world.robot();
    let travel = world.finger_travel().first().copied().unwrap_or(0.0);
    Observation {
        frame,
        camera: world.scene().camera.camera(),
        q: world.q().to_vec(),
        tcp: world.tcp_pose(),
        gripper: world.gripper_command(),
        gripper_position: robot.closure_of_travel(travel),
        ee_points: robot.ee_keypoints(world.q(), travel),
        t: world.time(),
        truth,
    }
}

/// The observation without a camera frame (agents that need none: scripted experts).
pub fn unrendered(world: &World) -> Observation {
    observation(world, Frame::empty(), None)
}

/// Renders the world's camera and assembles the observation; `truth` also renders the
/// ground-truth buffers and fills `Observation::truth`, `depth` keeps only the depth buffer
/// (a depth camera's frame, no ground truth).
pub fn observe(renderer: &mut Renderer, view: &mut SceneView, world: &World, truth: bool, depth: bool) -> Result<Observation> {
    observe_buffers(renderer, view, world, buffers(truth, depth), truth)
}

/// The buffers an observation with ground truth (`truth`) or a depth image (`depth`) renders:
/// a depth camera's frame has no ids or surface coordinates, which are ground truth.
pub fn buffers(truth: bool, depth: bool) -> Buffers {
    match (truth, depth) {
        (true, _) => Buffers::All,
        (false, true) => Buffers::RgbDepth,
        (false, false) => Buffers::Rgb,
    }
}

/// `observe` with the frame's buffers named (`which`) and `Observation::truth` filled or not.
pub fn observe_buffers(renderer: &mut Renderer, view: &mut SceneView, world: &World, which: Buffers, truth: bool) -> Result<Observation> {
    view.sync_objects(renderer, world);
    let camera = world.scene().camera.camera();
    let frame = renderer.render_buffers(&view.render_scene(world), &camera, which)?;
    let truth = truth.then(|| GroundTruth {
        parts: world
            .objects()
            .filter(|(id, _)| !world.hidden(*id))
            .flat_map(|(id, spec)| {
                let pose = world.object_pose(id);
                spec.parts.iter().enumerate().map(move |(k, p)| PartTruth {
                    instance_id: FIRST_OBJECT + id.0 as u16,
                    part_id: k as u16 + 1,
                    object: spec.name.clone(),
                    family: spec.family.clone(),
                    part: p.name.clone(),
                    affordances: p.affordances.clone(),
                    regions: p.regions.clone(),
                    pose,
                })
            })
            .collect(),
        state: Vec::new(),
    });
    Ok(observation(world, frame, truth))
}
