// projection: per lumitexel the normal equations of its non-negative projection onto the
// basis BRDFs: AᵀA (k×k), Aᵀb and bᵀb over the stacked samples of all channels. One
// thread per lumitexel; the small NNLS is solved on the CPU. Mirrors
// src/backend/cpu.rs projection.

const MAX_BASIS: u32 = 16u;

struct Uniforms {
    lobes: u32,
    entries: u32,
    basis: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var samples: texture_2d<f32>;
@group(0) @binding(2) var<storage, read> params: array<f32>;
@group(0) @binding(3) var<storage, read> entries: array<Segment>;
// Per entry: k*k Gram (row-major, full), then k values of Aᵀb, then bᵀb.
@group(0) @binding(4) var<storage, read_write> systems: array<f32>;

@compute @workgroup_size(64)
fn projection(@builtin(global_invocation_id) gid: vec3<u32>) {
    let entry = gid.x + gid.y * 65535u * 64u;
    if (entry >= u.entries) {
        return;
    }
    let k = u.basis;
    let texel = entries[entry];
    var gram: array<f32, 256>;
    var atb: array<f32, 16>;
    var btb = 0.0;
    var column: array<f32, 16>;
    for (var s = texel.start; s < texel.start + texel.count; s++) {
        let smp = fetch_sample(s);
        let g = sample_geometry(smp);
        for (var channel = 0u; channel < 3u; channel++) {
            let b = sample_value(smp, channel);
            for (var m = 0u; m < k; m++) {
                column[m] = model(load_params(m * 3u + channel), g);
            }
            for (var m = 0u; m < k; m++) {
                atb[m] += column[m] * b;
                for (var n = m; n < k; n++) {
                    gram[m * k + n] += column[m] * column[n];
                }
            }
            btb += b * b;
        }
    }
    let stride = k * k + k + 1u;
    let base = entry * stride;
    for (var m = 0u; m < k; m++) {
        for (var n = 0u; n < k; n++) {
            let v = select(gram[n * k + m], gram[m * k + n], n >= m);
            systems[base + m * k + n] = v;
        }
        systems[base + k * k + m] = atb[m];
    }
    systems[base + k * k + k] = btb;
}
