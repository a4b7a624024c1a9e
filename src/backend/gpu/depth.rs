//! Visibility and resampling on the GPU: depth maps instead of ray casts.
//!
//! The CPU reference is [`crate::backend::cpu::resample_image::resample`] with [`crate::model::visibility::classify`]
//! (obvhs ray casting); this stage applies the same rules in the same order
//! (`shaders/resample_image.wgsl`, mirroring `resample_image`, `classify`,
//! `footprint_check`, `bilinear_taps`, `tap_status` and `bilinear`), but asks "is the
//! segment clear" of depth maps rendered by `shaders/depth.wgsl`:
//!
//! - per photograph, the mesh's depth from its camera at the image's resolution;
//! - per photograph, a shadow map from its light: a frustum fitted to the object's bounding
//!   sphere (a light inside that sphere is an error: use `--visibility cpu`), of
//!   [`shadow_map_size`] texels a side;
//! - both with slope-scaled depth bias ([`GpuVisibilityOptions`]), so that a surface does
//!   not shadow itself where a depth texel's centre lies nearer than the point tested.
//!
//! Photographs are streamed in batches of [`GpuVisibilityOptions::images_per_batch`]: GPU
//! memory holds one batch's photographs and maps, never all of them. A count pass decides
//! every (texel, image) pair and counts each texel's samples; the counts' prefix sum gives
//! the CSR offsets; a write pass (the same entry point and decisions, streamed again)
//! writes every accepted sample at its place, in the 32-byte `Sample` records the GPU
//! backend's kernels read, and the records are copied into the backend's sample textures
//! on the GPU ([`GpuBackend::adopt_samples`]), so the backend does not upload them again.
//! The samples are also read back once into [`Lumitexels`]: the CPU stages of the fit
//! (clustering's LM jobs, starting values, previews) read them there.

use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec2, Vec3};

use crate::model::camera::{Camera, Light};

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

pub(crate) fn dot4(row: [f32; 4], p: Vec3) -> f32 {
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
    /// (centre, radius).
    pub fn camera(camera: &Camera, sphere: (Vec3, f32)) -> DepthView {
        let z = camera.to_camera(sphere.0).z;
        let (near, far) = depth_range(z, sphere.1);
        DepthView::from_matrix(
            camera.world_to_camera,
            [camera.fx, camera.fy, camera.cx, camera.cy],
            [camera.width as f32, camera.height as f32, near, far],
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

/// Near and far planes around a sphere whose centre is at view depth `z`, with a margin;
/// a view inside the sphere gets a near plane at a thousandth of the radius.
pub(crate) fn depth_range(z: f32, radius: f32) -> (f32, f32) {
    let r = 1.02 * radius;
    ((z - r).max(1e-3 * radius), (z + r).max(2e-3 * radius))
}
