// projection: per lumitexel the normal equations of its non-negative projection onto the
// basis BRDFs: AᵀA (k×k), Aᵀb and bᵀb over the stacked samples of all channels. One
// thread per lumitexel; the small NNLS is solved on the CPU. Mirrors
// src/backend/cpu/projection.rs.
//
// `projection` holds up to VECTOR_BASIS columns in vectors: on SIMD CPU drivers
// (llvmpipe) private arrays indexed in loops live in memory, vectors in registers (4x
// faster). `projection_wide` takes up to MAX_BASIS columns in arrays.

const MAX_BASIS: u32 = 16u;
const VECTOR_BASIS: u32 = 8u;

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

// Basis BRDF `m`'s parameters for `channel`, zeros beyond the basis.
fn basis_params(m: u32, channel: u32) -> Params {
    if (m < u.basis) {
        return load_params(m * 3u + channel);
    }
    let z = vec4<f32>(0.0);
    return Params(z, z, z);
}

// The first four basis BRDFs of one channel, loaded once per thread: on llvmpipe a
// storage load inside the sample loop is paid per sample.
struct Basis4 {
    m0: Params,
    m1: Params,
    m2: Params,
    m3: Params,
}

fn load_basis4(channel: u32, first: u32) -> Basis4 {
    return Basis4(
        basis_params(first, channel),
        basis_params(first + 1u, channel),
        basis_params(first + 2u, channel),
        basis_params(first + 3u, channel),
    );
}

// Columns `first..first + 4` of A for one sample and channel: f_m cos_i of basis BRDF m
// (0 beyond the basis).
fn basis_columns(g: SampleGeometry, b: Basis4, first: u32) -> vec4<f32> {
    var c = vec4<f32>(0.0);
    if (first < u.basis) {
        c.x = model(b.m0, g);
    }
    if (first + 1u < u.basis) {
        c.y = model(b.m1, g);
    }
    if (first + 2u < u.basis) {
        c.z = model(b.m2, g);
    }
    if (first + 3u < u.basis) {
        c.w = model(b.m3, g);
    }
    return c;
}

// Write row `row` (columns `first..first + 4`, those below k) of the Gram matrix.
fn put_gram(base: u32, row: u32, first: u32, v: vec4<f32>) {
    let k = u.basis;
    if (row >= k) {
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        if (first + j < k) {
            systems[base + row * k + first + j] = v[j];
        }
    }
}

// The vector kernel's sums. Gram blocks by rows: lo = columns 0..4, hi = 4..8; ll_i is
// row i of lo×lo, lh_i row i of lo×hi, hh_i row 4+i of hi×hi (full blocks: k is small).
struct ProjectionSums {
    ll0: vec4<f32>, ll1: vec4<f32>, ll2: vec4<f32>, ll3: vec4<f32>,
    lh0: vec4<f32>, lh1: vec4<f32>, lh2: vec4<f32>, lh3: vec4<f32>,
    hh0: vec4<f32>, hh1: vec4<f32>, hh2: vec4<f32>, hh3: vec4<f32>,
    atb_lo: vec4<f32>,
    atb_hi: vec4<f32>,
    btb: f32,
}

// q plus one sample's channel (a function called per channel, not a loop: every write to
// a loop-carried value is masked on llvmpipe).
fn add_channel(q: ProjectionSums, g: SampleGeometry, b: f32, channel: u32, basis_lo: Basis4) -> ProjectionSums {
    var out = q;
    let lo = basis_columns(g, basis_lo, 0u);
    out.atb_lo = fma(lo, vec4<f32>(b), q.atb_lo);
    out.ll0 = fma(lo, vec4<f32>(lo.x), q.ll0);
    out.ll1 = fma(lo, vec4<f32>(lo.y), q.ll1);
    out.ll2 = fma(lo, vec4<f32>(lo.z), q.ll2);
    out.ll3 = fma(lo, vec4<f32>(lo.w), q.ll3);
    if (u.basis > 4u) {
        // Basis BRDFs 5 to 8 are still loaded per sample (hoisting them too was not tried).
        let hi = basis_columns(g, load_basis4(channel, 4u), 4u);
        out.atb_hi = fma(hi, vec4<f32>(b), q.atb_hi);
        out.lh0 = fma(hi, vec4<f32>(lo.x), q.lh0);
        out.lh1 = fma(hi, vec4<f32>(lo.y), q.lh1);
        out.lh2 = fma(hi, vec4<f32>(lo.z), q.lh2);
        out.lh3 = fma(hi, vec4<f32>(lo.w), q.lh3);
        out.hh0 = fma(hi, vec4<f32>(hi.x), q.hh0);
        out.hh1 = fma(hi, vec4<f32>(hi.y), q.hh1);
        out.hh2 = fma(hi, vec4<f32>(hi.z), q.hh2);
        out.hh3 = fma(hi, vec4<f32>(hi.w), q.hh3);
    }
    out.btb = fma(b, b, q.btb);
    return out;
}

