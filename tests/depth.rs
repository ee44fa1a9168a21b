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
    let dir = std::env::temp_dir().join(format!("afford2act-test-{}-depth", std::process::id()));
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
