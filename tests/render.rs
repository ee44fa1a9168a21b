//! The offscreen renderer against geometry computed independently: ray casts, occlusion,
//! determinism, lighting, and the default scene.

use crate::common;

use afford2act::config::SceneConfig;
use afford2act::math::Iso;
use afford2act::render::{Camera, DrawItem, Intrinsics, Light, Material, Mesh, RenderScene, Renderer, look_at};
use afford2act::sim::World;
use afford2act::sim::view::{ROBOT_INSTANCE, SceneView, TABLE_INSTANCE};
use nalgebra::{Point3, Vector3};

fn renderer() -> Renderer {
    Renderer::new(Default::default()).expect("a wgpu adapter (run scripts/setup.sh for Mesa's drivers)")
}

fn camera() -> Camera {
    Camera {
        intrinsics: Intrinsics::from_vfov(160, 120, 50.0),
        pose: look_at(Point3::new(0.9, -0.7, 0.6), Point3::new(0.0, 0.0, 0.1), Vector3::z()),
        near: 0.05,
        far: 5.0,
    }
}

fn light() -> Light {
    Light { direction: [0.2, 0.4, -1.0], color: [1.0, 1.0, 1.0], intensity: 0.8 }
}

/// Two axis-aligned boxes: (centre, half extents, instance id).
const BOXES: [([f64; 3], [f64; 3], u16); 2] = [([0.0, 0.0, 0.1], [0.2, 0.15, 0.1], 5), ([0.35, -0.3, 0.05], [0.05, 0.05, 0.05], 6)];

fn box_scene(r: &mut Renderer) -> RenderScene {
    let items = BOXES
        .iter()
        .map(|(c, h, id)| DrawItem {
            mesh: r.add_mesh(&Mesh::cuboid(h.map(|x| x as f32))),
            pose: Iso::translation(c[0], c[1], c[2]),
            material: Material::solid([0.7, 0.4, 0.3]),
            instance_id: *id,
            part_id: *id + 100,
        })
        .collect();
    RenderScene { items, lights: vec![light()], ambient: [0.3; 3], background: [0.1, 0.1, 0.1] }
}

/// Nearest hit of a ray with an axis-aligned box (slab method); written for this test only.
fn ray_box(o: &Point3<f64>, d: &Vector3<f64>, c: [f64; 3], h: [f64; 3]) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        let (lo, hi) = (c[k] - h[k], c[k] + h[k]);
        if d[k].abs() < 1e-12 {
            if o[k] < lo || o[k] > hi {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo - o[k]) / d[k], (hi - o[k]) / d[k]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 <= t1).then_some(t0)
}

#[test]
fn projected_points_land_on_pixels_with_their_depth_and_part() {
    let mut r = renderer();
    let scene = box_scene(&mut r);
    let cam = camera();
    let frame = r.render(&scene, &cam, true).unwrap();
    let origin = Point3::from(cam.pose.translation.vector);
    let mut checked = 0;
    for v in (2..118).step_by(3) {
        for u in (2..158).step_by(3) {
            let (uc, vc) = (u as f64 + 0.5, v as f64 + 0.5);
            let dir = cam.ray(uc, vc);
            let hit = BOXES.iter().filter_map(|(c, h, id)| ray_box(&origin, &dir, *c, *h).map(|t| (t, *id))).min_by(|a, b| a.0.total_cmp(&b.0));
            let Some((t, id)) = hit else { continue };
            let p = origin + dir.into_inner() * t;
            // Skip points within 2 mm of a box edge, where the pixel centre could hit either face.
            let (c, h, _) = BOXES.iter().find(|b| b.2 == id).unwrap();
            let on_faces = (0..3).filter(|&k| ((p[k] - c[k]).abs() - h[k]).abs() < 2e-3).count();
            if on_faces != 1 {
                continue;
            }
            let proj = cam.project(&p).unwrap();
            assert_eq!(proj.pixel(160, 120), Some((u, v)), "project() of a ray point returns its pixel");
            let i = frame.index(u, v);
            assert!((frame.depth[i] as f64 - proj.depth).abs() <= 1e-3, "depth {} vs {} at ({u},{v})", frame.depth[i], proj.depth);
            assert_eq!(frame.instance_id[i], id);
            assert_eq!(frame.part_id[i], id + 100);
            let back = cam.unproject(uc, vc, proj.depth);
            assert!((back - p).norm() < 1e-9);
            checked += 1;
        }
    }
    assert!(checked > 100, "only {checked} pixels checked");
}