// The sums over a segment's samples, all channels.
fn texel_sums(texel: Segment) -> ProjectionSums {
    let z = vec4<f32>(0.0);
    var q = ProjectionSums(z, z, z, z, z, z, z, z, z, z, z, z, z, z, 0.0);
    let basis_r = load_basis4(0u, 0u);
    let basis_g = load_basis4(1u, 0u);
    let basis_b = load_basis4(2u, 0u);
    for (var s = texel.start; s < texel.start + texel.count; s++) {
        let smp = fetch_sample(s);
        let g = sample_geometry(smp);
        var next = add_channel(q, g, smp.r, 0u, basis_r);
        next = add_channel(next, g, smp.g, 1u, basis_g);
        q = add_channel(next, g, smp.b, 2u, basis_b);
    }
    return q;
}

@compute @workgroup_size(64)
fn projection(@builtin(global_invocation_id) gid: vec3<u32>) {
    let entry = gid.x + gid.y * 65535u * 64u;
    if (entry >= u.entries) {
        return;
    }
    let k = u.basis;
    let texel = entries[entry];
    let q = texel_sums(texel);
    let stride = k * k + k + 1u;
    let base = entry * stride;
    put_gram(base, 0u, 0u, q.ll0);
    put_gram(base, 1u, 0u, q.ll1);
    put_gram(base, 2u, 0u, q.ll2);
    put_gram(base, 3u, 0u, q.ll3);
    // lo×hi and its transpose, hi×lo.
    put_gram(base, 0u, 4u, q.lh0);
    put_gram(base, 1u, 4u, q.lh1);
    put_gram(base, 2u, 4u, q.lh2);
    put_gram(base, 3u, 4u, q.lh3);
    let hl = transpose(mat4x4<f32>(q.lh0, q.lh1, q.lh2, q.lh3));
    put_gram(base, 4u, 0u, hl[0]);
    put_gram(base, 5u, 0u, hl[1]);
    put_gram(base, 6u, 0u, hl[2]);
    put_gram(base, 7u, 0u, hl[3]);
    put_gram(base, 4u, 4u, q.hh0);
    put_gram(base, 5u, 4u, q.hh1);
    put_gram(base, 6u, 4u, q.hh2);
    put_gram(base, 7u, 4u, q.hh3);
    for (var m = 0u; m < min(k, 4u); m++) {
        systems[base + k * k + m] = q.atb_lo[m];
    }
    for (var m = 4u; m < k; m++) {
        systems[base + k * k + m] = q.atb_hi[m - 4u];
    }
    systems[base + k * k + k] = q.btb;
}

