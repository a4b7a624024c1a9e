//! Host side of `shaders/texel_errors.wgsl`.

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
    let lobes = candidates[0][0].variant();
    let guard = gpu.ensure_uploaded(data);
    let up: &DeviceSamples = &guard;
    let params = gpu.storage("params", bytemuck::cast_slice(&params_words(candidates)));
    let per_chunk = GpuBackend::pieces(up, data, texels, SEGMENT_SAMPLES as usize);
    gpu.run_pieces(
        &gpu.kernels(lobes).texel_errors,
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
