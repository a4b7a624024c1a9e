//! Types the kernels read and write, `#[repr(C)]` and `Pod` with the layout of their WGSL
//! twins (checked against naga in `backend/gpu/shaders.rs`): shared by the GPU host code
//! and the CPU references that produce the same data (`gather_samples`, `depth`).

use glam::{Mat4, Vec2, Vec3};

use crate::model::camera::{Camera, Light};
use bytemuck::{Pod, Zeroable};

use crate::model::lumitexels::Lumitexels;

/// One sample as the kernels read it (`Sample` in shaders/shared/sample.wgsl): two
/// `rgba32float` texels.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuSample {
    pub cos_i: f32,
    pub cos_o: f32,
    pub cos_io: f32,
    /// 1 / (samples of its lumitexel).
    pub weight: f32,
    pub r: f32,
    pub g: f32,
    pub b: f32,
    /// The footprint's normal spread (rad²; `Lumitexels::spread`).
    pub spread: f32,
}

/// Samples per texture row (`SAMPLES_PER_ROW` in shaders/shared/sample.wgsl): 8192 texels,
/// the smallest `max_texture_dimension_2d` wgpu allows.
pub const SAMPLES_PER_ROW: usize = 4096;

/// A run of samples of one cluster (`Tile` in shaders/lm_normal_equations.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuTile {
    pub cluster: u32,
    pub start: u32,
    pub count: u32,
    pub pad: u32,
}

/// A run of consecutive samples of one lumitexel (`Segment` in shaders/texel_errors.wgsl
/// and shaders/projection.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuSegment {
    pub start: u32,
    pub count: u32,
}

/// One copy of `gather_samples` (`GatherSegment` in shaders/gather_samples.wgsl): `count`
/// samples from `source` in a chunk of the data set to `destination` in an output piece;
/// `work` is the running total of the dispatch's earlier segments.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct GatherSegment {
    pub work: u32,
    pub source: u32,
    pub destination: u32,
    pub count: u32,
    /// `gather_normal_samples`: the segment's texel frame.
    pub frame: u32,
    pub pad: [u32; 3],
}

/// Every kernel's uniforms: four u32 (names differ per stage).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuUniforms {
    pub a: u32,
    pub b: u32,
    pub c: u32,
    pub pad: u32,
}

/// llvmpipe (lavapipe) ends any shader loop after 65535 iterations, counted over the
/// whole invocation: every kernel bounds its loops well below that.
pub const LOOP_LIMIT: usize = 65535;

/// Samples `tile_sums` takes per loop iteration: tiles are multiples of it.
pub(crate) const SAMPLE_STEP: usize = 8;

pub(crate) fn gpu_sample(data: &Lumitexels, s: usize, weight: f32) -> GpuSample {
    GpuSample {
        cos_i: data.cos_i[s],
        cos_o: data.cos_o[s],
        cos_io: data.cos_io[s],
        weight,
        r: data.r[s][0],
        g: data.r[s][1],
        b: data.r[s][2],
        spread: data.spread_of(s),
    }
}

/// A pinhole view of a depth map (`DepthView` in shaders/shared/depth_view.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct DepthView {
    /// Rows of the rigid world-to-view transform.
    pub row0: [f32; 4],
    pub row1: [f32; 4],
    pub row2: [f32; 4],
    /// fx, fy, cx, cy.
    pub intrinsics: [f32; 4],
    /// width, height, near, far.
    pub range: [f32; 4],
}

fn dot4(row: [f32; 4], p: Vec3) -> f32 {
    Vec3::new(row[0], row[1], row[2]).dot(p) + row[3]
}

impl DepthView {
    fn from_matrix(world_to_view: Mat4, intrinsics: [f32; 4], range: [f32; 4]) -> DepthView {
        let row = |i| world_to_view.row(i).to_array();
        DepthView {
            row0: row(0),
            row1: row(1),
            row2: row(2),
            intrinsics,
            range,
        }
    }

    /// A camera's view at its image's resolution, depth range around `sphere`
    /// (centre, radius). A camera with a lens gets the pinhole view of the same focal
    /// lengths that covers every ray its photograph sees (the undistorted image, which a
    /// barrel lens makes larger than the photograph): [`lens_margins`].
    pub fn camera(camera: &Camera, sphere: (Vec3, f32)) -> DepthView {
        let z = camera.to_camera(sphere.0).z;
        let (near, far) = depth_range(z, sphere.1);
        let [left, top, right, bottom] = lens_margins(camera);
        DepthView::from_matrix(
            camera.world_to_camera,
            [camera.fx, camera.fy, camera.cx + left, camera.cy + top],
            [
                (camera.width + left as u32 + right as u32) as f32,
                (camera.height + top as u32 + bottom as u32) as f32,
                near,
                far,
            ],
        )
    }