#[test]
fn same_scene_renders_byte_identical_buffers() {
    let mut r = renderer();
    let scene = box_scene(&mut r);
    let a = r.render(&scene, &camera(), true).unwrap();
    let b = r.render(&scene, &camera(), true).unwrap();
    assert_eq!(a, b);
    let mut r2 = renderer();
    let scene2 = box_scene(&mut r2);
    assert_eq!(a, r2.render(&scene2, &camera(), true).unwrap(), "a second renderer gives the same bytes");
}

#[test]
fn nearer_object_occludes_the_farther_in_instance_ids() {
    let mut r = renderer();
    let cam = camera();
    let eye = Point3::from(cam.pose.translation.vector);
    let far_c = Point3::new(0.0, 0.0, 0.1);
    let near_c = eye + (far_c - eye) * 0.5;
    let mesh = r.add_mesh(&Mesh::cuboid([0.05; 3]));
    let item = |c: Point3<f64>, id| DrawItem { mesh, pose: Iso::translation(c.x, c.y, c.z), material: Material::solid([0.5; 3]), instance_id: id, part_id: 1 };
    let scene = RenderScene { items: vec![item(far_c, 7), item(near_c, 8)], lights: vec![light()], ambient: [0.3; 3], background: [0.0; 3] };
    let frame = r.render(&scene, &cam, true).unwrap();
    let (u, v) = cam.project(&far_c).unwrap().pixel(160, 120).unwrap();
    assert_eq!(frame.instance_id[frame.index(u, v)], 8, "the nearer box covers the farther");
    assert!(!frame.instance_id.contains(&7), "the far box, half the size on screen, is fully hidden");
    // Without the near box, the far one shows.
    let alone = RenderScene { items: vec![item(far_c, 7)], ..scene };
    assert_eq!(r.render(&alone, &cam, true).unwrap().instance_id[frame.index(u, v)], 7);
}

fn default_world() -> (SceneConfig, World) {
    let scene = SceneConfig::load(&common::path("scenes/default.toml")).unwrap();
    let world = World::from_scene(&scene).unwrap();
    (scene, world)
}

#[test]
fn table_only_scene_has_no_robot_pixels_and_the_full_scene_does() {
    let (scene, world) = default_world();
    let mut r = renderer();
    let mut view = SceneView::new(&mut r, &world);
    let cam = scene.camera.camera();
    let full = r.render(&view.render_scene(&world), &cam, true).unwrap();
    let robot_px = full.instance_id.iter().filter(|&&i| i == ROBOT_INSTANCE).count();
    assert!(robot_px > 500, "the arm is in view ({robot_px} px)");
    view.show_robot = false;
    let mut table_only = view.render_scene(&world);
    table_only.items.retain(|i| i.instance_id == TABLE_INSTANCE);
    let f = r.render(&table_only, &cam, true).unwrap();
    assert!(!f.instance_id.contains(&ROBOT_INSTANCE));
    assert!(f.instance_id.iter().filter(|&&i| i == TABLE_INSTANCE).count() > 5000);
    assert!(f.instance_id.iter().all(|&i| i == 0 || i == TABLE_INSTANCE));
}

#[test]
fn moving_a_light_changes_rgb_but_not_depth() {
    let (scene, world) = default_world();
    let mut r = renderer();
    let view = SceneView::new(&mut r, &world);
    let cam = scene.camera.camera();
    let mut rs = view.render_scene(&world);
    let a = r.render(&rs, &cam, true).unwrap();
    rs.lights[0].direction = [-0.8, 0.3, -0.4];
    let b = r.render(&rs, &cam, true).unwrap();
    assert_ne!(a.rgb, b.rgb);
    let changed = a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x != y).count();
    assert!(changed > 1000, "{changed} channels changed");
    assert_eq!(a.depth, b.depth);
    assert_eq!(a.instance_id, b.instance_id);
}

#[test]
fn rgb_only_path_matches_the_full_path() {
    let (scene, world) = default_world();
    let mut r = renderer();
    let view = SceneView::new(&mut r, &world);
    let rs = view.render_scene(&world);
    let cam = scene.camera.camera();
    let fast = r.render(&rs, &cam, false).unwrap();
    let full = r.render(&rs, &cam, true).unwrap();
    assert_eq!(fast.rgb, full.rgb);
    assert!(!fast.has_buffers());
}

