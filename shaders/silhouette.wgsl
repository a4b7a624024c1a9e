// The mesh's silhouette at a camera pose: every triangle rasterised (pixel-centre
// coverage, no depth test, no culling) into an r8unorm target cleared to 0.
// CPU reference: `silhouette_vertex` and `silhouette` in src/backend/cpu/silhouette.rs.

struct SilhouetteCamera {
    // world_to_camera rows: xyz = R row, w = t (camera frame = R p + t).
    row0: vec4<f32>,
    row1: vec4<f32>,
    row2: vec4<f32>,
    // fx, fy, cx, cy in pixels.
    focal: vec4<f32>,
    // width, height, unused, unused.
    size: vec4<f32>,
}

@group(0) @binding(0) var<uniform> camera: SilhouetteCamera;

// Pixel x maps to NDC 2x/W - 1 and pixel y (down) to 1 - 2y/H, linearly in the camera
// frame so the rasteriser's perspective divide does the pinhole projection; depth is
// a constant half of w, so only w = Z > 0 clips.
@vertex
fn silhouette_vertex(@location(0) position: vec3<f32>) -> @builtin(position) vec4<f32> {
    let p = vec4<f32>(position, 1.0);
    let q = vec3<f32>(dot(camera.row0, p), dot(camera.row1, p), dot(camera.row2, p));
    let w = camera.size.x;
    let h = camera.size.y;
    let fx = camera.focal.x;
    let fy = camera.focal.y;
    let cx = camera.focal.z;
    let cy = camera.focal.w;
    return vec4<f32>(
        (2.0 * fx * q.x + (2.0 * cx - w) * q.z) / w,
        -(2.0 * fy * q.y + (2.0 * cy - h) * q.z) / h,
        0.5 * q.z,
        q.z,
    );
}

@fragment
fn silhouette_fragment() -> @location(0) vec4<f32> {
    return vec4<f32>(1.0, 0.0, 0.0, 1.0);
}
