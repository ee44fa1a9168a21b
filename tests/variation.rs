//! Scene variation knobs: reproducible, independent per factor, clutter placed legally, the
//! distractor moving in view, and the experts unaffected.

use crate::common;

use std::sync::Arc;

use afford2act::config::SceneConfig;
use afford2act::config::task::Split;
use afford2act::render::Renderer;
use afford2act::sim::view::{DISTRACTOR_INSTANCE, SceneView};
use afford2act::sim::{Robot, variation};
use afford2act::task::{self, episode};

fn scene(name: &str) -> SceneConfig {
    SceneConfig::load(&common::path(&format!("scenes/{name}.toml"))).unwrap()
}

#[test]
fn variation_is_seeded_and_each_knob_varies_alone() {
    let s = scene("varied");
    let a = variation::apply(&s, 7);
    let b = variation::apply(&s, 7);
    assert_eq!(format!("{a:?}"), format!("{b:?}"), "same seed, same scene");
    let mut walls = std::collections::HashSet::new();
    let mut tables = std::collections::HashSet::new();
    for seed in 0..40 {
        let v = variation::apply(&s, seed);
        walls.insert(format!("{:?}", v.background.wall));
        tables.insert(format!("{:?}", v.table.material));
    }
    assert!(walls.len() >= 4 && tables.len() >= 3, "{} walls, {} tables over 40 seeds", walls.len(), tables.len());
    // Changing the lighting knob's seed leaves every other factor as it was.
    let mut s2 = s.clone();
    s2.variation.lighting.as_mut().unwrap().seed += 1;
    let (x, y) = (variation::apply(&s, 3), variation::apply(&s2, 3));
    assert_eq!(format!("{:?}", x.background.wall), format!("{:?}", y.background.wall));
    assert_eq!(format!("{:?}", x.table.material), format!("{:?}", y.table.material));
    assert_eq!(x.camera.eye, y.camera.eye);
    assert_ne!(format!("{:?}", x.lighting), format!("{:?}", y.lighting));
    // Camera jitter stays within its range.
    let k = s.variation.camera.as_ref().unwrap();
    for i in 0..3 {
        assert!((x.camera.eye[i] - s.camera.eye[i]).abs() <= k.eye_jitter + 1e-12);
    }
}

#[test]
fn clutter_never_overlaps_or_touches_task_objects_at_reset() {
    let t = task::load(&common::path("tasks/lift.toml")).unwrap();
    let s = scene("clutter");
    let robot = Arc::new(Robot::load(&s.robot_path()).unwrap());
    let k = s.variation.clutter.clone().unwrap();
    for seed in 0..10 {
        let (world, ep, _) = episode::reset(&t, &s, &robot, Split::Seen, 0, seed).unwrap();
        let st = ep.state();
        let n = world.objects().count() - 1;
        assert!(n >= 1 && n <= k.count[1], "seed {seed}: {n} clutter objects");
        let main = world.object_pose(st.main).translation.vector;
        for (id, spec) in world.objects() {
            if id == st.main {
                continue;
            }
            assert!(spec.name.starts_with("clutter_"));
            let p = world.object_pose(id).translation.vector;
            assert!((p.xy() - main.xy()).norm() > k.clearance, "seed {seed}: {} too close to the mug", spec.name);
            assert!(p.z > -0.01, "seed {seed}: {} fell through the table", spec.name);
        }
    }
}

#[test]
fn clutter_keeps_out_of_the_sweeping_hands_strip() {
    let t = task::load(&common::path("tasks/sweep.toml")).unwrap();
    let s = scene("clutter");
    let robot = Arc::new(Robot::load(&s.robot_path()).unwrap());
    let mut placed = 0;
    for seed in 0..40 {
        let (world, ep, _) = episode::reset(&t, &s, &robot, Split::Unseen, 1, seed).unwrap();
        let discs = ep.keep_out(&world);
        assert!(discs.len() > 5, "the hand's strip is a chain of discs");
        for (id, spec) in world.objects().filter(|(_, sp)| sp.name.starts_with("clutter_")) {
            placed += 1;
            let p = world.object_pose(id).translation.vector;
            for d in &discs {
                // Every clutter footprint is over 2 cm, and the clearance comes on top.
                assert!((p.x - d[0]).hypot(p.y - d[1]) > d[2] + 0.02, "seed {seed}: {} in the hand's strip", spec.name);
            }
        }
    }
    assert!(placed >= 40, "clutter still finds room ({placed} objects over 40 seeds)");
}

