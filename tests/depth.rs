//! Depth tokens (`PolicyConfig::depth`): the simulated camera gives a depth-only frame (none of
//! the ground-truth ids) when asked, with the same colour image as without it; a depth policy
//! trains on the demonstrations' recorded depth, runs in closed loop from those frames, and its
//! checkpoint says so.

use crate::common;

use std::sync::Arc;

use afford2act::config::SceneConfig;
use afford2act::config::task::Split;
use afford2act::jobs::train;
use afford2act::keypoints::{PerceptionSpec, PipelineConfig};
use afford2act::policy::train::TrainConfig;
use afford2act::policy::{Checkpoint, KeypointAgent, PolicyConfig};
use afford2act::render::Renderer;
use afford2act::sim::Robot;
use afford2act::task::{self, SimEnv, Task};
use afford2act::types::{Agent, Env, Needs, ResetOptions, RolloutOptions, rollout};
use indicatif::ProgressBar;

fn setup() -> (Arc<dyn Task>, SceneConfig, Arc<Robot>) {
    let t = task::load(&common::path("tasks/cut.toml")).unwrap();
    let scene = SceneConfig::load(&t.config().scene_path()).unwrap();
    let robot = Arc::new(Robot::load(&scene.robot_path()).unwrap());
    (t, scene, robot)
}

#[test]
fn a_depth_camera_frame_has_metric_depth_and_no_ground_truth() {
    let (t, scene, robot) = setup();
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut env = SimEnv::new(t.clone(), &scene, robot.clone(), Some(&mut r));
    let colour = Needs { frames: true, ..Needs::default() };
    let plain = env.reset(3, &ResetOptions { split: Split::Seen, instance: 0, needs: colour }).unwrap().observation;
    let with = env.reset(3, &ResetOptions { split: Split::Seen, instance: 0, needs: Needs { depth: true, ..colour } }).unwrap().observation;
    assert!(plain.frame.depth.is_empty());
    assert_eq!(with.frame.rgb, plain.frame.rgb, "asking for depth changed the colour image");
    assert!(with.truth.is_none() && with.frame.instance_id.is_empty() && with.frame.part_id.is_empty() && with.frame.surface_coord.is_empty());
    assert_eq!(with.frame.depth.len(), (with.frame.width * with.frame.height) as usize);
    // It is the ground-truth render's depth buffer (checked against projections in
    // `render::projected_points_land_on_pixels_with_their_depth_and_part`).
    let truth = env.reset(3, &ResetOptions { split: Split::Seen, instance: 0, needs: Needs { truth_first: true, ..colour } }).unwrap().observation;
    assert!(truth.truth.is_some());
    assert_eq!(with.frame.depth, truth.frame.depth);
    assert!(with.frame.depth.iter().filter(|d| **d > 0.0).count() > with.frame.depth.len() / 2);
}

#[test]
fn a_depth_policy_trains_on_recorded_depth_and_acts_from_depth_frames() {
    let (t, scene, robot) = setup();
    let spec = PerceptionSpec { perception: "oracle".into(), tracker: "lk".into(), config: PipelineConfig::default() };
    let (reference, demos) = train::demonstrations(&t, &scene, &robot, &spec, 4, &TrainConfig::default(), &ProgressBar::hidden()).unwrap();
    // Every frame after the first is tracked on colour alone; its depth is the depth camera's.
    assert!(demos.iter().all(|d| d.frames.iter().all(|f| f.depth.as_ref().is_some_and(|z| z.len() == f.points.len()))));
    let policy = PolicyConfig { depth: true, ..PolicyConfig::default() };
    let tc = TrainConfig { steps: 40, ..TrainConfig::default() };
    let ckpt = train::fit(t.as_ref(), &reference, &demos, &spec, policy.clone(), &tc, &|_, _, _| {}).unwrap();
    assert_eq!(ckpt.policy.config.token_dim(), PolicyConfig { depth: false, ..PolicyConfig::default() }.token_dim() + 2);
    let l = &ckpt.meta.summary.losses;
    assert!(l.last().unwrap().1 < l[0].1, "{l:?}");
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-test-{}-depth", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let stem = dir.join("cut_depth");
    ckpt.save(&stem).unwrap();
    let back = Arc::new(Checkpoint::load(&stem).unwrap());
    assert!(back.policy.config.depth);
    let mut agent = KeypointAgent::new(back).unwrap();
    assert!(agent.needs().depth && !agent.needs().truth_tracking);
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut env = SimEnv::new(t.clone(), &scene, robot.clone(), Some(&mut r));
    let rec = rollout(&mut env, &mut agent, &RolloutOptions::new(Split::Unseen, 0, 300_000), &mut ()).unwrap().record;
    assert!(rec.error.is_none(), "{:?}", rec.error);
    assert!(rec.steps > 10);
    std::fs::remove_dir_all(&dir).ok();
}

