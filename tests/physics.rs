//! Physics of the arm, the gripper and a grasp: real rapier steps, checked outcomes.

use crate::common;

use afford2act::config::SceneConfig;
use afford2act::math::Iso;
use afford2act::sim::{World, motion};
use nalgebra::{Translation3, UnitQuaternion};

fn world() -> World {
    let scene = SceneConfig::load(&common::path("scenes/default.toml")).expect("scene loads");
    World::from_scene(&scene).expect("world builds")
}

fn at(world: &World, x: f64, y: f64, z: f64) -> Iso {
    let down: UnitQuaternion<f64> = world.tcp_pose().rotation;
    Iso::from_parts(Translation3::new(x, y, z), down)
}

#[test]
fn arm_tracks_a_joint_space_trajectory() {
    let mut w = world();
    let home = w.robot().home().to_vec();
    // 0.3 rad amplitude at 0.25 Hz: peak speed 0.47 rad/s, peak acceleration 0.74 rad/s^2,
    // well inside the UR3e's limits; the servo's velocity lag is speed / gain ~ 0.02 rad.
    let reference = |t: f64| -> Vec<f64> {
        let s = (2.0 * std::f64::consts::PI * 0.25 * t).sin() * 0.3;
        home.iter().enumerate().map(|(k, h)| h + s * [1.0, 0.6, -0.8, 0.5, 1.0, -1.0][k]).collect()
    };
    let mut worst: f64 = 0.0;
    for _ in 0..(4.0 / w.dt()) as usize {
        let t = w.time() + w.dt();
        w.set_joint_targets(&reference(t)).unwrap();
        w.step();
        // Skip the first half second, while the servo accelerates onto the moving reference.
        if w.time() > 0.5 {
            let err = w.q().iter().zip(reference(w.time())).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            worst = worst.max(err);
        }
    }
    assert!(worst < 0.03, "tracking error {worst} rad");
    // Once the reference stops, the arm settles on it.
    let last = reference(w.time());
    w.step_for(1.0);
    let settled = w.q().iter().zip(&last).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(settled < 1e-4, "settling error {settled} rad");
    assert!(w.qd().iter().zip(&w.robot().chain.velocity).all(|(v, lim)| v.abs() <= lim + 1e-9));
}

/// Scripted pick: above the cube, down, close, lift 10 cm, hold 2 s. Returns (cube z after the
/// lift, cube z after holding, pad contacts at the end).
fn pick_and_hold(w: &mut World) -> (f64, f64, Vec<bool>) {
    let cube = w.object_id("cube").unwrap();
    let c = w.object_pose(cube).translation.vector;
    assert!(motion::move_tcp(w, &at(w, c.x, c.y, c.z + 0.10), 0.0, 0.002, 60).unwrap(), "reach above");
    assert!(motion::move_tcp(w, &at(w, c.x, c.y, c.z), 0.0, 0.002, 60).unwrap(), "descend");
    motion::hold(w, 1.0, 1.0).unwrap();
    let grasp = w.pad_contacts(cube);
    assert_eq!(grasp, vec![true, true], "both pads touch the cube before lifting");
    motion::move_tcp(w, &at(w, c.x, c.y, c.z + 0.12), 1.0, 0.002, 60).unwrap();
    let lifted = w.object_pose(cube).translation.z;
    motion::hold(w, 1.0, 2.0).unwrap();
    (lifted, w.object_pose(cube).translation.z, w.pad_contacts(cube))
}

#[test]
fn gripper_closes_lifts_and_holds_a_box() {
    let mut w = world();
    let z0 = w.object_pose(w.object_id("cube").unwrap()).translation.z;
    let (lifted, held, contacts) = pick_and_hold(&mut w);
    assert!(lifted - z0 >= 0.10, "lifted {:.3} m", lifted - z0);
    assert!(held - z0 >= 0.10, "after 2 s hold the cube is {:.3} m up", held - z0);
    assert_eq!(contacts, vec![true, true]);
    // The pads stop at the cube: 50 mm opening, not closed.
    let opening = w.gripper_opening();
    assert!((opening - 0.05).abs() < 0.004, "opening {opening}");
}

#[test]
fn box_slips_out_with_low_pad_friction() {
    let mut w = world();
    w.set_pad_friction(0.005);
    let z0 = w.object_pose(w.object_id("cube").unwrap()).translation.z;
    let (_, held, _) = pick_and_hold(&mut w);
    assert!(held - z0 < 0.02, "the cube should slip, but is {:.3} m up", held - z0);
}

#[test]
fn same_seed_gives_bit_identical_poses_after_1000_steps() {
    let run = || {
        let mut w = world();
        let cube = w.object_id("cube").unwrap();
        let c = w.object_pose(cube).translation.vector;
        let target = at(&w, c.x, c.y, c.z);
        // Drive into contact so the solver has real work; 1000 physics steps in total.
        let mut q = Vec::new();
        while w.steps() < 1000 {
            let (dp, dr) = afford2act::math::pose_error(&w.tcp_pose(), &target);
            w.command_action(&motion::delta_action(dp, dr, if w.steps() > 600 { 1.0 } else { 0.0 })).unwrap();
            for _ in 0..8 {
                w.step();
            }
            q = w.q().to_vec();
        }
        (w.body_poses(), q)
    };
    let (a, qa) = run();
    let (b, qb) = run();
    assert_eq!(qa, qb);
    for ((na, pa), (nb, pb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert_eq!(pa.translation.vector, pb.translation.vector, "{na}");
        assert_eq!(pa.rotation.coords, pb.rotation.coords, "{na}");
    }
}

#[test]
fn nan_action_is_refused_and_nothing_moves() {
    let mut w = world();
    let before = w.q_target().to_vec();
    let bad = afford2act::types::Action { ee_delta: [0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0], gripper: 0.0 };
    let err = w.control_step(&bad).unwrap_err().to_string();
    assert!(err.contains("ee_delta[1]"), "{err}");
    assert_eq!(w.q_target(), &before[..]);
    assert_eq!(w.steps(), 0);
}

#[test]
fn demo_command_picks_the_cube_and_writes_frames() {
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-demo-{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_afford2act"))
        .args(["demo", "--frames"])
        .arg(&dir)
        .current_dir(common::root())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("grasped true") && stdout.contains("held after 2 s: true"), "{stdout}");
    for f in ["start.png", "cube_held.png"] {
        assert!(std::fs::metadata(dir.join(f)).map(|m| m.len() > 1000).unwrap_or(false), "{f} missing");
    }
}
