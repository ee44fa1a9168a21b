//! The keypoint pipeline on rendered task scenes: oracle correspondence across poses and
//! instances, tracking against exact tracks, clear errors, and the `keypoints` command.

use crate::common;

use std::sync::Arc;

use afford2act::config::SceneConfig;
use afford2act::config::task::Split;
use afford2act::sim::view::observe;
use afford2act::jobs::keypoints as kpeval;
use afford2act::keypoints::oracle::OracleAffordance;
use afford2act::keypoints::{Instance, Pipeline, PipelineConfig, Strategy};
use afford2act::render::Renderer;
use afford2act::sim::Robot;
use afford2act::sim::view::SceneView;
use afford2act::task::{self, Task, episode};

fn setup(name: &str) -> (Arc<dyn Task>, SceneConfig, Arc<Robot>) {
    let t = task::load(&common::path(&format!("tasks/{name}.toml"))).unwrap();
    let scene = SceneConfig::load(&t.config().scene_path()).unwrap();
    let robot = Arc::new(Robot::load(&scene.robot_path()).unwrap());
    (t, scene, robot)
}

fn part_at(obs: &afford2act::types::Observation, p: [f32; 2]) -> (String, [f32; 3]) {
    let f = &obs.frame;
    let i = f.index(p[0] as u32, p[1] as u32);
    let t = obs.truth.as_ref().unwrap().part(f.instance_id[i], f.part_id[i]).expect("a keypoint on an object part");
    (t.part.clone(), f.surface_coord[i])
}

/// The name of the object under pixel `p` (ground truth), if any.
fn object_at(obs: &afford2act::types::Observation, p: [f32; 2]) -> Option<String> {
    let f = &obs.frame;
    let i = f.index(p[0] as u32, p[1] as u32);
    obs.truth.as_ref().unwrap().part(f.instance_id[i], f.part_id[i]).map(|t| t.object.clone())
}

#[test]
fn oracle_correspondence_is_exact_on_a_reposed_instance_and_keeps_parts_across_instances() {
    let (t, scene, robot) = setup("stir");
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut pipe = Pipeline::oracle(PipelineConfig::default(), "oracle").unwrap();
    let (reference, ref_obs) = kpeval::reference(&t, &scene, &robot, &mut pipe, &mut r).unwrap();
    assert_eq!(reference.anchors.len(), 15);
    let anchors: Vec<(String, [f32; 3])> = reference.anchors.iter().map(|a| part_at(&ref_obs, a.pixel)).collect();
    // Stir has two prompts: the spoon's handle (hold) and its scoop (stir) — 8 + 7 anchors.
    assert_eq!(anchors.iter().filter(|(p, _)| p == "handle").count(), 8);
    for (split, seed, max_err) in [(Split::Seen, 17u64, 0.1f32), (Split::Unseen, 5, 0.2)] {
        let (world, _, _) = episode::reset(&t, &scene, &robot, split, 0, seed).unwrap();
        let mut view = SceneView::new(&mut r, &world);
        let obs = observe(&mut r, &mut view, &world, true, false).unwrap();
        let first = pipe.start(&obs, &reference).unwrap();
        let dist = |a: &[f32; 3], b: &[f32; 3]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt();
        let mut errs = Vec::new();
        for (k, (m, (part, coord))) in first.matches.iter().zip(&anchors).enumerate() {
            let (p, c) = part_at(&obs, m.pixel);
            assert_eq!(&p, part, "{split:?}: keypoint left its functional part");
            // The closest canonical coordinate this frame shows on that part inside the mask:
            // a re-posed object turns other faces to the camera, so "exact" is this optimum.
            let mask = &first.masks[usize::from(k >= 8)];
            let best = mask
                .pixels()
                .iter()
                .filter_map(|&(x, y)| {
                    let i = obs.frame.index(x, y);
                    let t = obs.truth.as_ref().unwrap().part(obs.frame.instance_id[i], obs.frame.part_id[i])?;
                    (&t.part == part).then(|| dist(&obs.frame.surface_coord[i], coord))
                })
                .fold(f32::MAX, f32::min);
            let e = dist(&c, coord);
            assert!(e <= best + 0.03, "{split:?} keypoint {k}: error {e}, best available {best}");
            errs.push(e);
        }
        errs.sort_by(f32::total_cmp);
        assert!(errs[errs.len() / 2] < max_err, "{split:?}: median canonical error {:?}", errs);
        // 15 object points then the 4 end-effector points, all in the image at the start.
        assert_eq!(first.keypoints.points.len(), 19);
        assert!(first.keypoints.visible[15..].iter().all(|&v| v));
    }
}