    /// The shadow view of a light: looking at the bounding sphere's centre, a square
    /// frustum of `size` texels that just covers the sphere. None when the light is inside
    /// (or on) the sphere.
    pub fn light(light: &Light, sphere: (Vec3, f32), size: u32) -> Option<DepthView> {
        let (centre, radius) = sphere;
        let to_centre = centre - light.position;
        let distance = to_centre.length();
        let radius = 1.02 * radius;
        if distance <= radius {
            return None;
        }
        let z = to_centre / distance;
        let helper = if z.y.abs() < 0.9 { Vec3::Y } else { Vec3::X };
        let x = helper.cross(z).normalize();
        let y = z.cross(x);
        let rotation = glam::Mat3::from_cols(x, y, z).transpose();
        let world_to_view = Mat4::from_mat3_translation(rotation, -(rotation * light.position));
        let half = (radius / distance).asin();
        let s = size as f32;
        let f = 0.5 * s / half.tan();
        let (near, far) = depth_range(distance, radius);
        Some(DepthView::from_matrix(
            world_to_view,
            [f, f, 0.5 * s, 0.5 * s],
            [s, s, near, far],
        ))
    }

    pub fn to_view(&self, p: Vec3) -> Vec3 {
        Vec3::new(dot4(self.row0, p), dot4(self.row1, p), dot4(self.row2, p))
    }

    pub fn project_view(&self, pc: Vec3) -> Vec2 {
        let [fx, fy, cx, cy] = self.intrinsics;
        Vec2::new(fx * pc.x / pc.z + cx, fy * pc.y / pc.z + cy)
    }

    /// Clip coordinates (x, y, z, w) as the vertex shader writes them.
    pub fn clip_of_view(&self, pc: Vec3) -> [f32; 4] {
        let [fx, fy, cx, cy] = self.intrinsics;
        let [w, h, near, far] = self.range;
        [
            (fx * pc.x + cx * pc.z) * 2.0 / w - pc.z,
            pc.z - (fy * pc.y + cy * pc.z) * 2.0 / h,
            (pc.z - near) * far / (far - near),
            pc.z,
        ]
    }

    pub fn linear_depth(&self, depth: f32) -> f32 {
        let [_, _, near, far] = self.range;
        near * far / (far - depth * (far - near))
    }
}

/// Whole pixels to add left, top, right and bottom of a camera's image so that its pinhole
/// view covers the rays of every pixel of its photograph (through [`Camera::unproject`] of
/// points along the image's border, plus one pixel for the bilinear footprint), at most
/// the image's own size on each side. All zero for a pinhole camera.
pub fn lens_margins(camera: &Camera) -> [f32; 4] {
    if camera.lens.is_none() {
        return [0.0; 4];
    }
    let (w, h) = (camera.width as f32, camera.height as f32);
    let (mut lo, mut hi) = (Vec2::splat(0.0), Vec2::new(w, h));
    let steps = 64;
    for i in 0..=steps {
        let t = i as f32 / steps as f32;
        for border in [
            Vec2::new(t * w, 0.0),
            Vec2::new(t * w, h),
            Vec2::new(0.0, t * h),
            Vec2::new(w, t * h),
        ] {
            let a = camera.unproject(border);
            let pinhole = Vec2::new(camera.fx * a.x + camera.cx, camera.fy * a.y + camera.cy);
            lo = lo.min(pinhole);
            hi = hi.max(pinhole);
        }
    }
    let pad = |v: f32, limit: f32| (v.max(0.0).ceil() + 1.0).min(limit);
    [
        pad(-lo.x, w),
        pad(-lo.y, h),
        pad(hi.x - w, w),
        pad(hi.y - h, h),
    ]
}

/// A photograph's camera with its lens (`Lens` in shaders/shared/lens.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuLens {
    /// fx, fy, cx, cy.
    pub intrinsics: [f32; 4],
    /// k1, k2, p1, p2.
    pub coefficients: [f32; 4],
    /// k3, max_r2, 1 if distorted else 0, unused.
    pub extra: [f32; 4],
    /// width, height, unused, unused.
    pub size: [f32; 4],
}

impl GpuLens {
    pub fn of(camera: &Camera) -> GpuLens {
        let (d, max_r2, on) = match &camera.lens {
            Some(l) => (l.distortion, l.max_r2.min(f32::MAX as f64) as f32, 1.0),
            None => (Default::default(), 0.0, 0.0),
        };
        let d: crate::model::camera::Distortion = d;
        GpuLens {
            intrinsics: [camera.fx, camera.fy, camera.cx, camera.cy],
            coefficients: [d.k1 as f32, d.k2 as f32, d.p1 as f32, d.p2 as f32],
            extra: [d.k3 as f32, max_r2, on, 0.0],
            size: [camera.width as f32, camera.height as f32, 0.0, 0.0],
        }
    }
}

/// Near and far planes around a sphere whose centre is at view depth `z`, with a margin;
/// a view inside the sphere gets a near plane at a thousandth of the radius.
fn depth_range(z: f32, radius: f32) -> (f32, f32) {
    let r = 1.02 * radius;
    ((z - r).max(1e-3 * radius), (z + r).max(2e-3 * radius))
}
