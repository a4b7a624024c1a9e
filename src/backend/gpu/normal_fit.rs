//! The `normal_fit` kernel (shaders/normal_fit.wgsl): every texel's normal LM in one GPU
//! thread, mirroring the CPU reference [`crate::backend::cpu::normal_fit::normal_fit`].
//!
//! Samples go in `rgba32float` textures of the same 32-byte layout as the other kernels
//! (texture fetches are vector gathers on llvmpipe), batched so a texture stays within
//! the chunk limit; texels go in a storage buffer with their blend weights, and one
//! 32-byte result per texel comes back. The basis BRDFs go in a uniform buffer (see
//! [`NORMAL_FIT_MAX_BASIS`]). A texel whose loops would pass llvmpipe's
//! 65535-iteration limit ((iterations + 2 + 8 × rings) × samples × basis), or a basis
//! of more than [`NORMAL_FIT_MAX_BASIS`] BRDFs, is fitted by the CPU reference instead
//! (counted in [`GpuNormalFit::cpu_texels`]).

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use crate::backend::gpu::dispatch::{kernel, Kernel, Slot};
use crate::backend::gpu::GpuBackend;
use crate::backend::layout::{GpuSample, LOOP_LIMIT};
use crate::backend::normal_problems::{NormalFitOptions, NormalProblems, NormalResult};
use crate::model::lafortune::ClusterParams;

/// Basis BRDFs the kernel holds (`MAX_BASIS` in shaders/normal_fit.wgsl): their
/// parameters sit in a fixed-size uniform array, and each thread keeps its texel's
/// weights in a private one. Problems with more are fitted by the CPU reference.
pub const NORMAL_FIT_MAX_BASIS: usize = 16;

/// Most samples one batch of problems gathers on the device (128 MiB): a batch of a
/// texture's size held a big scan's problems whole there once more (30M samples: 1 GB,
/// host memory on lavapipe); texels are independent, so batches change no result.
const NORMAL_FIT_BATCH_SAMPLES: usize = 1 << 22;

/// The kernel's uniforms (`Uniforms` in shaders/normal_fit.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct NormalFitUniforms {
    pub basis: u32,
    pub texels: u32,
    pub max_iterations: u32,
    pub pad: u32,
    pub gradient_tolerance: f32,
    pub parameter_tolerance: f32,
    pub function_tolerance: f32,
    pub initial_trust_region_radius: f32,
    pub min_trust_region_radius: f32,
    pub max_trust_region_radius: f32,
    pub min_diagonal: f32,
    pub max_diagonal: f32,
    pub min_relative_decrease: f32,
    pub cost_precision: f32,
    pub max_tilt: f32,
    /// The search step in radians, and the rings.
    pub search_step: f32,
    pub search_rings: u32,
    pub pad3: [u32; 3],
}

/// One pipeline per shader variant (the `LOBES` and `GGX` overrides), compiled on
/// first use like the backend's other kernels.
pub struct NormalFitKernels {
    module: wgpu::ShaderModule,
    kernels: Vec<std::sync::OnceLock<Kernel>>,
}

impl NormalFitKernels {
    pub fn new(device: &wgpu::Device) -> NormalFitKernels {
        let module = crate::backend::gpu::dispatch::shader_module(
            device,
            &super::shaders::stages(),
            "normal_fit",
        );
        NormalFitKernels {
            module,
            kernels: (0..=crate::model::lafortune::MAX_LOBES + 1)
                .map(|_| std::sync::OnceLock::new())
                .collect(),
        }
    }

    fn get(&self, device: &wgpu::Device, variant: usize) -> &Kernel {
        self.kernels[variant].get_or_init(|| {
            use Slot::*;
            let slots = [
                (0, Uniform),
                (1, Samples),
                (2, Uniform),
                (3, Read),
                (4, Read),
                (5, Write),
            ];
            kernel(device, &self.module, "normal_fit", &slots, variant)
        })
    }
}

/// What a GPU normal fit did besides its results.
#[derive(Clone, Copy, Debug, Default)]
pub struct GpuNormalFit {
    /// Texels too long for the kernel's loop limit, fitted on the CPU.
    pub cpu_texels: usize,
    pub batches: usize,
}

