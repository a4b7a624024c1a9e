// resample_image: visibility and resampling of a batch of photographs, one thread per
// texel looping over the batch's images in order. Mirrors src/backend/cpu/resample_image.rs
// (resample_image, bilinear_taps, tap_status, bilinear) and src/model/visibility.rs (classify,
// footprint_check) rule for rule, with one difference: "is the segment clear" is asked of
// depth maps (shaders/depth.wgsl) instead of ray casts.
//
// Two modes share this one entry point: mode 0 decides and counts (cursor[t] +=
// accepted, and every decision's code is written to `codes`); mode 1 writes each accepted
// sample at offsets[t] + cursor[t] (the texel's samples in image order, as the CPU's CSR),
// keeping those that fall in the current window. Mode 1 does not decide again: the host
// uploads mode 0's codes back into `codes`, so the depth maps are rendered once per
// photograph, not once per pass and window.

const GRAZING_VIEW: u32 = 0u;
const BEHIND_CAMERA: u32 = 1u;
const OUTSIDE_IMAGE: u32 = 2u;
const MASKED: u32 = 3u;
const GRAZING_LIGHT: u32 = 4u;
const OCCLUDED: u32 = 5u;
const SHADOWED: u32 = 6u;
const BAD_PIXEL: u32 = 7u;
const DEPTH_EDGE: u32 = 8u;
const SHADOW_EDGE: u32 = 9u;
const ACCEPTED: u32 = 10u;

// PixelStatus in the photograph's alpha channel.
const STATUS_MASKED: u32 = 1u;
const STATUS_BAD: u32 = 2u;

struct Uniforms {
    texels: u32,
    images: u32,
    mode: u32,
    // Image index (in scan.json) of the batch's first image.
    first_image: u32,
    window_start: u32,
    window_len: u32,
    slope_scale: f32,
    pad1: u32,
    min_cos_view: f32,
    min_cos_light: f32,
    // Absolute ray epsilon (ray_epsilon * bounding-box diagonal).
    eps: f32,
    edge_guard: f32,
}

struct Texel {
    position: vec4<f32>,
    // xyz: the unit normal; w: its curvature (footprint::normal_curvature).
    normal: vec4<f32>,
}

// One photograph of the batch: its camera, its light's shadow view, and the light.
struct Image {
    camera: DepthView,
    light: DepthView,
    // Camera centre (xyz).
    centre: vec4<f32>,
    // Light position (xyz).
    light_position: vec4<f32>,
    // Radiant intensity (rgb).
    intensity: vec4<f32>,
    // The photograph's camera and lens (shaders/shared/lens.wgsl): where it is read. The
    // camera's depth map is the pinhole view `camera`, which covers the same rays.
    lens: Lens,
}

// Sample: shaders/shared/sample.wgsl; Lens: shaders/shared/lens.wgsl (prepended).

// The columns of a sample the kernels do not read (GpuSampleExtra).
struct SampleExtra {
    w_i: vec3<f32>,
    image: u32,
    w_o: vec3<f32>,
    pad: f32,
}

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var<storage, read> texels: array<Texel>;
// The batch's images in a uniform buffer (MAX_BATCH_IMAGES in
// src/backend/gpu/resample_image.rs): llvmpipe loads a uniform at a thread-independent
// index once per SIMD vector, a storage buffer once per lane (the count pass 30% faster).
const MAX_BATCH_IMAGES: u32 = 32u;
@group(0) @binding(2) var<uniform> images: array<Image, MAX_BATCH_IMAGES>;
@group(0) @binding(3) var photos: texture_2d_array<f32>;
@group(0) @binding(4) var camera_depth: texture_depth_2d_array;
@group(0) @binding(5) var shadow_depth: texture_depth_2d_array;
@group(0) @binding(6) var<storage, read_write> codes: array<u32>;
@group(0) @binding(7) var<storage, read> offsets: array<u32>;
@group(0) @binding(8) var<storage, read_write> cursor: array<u32>;
@group(0) @binding(9) var<storage, read_write> samples: array<Sample>;
@group(0) @binding(10) var<storage, read_write> extras: array<SampleExtra>;

struct Taps {
    // Pixel (x, y) of each tap, and the four weights.
    p00: vec2<i32>,
    p10: vec2<i32>,
    p01: vec2<i32>,
    p11: vec2<i32>,
    w: vec4<f32>,
}

