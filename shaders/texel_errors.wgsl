// texel_errors: the seed's error of every lumitexel against every candidate BRDF, the
// mean over its samples of the channel-summed squared error. Mirrors
// src/backend/cpu/texel_errors.rs.
//
// One thread per (segment, candidate): a segment is at most SEGMENT_SAMPLES consecutive
// samples of one lumitexel (llvmpipe stops any loop after 65535 iterations, and a
// homogeneous sample set is one lumitexel of a million samples). The thread writes the
// segment's sum; the CPU adds a lumitexel's segments in order and divides by its count.

struct Uniforms {
    lobes: u32,
    segments: u32,
    candidates: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var samples: texture_2d<f32>;
@group(0) @binding(2) var<storage, read> params: array<f32>;
@group(0) @binding(3) var<storage, read> segments: array<Segment>;
@group(0) @binding(4) var<storage, read_write> errors: array<f32>;

@compute @workgroup_size(64)
fn texel_errors(@builtin(global_invocation_id) gid: vec3<u32>) {
    let item = gid.x + gid.y * 65535u * 64u;
    if (item >= u.segments * u.candidates) {
        return;
    }
    let segment = segments[item / u.candidates];
    let candidate = item % u.candidates;
    let p_r = load_params(candidate * 3u);
    let p_g = load_params(candidate * 3u + 1u);
    let p_b = load_params(candidate * 3u + 2u);
    var sum = 0.0;
    for (var s = segment.start; s < segment.start + segment.count; s++) {
        let smp = fetch_sample(s);
        let g = sample_geometry(smp);
        let e = vec3<f32>(model(p_r, g), model(p_g, g), model(p_b, g)) - vec3<f32>(smp.r, smp.g, smp.b);
        sum += dot(e, e);
    }
    errors[item] = sum;
}
