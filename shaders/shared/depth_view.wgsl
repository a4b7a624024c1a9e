// A pinhole view for depth maps, shared by depth.wgsl and resample_image.wgsl (prepended
// to each). Mirrors DepthView in src/backend/layout.rs. Cameras use the SPEC's frame
// (OpenCV: +x right, +y down, +z forward); a light's shadow map is the same kind of view,
// looking from the light at the object's bounding sphere.

struct DepthView {
    // Rows of the rigid world-to-view transform: view = (dot(row.xyz, p) + row.w).
    row0: vec4<f32>,
    row1: vec4<f32>,
    row2: vec4<f32>,
    // fx, fy, cx, cy (pixels).
    intrinsics: vec4<f32>,
    // width, height (pixels), near, far (view-space z bounding the object).
    range: vec4<f32>,
}

fn to_view(v: DepthView, p: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(
        dot(v.row0.xyz, p) + v.row0.w,
        dot(v.row1.xyz, p) + v.row1.w,
        dot(v.row2.xyz, p) + v.row2.w,
    );
}

// Continuous pixel coordinates of a view-space point with z > 0 (Camera::project_camera).
fn project_view(v: DepthView, pc: vec3<f32>) -> vec2<f32> {
    return vec2<f32>(
        v.intrinsics.x * pc.x / pc.z + v.intrinsics.z,
        v.intrinsics.y * pc.y / pc.z + v.intrinsics.w,
    );
}

// Clip coordinates whose perspective divide gives those pixel coordinates (NDC y up,
// framebuffer row 0 at the top) and depth 0 at `near`, 1 at `far`.
fn clip_of_view(v: DepthView, pc: vec3<f32>) -> vec4<f32> {
    let w = v.range.x;
    let h = v.range.y;
    let near = v.range.z;
    let far = v.range.w;
    let x = (v.intrinsics.x * pc.x + v.intrinsics.z * pc.z) * 2.0 / w - pc.z;
    let y = pc.z - (v.intrinsics.y * pc.y + v.intrinsics.w * pc.z) * 2.0 / h;
    let z = (pc.z - near) * far / (far - near);
    return vec4<f32>(x, y, z, pc.z);
}

// View-space z of a stored depth (the inverse of clip_of_view's z / w).
fn linear_depth(v: DepthView, depth: f32) -> f32 {
    let near = v.range.z;
    let far = v.range.w;
    return near * far / (far - depth * (far - near));
}
