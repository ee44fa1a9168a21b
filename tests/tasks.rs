//! Tasks on real physics: experts succeed, rubrics order, idle scores nothing, determinism.

use crate::common;

use afford2act::config::task::Split;
use afford2act::task::{self, ExpertAgent, episode};
use common::{episode_with, expert_episode, idle_episode, setup};

/// Runs the expert on 10 seeds per split and asserts at least `floor` successes on each.
fn expert_rate(name: &str, floor: usize) {
    let (t, scene, robot) = setup(name);
    for split in Split::ALL {
        let n_inst = t.config().objects.get(split).len();
        let mut ok = 0;
        let mut report = Vec::new();
        for seed in 0..10u64 {
            let r = expert_episode(&t, &scene, &robot, split, seed as usize % n_inst, 1000 + seed);
            // Success is every link of the ordered chain (diagnostics aside), first reached in
            // the listed order.
            let chain: Vec<Option<usize>> = r.subgoal_names.iter().zip(&r.first_step).filter(|(n, _)| !r.diagnostics.contains(n)).map(|(_, f)| *f).collect();
            assert_eq!(r.success, chain.iter().all(|f| f.is_some()), "{name} {split:?} seed {seed}: {:?}", r.first_step);
            if r.success {
                let steps: Vec<usize> = chain.iter().flatten().copied().collect();
                assert!(steps.windows(2).all(|w| w[0] <= w[1]), "{name} {split:?} seed {seed}: out of order {:?}", r.first_step);
                ok += 1;
            }
            report.push(format!("{}:{:?}", r.instance, r.first_step));
        }
        assert!(ok >= floor, "{name} expert on {split:?}: {ok}/10 < {floor} ({report:?})");
    }
}

#[test]
fn lift_expert_succeeds_on_every_split() {
    expert_rate("lift", 9);
}

#[test]
fn kick_expert_succeeds_on_every_split() {
    expert_rate("kick", 9);
}

#[test]
fn pour_expert_succeeds_on_every_split() {
    expert_rate("pour", 9);
}

#[test]
fn stir_expert_succeeds_on_every_split() {
    expert_rate("stir", 9);
}

#[test]
fn sweep_expert_succeeds_on_every_split() {
    expert_rate("sweep", 9);
}

#[test]
fn cut_expert_succeeds_on_every_split() {
    expert_rate("cut", 9);
}

#[test]
fn glued_food_holds_until_the_blade_presses_the_seam() {
    let (t, scene, robot) = setup("cut");
    let (mut world, mut ep, _) = episode::reset(&t, &scene, &robot, Split::Seen, 0, 3).unwrap();
    let (a, b) = (ep.state().prop("food_a"), ep.state().prop("food_b"));
    // Knocking one half sideways drags the other along while they are glued.
    let pa = world.object_pose(a);
    world.set_object_pose(a, &afford2act::math::Iso::from_parts((pa.translation.vector + nalgebra::Vector3::new(0.0, 0.0, 0.05)).into(), pa.rotation));
    world.step_for(0.05);
    let gap = (world.object_pose(a).translation.vector - world.object_pose(b).translation.vector).norm();
    assert!(gap < 0.01, "glued halves came apart by {gap} m");
    ep.after_step(&mut world);
    assert!(!ep.evaluate(&world).unwrap()[4], "no blade, no cut");
}

/// A kick episode with its ball put by hand on the goal's centre, and the episode.
fn ball_on_the_goal() -> (std::sync::Arc<dyn task::Task>, afford2act::sim::World, Box<dyn task::TaskEpisode>) {
    let (t, scene, robot) = setup("kick");
    let (mut world, ep, _) = episode::reset(&t, &scene, &robot, Split::Seen, 0, 4).unwrap();
    let (ball, goal) = (ep.state().main, ep.state().prop("goal"));
    let g = world.object_pose(goal).translation.vector;
    let b = world.object_pose(ball);
    world.set_object_pose(ball, &afford2act::math::Iso::from_parts(nalgebra::Translation3::new(g.x, g.y, b.translation.z), b.rotation));
    (t, world, ep)
}

