//! Cameras and lights as the pipeline uses them (SPEC section 1: OpenCV's camera frame,
//! pixel centres at +0.5), and the poses and intrinsics registration and light
//! calibration solve for, with the rotation maths they share.

use glam::{DMat2, DMat3, DQuat, DVec2, DVec3, Mat3, Mat4, Vec2, Vec3};

// ---------------------------------------------------------------------------------------
// Lens distortion

/// OpenCV's radial–tangential lens distortion (SPEC section 1; COLMAP's OPENCV and
/// FULL_OPENCV without k4–k6) on normalised image coordinates `a = X/Z, b = Y/Z`. This is
/// the one definition every projection (CPU and, mirrored, `shaders/shared/lens.wgsl`)
/// and every unprojection uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

/// Newton steps of [`Distortion::undistort`]: from the distorted point as the start, 8
/// reach f64 precision for any lens whose map is monotonic over the image (checked by
/// `tests/distortion.rs`); the GPU runs the same count.
pub const UNDISTORT_ITERATIONS: usize = 8;

impl Distortion {
    pub fn is_zero(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0 && self.k3 == 0.0
    }

    /// `distort(a) - a`: written as an offset so that a camera adds it to its pinhole
    /// pixel, and a zero lens changes no bit of the pinhole projection.
    #[inline]
    pub fn offset(&self, a: DVec2) -> DVec2 {
        let r2 = a.x * a.x + a.y * a.y;
        let radial = r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let ab = a.x * a.y;
        DVec2::new(
            a.x * radial + 2.0 * self.p1 * ab + self.p2 * (r2 + 2.0 * a.x * a.x),
            a.y * radial + self.p1 * (r2 + 2.0 * a.y * a.y) + 2.0 * self.p2 * ab,
        )
    }

    /// Normalised coordinates after distortion: `a' = a s + 2 p1 a b + p2 (r2 + 2 a^2)`,
    /// `b' = b s + p1 (r2 + 2 b^2) + 2 p2 a b`, `s = 1 + k1 r2 + k2 r2^2 + k3 r2^3`.
    #[inline]
    pub fn distort(&self, a: DVec2) -> DVec2 {
        a + self.offset(a)
    }

    /// d distort / d a (columns: by a.x, by a.y).
    pub fn jacobian(&self, a: DVec2) -> DMat2 {
        let r2 = a.x * a.x + a.y * a.y;
        let s = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // ds/dr2
        let ds = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let (x, y) = (a.x, a.y);
        let dxx = s + 2.0 * x * x * ds + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
        let dxy = 2.0 * x * y * ds + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dyx = 2.0 * x * y * ds + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dyy = s + 2.0 * y * y * ds + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
        DMat2::from_cols(DVec2::new(dxx, dyx), DVec2::new(dxy, dyy))
    }

    /// The normalised point `a` with `distort(a) = d` (Newton from `d`, a fixed number of
    /// steps). A zero lens returns `d` unchanged, bit for bit.
    pub fn undistort(&self, d: DVec2) -> DVec2 {
        let mut a = d;
        for _ in 0..UNDISTORT_ITERATIONS {
            let residual = self.distort(a) - d;
            let j = self.jacobian(a);
            let det = j.determinant();
            if det.is_nan() || det.abs() <= 1e-12 || !residual.is_finite() {
                break;
            }
            a -= j.inverse() * residual;
        }
        a
    }

    /// The largest `r2 = a^2 + b^2` up to which the radial part `r s(r)` still grows: a
    /// point beyond it would fold back into the picture (a barrel lens maps points far
    /// outside the field of view inwards), so projections refuse it. Searched up to
    /// `r = 10` (84° off axis); infinity for a lens that stays monotonic.
    pub fn max_r2(&self) -> f64 {
        if self.k1 == 0.0 && self.k2 == 0.0 && self.k3 == 0.0 {
            return f64::INFINITY;
        }
        // d(r s)/dr = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6
        let slope =
            |r2: f64| 1.0 + r2 * (3.0 * self.k1 + r2 * (5.0 * self.k2 + 7.0 * r2 * self.k3));
        let steps = 4000;
        let mut last = 0.0;
        for i in 1..=steps {
            let r = 10.0 * i as f64 / steps as f64;
            if slope(r * r) <= 0.0 {
                return last;
            }
            last = r * r;
        }
        f64::INFINITY
    }
}

// ---------------------------------------------------------------------------------------
// The validated scan

