//! The CPU reference of the depth pass (`shaders/depth.wgsl`): what a depth map holds,
//! found by ray casting (obvhs) through each pixel centre instead of rasterising.

use glam::{Vec2, Vec3};

use crate::backend::layout::DepthView;
use crate::model::visibility::MeshBvh;

/// The view-space depth of the nearest surface seen through continuous pixel position
/// `pixel` of `view`, within its near and far planes; `f32::INFINITY` where none is.
pub fn depth_at(bvh: &MeshBvh, view: &DepthView, pixel: Vec2) -> f32 {
    let [fx, fy, cx, cy] = view.intrinsics;
    let [_, _, near, far] = view.range;
    // The view's rows are a rigid transform p_view = R p + t: the origin is -Rᵀ t.
    let r = [view.row0, view.row1, view.row2];
    // Rᵀ v is the sum of R's rows weighted by v (the rows are the view's axes in world
    // coordinates).
    let row = |i: usize| Vec3::new(r[i][0], r[i][1], r[i][2]);
    let t = Vec3::new(r[0][3], r[1][3], r[2][3]);
    let origin = -(row(0) * t.x + row(1) * t.y + row(2) * t.z);
    let in_view = Vec3::new((pixel.x - cx) / fx, (pixel.y - cy) / fy, 1.0);
    let dir = (row(0) * in_view.x + row(1) * in_view.y + row(2) * in_view.z).normalize();
    let z_per_t = 1.0 / in_view.length();
    match bvh.closest_hit(origin, dir, near / z_per_t, far / z_per_t) {
        Some(hit) => hit.t * z_per_t,
        None => f32::INFINITY,
    }
}

/// The whole map of `view` (its width × height from `range`), row by row, pixel centres at
/// `+0.5` as the rasteriser samples them.
pub fn depth_map(bvh: &MeshBvh, view: &DepthView) -> Vec<f32> {
    let (w, h) = (view.range[0] as usize, view.range[1] as usize);
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| depth_at(bvh, view, Vec2::new(x as f32 + 0.5, y as f32 + 0.5)))
        .collect()
}