// Four taps and their bilinear weights (pixel centres at +0.5, clamped to the edge).
fn bilinear_taps(pixel: vec2<f32>, width: i32, height: i32) -> Taps {
    let fx = pixel.x - 0.5;
    let fy = pixel.y - 0.5;
    let x0 = floor(fx);
    let y0 = floor(fy);
    let tx = fx - x0;
    let ty = fy - y0;
    let xa = min(i32(max(x0, 0.0)), width - 1);
    let xb = min(i32(max(x0 + 1.0, 0.0)), width - 1);
    let ya = min(i32(max(y0, 0.0)), height - 1);
    let yb = min(i32(max(y0 + 1.0, 0.0)), height - 1);
    return Taps(
        vec2<i32>(xa, ya),
        vec2<i32>(xb, ya),
        vec2<i32>(xa, yb),
        vec2<i32>(xb, yb),
        vec4<f32>((1.0 - tx) * (1.0 - ty), tx * (1.0 - ty), (1.0 - tx) * ty, tx * ty),
    );
}

fn status_at(p: vec2<i32>, layer: u32, w: f32) -> u32 {
    if (w > 0.0) {
        return u32(textureLoad(photos, p, layer, 0).a);
    }
    return 0u;
}

// The worst status among the pixels a bilinear read at `pixel` uses (weight > 0).
fn tap_status(taps: Taps, layer: u32) -> u32 {
    return max(
        max(status_at(taps.p00, layer, taps.w.x), status_at(taps.p10, layer, taps.w.y)),
        max(status_at(taps.p01, layer, taps.w.z), status_at(taps.p11, layer, taps.w.w)),
    );
}

// Bilinear radiance at the taps.
fn bilinear(taps: Taps, layer: u32) -> vec3<f32> {
    var out = taps.w.x * textureLoad(photos, taps.p00, layer, 0).rgb;
    out += taps.w.y * textureLoad(photos, taps.p10, layer, 0).rgb;
    out += taps.w.z * textureLoad(photos, taps.p01, layer, 0).rgb;
    out += taps.w.w * textureLoad(photos, taps.p11, layer, 0).rgb;
    return out;
}

fn inside(v: DepthView, pixel: vec2<f32>) -> bool {
    return pixel.x >= 0.0 && pixel.y >= 0.0 && pixel.x < v.range.x && pixel.y < v.range.y;
}

// View-space z of the surface a depth map saw at `pixel` (inside the map), or -1 where it
// saw nothing.
fn seen_depth(v: DepthView, map_is_camera: bool, layer: u32, pixel: vec2<f32>) -> f32 {
    let p = vec2<i32>(floor(pixel));
    var d: f32;
    if (map_is_camera) {
        d = textureLoad(camera_depth, p, layer, 0);
    } else {
        d = textureLoad(shadow_depth, p, layer, 0);
    }
    if (d >= 1.0) {
        return -1.0;
    }
    return linear_depth(v, d);
}

// segment_clear from `p` to the view's centre, asked of its depth map: nothing nearer
// than `p` by more than `tolerance` where `p` projects. A point outside the map, or where
// the map saw nothing, is clear (the shadow frustum covers the whole object).
fn clear_in(v: DepthView, map_is_camera: bool, layer: u32, p: vec3<f32>, tolerance: f32) -> bool {
    let pc = to_view(v, p);
    if (pc.z <= 0.0) {
        return true;
    }
    let pixel = project_view(v, pc);
    if (!inside(v, pixel)) {
        return true;
    }
    let z = seen_depth(v, map_is_camera, layer, pixel);
    return z < 0.0 || pc.z <= z + tolerance;
}

// The camera's maps are rendered without bias (the edge guard reconstructs surface points
// from them), so the camera test allows the depth a plane through `p` with normal `n`
// gains over `slope_scale` pixels: the texel's centre lies up to 0.71 pixels from `p`.
fn camera_tolerance(cam: DepthView, pc_z: f32, cos_o: f32) -> f32 {
    let tan_o = sqrt(max(1.0 - cos_o * cos_o, 0.0)) / cos_o;
    return u.eps + u.slope_scale * pc_z / min(cam.intrinsics.x, cam.intrinsics.y) * tan_o;
}

// A view-space point back in the world (the transform is rigid).
fn to_world(v: DepthView, pc: vec3<f32>) -> vec3<f32> {
    let c = pc - vec3<f32>(v.row0.w, v.row1.w, v.row2.w);
    return c.x * v.row0.xyz + c.y * v.row1.xyz + c.z * v.row2.xyz;
}

struct Verdict {
    code: u32,
    pixel: vec2<f32>,
    w_i: vec3<f32>,
    light_distance: f32,
    w_o: vec3<f32>,
    cos_i: f32,
    cos_o: f32,
}