/// Each reduced mode fills exactly its buffers, with the full render's bits in them, on the
/// default scene seen from its camera and from a second, nearer viewpoint.
#[test]
fn every_buffer_mode_writes_the_full_renders_bits() {
    use afford2act::render::Buffers;
    let (scene, world) = default_world();
    let mut r = renderer();
    let view = SceneView::new(&mut r, &world);
    let rs = view.render_scene(&world);
    let near = Camera { pose: look_at(Point3::new(0.75, -0.35, 0.45), Point3::new(0.4, 0.0, 0.05), Vector3::z()), ..scene.camera.camera() };
    for cam in [scene.camera.camera(), near] {
        let full = r.render_buffers(&rs, &cam, Buffers::All).unwrap();
        let bits = |d: &[f32]| d.iter().map(|z| z.to_bits()).collect::<Vec<_>>();
        assert!(full.depth.iter().filter(|z| **z > 0.0).count() > full.depth.len() / 2);
        let rgbd = r.render_buffers(&rs, &cam, Buffers::RgbDepth).unwrap();
        assert_eq!(rgbd.rgb, full.rgb);
        assert_eq!(bits(&rgbd.depth), bits(&full.depth));
        assert!(rgbd.instance_id.is_empty() && rgbd.part_id.is_empty() && rgbd.surface_coord.is_empty());
        let depth = r.render_buffers(&rs, &cam, Buffers::Depth).unwrap();
        assert_eq!(bits(&depth.depth), bits(&full.depth));
        assert!(depth.rgb.is_empty() && depth.instance_id.is_empty() && depth.surface_coord.is_empty());
        assert_eq!((depth.width, depth.height), (full.width, full.height));
        let rgb = r.render_buffers(&rs, &cam, Buffers::Rgb).unwrap();
        assert_eq!(rgb.rgb, full.rgb);
        assert!(rgb.depth.is_empty());
    }
}

#[test]
fn default_camera_sees_the_workspace_and_the_cube() {
    let (scene, world) = default_world();
    let cam = scene.camera.camera();
    let lim = &world.robot().config.limits;
    // The table-top part of the workspace box projects inside the image.
    for x in [-0.5, -0.1] {
        for y in [-0.3, 0.3] {
            let p = cam.project(&Point3::new(x, y, 0.0)).unwrap();
            assert!(p.pixel(224, 224).is_some(), "workspace corner ({x},{y}) off-screen: {p:?}");
        }
    }
    assert!(lim.workspace_max[2] > 0.3);
    let mut r = renderer();
    let view = SceneView::new(&mut r, &world);
    let f = r.render(&view.render_scene(&world), &cam, true).unwrap();
    let cube = world.object_id("cube").unwrap();
    let c = world.object_pose(cube).translation.vector;
    let (u, v) = cam.project(&Point3::from(c + Vector3::new(0.0, 0.0, 0.02))).unwrap().pixel(224, 224).unwrap();
    assert_eq!(f.instance_id[f.index(u, v)], afford2act::sim::view::FIRST_OBJECT);
}

#[test]
fn no_adapter_error_names_the_driver_package() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_afford2act"))
        .args(["render", "--out", "/dev/null"])
        .env("WGPU_BACKEND", "metal")
        .current_dir(common::root())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("mesa-vulkan-drivers") && !err.contains("panicked"), "{err}");
}

#[test]
fn bad_camera_values_name_file_and_field() {
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(common::path("scenes/default.toml")).unwrap();
    for (edit, expect) in [
        (text.replace("vfov_deg = 55.0", "vfov_deg = 0.0"), "camera.vfov_deg"),
        (text.replace("near = 0.05", "near = 0.05\nzoom = 2"), "unknown field `zoom`"),
        (text.replace("intensity = 0.75", "intensity = -1.0"), "lighting.lights[0].intensity"),
        (text.replace("pattern = \"noise\"", "pattern = \"plaid\""), "unknown variant `plaid`"),
    ] {
        assert_ne!(edit, text, "case '{expect}' did not edit the scene");
        let p = dir.join("scene.toml");
        std::fs::write(&p, edit).unwrap();
        let err = SceneConfig::load(&p).unwrap_err().to_string();
        assert!(err.contains(expect) && err.contains("scene.toml"), "expected {expect}: {err}");
    }
}

#[test]
fn camera_can_be_given_by_calibrated_intrinsics_and_pose() {
    let scene = SceneConfig::load(&common::path("scenes/default.toml")).unwrap();
    let looked = scene.camera.camera();
    let mut cfg = scene.camera.clone();
    let k = looked.intrinsics;
    (cfg.fx, cfg.fy, cfg.cx, cfg.cy) = (Some(k.fx), Some(k.fy), Some(k.cx), Some(k.cy));
    let (r, p, y) = looked.pose.rotation.euler_angles();
    cfg.pose_xyz = Some(looked.pose.translation.vector.into());
    cfg.pose_rpy = Some([r, p, y]);
    let given = cfg.camera();
    assert_eq!(given.intrinsics, k);
    let q = Point3::new(-0.3, 0.1, 0.05);
    let (a, b) = (looked.project(&q).unwrap(), given.project(&q).unwrap());
    assert!((a.u - b.u).abs() < 1e-6 && (a.v - b.v).abs() < 1e-6 && (a.depth - b.depth).abs() < 1e-9);
}