#[test]
fn a_cut_trace_measures_what_the_rubric_thresholds() {
    use afford2act::types::{RolloutOptions, rollout};
    let (t, scene, robot) = setup("cut");
    let plain = expert_episode(&t, &scene, &robot, Split::Seen, 0, 1003);
    let mut env = task::SimEnv::new(t.clone(), &scene, robot.clone(), None);
    let mut trace = episode::Trace::default();
    let r = rollout(&mut env, &mut ExpertAgent::new(), &RolloutOptions::new(Split::Seen, 0, 1003), &mut trace).unwrap().record;
    assert_eq!(serde_json::to_string(&r).unwrap(), serde_json::to_string(&plain).unwrap(), "tracing changed the episode");
    assert!(r.success, "{:?}", r.first_step);
    assert_eq!(trace.names, ["seam_offset", "along_seam", "edge_over_food_top", "blade_yaw", "tcp_along_handle", "tcp_across_handle", "tcp_over_grasp", "grip_yaw", "jaw_opening"]);
    assert_eq!(trace.steps.len(), r.steps + 1);
    assert!(trace.steps.iter().enumerate().all(|(i, s)| s.step == i));
    let m = |i: usize| &trace.steps[i].measures;
    // At reset the knife lies `params.knife_offset` (0.2 m) from the food, on the table.
    assert!(m(0)[0].hypot(m(0)[1]) > 0.15 && m(0)[2] < 0.0, "{:?}", m(0));
    // Where `above_food` first latches the measures are inside its thresholds (the rubric's
    // 8 mm across the seam, the edge over the top), and the expert's blade is along the seam.
    let above = r.first_step[2].unwrap();
    assert!(trace.steps[above].subgoals[2] && !trace.steps[above - 1].subgoals[2]);
    let [offset, along, height, yaw, ..] = m(above)[..] else { unreachable!() };
    assert!(offset.abs() <= 0.008 && along.abs() < 0.05 && height > 0.0, "{:?}", m(above));
    assert!(yaw.abs() < 0.1, "blade {yaw} rad off the seam");
    // At reset the TCP (home, 30 cm up) is far from the handle's grasp point; where `grasp`
    // latches the expert's TCP is on it: along the handle within the pads' half width (1 cm),
    // across it and above it within 2 cm (the closing fingers centre the handle between them).
    assert!(m(0)[4..7].iter().map(|v| v * v).sum::<f64>().sqrt() > 0.1, "{:?}", m(0));
    let grasp = r.first_step[0].unwrap();
    let [gx, gy, gz, gyaw, jaw] = m(grasp)[4..] else { unreachable!() };
    assert!(gx.abs() < 0.01 && gy.abs() < 0.02 && gz.abs() < 0.02, "TCP off the grasp point: {:?}", &m(grasp)[4..]);
    // The knife lies at the food's heading + π/2 and the expert turns its jaw to close across
    // the handle (within its 0.05 rad rotation tolerance, and the knife's shift as the pads
    // meet it), and its jaw is shut on the handle, neither open nor closed on nothing.
    assert!(gyaw.abs() < 0.08, "pads {gyaw} rad oblique to the handle");
    assert!(m(0)[8] > 0.08 && jaw > 0.005 && jaw < 0.04, "jaw {} mm at home, {} mm at the grasp", m(0)[8] * 1e3, jaw * 1e3);
}

