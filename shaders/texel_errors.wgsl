// texel_errors: the seed's error of every lumitexel against every candidate BRDF, the
// mean over its samples of the channel-summed squared error. Mirrors
// src/backend/cpu.rs texel_errors.
//
// One thread per (segment, candidate): a segment is at most 2048 samples of one entry
// (llvmpipe stops any loop after 65535 iterations, and a homogeneous sample set is one
// lumitexel of a million samples). The thread writes the segment's sum; the CPU adds a
// texel's segments in order and divides by its sample count.

struct Uniforms {
    lobes: u32,
    segments: u32,
    candidates: u32,
    pad: u32,
}

struct Segment {
    texel: u32,
    start: u32,
    count: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var<storage, read> samples: array<Sample>;
@group(0) @binding(2) var<storage, read> offsets: array<u32>;
@group(0) @binding(3) var<storage, read> segments: array<Segment>;
@group(0) @binding(4) var<storage, read> params: array<f32>;
@group(0) @binding(5) var<storage, read_write> errors: array<f32>;

@compute @workgroup_size(64)
fn texel_errors(@builtin(global_invocation_id) gid: vec3<u32>) {
    let item = gid.x + gid.y * 65535u * 64u;
    if (item >= u.segments * u.candidates) {
        return;
    }
    let segment = segments[item / u.candidates];
    let candidate = item % u.candidates;
    let begin = offsets[segment.texel] + segment.start;
    let end = begin + segment.count;
    var sum = 0.0;
    for (var channel = 0u; channel < 3u; channel++) {
        var p: array<f32, 10>;
        for (var i = 0u; i < MAX_PARAMS; i++) {
            p[i] = params[(candidate * 3u + channel) * MAX_PARAMS + i];
        }
        for (var s = begin; s < end; s++) {
            let smp = samples[s];
            let e = model(&p, SampleGeometry(smp.cos_i, smp.cos_o, smp.cos_io)) - sample_value(smp, channel);
            sum += e * e;
        }
    }
    errors[item] = sum;
}
