//! Host side of `shaders/lm_normal_equations.wgsl`: tiles of the data set's samples in
//! place or of member runs, `tile_sums` and `reduce_tiles`, and only the small
//! per-cluster sums read back.

use crate::backend::gpu::dispatch::params_words;
use crate::backend::gpu::resident::SampleTexture;
use crate::backend::gpu::GpuBackend;
use crate::backend::layout::{GpuTile, GpuUniforms, SAMPLE_STEP};
use crate::backend::ClusterJob;
use crate::math::lm::NormalEquations;
use crate::model::lafortune::MAX_PARAMS;
use crate::model::lumitexels::Lumitexels;

/// Values per (cluster, channel) in `lm_normal_equations`: cost, Jᵀr, JᵀJ upper triangle.
pub(crate) const SUMS: usize = 1 + MAX_PARAMS + MAX_PARAMS * (MAX_PARAMS + 1) / 2;

/// Most samples per tile of `lm_normal_equations` (one thread per tile and channel).
pub(crate) const TILE_SAMPLES: usize = 1024;

/// Tiles a job aims for at least: small jobs get shorter tiles (down to
/// [`MIN_TILE_SAMPLES`]) so that their few workgroups spread evenly over the cores, but
/// not so short that summing the tiles' partials costs more than it saves.
pub(crate) const TARGET_TILES: usize = 2048;

pub(crate) const MIN_TILE_SAMPLES: usize = 512;

/// Tiles per `lm_normal_equations` batch: `reduce_tiles` loops over a cluster's tiles,
/// which must stay under [`LOOP_LIMIT`].
pub(crate) const MAX_BATCH_TILES: usize = 32768;

/// Mean samples a contiguous range of a job's lumitexels must reach for its tiles to read
/// the data set's samples in place rather than member runs (a masked last step costs at
/// most SAMPLE_STEP - 1 samples a range).
pub(crate) const MIN_IN_PLACE_RUN: usize = 64;

/// The sample ranges of `list`'s lumitexels, consecutive ones merged.
fn sample_ranges(data: &Lumitexels, list: &[u32]) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for &t in list {
        let r = data.range(t as usize);
        if r.is_empty() {
            continue;
        }
        match out.last_mut() {
            Some(last) if last.1 == r.start => last.1 = r.end,
            _ => out.push((r.start, r.end)),
        }
    }
    out
}

/// Samples per tile for a job of `job_samples`: see [`TARGET_TILES`].
fn tile_samples_for(job_samples: usize) -> usize {
    (job_samples / TARGET_TILES)
        .next_multiple_of(SAMPLE_STEP)
        .clamp(MIN_TILE_SAMPLES, TILE_SAMPLES)
}

/// `tiles` of one texture (sorted by cluster) as batches under [`MAX_BATCH_TILES`], each
/// with its clusters' first tiles.
fn push_batches<'a>(
    batches: &mut Vec<(&'a SampleTexture, Vec<GpuTile>, Vec<u32>)>,
    texture: &'a SampleTexture,
    tiles: Vec<GpuTile>,
    clusters: usize,
) {
    for batch in tiles.chunks(MAX_BATCH_TILES) {
        let mut cluster_tiles = vec![0u32; clusters + 1];
        for t in batch {
            cluster_tiles[t.cluster as usize + 1] += 1;
        }
        for k in 0..clusters {
            cluster_tiles[k + 1] += cluster_tiles[k];
        }
        batches.push((texture, batch.to_vec(), cluster_tiles));
    }
}