/// A camera in OpenCV's frame (+x right, +y down, +z forward): pinhole, or with lens
/// distortion when `lens` is set.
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
    /// Lens distortion; None for a pinhole (and for a lens whose coefficients are all 0).
    pub lens: Option<Lens>,
}

/// A camera's distortion with the limit of its valid field ([`Distortion::max_r2`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lens {
    pub distortion: Distortion,
    pub max_r2: f64,
}

impl Lens {
    /// None for a zero lens: such a camera is a pinhole, bit for bit.
    pub fn new(distortion: Distortion) -> Option<Lens> {
        (!distortion.is_zero()).then(|| Lens {
            distortion,
            max_r2: distortion.max_r2(),
        })
    }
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
    /// pixel covers `[0,1]x[0,1]`), through the lens if the camera has one. A point beyond
    /// the lens's valid field lands at infinity, outside every image.
    #[inline]
    pub fn project_camera(&self, pc: Vec3) -> Vec2 {
        let pinhole = Vec2::new(
            self.fx * pc.x / pc.z + self.cx,
            self.fy * pc.y / pc.z + self.cy,
        );
        let Some(lens) = &self.lens else {
            return pinhole;
        };
        let a = DVec2::new(pc.x as f64 / pc.z as f64, pc.y as f64 / pc.z as f64);
        if a.length_squared() > lens.max_r2 {
            return Vec2::splat(f32::INFINITY);
        }
        let o = lens.distortion.offset(a);
        pinhole + Vec2::new((self.fx as f64 * o.x) as f32, (self.fy as f64 * o.y) as f32)
    }

    /// Normalised image coordinates `(X/Z, Y/Z)` of the ray through continuous pixel
    /// coordinates: the inverse of [`Camera::project_camera`].
    pub fn unproject(&self, pixel: Vec2) -> Vec2 {
        let d = Vec2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        match &self.lens {
            None => d,
            Some(lens) => lens.distortion.undistort(d.as_dvec2()).as_vec2(),
        }
    }

    /// Continuous pixel coordinates of a world point, or None behind the camera.
    #[inline]
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        let pc = self.to_camera(p);
        (pc.z > 0.0).then(|| self.project_camera(pc))
    }

    /// Unit world-space direction of the ray through continuous pixel coordinates.
    pub fn ray_direction(&self, pixel: Vec2) -> Vec3 {
        let d = self.unproject(pixel).extend(1.0);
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

/// Intrinsics (SPEC: `x = fx X/Z + cx`, through the lens when `lens` is set) as
/// registration and light calibration solve with them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Lens distortion on normalised coordinates; None for a pinhole. Scaling the
    /// resolution ([`Intrinsics::supersampled`], [`Intrinsics::scaled`]) keeps it: it
    /// acts before the focal length.
    pub lens: Option<Lens>,
}

impl Intrinsics {
    /// A pinhole camera.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Intrinsics {
        Intrinsics {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            lens: None,
        }
    }

    /// Continuous pixel coordinates of a world point, None behind the camera or beyond
    /// the lens's valid field ([`Lens::max_r2`]).
    pub fn project(&self, pose: &Pose, p: DVec3) -> Option<DVec2> {
        let q = pose.apply(p);
        if q.z <= 0.0 {
            return None;
        }
        self.pixel_of(DVec2::new(q.x / q.z, q.y / q.z))
    }

    /// Pixel of normalised image coordinates `(X/Z, Y/Z)`, through the lens; None beyond
    /// its valid field.
    #[inline]
    pub fn pixel_of(&self, a: DVec2) -> Option<DVec2> {
        let d = match &self.lens {
            None => a,
            Some(lens) => {
                if a.length_squared() > lens.max_r2 {
                    return None;
                }
                lens.distortion.distort(a)
            }
        };
        Some(DVec2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy))
    }

    /// Normalised image coordinates of the ray through continuous pixel coordinates: the
    /// inverse of [`Intrinsics::pixel_of`].
    #[inline]
    pub fn unproject(&self, pixel: DVec2) -> DVec2 {
        let d = DVec2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        match &self.lens {
            None => d,
            Some(lens) => lens.distortion.undistort(d),
        }
    }

    /// The pinhole pixel (same fx, fy, cx, cy, no lens) that the distorted pixel
    /// `pixel` images: what a solver written for pinholes is given.
    pub fn undistorted_pixel(&self, pixel: DVec2) -> DVec2 {
        let a = self.unproject(pixel);
        DVec2::new(self.fx * a.x + self.cx, self.fy * a.y + self.cy)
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
            lens: self.lens,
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
            lens: self.lens,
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
