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

use bytemuck::{Pod, Zeroable};

use crate::model::lumitexels::Lumitexels;

/// One sample as the kernels read it (`Sample` in shaders/lafortune.wgsl): two
/// `rgba32float` texels.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuSample {
    pub cos_i: f32,
    pub cos_o: f32,
    pub cos_io: f32,
    /// 1 / (samples of its lumitexel).
    pub weight: f32,
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub pad: f32,
}

/// Samples per texture row (`SAMPLES_PER_ROW` in shaders/lafortune.wgsl): 8192 texels,
/// the smallest `max_texture_dimension_2d` wgpu allows.
pub const SAMPLES_PER_ROW: usize = 4096;

/// A run of samples of one cluster (`Tile` in shaders/lm_normal_equations.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuTile {
    pub cluster: u32,
    pub start: u32,
    pub count: u32,
    pub pad: u32,
}

/// A run of consecutive samples of one lumitexel (`Segment` in shaders/texel_errors.wgsl
/// and shaders/projection.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuSegment {
    pub start: u32,
    pub count: u32,
}

/// One copy of `gather_samples` (`GatherSegment` in shaders/gather_samples.wgsl): `count`
/// samples from `source` in a chunk of the data set to `destination` in an output piece;
/// `work` is the running total of the dispatch's earlier segments.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct GatherSegment {
    pub work: u32,
    pub source: u32,
    pub destination: u32,
    pub count: u32,
    /// `gather_normal_samples`: the segment's texel frame.
    pub frame: u32,
    pub pad: [u32; 3],
}

/// Every kernel's uniforms: four u32 (names differ per stage).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuUniforms {
    pub a: u32,
    pub b: u32,
    pub c: u32,
    pub pad: u32,
}

/// llvmpipe (lavapipe) ends any shader loop after 65535 iterations, counted over the
/// whole invocation: every kernel bounds its loops well below that.
pub const LOOP_LIMIT: usize = 65535;

/// Samples `tile_sums` takes per loop iteration: tiles are multiples of it.
pub(crate) const SAMPLE_STEP: usize = 8;

pub(crate) fn gpu_sample(data: &Lumitexels, s: usize, weight: f32) -> GpuSample {
    GpuSample {
        cos_i: data.cos_i[s],
        cos_o: data.cos_o[s],
        cos_io: data.cos_io[s],
        weight,
        r: data.r[s][0],
        g: data.r[s][1],
        b: data.r[s][2],
        pad: 0.0,
    }
}