// The edge guard: the surface seen `edge_guard` pixels left, right, above and below the
// projection must lie within the reach of the footprint around `p` (else DEPTH_EDGE), and
// be lit (else SHADOW_EDGE). Mirrors visibility::footprint_check.
fn footprint_check(im: Image, layer: u32, p: vec3<f32>, pixel: vec2<f32>, cos_o: f32) -> u32 {
    let cam = im.camera;
    let footprint = distance(im.centre.xyz, p) / min(cam.intrinsics.x, cam.intrinsics.y);
    let d = u.edge_guard;
    let reach = 3.0 * d * footprint / cos_o;
    for (var k = 0u; k < 4u; k++) {
        var offset = vec2<f32>(-d, 0.0);
        if (k == 1u) {
            offset = vec2<f32>(d, 0.0);
        } else if (k == 2u) {
            offset = vec2<f32>(0.0, -d);
        } else if (k == 3u) {
            offset = vec2<f32>(0.0, d);
        }
        let photo_probe = pixel + offset;
        if (!lens_inside(im.lens, photo_probe)) {
            return DEPTH_EDGE;
        }
        // The probe's ray in the camera's (pinhole) depth map: the same pixel without a lens.
        var probe = photo_probe;
        if (im.lens.extra.z != 0.0) {
            let a = lens_unproject(im.lens, photo_probe);
            probe = vec2<f32>(
                cam.intrinsics.x * a.x + cam.intrinsics.z,
                cam.intrinsics.y * a.y + cam.intrinsics.w,
            );
            if (!inside(cam, probe)) {
                return DEPTH_EDGE;
            }
        }
        let z = seen_depth(cam, true, layer, probe);
        if (z < 0.0) {
            return DEPTH_EDGE;
        }
        // Where the probe ray meets the depth its texel saw: the distance test, as the
        // CPU's probe ray, at the probe itself.
        let qc = vec3<f32>(
            (probe.x - cam.intrinsics.z) / cam.intrinsics.x * z,
            (probe.y - cam.intrinsics.w) / cam.intrinsics.y * z,
            z,
        );
        if (distance(to_world(cam, qc), p) > reach) {
            return DEPTH_EDGE;
        }
        // The lit test at the surface point seen through the texel's centre (exact: the map
        // is unbiased and depth is interpolated at pixel centres), so that the shadow map's
        // bias is the only slack it needs.
        let centre = floor(probe) + 0.5;
        let q = to_world(cam, vec3<f32>(
            (centre.x - cam.intrinsics.z) / cam.intrinsics.x * z,
            (centre.y - cam.intrinsics.w) / cam.intrinsics.y * z,
            z,
        ));
        if (!clear_in(im.light, false, layer, q, u.eps)) {
            return SHADOW_EDGE;
        }
    }
    return ACCEPTED;
}

// Per-axis variance (px²) of the pixel area a bilinear read at `pixel` averages
// (footprint::pixel_variance).
fn pixel_variance(pixel: vec2<f32>) -> vec2<f32> {
    let f = pixel - vec2<f32>(0.5);
    let t = f - floor(f);
    return vec2<f32>(1.0 / 12.0) + t * (vec2<f32>(1.0) - t);
}

// The footprint's normal spread (rad²) of a sample read at `pixel` of the image's camera
// (footprint::normal_spread): the pixel's footprint on the tangent plane through the
// curvature of the normal.
fn footprint_spread(im: Image, p: vec3<f32>, n: vec3<f32>, pixel: vec2<f32>, curvature: f32) -> f32 {
    if (curvature <= 0.0) {
        return 0.0;
    }
    let cam = im.camera;
    let centre = im.centre.xyz;
    let z = to_view(cam, p).z;
    let ex = cam.row0.xyz;
    let ey = cam.row1.xyz;
    let ray = (p - centre) / z;
    let along = dot(n, ray);
    if (z <= 0.0 || abs(along) < 1e-6) {
        return 0.0;
    }
    // The photograph's focal lengths (the lens's intrinsics).
    let du = (ex - ray * (dot(n, ex) / along)) * (z / im.lens.intrinsics.x);
    let dv = (ey - ray * (dot(n, ey) / along)) * (z / im.lens.intrinsics.y);
    let v = pixel_variance(pixel);
    return 0.5 * curvature * (v.x * dot(du, du) + v.y * dot(dv, dv));
}