#[test]
fn a_sweep_trace_counts_the_crumbs_the_rubric_counts() {
    use afford2act::types::{RolloutOptions, rollout};
    let (t, scene, robot) = setup("sweep");
    let mut env = task::SimEnv::new(t.clone(), &scene, robot.clone(), None);
    let mut trace = episode::Trace::default();
    let r = rollout(&mut env, &mut ExpertAgent::new(), &RolloutOptions::new(Split::Seen, 0, 1004), &mut trace).unwrap().record;
    assert!(r.success, "{:?}", r.first_step);
    assert_eq!(trace.names, ["crumbs_in", "centroid_along", "centroid_across", "farthest_crumb", "bristles_height", "head_along", "stray_along", "stray_across"]);
    let m = |i: usize| &trace.steps[i].measures;
    // At reset every crumb is in the pile, `params.zone_distance` (0.16 m) before the zone's
    // centre and within `pile_radius` (3 cm) of it, so none is in the zone and the first stray
    // is the pile's.
    let m0 = m(0);
    assert_eq!(m0[0], 0.0);
    assert!((m0[1] + 0.16).abs() < 0.035 && m0[2].abs() < 0.035, "{m0:?}");
    assert!((m0[6] + 0.16).abs() < 0.045 && m0[7].abs() < 0.045, "{m0:?}");
    // `swept` latches on the step the count first reaches 80 % of the six crumbs.
    let swept = r.first_step[3].unwrap();
    assert!(m(swept)[0] >= 5.0 && m(swept - 1)[0] < 5.0, "{} then {}", m(swept - 1)[0], m(swept)[0]);
    // The bristles were on the table (within 1 cm) when the crumbs were pushed in.
    assert!(m(swept)[4] < 0.01, "bristles {} m up", m(swept)[4]);
}

#[test]
fn experts_trace_writes_one_line_per_episode_beside_the_report() {
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("a2a_experts_trace_{}", std::process::id()));
    let trace = dir.join("trace.jsonl");
    afford2act::jobs::experts::run(std::path::Path::new("tasks/sweep.toml"), None, 1, true, &dir, Some(&trace)).unwrap();
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("sweep.json")).unwrap()).unwrap();
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&trace).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    // One episode per split, in the report's order, each traced from its reset to its end.
    assert_eq!(lines.iter().map(|l| l["split"].as_str().unwrap()).collect::<Vec<_>>(), ["seen", "unseen", "novel"]);
    let successes: u64 = report["splits"].as_array().unwrap().iter().map(|s| s["successes"].as_u64().unwrap()).sum();
    assert_eq!(lines.iter().filter(|l| l["success"] == true).count() as u64, successes);
    for l in &lines {
        let steps = l["steps"].as_array().unwrap();
        assert_eq!(steps[0]["step"], 0);
        assert_eq!(l["measure_names"].as_array().unwrap().len(), steps[0]["measures"].as_array().unwrap().len());
    }
    // A trace that cannot be written (its folder is a file) is an error naming it, after the
    // report is written.
    let other = dir.join("again");
    let bad = dir.join("sweep.json").join("trace.jsonl");
    let err = afford2act::jobs::experts::run(std::path::Path::new("tasks/sweep.toml"), None, 1, true, &other, Some(&bad)).unwrap_err().to_string();
    assert!(err.contains("--trace") && err.contains("trace.jsonl"), "{err}");
    assert_eq!(std::fs::read_to_string(other.join("sweep.json")).unwrap(), std::fs::read_to_string(dir.join("sweep.json")).unwrap());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_ball_put_in_the_goal_is_no_kick() {
    // The outcome holds (ball at rest in the zone) but nothing touched the ball: the ordered
    // chain scores neither sub-goal, and the diagnostic waypoint plays no part.
    let (t, mut world, mut ep) = ball_on_the_goal();
    world.step_for(1.0);
    let conds = ep.evaluate(&world).unwrap();
    assert_eq!(&conds[..2], &[false, true], "contact no, ball at rest in the zone yes");
    let mut rubric = afford2act::types::Rubric::with_diagnostics(t.subgoals(), t.diagnostics());
    rubric.latch(&conds, 1);
    assert!(!rubric.complete() && rubric.reached().iter().all(|r| !r), "{:?}", rubric.reached());
}

#[test]
fn a_rolling_ball_is_not_yet_in_the_goal() {
    let (_, mut world, mut ep) = ball_on_the_goal();
    world.set_object_velocity(ep.state().main, nalgebra::Vector3::new(0.0, 0.2, 0.0));
    assert!(!ep.evaluate(&world).unwrap()[1], "inside the zone but rolling at 0.2 m/s");
}

#[test]
fn idle_agent_scores_no_subgoal() {
    for name in task::TASKS {
        let (t, scene, robot) = setup(name);
        let r = idle_episode(&t, &scene, &robot, Split::Seen, 0, 5);
        assert!(r.subgoals.iter().all(|&s| !s), "{name}: {:?}", r.subgoals);
        assert!(!r.success);
        assert_eq!(r.steps, t.config().horizon);
    }
}

