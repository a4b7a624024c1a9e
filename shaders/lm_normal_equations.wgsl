// lm_normal_equations: per cluster and channel, cost, Jᵀr and the upper triangle of JᵀJ
// over all samples of its lumitexels, each sample weighted 1/n_t (the seed's mean per
// lumitexel). Mirrors src/backend/cpu/lm_normal_equations.rs.
//
// The samples are the job's, cut into tiles of one cluster each: contiguous ranges of
// the data set's own samples (the last step of each masked), or member runs (a scattered
// cluster's samples gathered and padded to whole steps). Pass 1 (tile_sums): one thread
// per tile sums its samples in order, for each channel. Pass 2 (reduce_tiles): one thread
// per (cluster, channel, value) sums its cluster's tile partials in order. No atomics:
// results are identical from run to run.
//
// JᵀJ is accumulated in blocks of the packed gradient (Params a, b, c), so every
// accumulator has a fixed place; blocks a lobe count does not use fold away.

// Values per (cluster, channel): cost, Jᵀr (10), JᵀJ upper triangle (55).
const SUMS: u32 = 66u;
// Samples per loop iteration of tile_sums (SAMPLE_STEP in src/backend/layout.rs).
const SAMPLE_STEP: u32 = 8u;

struct Uniforms {
    lobes: u32,
    tiles: u32,
    clusters: u32,
    pad: u32,
}