/// A live depth camera's depth node is registered to the colour image by its calibration
/// (`real::depth`). Checked against the renderer: the default scene seen by a depth sensor
/// beside the colour camera (5 cm aside, 3 cm down, turned 3° on two axes), with its own
/// resolution and a wider field of view, its depth saved in millimetres as the sensor gives it.
/// Each registered pixel carries the depth of one depth pixel whose footprint covers it (about
/// 1.6 colour pixels across here), so it must be a depth the colour camera itself sees within 2
/// pixels (and half a millimetre of rounding); only the silhouettes, where the two viewpoints
/// see different surfaces, may miss. A registration that ignores the extrinsics must fail it.
#[test]
fn a_depth_sensor_beside_the_colour_camera_registers_to_its_depth() {
    use afford2act::math::Iso;
    use afford2act::real::depth::DepthCalibration;
    use afford2act::render::{Camera, Intrinsics};
    use afford2act::sim::World;
    use afford2act::sim::view::SceneView;
    use nalgebra::{Translation3, UnitQuaternion};
    let scene = SceneConfig::load(&common::path("scenes/default.toml")).unwrap();
    let world = World::from_scene(&scene).unwrap();
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let view = SceneView::new(&mut r, &world);
    let rs = view.render_scene(&world);
    let colour = scene.camera.camera();
    let turn = 3f64.to_radians();
    let depth_in_colour = Iso::from_parts(Translation3::new(-0.05, 0.03, 0.002), UnitQuaternion::from_euler_angles(turn, turn, 0.0));
    let sensor = Camera { intrinsics: Intrinsics::from_vfov(160, 128, 65.0), pose: colour.pose * depth_in_colour, ..colour };
    let truth = r.render(&rs, &colour, true).unwrap().depth;
    let raw: Vec<u16> = r.render(&rs, &sensor, true).unwrap().depth.iter().map(|&z| (z * 1000.0).round() as u16).collect();
    let (w, h) = (colour.intrinsics.width as i64, colour.intrinsics.height as i64);
    // Where the sensor sees what the colour camera sees (its surface point not hidden from the
    // sensor) away from silhouettes (no depth step within 2 pixels, where the depth a sensor
    // pixel reports can be another surface's): there registration must leave no hole.
    let range = |x: i64, y: i64| {
        let ts = (-2..=2).flat_map(|dy| (-2..=2).map(move |dx| (x + dx, y + dy))).filter(|(nx, ny)| (0..w).contains(nx) && (0..h).contains(ny)).map(|(nx, ny)| truth[(ny * w + nx) as usize]);
        ts.fold((f32::MAX, 0f32), |(lo, hi), t| (lo.min(t), hi.max(t)))
    };
    let visible: Vec<bool> = (0..w * h)
        .map(|i| {
            let t = truth[i as usize] as f64;
            let (lo, hi) = range(i % w, i / w);
            if lo <= 0.0 || ((hi - lo) as f64) > 0.1 * t {
                return false;
            }
            let p = colour.unproject((i % w) as f64 + 0.5, (i / w) as f64 + 0.5, t);
            let q = sensor.project(&p);
            let px = q.and_then(|q| q.pixel(sensor.intrinsics.width, sensor.intrinsics.height).map(|(u, v)| (q.depth, raw[(v * sensor.intrinsics.width + u) as usize])));
            px.is_some_and(|(d, r)| (r as f64 * 0.001 - d).abs() < 0.01 + 0.02 * d)
        })
        .collect();
    let seen = visible.iter().filter(|v| **v).count();
    assert!(seen > visible.len() / 2, "the sensor sees {seen} of the colour camera's {} pixels", visible.len());
    // The share of the visible colour pixels left without a depth, and of the pixels that got
    // one, the share whose depth the colour camera sees within 2 pixels.
    let agreement = |cal: &DepthCalibration| {
        let got = cal.register(&raw, &colour.intrinsics).unwrap();
        let (mut have, mut near, mut holes) = (0usize, 0usize, 0usize);
        for y in 0..h {
            for x in 0..w {
                let g = got[(y * w + x) as usize];
                if g == 0.0 {
                    holes += usize::from(visible[(y * w + x) as usize]);
                    continue;
                }
                have += 1;
                let (lo, hi) = range(x, y);
                near += usize::from(g >= lo - 0.0005 && g <= hi + 0.0005);
            }
        }
        (holes as f64 / seen as f64, near as f64 / have.max(1) as f64)
    };
    let (holes, share) = agreement(&DepthCalibration::from_pose(sensor.intrinsics, &depth_in_colour, 0.001));
    assert!(holes < 0.002 && share > 0.97, "registered: {:.2} % of the pixels the sensor sees left empty, {:.1} % of the filled ones seen within 2 px", 100.0 * holes, 100.0 * share);
    let (holes, share) = agreement(&DepthCalibration::from_pose(sensor.intrinsics, &Iso::identity(), 0.001));
    assert!(share < 0.8, "without the extrinsics: {:.2} % empty, {:.1} % seen within 2 px", 100.0 * holes, 100.0 * share);
}