#[test]
fn target_keypoints_land_on_the_seam_and_follow_it_to_a_new_instance() {
    // Cut's target prompt "seam": 4 anchors after the knife's 15, on the band of the first food
    // half along the seam; the matches on an unseen knife's scene stay there. Checked in metric
    // space: each point, lifted with the depth buffer, lies within 1 cm of the seam plane (the
    // first half's local x = 0, from its pose), on the food (its top or a side), not the table.
    let (t, scene, robot) = setup("cut");
    assert_eq!(t.config().prompts.targets, ["seam"]);
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    // (object, distance from the seam plane, height above the table) of the surface at `p`.
    let at = |obs: &afford2act::types::Observation, p: [f32; 2]| {
        let f = &obs.frame;
        let i = f.index(p[0] as u32, p[1] as u32);
        let truth = obs.truth.as_ref().unwrap();
        let part = truth.part(f.instance_id[i], f.part_id[i])?;
        let seam = truth.parts.iter().find(|q| q.object == "food_a").expect("the first food half").pose;
        let world = obs.camera.unproject(p[0] as f64, p[1] as f64, f.depth[i] as f64);
        let local = seam.inverse_transform_point(&world);
        Some((part.object.clone(), local.x.abs(), world.z))
    };
    let mut plain = Pipeline::oracle(PipelineConfig::default(), "oracle").unwrap();
    let (base, _) = kpeval::reference(&t, &scene, &robot, &mut plain, &mut r).unwrap();
    assert_eq!((base.anchors.len(), base.targets.len()), (15, 0), "k_target 0 is the paper's pipeline");
    let mut pipe = Pipeline::oracle(PipelineConfig { k_target: 4, ..Default::default() }, "oracle").unwrap();
    let (reference, ref_obs) = kpeval::reference(&t, &scene, &robot, &mut pipe, &mut r).unwrap();
    assert_eq!(reference.anchors.len(), 19);
    assert_eq!(reference.targets, ["seam"]);
    assert_eq!(reference.prompts, ["cut_with", "seam"]);
    let check = |obs: &afford2act::types::Observation, k: usize, p: [f32; 2], what: &str| {
        let (object, off, z) = at(obs, p).unwrap_or_else(|| panic!("{what} {k} off every object"));
        if k >= 15 {
            assert_eq!(object, "food_a", "{what} {k}");
            assert!(off < 0.01 && z > 0.005, "{what} {k}: {off} m from the seam plane, {z} m high");
        } else {
            assert!(!object.starts_with("food"), "{what} {k} on {object}");
        }
    };
    for (k, a) in reference.anchors.iter().enumerate() {
        check(&ref_obs, k, a.pixel, "anchor");
        assert_eq!(a.prompt, if k >= 15 { "seam" } else { "cut_with" });
    }
    let (world, _, _) = episode::reset(&t, &scene, &robot, Split::Unseen, 0, 5).unwrap();
    let mut view = SceneView::new(&mut r, &world);
    let obs = observe(&mut r, &mut view, &world, true, false).unwrap();
    let first = pipe.start(&obs, &reference).unwrap();
    assert_eq!(first.keypoints.points.len(), 19 + 4);
    for (k, m) in first.matches.iter().enumerate() {
        check(&obs, k, m.pixel, "match");
    }
    // The learned net knows only its training labels, and "seam" is none of them: refused by
    // name rather than grounded to a part of the knife.
    let spec = afford2act::keypoints::PerceptionSpec { perception: "learned".into(), tracker: "lk".into(), config: PipelineConfig { k_target: 4, ..Default::default() } };
    let mut learned = spec.build().unwrap();
    let err = kpeval::reference(&t, &scene, &robot, &mut learned, &mut r).err().expect("a target outside the net's labels").to_string();
    assert!(err.contains("target prompt 'seam' is not a label of the learned affordance backend") && err.contains("cut"), "{err}");
}