/// Run the kernel over all problems (see the module documentation).
pub fn normal_fit(
    gpu: &GpuBackend,
    problems: &NormalProblems,
    basis: &[ClusterParams],
    options: &NormalFitOptions,
) -> (Vec<NormalResult>, GpuNormalFit) {
    let mut results = vec![NormalResult::zeroed(); problems.len()];
    let mut info = GpuNormalFit::default();
    if problems.is_empty() {
        return (results, info);
    }
    let k = problems.k;
    let lobes = basis.first().map_or(0, |p| p[0].variant());
    // The search's costs, the sums at its best, then one pass per iteration.
    let passes = options.lm.max_iterations + 2 + 8 * options.search_rings;
    let max_samples = LOOP_LIMIT / 2 / (passes * k.max(1));
    let (on_gpu, on_cpu): (Vec<usize>, Vec<usize>) = (0..problems.len()).partition(|&i| {
        k <= NORMAL_FIT_MAX_BASIS && (problems.entries[i].count as usize) <= max_samples
    });
    info.cpu_texels = on_cpu.len();
    for &i in &on_cpu {
        results[i] = crate::backend::cpu::normal_fit::normal_fit_texel(problems, i, basis, options);
    }
    if on_gpu.is_empty() {
        return (results, info);
    }
    // Three vectors per (BRDF, channel) in a fixed-size uniform array (MAX_BASIS in
    // shaders/normal_fit.wgsl).
    let mut params = vec![0f32; NORMAL_FIT_MAX_BASIS * 3 * 12];
    for (set, words) in params
        .chunks_mut(12)
        .zip(crate::backend::gpu::dispatch::params_words(basis).chunks(10))
    {
        set[..10].copy_from_slice(words);
    }
    let params = gpu
        .ctx
        .device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("normal_fit params"),
            contents: bytemuck::cast_slice(&params),
            usage: wgpu::BufferUsages::UNIFORM,
        });
    let o = &options.lm;
    let max_texels = (gpu.max_words() / 8).min(1 << 20);
    let max_batch_samples = gpu.max_chunk_samples().min(NORMAL_FIT_BATCH_SAMPLES);
    let mut batch: Vec<usize> = Vec::new();
    let mut batch_samples = 0usize;
    let mut flush = |batch: &mut Vec<usize>, results: &mut Vec<NormalResult>| {
        if batch.is_empty() {
            return;
        }
        info.batches += 1;
        // The batch's samples contiguous, its texels pointing into them: made on the
        // device from the data set there when it is (gather_normal_samples), else
        // uploaded from the problems.
        let resident = problems
            .source
            .as_ref()
            .filter(|_| gpu.samples_on_device)
            .and_then(|source| Some((source, gpu.resident_with_extras(&source.device)?)));
        let mut samples: Vec<GpuSample> = Vec::new();
        let mut copies = Vec::new();
        let mut frames: Vec<[[f32; 4]; 3]> = Vec::new();
        let mut batch_len = 0usize;
        let mut entries = Vec::with_capacity(batch.len());
        let mut weights = Vec::with_capacity(batch.len() * k);
        for &i in batch.iter() {
            let mut e = problems.entries[i];
            let from = e.start as usize;
            let to = from + e.count as usize;
            e.start = batch_len as u32;
            match &resident {
                Some((source, _)) => {
                    let runs = source.run_offsets[i] as usize..source.run_offsets[i + 1] as usize;
                    let mut at = batch_len;
                    for &[first, count] in &source.runs[runs] {
                        copies.push((at, first as usize, count as usize, frames.len() as u32));
                        at += count as usize;
                    }
                    debug_assert_eq!(at - batch_len, e.count as usize, "runs cover the samples");
                    frames.push(source.frames[i]);
                }
                None => samples.extend_from_slice(bytemuck::cast_slice::<_, GpuSample>(
                    &problems.samples[from..to],
                )),
            }
            batch_len += e.count as usize;
            entries.push(e);
            weights.extend_from_slice(&problems.weights[i * k..(i + 1) * k]);
        }
        let uniforms = NormalFitUniforms {
            basis: k as u32,
            texels: entries.len() as u32,
            max_iterations: o.max_iterations as u32,
            pad: 0,
            gradient_tolerance: o.gradient_tolerance as f32,
            parameter_tolerance: o.parameter_tolerance as f32,
            function_tolerance: o.function_tolerance as f32,
            initial_trust_region_radius: o.initial_trust_region_radius as f32,
            min_trust_region_radius: o.min_trust_region_radius as f32,
            max_trust_region_radius: o.max_trust_region_radius as f32,
            min_diagonal: o.min_diagonal as f32,
            max_diagonal: o.max_diagonal as f32,
            min_relative_decrease: o.min_relative_decrease as f32,
            cost_precision: o.cost_precision as f32,
            max_tilt: options.max_tilt_degrees.to_radians().tan() as f32,
            search_step: options.search_step_degrees.to_radians() as f32,
            search_rings: options.search_rings as u32,
            pad3: [0; 3],
        };
        let uniforms = gpu
            .ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("normal_fit uniforms"),
                contents: bytemuck::bytes_of(&uniforms),
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let texture = match resident {
            Some((_, up)) => {
                let frames = gpu.storage("normal frames", bytemuck::cast_slice(&frames));
                let mut textures = gpu.gather_on_device(&up, &copies, batch_len, Some(&frames));
                debug_assert_eq!(textures.len(), 1, "a batch fits one texture");
                textures.swap_remove(0)
            }
            None => gpu.sample_texture(&samples),
        };
        let texels = gpu.storage("normal texels", bytemuck::cast_slice(&entries));
        let weights = gpu.storage("normal weights", bytemuck::cast_slice(&weights));
        let words = entries.len() * 8;
        let out = gpu.output("normal results", words);
        let mut encoder = gpu.encoder();
        gpu.dispatch(
            gpu.normal_fit.get(&gpu.ctx.device, lobes),
            &[
                uniforms.as_entire_binding(),
                wgpu::BindingResource::TextureView(&texture.view),
                params.as_entire_binding(),
                texels.as_entire_binding(),
                weights.as_entire_binding(),
                out.as_entire_binding(),
            ],
            entries.len(),
            &mut encoder,
        );
        let values = gpu.read_back(encoder, &out, words);
        let got: &[NormalResult] = bytemuck::cast_slice(&values);
        for (&i, r) in batch.iter().zip(got) {
            results[i] = *r;
        }
        batch.clear();
    };
    for &i in &on_gpu {
        let count = problems.entries[i].count as usize;
        if !batch.is_empty()
            && (batch_samples + count > max_batch_samples || batch.len() >= max_texels)
        {
            flush(&mut batch, &mut results);
            batch_samples = 0;
        }
        batch.push(i);
        batch_samples += count;
    }
    flush(&mut batch, &mut results);
    (results, info)
}