#[test]
fn ghost_clutter_is_seen_like_clutter_and_touches_nothing() {
    use afford2act::math::iso_from_xyz_rpy;
    use afford2act::sim::objects::families;
    let t = task::load(&common::path("tasks/lift.toml")).unwrap();
    let s = scene("clutter");
    let mut g = s.clone();
    g.variation.clutter.as_mut().unwrap().ghost = true;
    let robot = Arc::new(Robot::load(&s.robot_path()).unwrap());
    let (mut solid, _, _) = episode::reset(&t, &s, &robot, Split::Seen, 0, 4).unwrap();
    let (mut ghost, _, _) = episode::reset(&t, &g, &robot, Split::Seen, 0, 4).unwrap();
    // The same objects in the same places (the solid ones settle for 0.2 s at reset, the
    // ghosts stay where they were put), and the camera sees them alike.
    let placed: Vec<_> = solid.objects().filter(|(_, sp)| sp.name.starts_with("clutter_")).map(|(id, sp)| (id, sp.name.clone())).collect();
    assert!(!placed.is_empty());
    for (id, name) in &placed {
        assert_eq!(ghost.object_id(name), Some(*id));
        let d = (solid.object_pose(*id).translation.vector - ghost.object_pose(*id).translation.vector).norm();
        assert!(d < 0.01, "{name} settled {d} m from its ghost");
    }
    let mut r = Renderer::new(Default::default()).unwrap();
    let cam = variation::apply(&s, 4).camera.camera();
    let mut frames = Vec::new();
    for w in [&solid, &ghost] {
        let view = SceneView::new(&mut r, w);
        frames.push(r.render(&view.render_scene(w), &cam, true).unwrap());
    }
    let same = frames[0].instance_id.iter().zip(&frames[1].instance_id).filter(|(a, b)| a == b).count();
    assert!(same as f64 > 0.99 * frames[0].instance_id.len() as f64, "{same} of {} pixels see the same object", frames[0].instance_id.len());
    // And they are in view: without clutter the frame differs.
    let mut bare = s.clone();
    bare.variation.clutter = None;
    let (empty, _, _) = episode::reset(&t, &bare, &robot, Split::Seen, 0, 4).unwrap();
    let view = SceneView::new(&mut r, &empty);
    let none = r.render(&view.render_scene(&empty), &cam, true).unwrap();
    let moved = none.depth.iter().zip(&frames[1].depth).filter(|(a, b)| (*a - *b).abs() > 0.01).count();
    assert!(moved > 100, "the ghosts change {moved} depth pixels");
    // A ball dropped onto the first clutter object falls straight through its ghost to the
    // table; on the solid object it stops higher or is knocked aside.
    let (id, _) = &placed[0];
    let p = ghost.object_pose(*id).translation.vector;
    let top = s.table.top_z;
    let ball = Arc::new(families::build("ball", 7).unwrap());
    let r_ball = -ball.bottom_z();
    let mut ends = Vec::new();
    for w in [&mut solid, &mut ghost] {
        let b = w.add_spec(ball.clone(), &iso_from_xyz_rpy([p.x, p.y, top + 0.3], [0.0, 0.0, 0.0])).unwrap();
        w.step_for(1.5);
        ends.push(w.object_pose(b).translation.vector);
    }
    let (on_solid, through) = (ends[0], ends[1]);
    assert!((through.z - (top + r_ball)).abs() < 0.005 && (through.xy() - p.xy()).norm() < 1e-4, "through the ghost onto the table: {through:?}, dropped over {p:?}");
    assert!(on_solid.z > top + r_ball + 0.005 || (on_solid.xy() - p.xy()).norm() > 1e-3, "the solid clutter stopped or deflected the ball: {on_solid:?}");
    assert!((ghost.object_pose(*id).translation.vector - p).norm() < 1e-9, "the ghost stays where it was placed");
}

