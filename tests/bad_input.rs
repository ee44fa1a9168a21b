//! Broken URDF, robot and scene files give errors that name the file and the element or
//! field; the CLI exits non-zero without panicking.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

use afford2act::config::SceneConfig;
use afford2act::sim::{Robot, RobotModel};

fn urdf_error(name: &str) -> String {
    let p = common::path(&format!("tests/data/urdf/{name}"));
    let err = RobotModel::load(&p).expect_err(name).to_string();
    assert!(err.contains(name), "error for {name} does not name the file: {err}");
    err
}

#[test]
fn broken_urdfs_name_file_element_and_problem() {
    let cases = [
        ("malformed_xml.urdf", "not a valid URDF"),
        ("missing_child_link.urdf", "joint 'shoulder_pan_joint'.child: link 'shoulder_link' is not defined"),
        ("missing_limit.urdf", "joint 'shoulder_pan_joint'.limit"),
        ("zero_axis.urdf", "joint 'shoulder_pan_joint'.axis"),
        ("bad_number.urdf", "not a valid URDF"),
        ("duplicate_link.urdf", "link 'base_link': is defined twice"),
        ("two_roots.urdf", "2 roots: base_link, floating_link"),
        ("mesh_geometry.urdf", "link 'base_link'.collision[0].geometry.mesh"),
        ("negative_mass.urdf", "link 'base_link'.inertial.mass"),
        ("bad_velocity.urdf", "joint 'shoulder_pan_joint'.limit.velocity"),
        ("planar_joint.urdf", "joint 'slider'.type"),
        ("mimic_unknown.urdf", "joint 'right_finger_joint'.mimic.joint: joint 'finger_joint' is not defined"),
    ];
    for (file, expect) in cases {
        let err = urdf_error(file);
        assert!(err.contains(expect), "{file}: expected '{expect}' in: {err}");
    }
}

#[test]
fn missing_urdf_file_is_an_io_error_naming_it() {
    let err = RobotModel::load(Path::new("/nonexistent/robot.urdf")).unwrap_err().to_string();
    assert!(err.contains("/nonexistent/robot.urdf") && err.contains("cannot read"), "{err}");
}

/// Replaces the whole line that starts with `prefix`.
fn replace_line(text: &str, prefix: &str, with: &str) -> String {
    text.lines().map(|l| if l.starts_with(prefix) { with } else { l }).collect::<Vec<_>>().join("\n")
}

/// Writes a copy of the shipped robot files with one edit into a fresh directory.
/// The directory is removed when the returned guard drops.
fn robot_variant(tag: &str, edit: impl Fn(String) -> String) -> (tempfile::TempDir, PathBuf) {
    let scratch = tempfile::Builder::new().prefix(&format!("afford2act-test-{tag}-")).tempdir().unwrap();
    let dir = scratch.path().to_path_buf();
    for f in ["ur3e.urdf", "robotiq_2f85.urdf"] {
        std::fs::copy(common::path(&format!("robots/{f}")), dir.join(f)).unwrap();
    }
    let text = std::fs::read_to_string(common::path("robots/ur3e.toml")).unwrap();
    let p = dir.join("ur3e.toml");
    let edited = edit(text.clone());
    assert_ne!(edited, text, "variant '{tag}' did not edit the robot file");
    std::fs::write(&p, edited).unwrap();
    (scratch, p)
}

#[test]
fn broken_robot_tomls_name_the_field() {
    let cases: Vec<(&str, Box<dyn Fn(String) -> String>, &str)> = vec![
        ("unknown", Box::new(|t| t.replace("name = \"ur3e\"", "name = \"ur3e\"\nspeed = 3")), "unknown field `speed`"),
        ("home", Box::new(|t| replace_line(&t, "home = ", "home = [0.0, 1.0]")), "home: needs 6 values"),
        ("rate", Box::new(|t| t.replace("physics_hz = 240.0", "physics_hz = 100.0")), "control.physics_hz: must be >= 240"),
        ("joints", Box::new(|t| t.replace("\"elbow_joint\"", "\"elbow\"")), "joints: URDF"),
        ("keypoints", Box::new(|t| t.replace("link = \"tool0\"\nxyz", "link = \"wrist_9\"\nxyz")), "ee_keypoints[3].link: no link 'wrist_9'"),
        ("workspace", Box::new(|t| t.replace("workspace_max = [0.55, 0.55, 0.6]", "workspace_max = [0.55, 0.55, -1.0]")), "limits.workspace_min"),
        ("type", Box::new(|t| t.replace("max_force = 20.0", "max_force = \"strong\"")), "max_force"),
        ("urdf", Box::new(|t| t.replace("urdf = \"ur3e.urdf\"", "urdf = \"missing.urdf\"")), "missing.urdf: cannot read"),
    ];
    for (tag, edit, expect) in cases {
        let (_scratch, p) = robot_variant(tag, edit);
        let err = Robot::load(&p).expect_err(tag).to_string();
        assert!(err.contains(expect), "{tag}: expected '{expect}' in: {err}");
        assert!(err.contains("ur3e.toml") || err.contains(".urdf"), "{tag}: no file named in: {err}");
    }
}

#[test]
fn broken_scene_names_the_field() {
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-test-{}-scene", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(common::path("scenes/default.toml")).unwrap();
    let cases = [
        (text.replace("top_z = 0.0", "top_z = 0.0\nshine = 1"), "unknown field `shine`"),
        (text.replace("mass = 0.12", "mass = -1.0"), "objects[0].mass: must be a finite number > 0"),
        (text.replace("size = [0.05, 0.05, 0.05]", "size = [0.05, 0.0, 0.05]"), "objects[0].shape.size[1]"),
        (text.replace("solver_iterations = 16", "solver_iterations = 0"), "physics.solver_iterations"),
    ];
    for (k, (body, expect)) in cases.iter().enumerate() {
        assert_ne!(body, &text, "case {k} did not edit the scene");
        let p = dir.join(format!("scene{k}.toml"));
        std::fs::write(&p, body).unwrap();
        let err = SceneConfig::load(&p).expect_err(expect).to_string();
        assert!(err.contains(expect) && err.contains(&format!("scene{k}.toml")), "expected '{expect}' in: {err}");
    }
}

#[test]
fn cli_exits_nonzero_with_the_error_and_no_panic() {
    let (_scratch, p) = robot_variant("cli", |t| replace_line(&t, "home = ", "home = [0.0]"));
    let out = Command::new(env!("CARGO_BIN_EXE_afford2act")).args(["robot", "--robot"]).arg(&p).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
    assert!(stderr.contains("ur3e.toml: home: needs 6 values"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let out = Command::new(env!("CARGO_BIN_EXE_afford2act"))
        .args(["robot", "--robot"])
        .arg(common::path("tests/data/urdf/missing_limit.urdf"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
}