/// Every frame an expert episode shows its watcher: (depth bits, colour bytes, ids, the truth's
/// part poses) after the first.
#[derive(Default)]
struct Frames(Vec<(Vec<u32>, usize, usize, Vec<[f64; 7]>)>);

impl<A: ?Sized> afford2act::types::Hooks<SimEnv<'_>, A> for Frames {
    fn decided(&mut self, _: &SimEnv<'_>, _: &A, _: usize, obs: &afford2act::types::Observation, _: &afford2act::types::Decision) -> afford2act::Result<()> {
        let f = &obs.frame;
        let poses = obs.truth.as_ref().map(|t| t.parts.iter().map(|p| {
            let (v, q) = (p.pose.translation.vector, p.pose.rotation.coords);
            [v.x, v.y, v.z, q.x, q.y, q.z, q.w]
        }).collect()).unwrap_or_default();
        self.0.push((f.depth.iter().map(|d| d.to_bits()).collect(), f.rgb.len(), f.instance_id.len() + f.surface_coord.len(), poses));
        Ok(())
    }
}

/// The exact-track oracle reads a later frame's depth and ground truth alone, so its agents ask
/// for depth-only later frames: no colour image, ids or surface coordinates, the full render's
/// depth bit for bit, the same ground truth. An image tracker's agent still gets its images.
#[test]
fn an_exact_tracks_later_frames_are_the_full_renders_depth_alone() {
    use afford2act::keypoints::Pipeline;
    use afford2act::task::ExpertAgent;
    assert!(Pipeline::oracle(PipelineConfig::default(), "oracle").unwrap().tracking_reads_depth_only());
    assert!(!Pipeline::oracle(PipelineConfig::default(), "lk").unwrap().tracking_reads_depth_only());
    assert!(!Pipeline::oracle(PipelineConfig { privileged: true, ..Default::default() }, "lk").unwrap().tracking_reads_depth_only());
    let (t, scene, robot) = setup();
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let full = Needs { frames: true, truth_first: true, truth_tracking: true, ..Needs::default() };
    let mut run = |needs: Needs| {
        let mut env = SimEnv::new(t.clone(), &scene, robot.clone(), Some(&mut r));
        let mut frames = Frames::default();
        let rec = rollout(&mut env, &mut ExpertAgent::observing(needs), &RolloutOptions { max_steps: Some(40), ..RolloutOptions::new(Split::Seen, 1, 21) }, &mut frames).unwrap().record;
        (rec, frames.0)
    };
    let (a, fa) = run(full);
    let (b, fb) = run(Needs { tracking_depth_only: true, ..full });
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    assert_eq!(fa.len(), 40);
    assert_eq!(fa.len(), fb.len());
    let px = fa[0].0.len();
    // The first frame is the full one in both; every later one is depth and truth alone.
    assert_eq!(fa[0], fb[0]);
    assert!(fa[0].1 == 3 * px && fa[0].2 > 0);
    for (k, (x, y)) in fa.iter().zip(&fb).enumerate().skip(1) {
        assert!(x.0 == y.0, "frame {k}: the depth differs from the full render's");
        assert_eq!(x.3, y.3, "frame {k}: ground truth");
        assert!(!x.3.is_empty());
        assert_eq!((y.1, y.2, x.1), (0, 0, 3 * px), "frame {k}");
    }
}