#[test]
fn same_seed_gives_the_same_episode() {
    for name in task::TASKS {
        let (t, scene, robot) = setup(name);
        let run = || episode_with(&t, &scene, &robot, &mut ExpertAgent::new(), Split::Unseen, 1, 77);
        let (a, b) = (run(), run());
        assert_eq!(a.0.first_step, b.0.first_step);
        assert_eq!(serde_json::to_string(&a.1).unwrap(), serde_json::to_string(&b.1).unwrap());
    }
}

#[test]
fn demos_are_byte_identical_across_runs_and_read_back() {
    let scratch = common::scratch();
    let out = |tag: &str| scratch.path().join(format!("afford2act-demos-{}-{tag}", std::process::id()));
    for tag in ["a", "b"] {
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_afford2act"))
            .args(["demos", "--task", "tasks/kick.toml", "--split", "seen", "--n", "3", "--out"])
            .arg(out(tag))
            .current_dir(common::root())
            .status()
            .unwrap();
        assert!(status.success());
    }
    let mut files: Vec<_> = std::fs::read_dir(out("a")).unwrap().map(|e| e.unwrap().file_name()).collect();
    files.sort();
    assert_eq!(files.len(), 6, "{files:?}");
    for f in &files {
        assert_eq!(std::fs::read(out("a").join(f)).unwrap(), std::fs::read(out("b").join(f)).unwrap(), "{f:?} differs");
    }
    let ep = afford2act::data::read_episode(&out("a").join("episode_000001.safetensors")).unwrap();
    assert!(ep.meta.success);
    let (shape, action) = &ep.arrays["action"];
    assert_eq!(shape, &vec![ep.meta.steps, 7]);
    assert!(action.iter().all(|x| x.is_finite()));
    let (_, subgoals) = &ep.arrays["subgoals"];
    assert!(subgoals[subgoals.len() - 3..].iter().all(|&s| s == 1.0), "the last step has every sub-goal");
    // A truncated file is an error naming it, not a panic.
    let p = out("a").join("episode_000002.safetensors");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let err = afford2act::data::read_episode(&p).unwrap_err().to_string();
    assert!(err.contains("episode_000002.safetensors"), "{err}");
}

