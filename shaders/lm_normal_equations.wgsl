// lm_normal_equations: per cluster and channel, cost, Jᵀr and the upper triangle of JᵀJ
// over all samples of its lumitexels, each sample weighted 1/n_t (the seed's mean per
// lumitexel). Mirrors src/backend/cpu.rs lm_normal_equations.
//
// The samples are the job's: grouped by cluster, each cluster's a contiguous run cut into
// tiles. Pass 1 (tile_sums): one thread per (tile, channel) sums a tile's samples in
// order. Pass 2 (reduce_tiles): one thread per (cluster, channel, value) sums its
// cluster's tile partials in order. No atomics: results are identical from run to run.
//
// JᵀJ is accumulated in blocks of the packed gradient (Params a, b, c), so every
// accumulator has a fixed place; blocks a lobe count does not use fold away.

// Values per (cluster, channel): cost, Jᵀr (10), JᵀJ upper triangle (55).
const SUMS: u32 = 66u;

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

// One sample's (or a few samples') contribution: cost, Jᵀr and the upper triangle of JᵀJ
// in blocks of the packed gradient. aa, bb, cc are upper triangles row by row (row i of
// aa is aa_i, starting at the diagonal); ab, ac, bc are full blocks, column j = x * y[j].
struct Sums {
    cost: f32,
    jtr: Params,
    aa0: vec4<f32>,
    aa1: vec3<f32>,
    aa2: vec2<f32>,
    aa3: f32,
    ab: mat4x4<f32>,
    ac: mat2x4<f32>,
    bb0: vec4<f32>,
    bb1: vec3<f32>,
    bb2: vec2<f32>,
    bb3: f32,
    bc: mat2x4<f32>,
    cc0: vec2<f32>,
    cc1: f32,
}

fn zero_sums() -> Sums {
    let z4 = vec4<f32>(0.0);
    return Sums(0.0, Params(z4, z4, z4), z4, vec3<f32>(0.0), vec2<f32>(0.0), 0.0, mat4x4<f32>(),
        mat2x4<f32>(), z4, vec3<f32>(0.0), vec2<f32>(0.0), 0.0, mat2x4<f32>(), vec2<f32>(0.0), 0.0);
}

// The weighted sums of one sample at parameters p; blocks the lobe count does not use
// stay zero (the branches fold away).
fn sample_sums(p: Params, smp: Sample, channel: u32) -> Sums {
    let mg = model_and_gradient(p, sample_geometry(smp));
    let e = mg.value - sample_value(smp, channel);
    let a = mg.grad.a;
    let b = mg.grad.b;
    let c = mg.grad.c.xy;
    let wa = smp.weight * a;
    var out = zero_sums();
    out.cost = smp.weight * e * e;
    out.jtr.a = wa * e;
    out.aa0 = wa.x * a;
    out.aa1 = wa.y * a.yzw;
    out.aa2 = wa.z * a.zw;
    out.aa3 = wa.w * a.w;
    if (LOBES >= 2u) {
        let wb = smp.weight * b;
        out.jtr.b = wb * e;
        out.ab = mat4x4<f32>(wa * b.x, wa * b.y, wa * b.z, wa * b.w);
        out.bb0 = wb.x * b;
        out.bb1 = wb.y * b.yzw;
        out.bb2 = wb.z * b.zw;
        out.bb3 = wb.w * b.w;
        if (LOBES >= 3u) {
            let wc = smp.weight * c;
            out.jtr.c = vec4<f32>(wc * e, 0.0, 0.0);
            out.ac = mat2x4<f32>(wa * c.x, wa * c.y);
            out.bc = mat2x4<f32>(wb * c.x, wb * c.y);
            out.cc0 = wc.x * c;
            out.cc1 = wc.y * c.y;
        }
    }
    return out;
}

fn add_sums(x: Sums, y: Sums) -> Sums {
    var out = x;
    out.cost += y.cost;
    out.jtr.a += y.jtr.a;
    out.aa0 += y.aa0;
    out.aa1 += y.aa1;
    out.aa2 += y.aa2;
    out.aa3 += y.aa3;
    if (LOBES >= 2u) {
        out.jtr.b += y.jtr.b;
        out.ab += y.ab;
        out.bb0 += y.bb0;
        out.bb1 += y.bb1;
        out.bb2 += y.bb2;
        out.bb3 += y.bb3;
        if (LOBES >= 3u) {
            out.jtr.c += y.jtr.c;
            out.ac += y.ac;
            out.bc += y.bc;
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
        partials[base + 1u + i] = t.jtr.a[i];
        partials[base + 5u + i] = t.jtr.b[i];
    }
    partials[base + 9u] = t.jtr.c.x;
    partials[base + 10u] = t.jtr.c.y;
    put_row(base, 0u, 0u, t.aa0, 4u);
    put_row(base, 1u, 1u, vec4<f32>(t.aa1, 0.0), 3u);
    put_row(base, 2u, 2u, vec4<f32>(t.aa2, 0.0, 0.0), 2u);
    put_row(base, 3u, 3u, vec4<f32>(t.aa3), 1u);
    for (var i = 0u; i < 4u; i++) {
        put_row(base, i, 4u, transpose(t.ab)[i], 4u);
        put_row(base, i, 8u, vec4<f32>(transpose(t.ac)[i], 0.0, 0.0), 2u);
    }
    put_row(base, 4u, 4u, t.bb0, 4u);
    put_row(base, 5u, 5u, vec4<f32>(t.bb1, 0.0), 3u);
    put_row(base, 6u, 6u, vec4<f32>(t.bb2, 0.0, 0.0), 2u);
    put_row(base, 7u, 7u, vec4<f32>(t.bb3), 1u);
    for (var i = 0u; i < 4u; i++) {
        put_row(base, 4u + i, 8u, vec4<f32>(transpose(t.bc)[i], 0.0, 0.0), 2u);
    }
    put_row(base, 8u, 8u, vec4<f32>(t.cc0, 0.0, 0.0), 2u);
    put_row(base, 9u, 9u, vec4<f32>(t.cc1), 1u);
}

@compute @workgroup_size(64)
fn tile_sums(@builtin(global_invocation_id) gid: vec3<u32>) {
    let item = gid.x + gid.y * 65535u * 64u;
    let tile_index = item / 3u;
    let channel = item % 3u;
    if (tile_index >= u.tiles) {
        return;
    }
    let tile = tiles[tile_index];
    let p = load_params(tile.cluster * 3u + channel);
    var acc = zero_sums();
    // Tiles are whole multiples of 4 samples (the job is padded with zero samples, which
    // add exactly 0). Four samples are summed before they touch the accumulators: on SIMD
    // CPU drivers every accumulator update inside a loop is a masked read-modify-write.
    for (var s = tile.start; s < tile.start + tile.count; s += 4u) {
        let q01 = add_sums(sample_sums(p, fetch_sample(s), channel), sample_sums(p, fetch_sample(s + 1u), channel));
        let q23 = add_sums(sample_sums(p, fetch_sample(s + 2u), channel), sample_sums(p, fetch_sample(s + 3u), channel));
        acc = add_sums(acc, add_sums(q01, q23));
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
    var total = 0.0;
    for (var t = cluster_tiles[cluster]; t < cluster_tiles[cluster + 1u]; t++) {
        total += partials[(t * 3u + channel) * SUMS + value];
    }
    sums[item] = total;
}