#[test]
fn sweep_target_keypoints_land_on_the_zone_and_on_the_crumbs() {
    // Sweep's target prompts: the goal zone and the crumbs (`debris`), 4 anchors each after the
    // brush's 15. Every anchor and every match on an unseen brush's scene lies on the object its
    // prompt names: the zone prop for 15..19, one of the crumbs for 19..23, never the brush.
    let (t, scene, robot) = setup("sweep");
    assert_eq!(t.config().prompts.targets, ["goal", "debris"]);
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut pipe = Pipeline::oracle(PipelineConfig { k_target: 4, ..Default::default() }, "oracle").unwrap();
    let (reference, ref_obs) = kpeval::reference(&t, &scene, &robot, &mut pipe, &mut r).unwrap();
    assert_eq!(reference.anchors.len(), 23);
    assert_eq!(reference.prompts, ["hold", "sweep", "goal", "debris"]);
    let check = |obs: &afford2act::types::Observation, k: usize, p: [f32; 2], what: &str| {
        let object = object_at(obs, p).unwrap_or_else(|| panic!("{what} {k} off every object"));
        match k {
            0..15 => assert!(!object.starts_with("crumb") && !object.contains("zone"), "{what} {k} on {object}"),
            15..19 => assert!(object.contains("zone"), "{what} {k} on {object}, not the zone"),
            _ => assert!(object.starts_with("crumb_"), "{what} {k} on {object}, not a crumb"),
        }
    };
    for (k, a) in reference.anchors.iter().enumerate() {
        check(&ref_obs, k, a.pixel, "anchor");
    }
    let (world, _, _) = episode::reset(&t, &scene, &robot, Split::Unseen, 1, 7).unwrap();
    let mut view = SceneView::new(&mut r, &world);
    let obs = observe(&mut r, &mut view, &world, true, false).unwrap();
    let first = pipe.start(&obs, &reference).unwrap();
    assert_eq!(first.keypoints.points.len(), 23 + 4);
    for (k, m) in first.matches.iter().enumerate() {
        check(&obs, k, m.pixel, "match");
    }
}

#[test]
fn lucas_kanade_follows_the_exact_tracks_through_an_expert_episode() {
    let (t, scene, robot) = setup("kick");
    let mut pipe = Pipeline::oracle(PipelineConfig::default(), "lk").unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let r = kpeval::evaluate(&t, &scene, &robot, &mut pipe, 1, 40, 100_000, &bar).unwrap();
    for s in &r.splits {
        assert!(s.mask_iou_mean > 0.8, "{:?}", s);
        assert!(s.track_error_median_px < 1.5, "{:?}", s);
        assert!(s.track_kept > 0.7, "{:?}", s);
    }
    assert_eq!(r.pipeline, "oracle+oracle+lucas-kanade");
}

#[test]
fn a_prompt_no_part_carries_is_a_clear_error() {
    let (t, scene, robot) = setup("lift");
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let (world, _, _) = episode::reset(&t, &scene, &robot, Split::Seen, 0, 1).unwrap();
    let mut view = SceneView::new(&mut r, &world);
    let obs = observe(&mut r, &mut view, &world, true, false).unwrap();
    let e = OracleAffordance::region(&obs, "fly_with").unwrap_err().to_string();
    assert!(e.contains("fly_with"), "{e}");
    let mut no_truth = obs.clone();
    no_truth.truth = None;
    assert!(OracleAffordance::region(&no_truth, "hold").unwrap_err().to_string().contains("ground truth"));
    assert!(OracleAffordance::region(&obs, " Hold ").is_ok());
}