// Decide one (texel, image) pair, as visibility::classify, then the bad-pixel check of
// resample_image.
fn classify(t: Texel, im: Image, layer: u32) -> Verdict {
    var v: Verdict;
    v.code = ACCEPTED;
    let p = t.position.xyz;
    let n = t.normal.xyz;
    let to_camera = im.centre.xyz - p;
    v.w_o = normalize(to_camera);
    v.cos_o = dot(n, v.w_o);
    if (v.cos_o <= u.min_cos_view) {
        v.code = GRAZING_VIEW;
        return v;
    }
    let pc = to_view(im.camera, p);
    if (pc.z <= 0.0) {
        v.code = BEHIND_CAMERA;
        return v;
    }
    v.pixel = lens_project(im.lens, pc);
    if (!lens_inside(im.lens, v.pixel)) {
        v.code = OUTSIDE_IMAGE;
        return v;
    }
    let taps = bilinear_taps(v.pixel, i32(im.lens.size.x), i32(im.lens.size.y));
    let status = tap_status(taps, layer);
    if (status == STATUS_MASKED) {
        v.code = MASKED;
        return v;
    }
    let to_light = im.light_position.xyz - p;
    v.light_distance = length(to_light);
    v.w_i = to_light / v.light_distance;
    v.cos_i = dot(n, v.w_i);
    if (v.cos_i <= u.min_cos_light) {
        v.code = GRAZING_LIGHT;
        return v;
    }
    if (!clear_in(im.camera, true, layer, p, camera_tolerance(im.camera, pc.z, v.cos_o))) {
        v.code = OCCLUDED;
        return v;
    }
    if (!clear_in(im.light, false, layer, p, u.eps)) {
        v.code = SHADOWED;
        return v;
    }
    if (u.edge_guard > 0.0) {
        v.code = footprint_check(im, layer, p, v.pixel, max(v.cos_o, u.min_cos_view));
        if (v.code != ACCEPTED) {
            return v;
        }
    }
    if (status == STATUS_BAD) {
        v.code = BAD_PIXEL;
    }
    return v;
}

// Mode 1's geometry of a pair mode 0 accepted: classify's expressions for the values a
// sample keeps, without the tests. Keep the two in step. They stay apart on purpose:
// classify built on this function, computing everything before its first test, made the
// count pass 10-25% slower on lavapipe (the small scan's resampling 2.2 s -> 2.5-2.9 s).
// tests/gpu_visibility.rs compares the written values with the CPU reference's.
fn accepted_geometry(t: Texel, im: Image) -> Verdict {
    var v: Verdict;
    v.code = ACCEPTED;
    let p = t.position.xyz;
    let n = t.normal.xyz;
    let to_camera = im.centre.xyz - p;
    v.w_o = normalize(to_camera);
    v.cos_o = dot(n, v.w_o);
    let pc = to_view(im.camera, p);
    v.pixel = lens_project(im.lens, pc);
    let to_light = im.light_position.xyz - p;
    v.light_distance = length(to_light);
    v.w_i = to_light / v.light_distance;
    v.cos_i = dot(n, v.w_i);
    return v;
}

@compute @workgroup_size(64)
fn resample_image(@builtin(global_invocation_id) gid: vec3<u32>) {
    let t = gid.x + gid.y * 65535u * 64u;
    if (t >= u.texels) {
        return;
    }
    let texel = texels[t];
    var rank = cursor[t];
    let start = offsets[t];
    let count = offsets[t + 1u] - start;
    let weight = 1.0 / f32(max(count, 1u));
    for (var k = 0u; k < u.images; k++) {
        let im = images[k];
        var v: Verdict;
        if (u.mode == 0u) {
            v = classify(texel, im, k);
            codes[t * u.images + k] = v.code;
            if (v.code != ACCEPTED) {
                continue;
            }
        } else {
            if (codes[t * u.images + k] != ACCEPTED) {
                continue;
            }
            v = accepted_geometry(texel, im);
        }
        // rank < count: a texel never writes into its neighbour's samples (the CPU checks
        // that every texel wrote exactly its count).
        if (u.mode == 1u && rank < count) {
            let at = start + rank;
            if (at >= u.window_start && at - u.window_start < u.window_len) {
                let taps = bilinear_taps(v.pixel, i32(im.lens.size.x), i32(im.lens.size.y));
                let radiance = bilinear(taps, k);
                let d2 = v.light_distance * v.light_distance;
                let r = radiance * d2 / im.intensity.rgb;
                let i = at - u.window_start;
                let spread = footprint_spread(im, texel.position.xyz, texel.normal.xyz, v.pixel, texel.normal.w);
                samples[i] = Sample(v.cos_i, v.cos_o, dot(v.w_i, v.w_o), weight, r.x, r.y, r.z, spread);
                extras[i] = SampleExtra(v.w_i, u.first_image + k, v.w_o, 0.0);
            }
        }
        rank += 1u;
    }
    cursor[t] = rank;
}