#[test]
fn malformed_task_files_name_file_and_field() {
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-tasks-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(common::path("tasks/lift.toml")).unwrap();
    let scene = common::path("scenes/default.toml");
    let text = text.replace("../scenes/default.toml", scene.to_str().unwrap());
    for (edit, expect) in [
        (text.replace("horizon = 150", "horizon = 150\nspeedup = 2"), "unknown field `speedup`"),
        (text.replace("novel = [", "# novel = ["), "missing field `novel`"),
        (text.replace("lift_height = 0.10", "lift_height = -0.10"), "rubric.lift_height"),
        (text.replace("family = \"teapot\", seed = 1", "family = \"kettle\", seed = 1"), "objects.novel[0].family: unknown object family 'kettle'"),
        (text.replace("hold_seconds = 2.0", "hold_secs = 2.0"), "rubric.hold_seconds: missing"),
        (text.replace("eval = [\"grab_handle\"", "eval = [\"grasp\""), "prompts.eval"),
        (text.replace("eval = [\"grab_handle\"", "targets = [\"grasp\"]\neval = [\"grab_handle\""), "prompts.targets[0]: 'grasp' is already one of the task's prompts"),
        (text.replace("eval = [\"grab_handle\"", "targets = [\"mug\", \" \"]\neval = [\"grab_handle\""), "prompts.targets[1]: is empty"),
        (format!("{text}\n[policy]\nproprio_held = true\n"), "policy.proprio_held"),
        (format!("{text}\n[policy]\nproprio = \"elbow\"\n"), "proprio 'elbow' is not off, rotation or pose"),
        (format!("{text}\n[policy]\nmembers = 0\n"), "policy.members: is 0; an ensemble holds 1 to 32 networks"),
        (format!("{text}\n[policy]\nmembers = 33\n"), "policy.members: is 33"),
        (format!("{text}\n[policy]\nmembers = -1\n"), "members"),
        (format!("{text}\n[policy]\ntracker = \"klt\"\n"), "policy.tracker: unknown tracker 'klt'"),
        (format!("{text}\n[policy]\nk_target = 4\n"), "policy.k_target: is 4, and prompts.targets names no target prompt"),
        (format!("{text}\n[policy]\nproprio_open = true\n"), "policy.proprio_open: is true, and policy.proprio names no proprioception"),
        (format!("{text}\n[policy]\nproprio = true\nproprio_held = true\nproprio_open = true\n"), "policy.proprio_open: is true"),
    ] {
        assert_ne!(edit, text, "edit for '{expect}' changed nothing");
        let p = dir.join("task.toml");
        std::fs::write(&p, edit).unwrap();
        let err = task::load(&p).err().expect(expect).to_string();
        assert!(err.contains(expect) && err.contains("task.toml"), "expected '{expect}': {err}");
    }
    // The shipped pour file asks for the held TCP pose; lift for nothing.
    let pour = afford2act::config::task::TaskConfig::load(&common::path("tasks/pour.toml")).unwrap();
    assert_eq!(pour.policy.resolve(None, None, None), (afford2act::policy::Proprio::Pose, true, false));
    assert_eq!(task::load(&common::path("tasks/lift.toml")).unwrap().config().policy.resolve(None, None, None), (afford2act::policy::Proprio::Off, false, false));
    // Cut's the TCP pose while the gripper is open (stop 61); a pinned `proprio = false` drops it.
    let cut = afford2act::config::task::TaskConfig::load(&common::path("tasks/cut.toml")).unwrap();
    assert_eq!(cut.policy.resolve(None, None, None), (afford2act::policy::Proprio::Pose, false, true));
    assert_eq!(cut.policy.resolve(Some(afford2act::policy::Proprio::Off), None, None), (afford2act::policy::Proprio::Off, false, false));
    // Sweep's asks for a 3-member ensemble (confirmed on validation seeds, stop 54); the others
    // for one network, and an explicit choice replaces the table's.
    let sweep = afford2act::config::task::TaskConfig::load(&common::path("tasks/sweep.toml")).unwrap();
    assert_eq!((sweep.policy.members(None), sweep.policy.members(Some(1)), pour.policy.members(None)), (3, 1, 1));
    // And six keypoints per target prompt with exact tracks (stop 60), on the oracle
    // affordance only: the learned net lights no target prompt.
    assert_eq!(sweep.policy.targets("oracle", None, None), ("oracle".to_string(), 6));
    assert_eq!(sweep.policy.targets("learned", None, None), ("lk".to_string(), 0));
    assert_eq!(sweep.policy.targets("oracle", None, Some(0)), ("lk".to_string(), 0));
    // A pour or stir bowl that cannot hold anything is refused at load, naming the prop.
    for name in ["pour", "stir"] {
        let text = std::fs::read_to_string(common::path(&format!("tasks/{name}.toml"))).unwrap().replace("../scenes/default.toml", scene.to_str().unwrap());
        let edit = text.replace("bowl = { family = \"bowl\"", "bowl = { family = \"ball\"");
        assert_ne!(edit, text, "{name}: the bowl edit changed nothing");
        let p = dir.join("task.toml");
        std::fs::write(&p, edit).unwrap();
        let err = task::load(&p).err().expect("a ball is no bowl").to_string();
        assert!(err.contains("props.bowl") && err.contains("not an open vessel") && err.contains("task.toml"), "{name}: {err}");
    }
}

#[test]
fn agents_get_what_they_need_or_a_clear_error() {
    use afford2act::task::SimEnv;
    use afford2act::types::{Needs, RolloutOptions, rollout};
    let (t, scene, robot) = setup("lift");
    // Frames without a renderer: refused at reset, naming the task.
    let mut env = SimEnv::new(t.clone(), &scene, robot.clone(), None);
    let mut watcher = ExpertAgent::observing(Needs { frames: true, ..Needs::default() });
    let e = rollout(&mut env, &mut watcher, &RolloutOptions::new(Split::Seen, 0, 1), &mut ()).unwrap_err().to_string();
    assert!(e.contains("lift") && e.contains("renderer"), "{e}");
    // An instance the split does not have: the task file and the field.
    let e = rollout(&mut env, &mut ExpertAgent::new(), &RolloutOptions::new(Split::Seen, 99, 1), &mut ()).unwrap_err().to_string();
    assert!(e.contains("lift.toml") && e.contains("objects.seen"), "{e}");
}

