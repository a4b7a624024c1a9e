//! The GPU backend (wgpu): the bulk questions of [`crate::backend::Backend`] answered by
//! WGSL compute kernels, one file per stage in `shaders/`, each mirroring the CPU reference
//! function of the same name in `src/backend/cpu/`.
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

use std::sync::{Mutex, OnceLock};

use crate::backend::gpu::device::{GpuContext, GpuOptions};
use crate::backend::gpu::dispatch::{kernel, shader_module, Kernel};
use crate::backend::gpu::resident::MemberCache;
use crate::backend::{Backend, ClusterJob, ProjectionSystems, ProjectionWeights};
use crate::math::lm::NormalEquations;
use crate::model::lafortune::ClusterParams;
use crate::model::lumitexels::Lumitexels;

pub mod depth;
pub mod device;
pub mod dispatch;
pub mod gather_samples;
pub mod lm_normal_equations;
pub mod normal_fit;
pub mod projection;
pub mod relit;
pub mod resample_image;
pub mod resident;
pub mod shaders;
pub mod silhouette;
pub mod texel_errors;

/// The shader modules the per-variant [`Kernels`] are compiled from.
pub(crate) struct KernelModules {
    lm: wgpu::ShaderModule,
    errors: wgpu::ShaderModule,
    projection: wgpu::ShaderModule,
}

/// The kernels for one shader variant (the `LOBES` and `GGX` overrides of the shaders:
/// [`crate::model::lafortune::ChannelParams::variant`]).
pub(crate) struct Kernels {
    pub(crate) tile_sums: Kernel,
    pub(crate) reduce_tiles: Kernel,
    pub(crate) texel_errors: Kernel,
    pub(crate) projection: Kernel,
    pub(crate) projection_wide: Kernel,
    pub(crate) projection_nnls: Kernel,
}

/// The GPU backend.
pub struct GpuBackend {
    pub ctx: std::sync::Arc<GpuContext>,
    /// Index = variant (0..=MAX_LOBES + 1), each compiled on first use ([`GpuBackend::kernels`]).
    kernels: Vec<OnceLock<Kernels>>,
    kernel_modules: KernelModules,
    pub(crate) members: Mutex<MemberCache>,
    /// Where `projection_weights` solves the NNLS (see [`GpuOptions::solve_projection_on_gpu`]).
    pub solve_projection_on_gpu: bool,
    pub(crate) normal_fit: normal_fit::NormalFitKernels,
    pub(crate) gather: Kernel,
    pub(crate) gather_normal: Kernel,
    pub(crate) relit: Kernel,
    /// Derive samples on the device (see [`GpuOptions::samples_on_device`]).
    pub samples_on_device: bool,
    /// Most texture rows per sample chunk (default 8192: 1 GiB) and per gather output
    /// piece (default: what one storage binding holds). Tests lower them to cross the
    /// boundaries with small data.
    pub max_chunk_rows: usize,
    pub max_gather_piece_rows: usize,
    /// Sample bytes uploaded from the host so far (see [`GpuBackend::host_sample_bytes`]).
    pub(crate) host_sample_bytes: std::sync::atomic::AtomicU64,
    /// Time spent making member runs, and their samples (see [`GpuBackend::member_uploads`]).
    pub(crate) member_upload_nanos: std::sync::atomic::AtomicU64,
    pub(crate) member_upload_samples: std::sync::atomic::AtomicU64,
}

impl Kernels {
    fn new(device: &wgpu::Device, m: &KernelModules, variant: usize) -> Kernels {
        use dispatch::Slot::*;
        let per_item = [(0, Uniform), (1, Samples), (2, Read), (3, Read), (4, Write)];
        Kernels {
            tile_sums: kernel(
                device,
                &m.lm,
                "tile_sums",
                &[
                    (0, Uniform),
                    (1, Samples),
                    (2, Read),
                    (3, Read),
                    (4, Write),
                    (7, Read),
                ],
                variant,
            ),
            reduce_tiles: kernel(
                device,
                &m.lm,
                "reduce_tiles",
                &[(0, Uniform), (4, Write), (5, Read), (6, Write)],
                variant,
            ),
            texel_errors: kernel(device, &m.errors, "texel_errors", &per_item, variant),
            projection: kernel(device, &m.projection, "projection", &per_item, variant),
            projection_wide: kernel(device, &m.projection, "projection_wide", &per_item, variant),
            projection_nnls: kernel(
                device,
                &m.projection,
                "projection_nnls",
                &[
                    (0, Uniform),
                    (1, Samples),
                    (2, Read),
                    (3, Read),
                    (4, Write),
                    (5, Read),
                ],
                variant,
            ),
        }
    }
}

impl GpuBackend {
    /// The kernels of one shader variant, compiled the first time they are asked for.
    pub(crate) fn kernels(&self, variant: usize) -> &Kernels {
        self.kernels[variant]
            .get_or_init(|| Kernels::new(&self.ctx.device, &self.kernel_modules, variant))
    }