#[test]
fn late_clutter_is_missing_from_the_first_frame_and_in_every_later_one() {
    use afford2act::task::env::SimEnv;
    use afford2act::types::{Action, Env, Needs, ResetOptions};
    let t = task::load(&common::path("tasks/lift.toml")).unwrap();
    let mut ghost = scene("clutter");
    ghost.variation.clutter.as_mut().unwrap().ghost = true;
    let mut late = ghost.clone();
    late.variation.clutter.as_mut().unwrap().late = true;
    let robot = Arc::new(Robot::load(&ghost.robot_path()).unwrap());
    let mut r = Renderer::new(Default::default()).unwrap();
    let needs = Needs { frames: true, truth_first: true, truth_tracking: true, ..Needs::default() };
    let opts = ResetOptions { split: Split::Seen, instance: 0, needs };
    // The first two frames of an episode that holds still, in each scene.
    let mut run = |s: &SceneConfig| {
        let mut env = SimEnv::new(t.clone(), s, robot.clone(), Some(&mut r));
        let first = env.reset(4, &opts).unwrap().observation;
        let second = env.step(&Action { ee_delta: [0.0; 6], gripper: 0.0 }).unwrap().observation;
        (first, second)
    };
    let ((g0, g1), (l0, l1)) = (run(&ghost), run(&late));
    let clutter: Vec<u16> = g0.truth.as_ref().unwrap().parts.iter().filter(|p| p.object.starts_with("clutter_")).map(|p| p.instance_id).collect();
    assert!(!clutter.is_empty(), "the ghost scene has clutter in its first frame's ground truth");
    let seen = |o: &afford2act::types::Observation| o.frame.instance_id.iter().filter(|i| clutter.contains(i)).count();
    let listed = |o: &afford2act::types::Observation| o.truth.as_ref().unwrap().parts.iter().filter(|p| clutter.contains(&p.instance_id)).count();
    assert!(seen(&g0) > 100, "the ghosts are in view of the first frame ({} pixels)", seen(&g0));
    // Late: the first frame shows none of it and its ground truth lists none.
    assert_eq!((seen(&l0), listed(&l0)), (0, 0), "late clutter in the first frame");
    // From the first action on it is the render-only clutter's view, pixel for pixel (the
    // same world: ghosts touch nothing, and hiding them changed no physics).
    assert_eq!((seen(&l1), listed(&l1)), (seen(&g1), listed(&g1)));
    let same = l1.frame.depth.iter().zip(&g1.frame.depth).filter(|(a, b)| a == b).count();
    assert_eq!(same, g1.frame.depth.len(), "late clutter's second frame differs from the ghosts'");
    assert!(l1.frame.rgb == g1.frame.rgb, "the colour images differ");
    // Outside the clutter's pixels the first frames are the same scene.
    let off: Vec<usize> = (0..g0.frame.instance_id.len()).filter(|&k| !clutter.contains(&g0.frame.instance_id[k])).collect();
    let agree = off.iter().filter(|&&k| l0.frame.depth[k] == g0.frame.depth[k]).count();
    assert_eq!(agree, off.len(), "the late first frame differs from the ghosts' off the clutter");
    // And a scene file cannot ask for late clutter that the arm could touch.
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_late_clutter_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = std::fs::read_to_string(common::path("scenes/clutter.toml")).unwrap();
    let bad = src.replace("[variation.clutter]", "[variation.clutter]\nlate = true");
    assert_ne!(bad, src, "scenes/clutter.toml has a [variation.clutter] table");
    let path = dir.join("late.toml");
    std::fs::write(&path, bad.replace("robot = \"../", &format!("robot = \"{}/", common::path("").display()))).unwrap();
    let err = SceneConfig::load(&path).unwrap_err().to_string();
    assert!(err.contains("variation.clutter.late"), "{err}");
}

#[test]
fn distractor_is_in_view_and_moves() {
    let s = variation::apply(&scene("distractor"), 3);
    let robot = Arc::new(Robot::load(&s.robot_path()).unwrap());
    let mut world = afford2act::sim::World::new(&s, robot).unwrap();
    world.set_seed(3);
    let mut r = Renderer::new(Default::default()).unwrap();
    let view = SceneView::new(&mut r, &world);
    let cam = s.camera.camera();
    let mut masks = Vec::new();
    for _ in 0..2 {
        world.step_for(1.5);
        let f = r.render(&view.render_scene(&world), &cam, true).unwrap();
        masks.push(f.instance_id.iter().map(|&i| i == DISTRACTOR_INSTANCE).collect::<Vec<_>>());
    }
    let count = |m: &Vec<bool>| m.iter().filter(|&&b| b).count();
    assert!(count(&masks[0]) > 200 && count(&masks[1]) > 200, "{} / {} distractor pixels", count(&masks[0]), count(&masks[1]));
    assert_ne!(masks[0], masks[1], "the figure moved between the two frames");
}

#[test]
fn experts_succeed_under_every_factor() {
    let s = scene("all_factors");
    let robot = Arc::new(Robot::load(&s.robot_path()).unwrap());
    // The same bar as tests/tasks.rs: the experts reach >= 95 % on every split (README), so
    // 9 of 10 on these seeds.
    for name in task::TASKS {
        let floor = 9;
        let t = task::load(&common::path(&format!("tasks/{name}.toml"))).unwrap();
        let ok = (0..10u64)
            .filter(|&seed| common::expert_episode(&t, &s, &robot, Split::Seen, seed as usize % 3, 2000 + seed).success)
            .count();
        assert!(ok >= floor, "{name} under all factors: {ok}/10 < {floor}");
    }
}

#[test]
fn bad_variation_values_name_the_field() {
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-variation-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(common::path("scenes/all_factors.toml")).unwrap().replace("../robots", common::path("robots").to_str().unwrap());
    for (edit, expect) in [
        (text.replace("count = [3, 6]", "count = [6, 3]"), "variation.clutter.count"),
        (text.replace("families = [\"bowl\"", "families = [\"sofa\""), "unknown object family 'sofa'"),
        (text.replace("eye_jitter = 0.03", "eye_jitter = 3.0"), "variation.camera.eye_jitter"),
        (text.replace("seed = 16\n", "seed = 16\nspin = 1\n"), "unknown field `spin`"),
    ] {
        assert_ne!(edit, text, "edit for {expect} changed nothing");
        let p = dir.join("scene.toml");
        std::fs::write(&p, edit).unwrap();
        let err = SceneConfig::load(&p).unwrap_err().to_string();
        assert!(err.contains(expect) && err.contains("scene.toml"), "expected {expect}: {err}");
    }
}
