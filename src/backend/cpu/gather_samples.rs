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

use bytemuck::Zeroable;

use crate::backend::layout::{gpu_sample, GpuSample};
use crate::model::lumitexels::Lumitexels;

/// The CPU reference of `gather_samples` (shaders/gather_samples.wgsl): a member
/// upload's samples, each lumitexel's `count` samples from `source` placed at `destination`
/// with weight `1 / count` (copies are whole lumitexels), zero samples between.
pub fn gather_samples(
    data: &Lumitexels,
    copies: &[(usize, usize, usize)],
    total: usize,
) -> Vec<GpuSample> {
    let mut gathered = vec![GpuSample::zeroed(); total];
    for &(destination, source, count) in copies {
        let weight = 1.0 / count as f32;
        for offset in 0..count {
            gathered[destination + offset] = gpu_sample(data, source + offset, weight);
        }
    }
    gathered
}
