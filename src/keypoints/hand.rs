//! The in-hand prior of the tracker. Once the gripper holds an object, the object's points
//! move with the tool centre point, whose pose is known exactly from forward kinematics, and
//! image evidence is weakest exactly there: a knife's blade is a textureless line 1–2 px wide
//! in front of a textured table, and the fingers cover a handle. So for a group in hand the
//! tracker starts Lucas–Kanade from where the TCP's motion carries the point, keeps that
//! prediction when the image disagrees (the track then followed the background), and carries
//! lost points along, instead of the median motion of points that are themselves unreliable.
//!
//! A point is anchored to the hand when the grasp takes it, and whenever the image confirms
//! it: back-projected to the TCP's depth (the held object is in the hand) and expressed in the
//! TCP frame. Each frame places it from the anchor afresh, so errors do not add up step by
//! step; the depth guess only matters as the hand turns or moves along the optical axis.

use nalgebra::Point3;

use crate::math::Iso;
use crate::types::Camera;

/// Fingers this far short of a closing command have stopped on an object (a Robotiq reports
/// the same as "object detected").
const STOPPED_SHORT: f64 = 0.05;

/// The gripper in one frame: the TCP pose and the camera (base frame), the commanded closure
/// and where the fingers are (both in [0, 1]).
#[derive(Debug, Clone, PartialEq)]
pub struct Hand {
    pub tcp: Iso,
    pub camera: Camera,
    pub command: f64,
    pub position: f64,
    /// The end-effector keypoints in the image (off-camera ones left out).
    pub points: Vec<[f32; 2]>,
}

impl Hand {
    pub fn of(obs: &crate::types::Observation) -> Hand {
        let points = obs.ee_points.iter().filter_map(|p| obs.camera.project(p)).map(|q| [q.u as f32, q.v as f32]).collect();
        Hand { tcp: obs.tcp, camera: obs.camera, command: obs.gripper, position: obs.gripper_position, points }
    }

    /// Holding something: told to close and stopped short of it.
    pub fn holds(&self) -> bool {
        self.command >= 0.5 && self.command - self.position >= STOPPED_SHORT
    }

    /// Image point `p` as a point of the hand: back-projected to the TCP's depth and
    /// expressed in the TCP frame (None when the TCP is behind the camera).
    pub fn anchor(&self, p: [f32; 2]) -> Option<Point3<f64>> {
        let depth = self.camera.project(&self.tcp.translation.vector.into())?.depth;
        Some(self.tcp.inverse_transform_point(&self.camera.unproject(p[0] as f64, p[1] as f64, depth)))
    }

    /// Where a point of the hand (TCP frame) is in this frame's image.
    pub fn place(&self, anchor: &Point3<f64>) -> Option<[f32; 2]> {
        let q = self.camera.project(&(self.tcp * anchor))?;
        Some([q.u as f32, q.v as f32])
    }

    /// Distance (px) from `p` to the nearest end-effector keypoint.
    pub fn distance(&self, p: [f32; 2]) -> f32 {
        self.points.iter().map(|q| (q[0] - p[0]).hypot(q[1] - p[1])).fold(f32::INFINITY, f32::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Intrinsics;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn hand(tcp: Iso, command: f64, position: f64) -> Hand {
        let camera = Camera { intrinsics: Intrinsics::from_vfov(224, 224, 55.0), pose: Iso::identity(), near: 0.05, far: 5.0 };
        Hand { tcp, camera, command, position, points: vec![] }
    }

    #[test]
    fn a_held_point_moves_with_the_tcp_and_only_a_grasp_that_stopped_short_holds() {
        // Camera at the origin looking along +z; the TCP 0.6 m in front of it.
        let a = Iso::from_parts(Translation3::new(0.0, 0.0, 0.6), UnitQuaternion::identity());
        let b = Iso::from_parts(Translation3::new(0.05, -0.02, 0.6), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.2));
        let (ha, hb) = (hand(a, 1.0, 0.6), hand(b, 1.0, 0.6));
        assert!(hb.holds());
        assert!(!hand(b, 1.0, 0.98).holds(), "closed on nothing");
        assert!(!hand(b, 0.0, 0.0).holds(), "open");
        // A point of the object 3 cm beside the TCP, at the TCP's depth: placed exactly after
        // the hand moved.
        let x = Point3::new(0.03, 0.01, 0.6);
        let p = ha.camera.project(&x).unwrap();
        let want = hb.camera.project(&(b * a.inverse() * x)).unwrap();
        let got = hb.place(&ha.anchor([p.u as f32, p.v as f32]).unwrap()).unwrap();
        assert!((got[0] - want.u as f32).abs() < 1e-3 && (got[1] - want.v as f32).abs() < 1e-3, "{got:?} vs {want:?}");
        // A hand that did not move places a point where it was.
        let still = ha.place(&ha.anchor([100.0, 80.0]).unwrap()).unwrap();
        assert!((still[0] - 100.0).abs() < 1e-3 && (still[1] - 80.0).abs() < 1e-3);
    }
}