pub(crate) fn lm_normal_equations(
    gpu: &GpuBackend,
    data: &Lumitexels,
    job: &ClusterJob,
) -> Vec<[NormalEquations; 3]> {
    let clusters = job.params.len();
    let lobes = job.params.first().map_or(0, |p| p[0].variant());
    // Each cluster's member list, in job order; clusters with the same list (the
    // starts of one cluster) share one upload.
    let mut lists: Vec<Vec<u32>> = vec![Vec::new(); clusters];
    for (&t, &c) in job.texels.iter().zip(job.cluster) {
        lists[c as usize].push(t);
    }
    // A cluster's samples as contiguous ranges of the data set's own (consecutive member
    // lumitexels merged). Where they are long, or every cluster is one lumitexel (the
    // per-texel gradients of a split), tiles read the data set's samples in place (last
    // step masked): no member runs to make, which on lavapipe took a fifth of the
    // clustering's LM time. Scattered members (short ranges) get member runs instead,
    // whose tiles are full.
    let ranges: Vec<Vec<(usize, usize)>> = lists.iter().map(|l| sample_ranges(data, l)).collect();
    let range_count: usize = ranges.iter().map(Vec::len).sum();
    let range_samples: usize = ranges.iter().flatten().map(|(a, b)| b - a).sum();
    let in_place = lists.iter().all(|l| l.len() <= 1)
        || range_samples >= MIN_IN_PLACE_RUN * range_count.max(1);
    let resident = in_place.then(|| gpu.ensure_uploaded(data));
    let mut members = None;
    let mut batches = Vec::new();
    // Real samples per cluster (what enters its sums).
    let mut cluster_samples = vec![0u64; clusters];
    if let Some(up) = &resident {
        let tile_samples = tile_samples_for(range_samples);
        let mut tiles_of: Vec<Vec<GpuTile>> = vec![Vec::new(); up.chunks.len()];
        for (c, cluster_ranges) in ranges.iter().enumerate() {
            for &(start, end) in cluster_ranges {
                cluster_samples[c] += (end - start) as u64;
                let mut s = start;
                while s < end {
                    let k = up.chunks.partition_point(|ch| ch.base + ch.len <= s);
                    let chunk = &up.chunks[k];
                    let count = (end.min(chunk.base + chunk.len) - s).min(tile_samples);
                    // In cluster order, as reduce_tiles expects.
                    tiles_of[k].push(GpuTile {
                        cluster: c as u32,
                        start: (s - chunk.base) as u32,
                        count: count as u32,
                        pad: 0,
                    });
                    s += count;
                }
            }
        }
        for (chunk, mut tiles) in up.chunks.iter().zip(tiles_of) {
            // Ranges have any length: within a cluster, tiles of like length side by side
            // keep a SIMD group's loops even (unsorted, the LM passes took 30% longer).
            tiles.sort_by_key(|t| (t.cluster, t.count));
            push_batches(&mut batches, &chunk.samples, tiles, clusters);
        }
    } else {
        let mut distinct: Vec<&[u32]> = Vec::new();
        let mut users: Vec<Vec<usize>> = Vec::new();
        let mut by_key = std::collections::HashMap::new();
        for (c, list) in lists.iter().enumerate() {
            let d = *by_key.entry(list.as_slice()).or_insert_with(|| {
                distinct.push(list);
                users.push(Vec::new());
                distinct.len() - 1
            });
            users[d].push(c);
        }
        members = Some(gpu.ensure_members(data, &distinct));
        let (cache, found) = members.as_ref().expect("just made");
        // Tiles per texture: every cluster using a list gets its own tiles over the list's
        // run, cut at texture boundaries; sorted by cluster, as reduce_tiles expects, and
        // in batches under the loop limit.
        let per_texture = gpu.max_chunk_samples();
        let job_samples: usize = found
            .iter()
            .zip(&users)
            .map(|(&(u, r), users)| cache.uploads[u].runs[r].len * users.len())
            .sum();
        let tile_samples = tile_samples_for(job_samples);
        let mut tiles_of: std::collections::BTreeMap<(usize, usize), Vec<GpuTile>> =
            Default::default();
        for (d, &(u, r)) in found.iter().enumerate() {
            let run = &cache.uploads[u].runs[r];
            for &cluster in &users[d] {
                cluster_samples[cluster] = run.samples;
                let mut s = run.start;
                while s < run.start + run.len {
                    let texture = s / per_texture;
                    let end = (run.start + run.len).min((texture + 1) * per_texture);
                    let count = (end - s).min(tile_samples);
                    tiles_of.entry((u, texture)).or_default().push(GpuTile {
                        cluster: cluster as u32,
                        start: (s - texture * per_texture) as u32,
                        count: count as u32,
                        pad: 0,
                    });
                    s += count;
                }
            }
        }
        for ((u, texture), mut tiles) in tiles_of {
            tiles.sort_by_key(|t| t.cluster);
            push_batches(
                &mut batches,
                &cache.uploads[u].textures[texture],
                tiles,
                clusters,
            );
        }
    }
    let mut totals = vec![[NormalEquations::default(); 3]; clusters];
    let params = gpu.storage("params", bytemuck::cast_slice(&params_words(job.params)));
    let masks: Vec<u32> = (0..clusters)
        .map(|c| {
            let wanted = job.wanted(c);
            (0..3).filter(|&ch| wanted[ch]).map(|ch| 1u32 << ch).sum()
        })
        .collect();
    let masks = gpu.storage("channel masks", bytemuck::cast_slice(&masks));
    let kernels = gpu.kernels(lobes);
    let words = clusters * 3 * SUMS;
    // A batch where no cluster has more than one tile (per-texel jobs) needs no second
    // pass: its tile partials are the sums. Each batch's results get an aligned region
    // of one buffer per submission, read back once.
    let align = (gpu.ctx.limits.min_storage_buffer_offset_alignment as usize / 4).max(1);
    let region = |tiles: &[GpuTile], cluster_tiles: &[u32]| {
        let direct = cluster_tiles.windows(2).all(|w| w[1] - w[0] <= 1);
        let len = if direct {
            tiles.len() * 3 * SUMS
        } else {
            words
        };
        (direct, len.next_multiple_of(align))
    };
    let mut next = 0;
    while next < batches.len() {
        // As many batches as one buffer binding holds.
        let mut end = next;
        let mut total = 0;
        while end < batches.len() {
            let (_, len) = region(&batches[end].1, &batches[end].2);
            if end > next && total + len > gpu.max_words() {
                break;
            }
            total += len;
            end += 1;
        }
        let results = gpu.output("sums", total);
        let mut encoder = gpu.encoder();
        let mut keep_alive = Vec::new();
        let mut offset = 0;
        let mut layout = Vec::new();
        for (texture, tiles, cluster_tiles) in &batches[next..end] {
            let (direct, len) = region(tiles, cluster_tiles);
            let uniforms = gpu.uniform(GpuUniforms {
                a: lobes as u32,
                b: tiles.len() as u32,
                c: clusters as u32,
                pad: 0,
            });
            let tiles_buffer = gpu.storage("tiles", bytemuck::cast_slice(tiles));
            let cluster_tiles_buffer =
                gpu.storage("cluster tiles", bytemuck::cast_slice(cluster_tiles));
            let partials = (!direct).then(|| gpu.output("partials", tiles.len() * 3 * SUMS));
            let at = |len: usize| {
                wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &results,
                    offset: (offset * 4) as u64,
                    size: std::num::NonZeroU64::new((len.max(1) * 4) as u64),
                })
            };
            gpu.dispatch(
                &kernels.tile_sums,
                &[
                    uniforms.as_entire_binding(),
                    wgpu::BindingResource::TextureView(&texture.view),
                    params.as_entire_binding(),
                    tiles_buffer.as_entire_binding(),
                    match &partials {
                        Some(p) => p.as_entire_binding(),
                        None => at(tiles.len() * 3 * SUMS),
                    },
                    masks.as_entire_binding(),
                ],
                tiles.len() * 3,
                &mut encoder,
            );
            if let Some(partials) = &partials {
                gpu.dispatch(
                    &kernels.reduce_tiles,
                    &[
                        uniforms.as_entire_binding(),
                        partials.as_entire_binding(),
                        cluster_tiles_buffer.as_entire_binding(),
                        at(words),
                    ],
                    words,
                    &mut encoder,
                );
            }
            layout.push((offset, direct, tiles, cluster_tiles));
            offset += len;
            keep_alive.push((uniforms, tiles_buffer, cluster_tiles_buffer, partials));
        }
        let values = gpu.read_back(encoder, &results, total);
        drop(keep_alive);
        let mut add = |cluster: usize, v: &[f32]| {
            for (ch, v) in v.chunks(SUMS).enumerate() {
                let ne = &mut totals[cluster][ch];
                ne.cost += v[0] as f64;
                for i in 0..MAX_PARAMS {
                    ne.jtr[i] += v[1 + i] as f64;
                    for j in i..MAX_PARAMS {
                        let idx = 1 + MAX_PARAMS + i * MAX_PARAMS - i * (i + 1) / 2 + j;
                        ne.jtj[i][j] += v[idx] as f64;
                    }
                }
            }
        };
        for (offset, direct, tiles, cluster_tiles) in layout {
            if direct {
                for (i, t) in tiles.iter().enumerate() {
                    let at = offset + i * 3 * SUMS;
                    add(t.cluster as usize, &values[at..at + 3 * SUMS]);
                }
            } else {
                for k in 0..clusters {
                    if cluster_tiles[k + 1] > cluster_tiles[k] {
                        let at = offset + k * 3 * SUMS;
                        add(k, &values[at..at + 3 * SUMS]);
                    }
                }
            }
        }
        next = end;
    }
    drop(members);
    drop(resident);
    for (k, ne3) in totals.iter_mut().enumerate() {
        for (ne, wanted) in ne3.iter_mut().zip(job.wanted(k)) {
            ne.samples = if wanted { cluster_samples[k] } else { 0 };
            ne.symmetrise();
        }
    }
    totals
}