@compute @workgroup_size(64)
fn projection_wide(@builtin(global_invocation_id) gid: vec3<u32>) {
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

// projection_nnls: the whole projection of a lumitexel on the GPU, for up to four basis
// BRDFs (the other path returns the normal equations and the CPU solves them). The
// regularised normal equations of src/backend/mod.rs solve_projection (PROJECTION_RIDGE, PROJECTION_SUM_TO_ONE, the tie to
// `nearest`) are solved exactly by enumeration: the system is positive definite, so the
// NNLS optimum is the unconstrained optimum on its support, and it is the feasible
// support solution of least objective. Output per texel: k weights, then |Aw - b|².

const RIDGE: f32 = 1e-3;
const SUM_TO_ONE: f32 = 1e-2;

@group(0) @binding(5) var<storage, read> nearest: array<u32>;

// Solve the symmetric positive definite 4×4 system (rows g0..g3) by elimination.
fn solve4(g0: vec4<f32>, g1: vec4<f32>, g2: vec4<f32>, g3: vec4<f32>, h: vec4<f32>) -> vec4<f32> {
    var r1 = g1 - g0 * (g1.x / g0.x);
    var r2 = g2 - g0 * (g2.x / g0.x);
    var r3 = g3 - g0 * (g3.x / g0.x);
    var b = h;
    b.y -= h.x * (g1.x / g0.x);
    b.z -= h.x * (g2.x / g0.x);
    b.w -= h.x * (g3.x / g0.x);
    let f2 = r2.y / r1.y;
    let f3 = r3.y / r1.y;
    r2 -= r1 * f2;
    r3 -= r1 * f3;
    b.z -= b.y * f2;
    b.w -= b.y * f3;
    let f33 = r3.z / r2.z;
    r3 -= r2 * f33;
    b.w -= b.z * f33;
    var x = vec4<f32>(0.0);
    x.w = b.w / r3.w;
    x.z = (b.z - r2.w * x.w) / r2.z;
    x.y = (b.y - r1.z * x.z - r1.w * x.w) / r1.y;
    x.x = (b.x - g0.y * x.y - g0.z * x.z - g0.w * x.w) / g0.x;
    return x;
}

@compute @workgroup_size(64)
fn projection_nnls(@builtin(global_invocation_id) gid: vec3<u32>) {
    let entry = gid.x + gid.y * 65535u * 64u;
    if (entry >= u.entries) {
        return;
    }
    let k = u.basis;
    let texel = entries[entry];
    let q = texel_sums(texel);
    // Regularised system over the m equations; columns beyond k are the identity.
    let m = 3.0 * f32(texel.count);
    let lambda = RIDGE * q.btb / m;
    let lambda_sum = SUM_TO_ONE * q.btb / m;
    let in_basis = vec4<f32>(vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(k));
    let ls = vec4<f32>(lambda_sum) * in_basis;
    let tie = vec4<f32>(vec4<u32>(0u, 1u, 2u, 3u) == vec4<u32>(nearest[entry]));
    let big_g0 = (q.ll0 / m + ls) * in_basis.x + vec4<f32>(lambda, 0.0, 0.0, 0.0);
    let big_g1 = (q.ll1 / m + ls) * in_basis.y + vec4<f32>(0.0, lambda, 0.0, 0.0);
    let big_g2 = (q.ll2 / m + ls) * in_basis.z + vec4<f32>(0.0, 0.0, lambda, 0.0);
    let big_g3 = (q.ll3 / m + ls) * in_basis.w + vec4<f32>(0.0, 0.0, 0.0, lambda);
    let h = (q.atb_lo / m + ls + lambda * tie) * in_basis;
    var best = vec4<f32>(0.0);
    var best_objective = 0.0;
    for (var support = 1u; support < (1u << k); support++) {
        let on = vec4<f32>((vec4<u32>(support) >> vec4<u32>(0u, 1u, 2u, 3u)) & vec4<u32>(1u));
        let off = vec4<f32>(1.0) - on;
        // The system restricted to the support, identity elsewhere.
        let x = solve4(
            big_g0 * on * on.x + vec4<f32>(off.x, 0.0, 0.0, 0.0),
            big_g1 * on * on.y + vec4<f32>(0.0, off.y, 0.0, 0.0),
            big_g2 * on * on.z + vec4<f32>(0.0, 0.0, off.z, 0.0),
            big_g3 * on * on.w + vec4<f32>(0.0, 0.0, 0.0, off.w),
            h * on,
        ) * on;
        let gx = vec4<f32>(dot(big_g0, x), dot(big_g1, x), dot(big_g2, x), dot(big_g3, x));
        let objective = dot(x, gx) - 2.0 * dot(h, x);
        let feasible = all(x >= vec4<f32>(0.0));
        let better = feasible && objective < best_objective;
        best = select(best, x, better);
        best_objective = select(best_objective, objective, better);
    }
    // |Aw - b|² with the unregularised sums.
    let aw = vec4<f32>(dot(q.ll0, best), dot(q.ll1, best), dot(q.ll2, best), dot(q.ll3, best));
    let squared_residual = max(q.btb - 2.0 * dot(best, q.atb_lo) + dot(best, aw), 0.0);
    let base = entry * (k + 1u);
    for (var a = 0u; a < k; a++) {
        systems[base + a] = best[a];
    }
    systems[base + k] = squared_residual;
}
