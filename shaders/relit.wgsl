// relit: the lumitexels with cos_i, cos_o taken against per-texel shading normals, made
// on the device from the samples and their directions already there (the CPU reference
// is `relit` in src/backend/cpu/relit.rs, with the same rules). cos_io, the weight and the
// value do not depend on the normal and are copied.
//
// One thread per sample of a piece of one chunk; a sample finds its lumitexel by binary
// search in the data set's offsets.

struct RelitUniforms {
    // First sample of this piece (chunk-local), samples in it, the chunk's first sample
    // in the data set, and the number of lumitexels.
    first: u32,
    count: u32,
    chunk_base: u32,
    texels: u32,
}

@group(0) @binding(0) var<uniform> u: RelitUniforms;
@group(0) @binding(1) var samples: texture_2d<f32>;
// Declared for the shared model code (every stage has it); this entry point does not read it.
@group(0) @binding(2) var<storage, read> params: array<f32>;
// w_i (and the image) and w_o of each sample, in the samples' layout.
@group(0) @binding(3) var extras: texture_2d<f32>;
@group(0) @binding(4) var<storage, read_write> relit_samples: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> offsets: array<u32>;
// Per lumitexel, its shading normal (xyz).
@group(0) @binding(6) var<storage, read> normals: array<vec4<f32>>;

@compute @workgroup_size(64)
fn relit(@builtin(global_invocation_id) id: vec3<u32>) {
    let w = id.x + id.y * 65535u * 64u;
    if w >= u.count {
        return;
    }
    let s = u.first + w;
    let global = u.chunk_base + s;
    // The last lumitexel whose first sample is at or before this one.
    var lo = 0u;
    var hi = u.texels;
    while hi - lo > 1u {
        let mid = (lo + hi) / 2u;
        if offsets[mid] <= global {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let n = normals[lo].xyz;
    let x = (s % SAMPLES_PER_ROW) * 2u;
    let y = s / SAMPLES_PER_ROW;
    let geometry = textureLoad(samples, vec2<u32>(x, y), 0);
    let value = textureLoad(samples, vec2<u32>(x + 1u, y), 0);
    let w_i = textureLoad(extras, vec2<u32>(x, y), 0).xyz;
    let w_o = textureLoad(extras, vec2<u32>(x + 1u, y), 0).xyz;
    let ci = dot(n, w_i);
    let co = dot(n, w_o);
    // A sample the normal turns away from the light or the camera predicts zero radiance.
    let turned_away = ci <= 0.0 || co <= 0.0;
    relit_samples[2u * w] = vec4<f32>(select(ci, 0.0, turned_away), max(co, 0.0), geometry.z, geometry.w);
    relit_samples[2u * w + 1u] = value;
}