#[test]
fn keypoints_command_draws_the_picture() {
    let scratch = common::scratch();
    let out = scratch.path().join(format!("afford2act_kp_{}.png", std::process::id()));
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_afford2act"))
        .args(["keypoints", "--task", "tasks/cut.toml", "--split", "novel", "--seed", "3", "--out"])
        .arg(&out)
        .current_dir(common::root())
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let stdout = String::from_utf8_lossy(&st.stdout);
    assert!(stdout.contains("oracle") && stdout.contains("15 object + 4 end-effector"), "{stdout}");
    let img = std::fs::read(&out).unwrap();
    assert_eq!(&img[1..4], b"PNG");
    std::fs::remove_file(&out).ok();
}

#[test]
fn e1_baselines_fail_on_classes_outside_their_vocabulary() {
    let bar = indicatif::ProgressBar::hidden();
    let run_on = |name: &str, st: Strategy| {
        let (t, scene, robot) = setup(name);
        let mut pipe = Pipeline::oracle(PipelineConfig { strategy: st, ..Default::default() }, "oracle").unwrap();
        let r = kpeval::evaluate(&t, &scene, &robot, &mut pipe, 2, 0, 100_000, &bar).unwrap();
        assert_eq!(r.strategy, st.name());
        r.splits
    };
    let run = |st: Strategy| run_on("lift", st);
    let ours = run(Strategy::Afford2act);
    let det = run(Strategy::DetectorFeatures);
    let seg = run(Strategy::SegmenterFeatures);
    let dino = run(Strategy::DinoOnly);
    for k in 0..3 {
        assert!(ours[k].on_affordance > 0.95 && ours[k].same_part > 0.95, "{:?}", ours[k]);
        assert!(dino[k].on_affordance < 0.5, "features over the whole image spread off the handle: {:?}", dino[k]);
    }
    // A detector or segmenter asked for a cup finds a mug (seen, unseen) but neither the
    // teapot (no COCO class) nor the pitcher (a vase to it).
    for r in [&det, &seg] {
        assert!(r[0].same_part > 0.5 && r[1].same_part > 0.5, "{:?}", r);
        assert_eq!(r[2].same_part, 0.0, "novel: {:?}", r[2]);
    }
    // The vocabulary is of classes, not the seen family's name: asked for a knife, the
    // segmenter finds cut's never-seen cleaver and puts keypoints on its parts.
    let cut = run_on("cut", Strategy::SegmenterFeatures);
    assert!(cut[2].same_part > 0.0, "novel cleaver: {:?}", cut[2]);
}

#[test]
fn the_task_workspace_holds_every_instances_affordance_parts_and_cuts_the_robot_out() {
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    for name in task::TASKS {
        let (t, scene, robot) = setup(name);
        let ws = kpeval::workspace(&t, &scene, &robot).unwrap();
        for split in Split::ALL {
            for i in 0..t.config().objects.get(split).len() {
                let seed = 31 * i as u64 + 7;
                let (world, _, _) = episode::reset(&t, &scene, &robot, split, i, seed).unwrap();
                let mut view = SceneView::new(&mut r, &world);
                let obs = observe(&mut r, &mut view, &world, true, false).unwrap();
                let (w, h) = (obs.frame.width, obs.frame.height);
                let roi = ws.roi(&obs.camera, w, h);
                // The region is a real crop: the gripper hangs above it at reset.
                assert!(roi.width() * roi.height() < w * h / 2, "{name}: workspace covers {roi:?} of {w}x{h}");
                for p in &t.config().prompts.canonical {
                    let part = OracleAffordance::region(&obs, p).unwrap();
                    let n = part.data.iter().filter(|&&v| v > 0.0).count();
                    assert!(n > 0, "{name} {split:?} #{i}: '{p}' not in view");
                    let outside = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).filter(|&(x, y)| part.at(x, y) > 0.0 && !roi.contains(x, y)).count();
                    assert_eq!(outside, 0, "{name} {split:?} #{i} seed {seed}: {outside} of {n} '{p}' pixels outside the workspace {roi:?}");
                }
                let ee: Vec<[f32; 2]> = obs.ee_points.iter().filter_map(|p| obs.camera.project(p)).map(|p| [p.u as f32, p.v as f32]).collect();
                assert!(ee.iter().all(|p| !roi.contains(p[0] as u32, p[1] as u32)), "{name}: the gripper is inside the workspace at reset");
            }
        }
    }
}

