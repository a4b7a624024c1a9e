//! The GPU backend (wgpu): the bulk questions of [`crate::backend::Backend`] answered by
//! WGSL compute kernels, one file per stage in `shaders/`, each mirroring the CPU reference
//! function of the same name in `src/backend/cpu.rs`.
//!
//! Samples live in `rgba32float` textures, 32 bytes per sample (`cos_i`, `cos_o`, `cos_io`,
//! the lumitexel's weight, RGB): on llvmpipe (lavapipe) a texture fetch is a vector gather,
//! while a storage-buffer load with a per-invocation index is a scalar loop over the SIMD
//! lanes with a bounds check each, several times slower. The lumitexels are uploaded once
//! per data set and reused by `texel_errors` and `projection`; for LM each cluster's member
//! list is uploaded once as a contiguous run and reused by every iteration of every start,
//! so a tile is a contiguous run. Textures are split into chunks at lumitexel boundaries
//! within the adapter's texture limits, dispatches use a second grid dimension beyond 65535
//! workgroups, and only the small per-cluster sums come back from `lm_normal_equations`.

use crate::backend::gpu::dispatch::params_words;
use crate::backend::gpu::resident::DeviceSamples;
use crate::backend::gpu::GpuBackend;
use crate::model::lafortune::ClusterParams;
use crate::model::lumitexels::Lumitexels;

/// Samples per segment of `texel_errors` (one loop iteration each).
pub(crate) const SEGMENT_SAMPLES: u32 = 16384;

pub(crate) fn texel_errors(
    gpu: &GpuBackend,
    data: &Lumitexels,
    texels: &[u32],
    candidates: &[ClusterParams],
) -> Vec<f64> {
    let k = candidates.len();
    let mut out = vec![0.0; texels.len() * k];
    if k == 0 || texels.is_empty() {
        return out;
    }
    let lobes = candidates[0][0].lobes;
    let guard = gpu.ensure_uploaded(data);
    let up: &DeviceSamples = &guard;
    let params = gpu.storage("params", bytemuck::cast_slice(&params_words(candidates)));
    let per_chunk = GpuBackend::pieces(up, data, texels, SEGMENT_SAMPLES as usize);
    gpu.run_pieces(
        &gpu.kernels[lobes].texel_errors,
        up,
        &per_chunk,
        lobes,
        k,
        &params,
        k,
        k,
        None,
        |j, values| {
            for (o, v) in out[j * k..(j + 1) * k].iter_mut().zip(values) {
                *o += *v as f64;
            }
        },
    );
    crate::backend::divide_by_sample_counts(&mut out, data, texels, k);
    out
}
