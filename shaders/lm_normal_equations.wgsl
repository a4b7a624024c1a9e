// lm_normal_equations: per cluster and channel, cost, Jᵀr and the upper triangle of JᵀJ
// over all samples of its lumitexels, each sample weighted 1/n_t (the seed's mean per
// lumitexel). Mirrors src/backend/cpu.rs lm_normal_equations.
//
// Pass 1 (tile_sums): one thread per (tile, channel) sums a tile's samples in order.
// Pass 2 (reduce_tiles): one thread per (cluster, channel, value) sums its cluster's tile
// partials in order. No atomics: results are identical from run to run.

// Values per (cluster, channel): cost, Jᵀr (10), JᵀJ upper triangle (55).
const SUMS: u32 = 66u;

struct Uniforms {
    lobes: u32,
    tiles: u32,
    clusters: u32,
    pad: u32,
}

// A run of `count` samples of the job, starting `skip` samples into entry `entry`, all
// of cluster `cluster`.
struct Tile {
    cluster: u32,
    entry: u32,
    skip: u32,
    count: u32,
}

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var<storage, read> samples: array<Sample>;
@group(0) @binding(2) var<storage, read> offsets: array<u32>;
@group(0) @binding(3) var<storage, read> entries: array<u32>;
@group(0) @binding(4) var<storage, read> tiles: array<Tile>;
@group(0) @binding(5) var<storage, read> params: array<f32>;
@group(0) @binding(6) var<storage, read_write> partials: array<f32>;
@group(0) @binding(7) var<storage, read> cluster_tiles: array<u32>;
@group(0) @binding(8) var<storage, read_write> sums: array<f32>;

fn upper_index(i: u32, j: u32) -> u32 {
    // Row-major upper triangle of a 10x10 matrix, i <= j.
    return 11u + i * MAX_PARAMS - (i * (i + 1u)) / 2u + j;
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
    var p: array<f32, 10>;
    for (var i = 0u; i < MAX_PARAMS; i++) {
        p[i] = params[(tile.cluster * 3u + channel) * MAX_PARAMS + i];
    }
    let n = 1u + 3u * LOBES;
    var acc: array<f32, 66>;
    var grad: array<f32, 10>;
    var entry = tile.entry;
    var s = offsets[entries[entry]] + tile.skip;
    var remaining = tile.count;
    while (remaining > 0u) {
        let texel = entries[entry];
        let end = offsets[texel + 1u];
        let weight = 1.0 / f32(end - offsets[texel]);
        let take = min(end - s, remaining);
        for (var k = 0u; k < take; k++) {
            let smp = samples[s + k];
            let g = SampleGeometry(smp.cos_i, smp.cos_o, smp.cos_io);
            let e = model_and_gradient(&p, g, &grad) - sample_value(smp, channel);
            acc[0] += weight * e * e;
            for (var i = 0u; i < n; i++) {
                let wgi = weight * grad[i];
                acc[1u + i] += wgi * e;
                for (var j = i; j < n; j++) {
                    acc[upper_index(i, j)] += wgi * grad[j];
                }
            }
        }
        remaining -= take;
        entry += 1u;
        if (remaining > 0u) {
            s = offsets[entries[entry]];
        }
    }
    let base = (tile_index * 3u + channel) * SUMS;
    for (var v = 0u; v < SUMS; v++) {
        partials[base + v] = acc[v];
    }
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