/// First-frame keypoints, over six unseen resets of `scene`, that land on an object whose name
/// starts with `prefix`, under the mask rule `instance` (the reference from `t`'s own scene).
fn keypoints_on(t: &Arc<dyn Task>, scene: &SceneConfig, robot: &Arc<Robot>, instance: Instance, prefix: &str, r: &mut Renderer) -> usize {
    let own = SceneConfig::load(&t.config().scene_path()).unwrap();
    let mut pipe = Pipeline::oracle(PipelineConfig { instance, ..Default::default() }, "oracle").unwrap();
    let (reference, _) = kpeval::reference(t, &own, robot, &mut pipe, r).unwrap();
    (0..6u64)
        .map(|seed| {
            let (world, _, _) = episode::reset(t, scene, robot, Split::Unseen, seed as usize % 3, 41 + seed).unwrap();
            let mut view = SceneView::new(r, &world);
            let obs = observe(r, &mut view, &world, true, false).unwrap();
            let first = pipe.start(&obs, &reference).unwrap();
            first.matches.iter().filter(|m| object_at(&obs, m.pixel).is_some_and(|o| o.starts_with(prefix))).count()
        })
        .sum()
}

#[test]
fn one_mask_instance_keeps_the_keypoints_off_clutter_that_affords_the_prompt() {
    // The clutter scene draws mugs, brushes and spoons: parts that afford "hold" beside the
    // task's own. The paper's whole mask spreads the keypoints over them; the component
    // nearest the task object's place, and the referenced rule (which adds only the props the
    // reference frame's mask covered), keep every keypoint on the task's objects.
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    for name in ["lift", "stir"] {
        let (t, _, robot) = setup(name);
        let scene = SceneConfig::load(&common::path("scenes/clutter.toml")).unwrap();
        let all = keypoints_on(&t, &scene, &robot, Instance::All, "clutter_", &mut r);
        assert!(all > 0, "{name}: no keypoint on clutter with the whole mask (the scenes test nothing)");
        for rule in [Instance::Nearest, Instance::Referenced] {
            let n = keypoints_on(&t, &scene, &robot, rule, "clutter_", &mut r);
            assert_eq!(n, 0, "{name}: {n} keypoints on clutter with the {} rule (whole mask: {all})", rule.name());
        }
    }
}

#[test]
fn the_referenced_mask_keeps_the_props_its_reference_frame_covered() {
    // Stir's bowl affords "stir": the reference frame's whole mask covers it, so the referenced
    // rule keeps keypoints on it as the whole mask does, where the nearest component puts
    // every "stir" keypoint on the spoon.
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let (t, scene, robot) = setup("stir");
    let on_bowl = |rule, r: &mut Renderer| keypoints_on(&t, &scene, &robot, rule, "bowl", r);
    let (all, nearest, referenced) = (on_bowl(Instance::All, &mut r), on_bowl(Instance::Nearest, &mut r), on_bowl(Instance::Referenced, &mut r));
    assert_eq!(nearest, 0, "nearest keeps {nearest} keypoints on the bowl");
    assert!(referenced > 0 && referenced == all, "referenced {referenced} keypoints on the bowl, the whole mask {all}");
}