    /// The backend on `ctx` with the default [`GpuOptions`].
    pub fn new(ctx: impl Into<std::sync::Arc<GpuContext>>) -> GpuBackend {
        GpuBackend::with_options(ctx, GpuOptions::default())
    }

    pub fn with_options(
        ctx: impl Into<std::sync::Arc<GpuContext>>,
        options: GpuOptions,
    ) -> GpuBackend {
        let ctx = ctx.into();
        let device = &ctx.device;
        let stages = shaders::stages();
        let module = |name: &str| shader_module(device, &stages, name);
        let kernel_modules = KernelModules {
            lm: module("lm_normal_equations"),
            errors: module("texel_errors"),
            projection: module("projection"),
        };
        use dispatch::Slot::*;
        // Compiled on first use: a fit needs one or two of the variants, and each costs
        // start-up time (on lavapipe about 0.06 s a variant for the six pipelines).
        let kernels = (0..=crate::model::lafortune::MAX_LOBES + 1)
            .map(|_| OnceLock::new())
            .collect();
        let gather = kernel(
            device,
            &module("gather_samples"),
            "gather_samples",
            &[(0, Uniform), (1, Samples), (3, Read), (4, Write)],
            0,
        );
        let gather_normal = kernel(
            device,
            &module("gather_samples"),
            "gather_normal_samples",
            &[
                (0, Uniform),
                (1, Samples),
                (3, Read),
                (4, Write),
                (5, Read),
                (6, Samples),
            ],
            0,
        );
        let relit = kernel(
            device,
            &module("relit"),
            "relit",
            &[
                (0, Uniform),
                (1, Samples),
                (3, Samples),
                (4, Write),
                (5, Read),
                (6, Read),
            ],
            0,
        );
        GpuBackend {
            normal_fit: normal_fit::NormalFitKernels::new(device),
            gather,
            gather_normal,
            relit,
            samples_on_device: options.samples_on_device,
            host_sample_bytes: Default::default(),
            member_upload_nanos: Default::default(),
            member_upload_samples: Default::default(),
            max_chunk_rows: 8192,
            max_gather_piece_rows: usize::MAX,
            kernels,
            kernel_modules,
            members: Mutex::new(MemberCache::default()),
            solve_projection_on_gpu: options.solve_projection_on_gpu,
            ctx,
        }
    }
}

impl GpuBackend {
    /// Sample bytes this backend has uploaded from the host: the data set once (unless
    /// resampling wrote it on the device), member uploads when they are built on the host,
    /// and the normal fit's samples. A GPU fit on GPU visibility with the member gather
    /// keeps the first two at zero.
    pub fn host_sample_bytes(&self) -> u64 {
        self.host_sample_bytes
            .load(std::sync::atomic::Ordering::Relaxed)
    }
}

impl GpuBackend {
    /// LM member runs made so far: (seconds, samples), on the device or the host.
    pub fn member_uploads(&self) -> (f64, u64) {
        use std::sync::atomic::Ordering::Relaxed;
        (
            self.member_upload_nanos.load(Relaxed) as f64 * 1e-9,
            self.member_upload_samples.load(Relaxed),
        )
    }
}

impl Backend for GpuBackend {
    fn name(&self) -> String {
        format!("gpu ({})", self.ctx.adapter.name)
    }

    fn adapter(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.ctx.adapter).ok()
    }

    fn cost_precision(&self) -> f64 {
        // f32 sums over tiles of 1024 samples, tiles summed with compensation, read back
        // as f32: a few f32 ulps, with margin.
        3e-7
    }

    fn lm_normal_equations(
        &self,
        data: &Lumitexels,
        job: &ClusterJob,
    ) -> Vec<[NormalEquations; 3]> {
        lm_normal_equations::lm_normal_equations(self, data, job)
    }

    fn texel_errors(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        candidates: &[ClusterParams],
    ) -> Vec<f64> {
        texel_errors::texel_errors(self, data, texels, candidates)
    }

    fn relit(&self, data: &Lumitexels, normals: &[glam::Vec3]) -> Lumitexels {
        relit::relit(self, data, normals)
    }

    fn release_lm_cache(&self) {
        *self.members.lock().expect("not poisoned") = MemberCache::default();
    }

    fn normal_fit(
        &self,
        problems: &crate::backend::normal_problems::NormalProblems,
        basis: &[ClusterParams],
        options: &crate::backend::normal_problems::NormalFitOptions,
    ) -> Vec<crate::backend::normal_problems::NormalResult> {
        normal_fit::normal_fit(self, problems, basis, options).0
    }

    fn projection(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
    ) -> ProjectionSystems {
        projection::projection(self, data, texels, basis)
    }

    fn projection_weights(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
        nearest: &[u32],
    ) -> ProjectionWeights {
        projection::projection_weights(self, data, texels, basis, nearest)
    }
}