// `count` consecutive samples from `start`, all of cluster `cluster`.
struct Tile {
    cluster: u32,
    start: u32,
    count: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var samples: texture_2d<f32>;
@group(0) @binding(2) var<storage, read> params: array<f32>;
@group(0) @binding(3) var<storage, read> tiles: array<Tile>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;
@group(0) @binding(5) var<storage, read> cluster_tiles: array<u32>;
@group(0) @binding(6) var<storage, read_write> sums: array<f32>;
// Per cluster: bit c set where channel c's sums are wanted (ClusterJob::channels).
@group(0) @binding(7) var<storage, read> channel_masks: array<u32>;

// One sample's (or a few samples') contribution: cost, Jᵀr and the upper triangle of JᵀJ
// in blocks of the packed gradient. aa, bb, cc are upper triangles row by row (row i of
// aa is aa_i, starting at the diagonal); ab_j, ac_j, bc_j are columns j of full blocks,
// x * y[j]. Only vectors (no matrices, no arrays), so the whole struct stays in registers.
struct Sums {
    cost: f32,
    jtr_a: vec4<f32>,
    jtr_b: vec4<f32>,
    jtr_c: vec2<f32>,
    aa0: vec4<f32>,
    aa1: vec3<f32>,
    aa2: vec2<f32>,
    aa3: f32,
    ab0: vec4<f32>,
    ab1: vec4<f32>,
    ab2: vec4<f32>,
    ab3: vec4<f32>,
    ac0: vec4<f32>,
    ac1: vec4<f32>,
    bb0: vec3<f32>,
    bb1: vec2<f32>,
    bb2: f32,
    // Column 7 (b.w, the third lobe's cxy) of the b×b block, rows 4..7.
    bw: vec4<f32>,
    bc0: vec4<f32>,
    bc1: vec4<f32>,
    cc0: vec2<f32>,
    cc1: f32,
}

fn zero_sums() -> Sums {
    let z4 = vec4<f32>(0.0);
    let z3 = vec3<f32>(0.0);
    let z2 = vec2<f32>(0.0);
    return Sums(0.0, z4, z4, z2, z4, z3, z2, 0.0, z4, z4, z4, z4, z4, z4, z3, z2, 0.0, z4, z4, z4, z2, 0.0);
}

// q plus one sample's weighted sums at parameters p (fused multiply-adds); blocks the
// lobe count does not use stay zero (the branches fold away).
fn add_sample(q: Sums, p: Params, smp: Sample, channel: u32) -> Sums {
    let mg = model_and_gradient(p, sample_geometry(smp));
    let e = mg.value - sample_value(smp, channel);
    let a = mg.grad.a;
    let b = mg.grad.b;
    let c = mg.grad.c.xy;
    let we = smp.weight * e;
    let wa = smp.weight * a;
    var out = q;
    out.cost = fma(we, e, q.cost);
    out.jtr_a = fma(a, vec4<f32>(we), q.jtr_a);
    out.aa0 = fma(vec4<f32>(wa.x), a, q.aa0);
    out.aa1 = fma(vec3<f32>(wa.y), a.yzw, q.aa1);
    out.aa2 = fma(vec2<f32>(wa.z), a.zw, q.aa2);
    out.aa3 = fma(wa.w, a.w, q.aa3);
    if (LOBES >= 2u) {
        let wb = smp.weight * b;
        out.jtr_b = fma(b, vec4<f32>(we), q.jtr_b);
        out.ab0 = fma(wa, vec4<f32>(b.x), q.ab0);
        out.ab1 = fma(wa, vec4<f32>(b.y), q.ab1);
        out.ab2 = fma(wa, vec4<f32>(b.z), q.ab2);
        out.bb0 = fma(vec3<f32>(wb.x), b.xyz, q.bb0);
        out.bb1 = fma(vec2<f32>(wb.y), b.yz, q.bb1);
        out.bb2 = fma(wb.z, b.z, q.bb2);
        // b.w is zero below three lobes: its products are not formed.
        if (LOBES >= 3u) {
            out.ab3 = fma(wa, vec4<f32>(b.w), q.ab3);
            out.bw = fma(wb, vec4<f32>(b.w), q.bw);
            let wc = smp.weight * c;
            out.jtr_c = fma(c, vec2<f32>(we), q.jtr_c);
            out.ac0 = fma(wa, vec4<f32>(c.x), q.ac0);
            out.ac1 = fma(wa, vec4<f32>(c.y), q.ac1);
            out.bc0 = fma(wb, vec4<f32>(c.x), q.bc0);
            out.bc1 = fma(wb, vec4<f32>(c.y), q.bc1);
            out.cc0 = fma(vec2<f32>(wc.x), c, q.cc0);
            out.cc1 = fma(wc.y, c.y, q.cc1);
        }
    }
    return out;
}

// The sums of the SAMPLE_STEP samples from s, written out (a loop would mask every write).
fn step_sums(p: Params, s: u32, channel: u32) -> Sums {
    var q = add_sample(zero_sums(), p, fetch_sample(s), channel);
    q = add_sample(q, p, fetch_sample(s + 1u), channel);
    q = add_sample(q, p, fetch_sample(s + 2u), channel);
    q = add_sample(q, p, fetch_sample(s + 3u), channel);
    q = add_sample(q, p, fetch_sample(s + 4u), channel);
    q = add_sample(q, p, fetch_sample(s + 5u), channel);
    q = add_sample(q, p, fetch_sample(s + 6u), channel);
    return add_sample(q, p, fetch_sample(s + 7u), channel);
}

// Sample s of a run that ends at `end`, or, past it, its last sample with weight 0 (it
// adds exactly 0): runs read from the data set's own samples are not padded to steps.
fn fetch_in_run(s: u32, end: u32) -> Sample {
    var smp = fetch_sample(min(s, end - 1u));
    smp.weight = select(0.0, smp.weight, s < end);
    return smp;
}

// step_sums for the last, partial step of an unpadded run.
fn tail_sums(p: Params, s: u32, end: u32, channel: u32) -> Sums {
    var q = add_sample(zero_sums(), p, fetch_in_run(s, end), channel);
    q = add_sample(q, p, fetch_in_run(s + 1u, end), channel);
    q = add_sample(q, p, fetch_in_run(s + 2u, end), channel);
    q = add_sample(q, p, fetch_in_run(s + 3u, end), channel);
    q = add_sample(q, p, fetch_in_run(s + 4u, end), channel);
    q = add_sample(q, p, fetch_in_run(s + 5u, end), channel);
    q = add_sample(q, p, fetch_in_run(s + 6u, end), channel);
    return add_sample(q, p, fetch_in_run(s + 7u, end), channel);
}

fn add_sums(x: Sums, y: Sums) -> Sums {
    var out = x;
    out.cost += y.cost;
    out.jtr_a += y.jtr_a;
    out.aa0 += y.aa0;
    out.aa1 += y.aa1;
    out.aa2 += y.aa2;
    out.aa3 += y.aa3;
    if (LOBES >= 2u) {
        out.jtr_b += y.jtr_b;
        out.ab0 += y.ab0;
        out.ab1 += y.ab1;
        out.ab2 += y.ab2;
        out.bb0 += y.bb0;
        out.bb1 += y.bb1;
        out.bb2 += y.bb2;
        if (LOBES >= 3u) {
            out.ab3 += y.ab3;
            out.bw += y.bw;
            out.jtr_c += y.jtr_c;
            out.ac0 += y.ac0;
            out.ac1 += y.ac1;
            out.bc0 += y.bc0;
            out.bc1 += y.bc1;
            out.cc0 += y.cc0;
            out.cc1 += y.cc1;
        }
    }
    return out;
}

// Row-major upper triangle of a 10×10 matrix in the SUMS layout, i <= j.
fn upper_index(i: u32, j: u32) -> u32 {
    return 1u + MAX_PARAMS + i * MAX_PARAMS - (i * (i + 1u)) / 2u + j;
}

// Write n components of row i of JᵀJ from column j0.
fn put_row(base: u32, i: u32, j0: u32, v: vec4<f32>, n: u32) {
    for (var k = 0u; k < n; k++) {
        partials[base + upper_index(i, j0 + k)] = v[k];
    }
}

fn put_sums(base: u32, t: Sums) {
    partials[base] = t.cost;
    for (var i = 0u; i < 4u; i++) {
        partials[base + 1u + i] = t.jtr_a[i];
        partials[base + 5u + i] = t.jtr_b[i];
    }
    partials[base + 9u] = t.jtr_c.x;
    partials[base + 10u] = t.jtr_c.y;
    put_row(base, 0u, 0u, t.aa0, 4u);
    put_row(base, 1u, 1u, vec4<f32>(t.aa1, 0.0), 3u);
    put_row(base, 2u, 2u, vec4<f32>(t.aa2, 0.0, 0.0), 2u);
    put_row(base, 3u, 3u, vec4<f32>(t.aa3), 1u);
    // Row i of the a×b block is (ab0[i], ab1[i], ab2[i], ab3[i]); likewise a×c, b×c.
    let ab = transpose(mat4x4<f32>(t.ab0, t.ab1, t.ab2, t.ab3));
    let ac = transpose(mat2x4<f32>(t.ac0, t.ac1));
    let bc = transpose(mat2x4<f32>(t.bc0, t.bc1));
    for (var i = 0u; i < 4u; i++) {
        put_row(base, i, 4u, ab[i], 4u);
        put_row(base, i, 8u, vec4<f32>(ac[i], 0.0, 0.0), 2u);
        put_row(base, 4u + i, 8u, vec4<f32>(bc[i], 0.0, 0.0), 2u);
    }
    put_row(base, 4u, 4u, vec4<f32>(t.bb0, t.bw.x), 4u);
    put_row(base, 5u, 5u, vec4<f32>(t.bb1, t.bw.y, 0.0), 3u);
    put_row(base, 6u, 6u, vec4<f32>(t.bb2, t.bw.z, 0.0, 0.0), 2u);
    put_row(base, 7u, 7u, vec4<f32>(t.bw.w), 1u);
    put_row(base, 8u, 8u, vec4<f32>(t.cc0, 0.0, 0.0), 2u);
    put_row(base, 9u, 9u, vec4<f32>(t.cc1), 1u);
}

// Threads channel-major (all tiles' channel 0, then 1, then 2): the threads of a channel
// no solver waits for are neighbours, so whole SIMD groups skip it, writing zeros.
@compute @workgroup_size(64)
fn tile_sums(@builtin(global_invocation_id) gid: vec3<u32>) {
    let item = gid.x + gid.y * 65535u * 64u;
    let channel = item / max(u.tiles, 1u);
    let tile_index = item % max(u.tiles, 1u);
    if (channel >= 3u) {
        return;
    }
    let tile = tiles[tile_index];
    if (((channel_masks[tile.cluster] >> channel) & 1u) == 0u) {
        put_sums((tile_index * 3u + channel) * SUMS, zero_sums());
        return;
    }
    let p = load_params(tile.cluster * 3u + channel);
    var acc = zero_sums();
    let end = tile.start + tile.count;
    let whole = tile.start + tile.count / SAMPLE_STEP * SAMPLE_STEP;
    for (var s = tile.start; s < whole; s += SAMPLE_STEP) {
        acc = add_sums(acc, step_sums(p, s, channel));
    }
    if (whole < end) {
        acc = add_sums(acc, tail_sums(p, whole, end, channel));
    }
    put_sums((tile_index * 3u + channel) * SUMS, acc);
}

@compute @workgroup_size(64)
fn reduce_tiles(@builtin(global_invocation_id) gid: vec3<u32>) {
    let item = gid.x;
    if (item >= u.clusters * 3u * SUMS) {
        return;
    }
    let value = item % SUMS;
    let channel = (item / SUMS) % 3u;
    let cluster = item / (3u * SUMS);
    // Compensated (Kahan) sum: thousands of tile partials would otherwise lose digits the
    // LM step control needs.
    var total = 0.0;
    var compensation = 0.0;
    for (var t = cluster_tiles[cluster]; t < cluster_tiles[cluster + 1u]; t++) {
        let y = partials[(t * 3u + channel) * SUMS + value] - compensation;
        let next = total + y;
        compensation = (next - total) - y;
        total = next;
    }
    sums[item] = total;
}
