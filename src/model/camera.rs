//! Cameras and lights as the pipeline uses them (SPEC section 1: OpenCV's camera frame,
//! pixel centres at +0.5), and the poses and intrinsics registration and light
//! calibration solve for, with the rotation maths they share.

use glam::{DMat3, DQuat, DVec2, DVec3, Mat3, Mat4, Vec2, Vec3};

// ---------------------------------------------------------------------------------------
// The validated scan

/// A pinhole camera in OpenCV's frame (+x right, +y down, +z forward).
#[derive(Clone, Debug)]
pub struct Camera {
    pub id: String,
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub world_to_camera: Mat4,
    /// Camera centre in world coordinates.
    pub centre: Vec3,
}

impl Camera {
    pub fn rotation(&self) -> Mat3 {
        Mat3::from_mat4(self.world_to_camera)
    }

    /// World point → camera frame.
    #[inline]
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        self.world_to_camera.transform_point3(p)
    }

    /// Continuous pixel coordinates of a camera-frame point with Z > 0 (SPEC: the top-left
    /// pixel covers `[0,1]x[0,1]`).
    #[inline]
    pub fn project_camera(&self, pc: Vec3) -> Vec2 {
        Vec2::new(
            self.fx * pc.x / pc.z + self.cx,
            self.fy * pc.y / pc.z + self.cy,
        )
    }

    /// Continuous pixel coordinates of a world point, or None behind the camera.
    #[inline]
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        let pc = self.to_camera(p);
        (pc.z > 0.0).then(|| self.project_camera(pc))
    }

    /// Unit world-space direction of the ray through continuous pixel coordinates.
    pub fn ray_direction(&self, pixel: Vec2) -> Vec3 {
        let d = Vec3::new(
            (pixel.x - self.cx) / self.fx,
            (pixel.y - self.cy) / self.fy,
            1.0,
        );
        (self.rotation().transpose() * d).normalize()
    }

    /// Whether continuous pixel coordinates fall inside the image.
    #[inline]
    pub fn inside(&self, pixel: Vec2) -> bool {
        pixel.x >= 0.0
            && pixel.y >= 0.0
            && pixel.x < self.width as f32
            && pixel.y < self.height as f32
    }
}

/// An isotropic point light.
#[derive(Clone, Debug)]
pub struct Light {
    pub id: String,
    pub position: Vec3,
    /// Radiant intensity per channel, all > 0.
    pub intensity: [f32; 3],
}

/// A rigid world → camera transform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Pose {
    /// From a scan.json row-major 4x4.
    pub fn from_rows(m: &[[f64; 4]; 4]) -> Pose {
        Pose {
            rotation: DMat3::from_cols(
                DVec3::new(m[0][0], m[1][0], m[2][0]),
                DVec3::new(m[0][1], m[1][1], m[2][1]),
                DVec3::new(m[0][2], m[1][2], m[2][2]),
            ),
            translation: DVec3::new(m[0][3], m[1][3], m[2][3]),
        }
    }

    /// As a scan.json row-major 4x4.
    pub fn to_rows(&self) -> [[f64; 4]; 4] {
        let r = self.rotation;
        let t = self.translation;
        [
            [r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x],
            [r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y],
            [r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    #[inline]
    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }

    /// Camera centre in world coordinates.
    pub fn centre(&self) -> DVec3 {
        -(self.rotation.transpose() * self.translation)
    }

    /// The camera turned by `angle` radians about `axis` (through its centre) and its
    /// centre moved by `shift` (world units).
    pub fn perturbed(&self, axis: DVec3, angle: f64, shift: DVec3) -> Pose {
        let rotation = rotation_exp(axis.normalize() * angle) * self.rotation;
        let centre = self.centre() + shift;
        Pose {
            rotation,
            translation: -(rotation * centre),
        }
    }
}

/// Pinhole intrinsics (SPEC: `x = fx X/Z + cx`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Continuous pixel coordinates of a world point, None behind the camera.
    pub fn project(&self, pose: &Pose, p: DVec3) -> Option<DVec2> {
        let q = pose.apply(p);
        (q.z > 0.0)
            .then(|| DVec2::new(self.fx * q.x / q.z + self.cx, self.fy * q.y / q.z + self.cy))
    }

    /// The same camera at `factor` times the resolution: pixel `(x, y)` of `self` is
    /// covered by the `factor`×`factor` pixels from `(factor x, factor y)`, whose centres
    /// are a stratified grid over it.
    pub fn supersampled(&self, factor: u32) -> Intrinsics {
        let s = factor as f64;
        Intrinsics {
            width: self.width * factor,
            height: self.height * factor,
            fx: self.fx * s,
            fy: self.fy * s,
            cx: self.cx * s,
            cy: self.cy * s,
        }
    }

    /// The same camera at `1/factor` of the resolution (coarse levels of the search).
    pub fn scaled(&self, factor: u32) -> Intrinsics {
        let s = 1.0 / factor as f64;
        Intrinsics {
            width: self.width.div_ceil(factor),
            height: self.height.div_ceil(factor),
            fx: self.fx * s,
            fy: self.fy * s,
            cx: self.cx * s,
            cy: self.cy * s,
        }
    }
}

/// `exp([w]×)`: rotation by |w| radians about w.
pub fn rotation_exp(w: DVec3) -> DMat3 {
    DMat3::from_quat(DQuat::from_scaled_axis(w))
}

pub(crate) fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    )
}

/// Left Jacobian of SO(3): `exp(w + δ) ≈ exp(J_l(w) δ) exp(w)`.
pub(crate) fn left_jacobian(w: DVec3) -> DMat3 {
    let theta = w.length();
    let k = skew(w);
    if theta < 1e-6 {
        return DMat3::IDENTITY + 0.5 * k + (1.0 / 6.0) * k * k;
    }
    let t2 = theta * theta;
    DMat3::IDENTITY
        + ((1.0 - theta.cos()) / t2) * k
        + ((theta - theta.sin()) / (t2 * theta)) * (k * k)
}
