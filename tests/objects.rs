//! Every object family: named parts with affordances, stable on the table, rendered with
//! per-part ids and canonical surface coordinates in [0, 1]^3.

use crate::common;

use std::sync::Arc;

use afford2act::config::SceneConfig;
use afford2act::render::Renderer;
use afford2act::sim::objects::{BodyKind, families};
use afford2act::sim::view::{FIRST_OBJECT, SceneView};
use afford2act::sim::{Robot, World};

/// The affordance each family must carry on some part.
const EXPECTED: &[(&str, &str)] = &[
    ("mug", "hold"), ("mug", "pour"), ("teapot", "hold"), ("teapot", "pour"), ("pitcher", "hold"), ("jug", "hold"), ("jug", "pour"), ("bowl", "stir"),
    ("ball", "kick"), ("can", "kick"), ("goal", "goal"), ("goal_zone", "goal"), ("knife", "cut_with"), ("knife", "hold"), ("cleaver", "cut_with"),
    ("brush", "sweep"), ("broom", "sweep"), ("spoon", "stir"), ("spatula", "stir"), ("ladle", "stir"),
];

fn empty_world() -> World {
    let mut scene = SceneConfig::load(&common::path("scenes/default.toml")).unwrap();
    scene.objects.clear();
    World::new(&scene.clone(), Arc::new(Robot::load(&scene.robot_path()).unwrap())).unwrap()
}

#[test]
fn every_family_has_its_affordances_and_instances_differ() {
    for family in families::FAMILIES {
        let a = families::build(family, 1).unwrap();
        let b = families::build(family, 2).unwrap();
        assert_eq!(a, families::build(family, 1).unwrap(), "{family}: same seed, same instance");
        assert_ne!(a, b, "{family}: instances 1 and 2 are identical");
        for (f, aff) in EXPECTED.iter().filter(|(f, _)| f == family) {
            assert!(!a.parts_with(aff).is_empty(), "{f} has no '{aff}' part");
        }
    }
    assert!(families::build("sofa", 1).is_none());
}

#[test]
fn every_family_rests_stably_on_the_table() {
    // Ten families per world, far enough apart that no two touch (the broom is 25 cm long).
    for chunk in families::FAMILIES.chunks(10) {
        let mut w = empty_world();
        let mut ids = Vec::new();
        for (k, family) in chunk.iter().enumerate() {
            let spec = Arc::new(families::build(family, 3).unwrap());
            let (x, y) = (-0.7 + 0.3 * (k % 3) as f64, -0.5 + 0.2 * (k / 3) as f64);
            ids.push((family, w.add_resting(spec, x, y, 0.3, 0.0).unwrap()));
        }
        let before: Vec<_> = ids.iter().map(|(_, id)| w.object_pose(*id)).collect();
        w.step_for(2.0);
        for ((family, id), p0) in ids.iter().zip(before) {
            let p = w.object_pose(*id);
            let moved = (p.translation.vector - p0.translation.vector).norm();
            let turned = (p.rotation * p0.rotation.inverse()).angle();
            assert!(moved < 0.01 && turned < 0.05, "{family} moved {moved:.4} m / turned {turned:.3} rad while resting");
            if w.object_spec(*id).kind == BodyKind::Dynamic {
                assert!(p.translation.z > -0.005, "{family} sank through the table");
            }
        }
    }
}

#[test]
fn parts_render_with_their_ids_and_normalised_surface_coords() {
    let mut w = empty_world();
    let a = w.add_resting(Arc::new(families::build("mug", 1).unwrap()), -0.36, -0.05, -1.57, 0.0).unwrap();
    let b = w.add_resting(Arc::new(families::build("mug", 2).unwrap()), -0.2, -0.05, -1.57, 0.0).unwrap();
    let mut r = Renderer::new(Default::default()).unwrap();
    let view = SceneView::new(&mut r, &w);
    let f = r.render(&view.render_scene(&w), &w.scene().camera.camera(), true).unwrap();
    let handle = families::build("mug", 1).unwrap().part_index("handle").unwrap() as u16 + 1;
    for id in [a, b] {
        let inst = FIRST_OBJECT + id.0 as u16;
        let parts: std::collections::BTreeSet<u16> = (0..f.instance_id.len()).filter(|&i| f.instance_id[i] == inst).map(|i| f.part_id[i]).collect();
        assert!(parts.contains(&handle) && parts.len() >= 2, "instance {inst} shows parts {parts:?}");
        // Canonical coordinates lie in [0, 1]^3 on every pixel of the object.
        assert!((0..f.instance_id.len()).filter(|&i| f.instance_id[i] == inst).all(|i| f.surface_coord[i].iter().all(|c| (-1e-4..=1.0001).contains(c))));
    }
}