#[test]
fn a_cut_expert_labels_from_where_another_agent_carried_the_knife() {
    // DAgger's labels: a policy that lifts the knife only 4.5 cm over the food and carries it
    // straight over the seam never reaches the expert's hover or its high travel waypoint. The
    // expert must read its phase from the blade and say "come down" from there (and then cut),
    // not "back up to my hover" for the rest of the episode.
    use afford2act::types::Action;
    use nalgebra::{Point3, Vector3};
    let (t, scene, robot) = setup("cut");
    let (mut world, mut ep, mut rng) = episode::reset(&t, &scene, &robot, Split::Seen, 0, 5).unwrap();
    let (knife, food) = (ep.state().main, ep.state().prop("food_a"));
    let spec = world.object_spec(knife).clone();
    let (c, h) = spec.part_box(spec.parts_with("cut_with")[0]);
    let edge_local = Point3::new(c.x, c.y, c.z - h[2]);
    let (_, fh) = world.object_spec(food).part_box(0);
    let top = 2.0 * fh[2];
    let rest_z = world.object_com(knife).z;
    let step = |world: &mut afford2act::sim::World, ep: &mut Box<dyn task::TaskEpisode>, a: &Action| {
        world.control_step(a).unwrap();
        ep.after_step(world);
    };
    // The expert grasps and starts its lift (phase 3: the hover is fixed).
    let mut n = 0;
    while world.object_com(knife).z < rest_z + 0.01 {
        let a = ep.expert(&world, &mut rng).unwrap();
        step(&mut world, &mut ep, &a);
        n += 1;
        assert!(n < 120, "the expert did not lift the knife");
    }
    // Another agent: straight up to 4.5 cm over the food top, then across to over the seam,
    // while the expert labels every state (as DAgger queries it).
    let centre = world.object_pose(food).translation.vector;
    let goal_z = top + 0.045;
    let mut leg = 0;
    for _ in 0..200 {
        let e = world.object_pose(knife) * edge_local;
        let target = if leg == 0 { Point3::new(e.x, e.y, goal_z) } else { Point3::new(centre.x, centre.y, goal_z) };
        let mut dp: Vector3<f64> = target - e;
        if dp.norm() < 0.003 {
            if leg == 1 {
                break;
            }
            leg = 1;
        }
        if dp.norm() > 0.005 {
            dp *= 0.005 / dp.norm();
        }
        let _ = ep.expert(&world, &mut rng).unwrap();
        step(&mut world, &mut ep, &Action { ee_delta: [dp.x as f32, dp.y as f32, dp.z as f32, 0.0, 0.0, 0.0], gripper: 1.0 });
    }
    let e = world.object_pose(knife) * edge_local;
    assert!((e.coords.xy() - centre.xy()).norm() < 0.005 && (e.z - goal_z).abs() < 0.005, "the carry ended at {e:?}, not over the seam");
    let a = ep.expert(&world, &mut rng).unwrap();
    assert!(a.gripper > 0.5, "a release labelled: {a:?}");
    assert!(a.ee_delta[2] < -0.001, "the expert's label climbs back instead of coming down: {a:?}");
    // From there the expert's own labels finish the cut.
    step(&mut world, &mut ep, &a);
    let mut above = false;
    for _ in 0..150 {
        let a = ep.expert(&world, &mut rng).unwrap();
        step(&mut world, &mut ep, &a);
        let conds = ep.evaluate(&world).unwrap();
        above |= conds[2];
        if conds[4] {
            break;
        }
    }
    assert!(above && ep.evaluate(&world).unwrap()[4], "the expert did not cut from the carried state (over the food: {above})");
}
