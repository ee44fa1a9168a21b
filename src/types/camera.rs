//! Pinhole camera shared by the renderer and the real robot's calibration: OpenCV axes
//! (x right, y down, z forward), intrinsics in pixels, pose = camera frame in the robot base.

use nalgebra::{Matrix4, Point3, Rotation3, Unit, Vector3};

use crate::math::Iso;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels, principal point at the image centre, from the vertical field of view.
    pub fn from_vfov(width: u32, height: u32, vfov_deg: f64) -> Self {
        let fy = height as f64 / 2.0 / (vfov_deg.to_radians() / 2.0).tan();
        Intrinsics { width, height, fx: fy, fy, cx: width as f64 / 2.0, cy: height as f64 / 2.0 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    /// Camera frame in the base frame (T_base_cam).
    pub pose: Iso,
    pub near: f64,
    pub far: f64,
}

/// A projected point: continuous pixel coordinates (pixel (i, j) covers [i, i+1) x [j, j+1))
/// and the depth along the optical axis (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub u: f64,
    pub v: f64,
    pub depth: f64,
}

impl Projection {
    /// Integer pixel, if inside an image of the given size.
    pub fn pixel(&self, width: u32, height: u32) -> Option<(u32, u32)> {
        (self.u >= 0.0 && self.v >= 0.0 && self.u < width as f64 && self.v < height as f64).then(|| (self.u as u32, self.v as u32))
    }
}

/// Camera pose looking from `eye` at `target`, with `up` roughly up in the image.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Iso {
    let z = (target - eye).normalize();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
    Iso::from_parts(eye.coords.into(), nalgebra::UnitQuaternion::from_rotation_matrix(&rot))
}

impl Camera {
    /// Projects a base-frame point; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Projection> {
        let c = self.pose.inverse_transform_point(p);
        if c.z <= 1e-9 {
            return None;
        }
        let k = &self.intrinsics;
        Some(Projection { u: k.fx * c.x / c.z + k.cx, v: k.fy * c.y / c.z + k.cy, depth: c.z })
    }

    /// The base-frame point at continuous pixel (u, v) and depth `depth`.
    pub fn unproject(&self, u: f64, v: f64, depth: f64) -> Point3<f64> {
        let k = &self.intrinsics;
        let c = Point3::new((u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth);
        self.pose * c
    }

    /// Unit ray direction (base frame) through continuous pixel (u, v).
    pub fn ray(&self, u: f64, v: f64) -> Unit<Vector3<f64>> {
        let k = &self.intrinsics;
        Unit::new_normalize(self.pose.rotation * Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0))
    }

    /// Base frame -> wgpu clip space (NDC y up, depth in [0, 1]), consistent with `project`.
    pub fn view_proj(&self) -> Matrix4<f32> {
        let k = &self.intrinsics;
        let (w, h) = (k.width as f64, k.height as f64);
        let (n, f) = (self.near, self.far);
        #[rustfmt::skip]
        let p = Matrix4::new(
            2.0 * k.fx / w, 0.0, 2.0 * k.cx / w - 1.0, 0.0,
            0.0, -2.0 * k.fy / h, 1.0 - 2.0 * k.cy / h, 0.0,
            0.0, 0.0, f / (f - n), -f * n / (f - n),
            0.0, 0.0, 1.0, 0.0,
        );
        (p * self.pose.inverse().to_homogeneous()).cast::<f32>()
    }
}
