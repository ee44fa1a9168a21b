//! Kinematics of the URDF chain against numbers computed independently of the code under test.

use crate::common;

use afford2act::math::{Iso, pose_error};
use afford2act::sim::{IkParams, Robot};
use nalgebra::{Matrix4, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Standard DH forward kinematics of the UR3e, written from Universal Robots' published table
/// and sharing nothing with the URDF loader or `Chain`.
fn dh_fk(q: &[f64]) -> Matrix4<f64> {
    use std::f64::consts::FRAC_PI_2;
    let d = [0.15185, 0.0, 0.0, 0.13105, 0.08535, 0.0921];
    let a = [0.0, -0.24355, -0.2132, 0.0, 0.0, 0.0];
    let alpha = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];
    let mut t = Matrix4::identity();
    for i in 0..6 {
        let (ct, st) = (q[i].cos(), q[i].sin());
        let (ca, sa) = (alpha[i].cos(), alpha[i].sin());
        #[rustfmt::skip]
        let ti = Matrix4::new(
            ct, -st * ca,  st * sa, a[i] * ct,
            st,  ct * ca, -ct * sa, a[i] * st,
            0.0,      sa,       ca,      d[i],
            0.0,     0.0,      0.0,       1.0,
        );
        t *= ti;
    }
    t
}

fn robot() -> Robot {
    Robot::load(&common::path("robots/ur3e.toml")).expect("robot loads")
}

fn random_q(rng: &mut ChaCha8Rng, robot: &Robot, span: f64) -> Vec<f64> {
    (0..robot.dof())
        .map(|k| {
            let lo = robot.chain.lower[k].max(-span);
            let hi = robot.chain.upper[k].min(span);
            rng.random_range(lo..hi)
        })
        .collect()
}

#[test]
fn flange_fk_matches_standard_dh_at_200_random_joint_vectors() {
    let mut r = robot();
    r.chain.set_tool(Iso::identity());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..200 {
        let q = random_q(&mut rng, &r, 2.0 * std::f64::consts::PI);
        let fk = r.chain.fk(&q).to_homogeneous();
        let dh = dh_fk(&q);
        let dp = (fk.fixed_view::<3, 1>(0, 3) - dh.fixed_view::<3, 1>(0, 3)).norm();
        let r_fk = fk.fixed_view::<3, 3>(0, 0).into_owned();
        let r_dh = dh.fixed_view::<3, 3>(0, 0).into_owned();
        // For small angles ||R1 - R2||_F = sqrt(2) * angle; acos-based angles are NaN-prone here.
        let angle = (r_fk - r_dh).norm() / std::f64::consts::SQRT_2;
        assert!(dp <= 1e-6, "position error {dp} at q = {q:?}");
        assert!(angle <= 1e-6, "rotation error {angle} at q = {q:?}");
    }
}

#[test]
fn zero_pose_is_the_stretched_arm_of_the_real_robot() {
    // At q = 0 a UR arm lies stretched along -x of the base: flange at
    // x = a2 + a3, y = -(d4 + d6), z = d1 - d5 (UR's own zero-position drawing).
    let mut r = robot();
    r.chain.set_tool(Iso::identity());
    let p = r.chain.fk(&[0.0; 6]).translation.vector;
    let expect = Vector3::new(-0.24355 - 0.2132, -(0.13105 + 0.0921), 0.15185 - 0.08535);
    assert!((p - expect).norm() < 1e-9, "{p:?} vs {expect:?}");
}

#[test]
fn jacobian_matches_finite_differences() {
    let r = robot();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..20 {
        let q = random_q(&mut rng, &r, 3.0);
        let (pose, cols) = r.chain.jacobian(&q);
        for k in 0..6 {
            let h = 1e-6;
            let mut qp = q.clone();
            qp[k] += h;
            let (dp, dr) = pose_error(&pose, &r.chain.fk(&qp));
            let num = [dp / h, dr / h];
            for i in 0..3 {
                assert!((cols[k][i] - num[0][i]).abs() < 1e-4, "linear J[{i},{k}]");
                assert!((cols[k][3 + i] - num[1][i]).abs() < 1e-4, "angular J[{i},{k}]");
            }
        }
    }
}

#[test]
fn ik_round_trip_on_random_reachable_poses() {
    let r = robot();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let params = IkParams::default();
    let mut solved = 0;
    for _ in 0..300 {
        let q_true = random_q(&mut rng, &r, 3.0);
        let target = r.tcp(&q_true);
        // Seeds near the answer, as in closed-loop control (the current joints).
        let seed: Vec<f64> = q_true.iter().map(|v| v + rng.random_range(-0.3..0.3)).collect();
        let sol = r.chain.ik(&target, &seed, &params).unwrap();
        let (dp, dr) = pose_error(&r.tcp(&sol.q), &target);
        assert!(dp.norm() <= 1e-3 && dr.norm() <= 0.01, "pose error {} m / {} rad from seed {seed:?}", dp.norm(), dr.norm());
        assert!(sol.converged);
        solved += 1;
    }
    assert_eq!(solved, 300);
}

#[test]
fn ik_from_home_reaches_table_poses() {
    let r = robot();
    let home = r.home().to_vec();
    let down = r.tcp(&home).rotation;
    for (x, y, z) in [(-0.3, -0.13, 0.03), (-0.4, 0.1, 0.1), (-0.2, -0.3, 0.05), (-0.35, 0.25, 0.2)] {
        let target = Iso::from_parts(nalgebra::Translation3::new(x, y, z), down);
        let sol = r.chain.ik(&target, &home, &IkParams::default()).unwrap();
        assert!(sol.converged, "({x},{y},{z}): {} m {} rad", sol.pos_err, sol.rot_err);
    }
}

#[test]
fn unreachable_pose_gives_clamped_finite_answer() {
    let r = robot();
    let home = r.home().to_vec();
    let far = Iso::translation(2.0, 1.5, 1.0);
    let sol = r.chain.ik(&far, &home, &IkParams::default()).unwrap();
    assert!(!sol.converged);
    assert!(sol.q.iter().all(|v| v.is_finite()));
    for (k, v) in sol.q.iter().enumerate() {
        assert!(*v >= r.chain.lower[k] && *v <= r.chain.upper[k]);
    }
    // The best effort points the arm at the target: it gets much closer than home is.
    let d_home = (r.tcp(&home).translation.vector - far.translation.vector).norm();
    assert!(sol.pos_err < d_home - 0.3, "{} vs {}", sol.pos_err, d_home);
    // Non-finite targets are refused, not propagated.
    let nan = Iso::translation(f64::NAN, 0.0, 0.0);
    assert!(r.chain.ik(&nan, &home, &IkParams::default()).is_err());
}

#[test]
fn ee_keypoints_sit_on_the_gripper() {
    let r = robot();
    let q = r.home().to_vec();
    let kp = r.ee_keypoints(&q, 0.0);
    assert_eq!(kp.len(), 4);
    let tcp = r.tcp(&q).translation.vector;
    // Open pads are 85 mm apart (plus the pad half thickness each side) around the TCP.
    let width = (kp[0] - kp[1]).norm();
    assert!((width - 0.085 - 0.0).abs() < 1e-9, "pad tip distance {width}");
    let mid = (kp[0].coords + kp[1].coords) / 2.0;
    assert!((mid - tcp).norm() < 0.021, "pad tips straddle the TCP");
    let closed = r.ee_keypoints(&q, 0.0425);
    assert!((closed[0] - closed[1]).norm() < 1e-9);
}
