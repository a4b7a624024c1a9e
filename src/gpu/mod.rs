//! The GPU backend (wgpu): the bulk questions of [`crate::backend::Backend`] answered by
//! WGSL compute kernels, one file per stage in `shaders/`, each mirroring the CPU
//! reference function of the same name in `src/backend/cpu.rs`.
//!
//! Samples live in `rgba32float` textures, 32 bytes per sample (`cos_i`, `cos_o`,
//! `cos_io`, the lumitexel's weight, RGB): on llvmpipe (lavapipe) a texture fetch is a
//! vector gather, while a storage-buffer load with a per-invocation index is a scalar loop
//! over the SIMD lanes with a bounds check each, several times slower. The lumitexels are
//! uploaded once per data set and reused by `texel_errors` and `projection`; each LM job
//! (which texels, in which cluster) gets its samples regrouped by cluster once and reused
//! by every iteration, so a tile is a contiguous run. Textures are split into chunks at
//! lumitexel boundaries within the adapter's texture limits, dispatches use a second grid
//! dimension beyond 65535 workgroups, and only the small per-cluster sums come back from
//! `lm_normal_equations`.

pub mod shaders;
pub mod silhouette;

use bytemuck::{Pod, Zeroable};
use std::sync::Mutex;
use wgpu::util::DeviceExt;

use crate::backend::{Backend, ClusterJob, ClusterParams, NormalEquations, ProjectionSystems};
use crate::lafortune::MAX_PARAMS;
use crate::resample::Lumitexels;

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

/// llvmpipe (lavapipe) ends any shader loop after 65535 iterations, counted over the
/// whole invocation: every kernel bounds its loops well below that.
pub const LOOP_LIMIT: usize = 65535;
/// Samples per segment of `texel_errors` (one loop iteration each).
const SEGMENT_SAMPLES: u32 = 16384;

/// Every kernel's uniforms: four u32 (names differ per stage).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuUniforms {
    pub a: u32,
    pub b: u32,
    pub c: u32,
    pub pad: u32,
}

/// Values per (cluster, channel) in `lm_normal_equations`: cost, Jᵀr, JᵀJ upper triangle.
const SUMS: usize = 1 + MAX_PARAMS + MAX_PARAMS * (MAX_PARAMS + 1) / 2;
/// Samples per tile of `lm_normal_equations` (one thread per tile and channel).
const TILE_SAMPLES: u32 = 1024;
/// Samples `tile_sums` takes per loop iteration: tiles are multiples of it.
const SAMPLE_STEP: usize = 8;
/// Tiles per `lm_normal_equations` batch: `reduce_tiles` loops over a cluster's tiles,
/// which must stay under [`LOOP_LIMIT`].
const MAX_BATCH_TILES: usize = 32768;
/// Most basis BRDFs the projection kernel holds (MAX_BASIS in projection.wgsl).
pub const MAX_BASIS: usize = 16;
const WORKGROUP: u32 = 64;

#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter{filter}: install a Vulkan driver (Debian: apt-get install mesa-vulkan-drivers) or use --backend cpu", filter = .0.as_ref().map(|f| format!(" matching \"{f}\"")).unwrap_or_default())]
    NoAdapter(Option<String>),
    #[error("GPU adapter {adapter} allows textures of only {found} texels a side; lumifit needs {needed} (use --backend cpu)")]
    TextureTooSmall {
        adapter: String,
        found: u32,
        needed: u32,
    },
    #[error("cannot open the GPU device {adapter}: {source}")]
    RequestDevice {
        adapter: String,
        #[source]
        source: wgpu::RequestDeviceError,
    },
}

/// What the report says about the adapter.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterReport {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub driver_info: String,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_compute_workgroups_per_dimension: u32,
    pub max_texture_dimension_2d: u32,
}

/// The one GPU context of a run: adapter, device and queue, created once and passed in.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: AdapterReport,
    pub limits: wgpu::Limits,
}

/// Environment variable that picks an adapter by (part of) its name.
pub const ADAPTER_ENV: &str = "LUMIFIT_ADAPTER";

impl GpuContext {
    /// Open the first adapter whose name contains `filter` (case-insensitive; default from
    /// `LUMIFIT_ADAPTER`), preferring real GPUs over software ones.
    pub fn new(filter: Option<&str>) -> Result<GpuContext, GpuError> {
        let filter = filter
            .map(str::to_string)
            .or_else(|| std::env::var(ADAPTER_ENV).ok())
            .filter(|f| !f.is_empty());
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::VULKAN,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN));
        if let Some(f) = &filter {
            let f = f.to_lowercase();
            adapters.retain(|a| a.get_info().name.to_lowercase().contains(&f));
        }
        // Discrete, integrated, virtual, then CPU (lavapipe).
        adapters.sort_by_key(|a| match a.get_info().device_type {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            wgpu::DeviceType::Other => 3,
            wgpu::DeviceType::Cpu => 4,
        });
        let adapter = adapters
            .into_iter()
            .next()
            .ok_or(GpuError::NoAdapter(filter))?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let needed = 2 * SAMPLES_PER_ROW as u32;
        if limits.max_texture_dimension_2d < needed {
            return Err(GpuError::TextureTooSmall {
                adapter: info.name,
                found: limits.max_texture_dimension_2d,
                needed,
            });
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("lumifit"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|source| GpuError::RequestDevice {
            adapter: info.name.clone(),
            source,
        })?;
        Ok(GpuContext {
            device,
            queue,
            adapter: AdapterReport {
                name: info.name.clone(),
                backend: format!("{:?}", info.backend),
                device_type: format!("{:?}", info.device_type),
                driver: info.driver.clone(),
                driver_info: info.driver_info.clone(),
                max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
                max_buffer_size: limits.max_buffer_size,
                max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
                max_texture_dimension_2d: limits.max_texture_dimension_2d,
            },
            limits,
        })
    }
}

struct Kernel {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    /// Binding numbers, in the order `dispatch` gets its resources.
    bindings: Vec<u32>,
}

/// What one binding of a kernel is.
#[derive(Clone, Copy)]
enum Slot {
    Uniform,
    Samples,
    Read,
    Write,
}

/// A kernel with an explicit bind group layout of (binding, slot) pairs.
fn kernel(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    entry: &str,
    slots: &[(u32, Slot)],
    lobes: usize,
) -> Kernel {
    let entries: Vec<wgpu::BindGroupLayoutEntry> = slots
        .iter()
        .map(|&(binding, slot)| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: match slot {
                Slot::Uniform => wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                Slot::Samples => wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Float { filterable: false },
                    view_dimension: wgpu::TextureViewDimension::D2,
                    multisampled: false,
                },
                Slot::Read | Slot::Write => wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage {
                        read_only: matches!(slot, Slot::Read),
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
            },
            count: None,
        })
        .collect();
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(entry),
        entries: &entries,
    });
    let bindings = slots.iter().map(|s| s.0).collect();
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(entry),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(entry),
        layout: Some(&pipeline_layout),
        module,
        entry_point: Some(entry),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants: &[("LOBES", lobes as f64)],
            zero_initialize_workgroup_memory: true,
        },
        cache: None,
    });
    Kernel {
        pipeline,
        layout,
        bindings,
    }
}

/// Samples in an `rgba32float` texture ([`SAMPLES_PER_ROW`] per row).
struct SampleTexture {
    view: wgpu::TextureView,
    _texture: wgpu::Texture,
}

/// A slice of the data set's samples on the GPU: samples `base..base + len`. Chunks cut
/// through lumitexels where they must; every kernel sums a lumitexel's pieces.
struct Chunk {
    base: usize,
    len: usize,
    samples: SampleTexture,
}

struct Uploaded {
    key: (usize, usize, usize, u64),
    chunks: Vec<Chunk>,
}

/// One texture of an LM job's samples, grouped by cluster, and its tiles in batches.
struct JobChunk {
    samples: SampleTexture,
    batches: Vec<JobBatch>,
}

struct JobBatch {
    tiles: wgpu::Buffer,
    tile_count: usize,
    /// Per cluster, its first tile in the batch (and one past the last).
    cluster_tiles: wgpu::Buffer,
}

/// An LM job (texels and their clusters) as uploaded, reused while the job stays the same.
struct UploadedJob {
    key: (u64, usize, usize),
    chunks: Vec<JobChunk>,
    /// Per cluster, the samples that enter its sums.
    samples: Vec<u64>,
}

/// The kernels for one lobe count (the `LOBES` override of the shaders).
struct Kernels {
    tile_sums: Kernel,
    reduce_tiles: Kernel,
    texel_errors: Kernel,
    projection: Kernel,
}

/// The GPU backend.
pub struct GpuBackend {
    pub ctx: GpuContext,
    /// Index = lobes (0..=MAX_LOBES).
    kernels: Vec<Kernels>,
    uploaded: Mutex<Option<Uploaded>>,
    job: Mutex<Option<UploadedJob>>,
}

fn data_key(data: &Lumitexels) -> (usize, usize, usize, u64) {
    // Cheap identity of a data set: address, sizes, and a sample of its values.
    let mut h: u64 = 1469598103934665603;
    let n = data.r.len();
    for i in (0..n).step_by((n / 64).max(1)) {
        h = (h ^ data.r[i][0].to_bits() as u64 ^ (data.cos_i[i].to_bits() as u64) << 32)
            .wrapping_mul(1099511628211);
    }
    (data.r.as_ptr() as usize, n, data.offsets.len(), h)
}

fn job_key(data_key: u64, job: &ClusterJob) -> (u64, usize, usize) {
    // The whole assignment is hashed: a job differs from the last one after any reassignment.
    let mut h = data_key;
    for (&t, &c) in job.texels.iter().zip(job.cluster) {
        h = (h ^ (t as u64) ^ ((c as u64) << 32)).wrapping_mul(1099511628211);
    }
    (h, job.texels.len(), job.params.len())
}

fn gpu_sample(data: &Lumitexels, s: usize, weight: f32) -> GpuSample {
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

impl GpuBackend {
    pub fn new(ctx: GpuContext) -> GpuBackend {
        let device = &ctx.device;
        let stages = shaders::stages();
        let module = |name: &str| {
            let (_, source) = stages
                .iter()
                .find(|(n, _)| *n == name)
                .expect("known stage");
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(source.as_str().into()),
            })
        };
        let lm = module("lm_normal_equations");
        let errors = module("texel_errors");
        let projection = module("projection");
        use Slot::*;
        let per_item = [(0, Uniform), (1, Samples), (2, Read), (3, Read), (4, Write)];
        let kernels = (0..=crate::lafortune::MAX_LOBES)
            .map(|lobes| Kernels {
                tile_sums: kernel(device, &lm, "tile_sums", &per_item, lobes),
                reduce_tiles: kernel(
                    device,
                    &lm,
                    "reduce_tiles",
                    &[(0, Uniform), (4, Write), (5, Read), (6, Write)],
                    lobes,
                ),
                texel_errors: kernel(device, &errors, "texel_errors", &per_item, lobes),
                projection: kernel(device, &projection, "projection", &per_item, lobes),
            })
            .collect();
        GpuBackend {
            kernels,
            uploaded: Mutex::new(None),
            job: Mutex::new(None),
            ctx,
        }
    }

    fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        // Zero-length bindings are not allowed: pad to one word.
        let padded;
        let contents = if bytes.is_empty() {
            padded = [0u8; 4];
            &padded[..]
        } else {
            bytes
        };
        self.ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            })
    }

    fn uniform(&self, u: GpuUniforms) -> wgpu::Buffer {
        self.ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("uniforms"),
                contents: bytemuck::bytes_of(&u),
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }

    fn output(&self, label: &str, words: usize) -> wgpu::Buffer {
        self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (words.max(1) * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }

    /// Largest number of f32 one storage binding may hold.
    fn max_words(&self) -> usize {
        self.ctx
            .limits
            .max_storage_buffer_binding_size
            .min(self.ctx.limits.max_buffer_size) as usize
            / 4
    }

    /// Most samples one texture holds: rows up to the adapter's limit, and 1 GiB.
    fn max_chunk_samples(&self) -> usize {
        let rows = (self.ctx.limits.max_texture_dimension_2d as usize).min(8192);
        rows * SAMPLES_PER_ROW
    }

    /// A texture holding `samples` (the last row padded with zero samples).
    fn sample_texture(&self, samples: &[GpuSample]) -> SampleTexture {
        let rows = samples.len().div_ceil(SAMPLES_PER_ROW).max(1);
        let texture = self.ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("samples"),
            size: wgpu::Extent3d {
                width: 2 * SAMPLES_PER_ROW as u32,
                height: rows as u32,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let write_rows = |first_row: usize, rows: &[GpuSample]| {
            let count = rows.len() / SAMPLES_PER_ROW;
            self.ctx.queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: 0,
                        y: first_row as u32,
                        z: 0,
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                bytemuck::cast_slice(rows),
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(
                        (SAMPLES_PER_ROW * std::mem::size_of::<GpuSample>()) as u32,
                    ),
                    rows_per_image: Some(count as u32),
                },
                wgpu::Extent3d {
                    width: 2 * SAMPLES_PER_ROW as u32,
                    height: count as u32,
                    depth_or_array_layers: 1,
                },
            );
        };
        // Whole rows straight from the slice; only the last, partial row is copied.
        let whole = samples.len() / SAMPLES_PER_ROW * SAMPLES_PER_ROW;
        if whole > 0 {
            write_rows(0, &samples[..whole]);
        }
        if whole < samples.len() || samples.is_empty() {
            let mut last = samples[whole..].to_vec();
            last.resize(SAMPLES_PER_ROW, GpuSample::zeroed());
            write_rows(whole / SAMPLES_PER_ROW, &last);
        }
        SampleTexture {
            view: texture.create_view(&wgpu::TextureViewDescriptor::default()),
            _texture: texture,
        }
    }

    /// Upload the lumitexels once; later calls with the same data reuse them.
    fn ensure_uploaded(&self, data: &Lumitexels) -> std::sync::MutexGuard<'_, Option<Uploaded>> {
        let key = data_key(data);
        let mut guard = self.uploaded.lock().expect("not poisoned");
        if guard.as_ref().is_some_and(|u| u.key == key) {
            return guard;
        }
        *guard = None;
        let mut weight = vec![0f32; data.sample_count()];
        for t in 0..data.texel_count() {
            let range = data.range(t);
            let w = 1.0 / range.len().max(1) as f32;
            weight[range].fill(w);
        }
        let per_chunk = self.max_chunk_samples();
        let chunks = (0..data.sample_count())
            .step_by(per_chunk)
            .map(|base| {
                let len = per_chunk.min(data.sample_count() - base);
                let samples: Vec<GpuSample> = (base..base + len)
                    .map(|s| gpu_sample(data, s, weight[s]))
                    .collect();
                Chunk {
                    base,
                    len,
                    samples: self.sample_texture(&samples),
                }
            })
            .collect();
        *guard = Some(Uploaded { key, chunks });
        guard
    }

    /// Regroup the job's samples by cluster and cut them into tiles, once per job.
    fn ensure_job(
        &self,
        data: &Lumitexels,
        job: &ClusterJob,
    ) -> std::sync::MutexGuard<'_, Option<UploadedJob>> {
        let key = job_key(data_key(data).3, job);
        let mut guard = self.job.lock().expect("not poisoned");
        if guard.as_ref().is_some_and(|j| j.key == key) {
            return guard;
        }
        *guard = None;
        let clusters = job.params.len();
        let mut order: Vec<usize> = (0..job.texels.len()).collect();
        order.sort_by_key(|&i| job.cluster[i]);
        // The job's samples in cluster order, and each cluster's run of them.
        let mut samples: Vec<GpuSample> = Vec::new();
        let mut runs = vec![(0usize, 0usize); clusters];
        let mut counts = vec![0u64; clusters];
        for (n, &i) in order.iter().enumerate() {
            let cluster = job.cluster[i] as usize;
            let range = data.range(job.texels[i] as usize);
            let weight = 1.0 / range.len().max(1) as f32;
            let run = &mut runs[cluster];
            if run.1 == 0 {
                run.0 = samples.len();
            }
            counts[cluster] += range.len() as u64;
            samples.extend(range.map(|s| gpu_sample(data, s, weight)));
            // Each run is padded to a multiple of SAMPLE_STEP with zero samples (weight 0,
            // cos_i 0: they add exactly 0), so tile_sums needs no remainder loop.
            if order
                .get(n + 1)
                .is_none_or(|&j| job.cluster[j] as usize != cluster)
            {
                samples.resize(
                    samples.len().next_multiple_of(SAMPLE_STEP),
                    GpuSample::zeroed(),
                );
            }
            runs[cluster].1 = samples.len() - runs[cluster].0;
        }
        let per_chunk = self.max_chunk_samples();
        let mut chunks = Vec::new();
        for base in (0..samples.len()).step_by(per_chunk) {
            let end = (base + per_chunk).min(samples.len());
            // Tiles of each cluster's run within this chunk, in cluster order.
            let mut tiles = Vec::new();
            for (cluster, &(start, len)) in runs.iter().enumerate() {
                let (from, to) = (start.max(base), (start + len).min(end));
                let mut s = from;
                while s < to {
                    let count = (to - s).min(TILE_SAMPLES as usize);
                    tiles.push(GpuTile {
                        cluster: cluster as u32,
                        start: (s - base) as u32,
                        count: count as u32,
                        pad: 0,
                    });
                    s += count;
                }
            }
            let batches = tiles
                .chunks(MAX_BATCH_TILES)
                .map(|batch| {
                    let mut cluster_tiles = vec![0u32; clusters + 1];
                    for t in batch {
                        cluster_tiles[t.cluster as usize + 1] += 1;
                    }
                    for k in 0..clusters {
                        cluster_tiles[k + 1] += cluster_tiles[k];
                    }
                    JobBatch {
                        tiles: self.storage("tiles", bytemuck::cast_slice(batch)),
                        tile_count: batch.len(),
                        cluster_tiles: self
                            .storage("cluster tiles", bytemuck::cast_slice(&cluster_tiles)),
                    }
                })
                .collect();
            chunks.push(JobChunk {
                samples: self.sample_texture(&samples[base..end]),
                batches,
            });
        }
        *guard = Some(UploadedJob {
            key,
            chunks,
            samples: counts,
        });
        guard
    }

    fn dispatch(
        &self,
        kernel: &Kernel,
        bindings: &[wgpu::BindingResource],
        items: usize,
        encoder: &mut wgpu::CommandEncoder,
    ) {
        let entries: Vec<wgpu::BindGroupEntry> = bindings
            .iter()
            .zip(&kernel.bindings)
            .map(|(b, &binding)| wgpu::BindGroupEntry {
                binding,
                resource: b.clone(),
            })
            .collect();
        let group = self
            .ctx
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout: &kernel.layout,
                entries: &entries,
            });
        let groups = (items as u32).div_ceil(WORKGROUP).max(1);
        let max = self
            .ctx
            .limits
            .max_compute_workgroups_per_dimension
            .min(65535);
        let (x, y) = (groups.min(max), groups.div_ceil(max));
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: None,
            timestamp_writes: None,
        });
        pass.set_pipeline(&kernel.pipeline);
        pass.set_bind_group(0, &group, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }

    /// Run the encoder and read `buffer` back as f32.
    fn read_back(
        &self,
        mut encoder: wgpu::CommandEncoder,
        buffer: &wgpu::Buffer,
        words: usize,
    ) -> Vec<f32> {
        let size = (words.max(1) * 4) as u64;
        let staging = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read back"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
        self.ctx.queue.submit(Some(encoder.finish()));
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .expect("GPU device lost while waiting");
        rx.recv()
            .expect("map callback ran")
            .expect("GPU buffer mapping failed");
        let view = staging.get_mapped_range(..).expect("mapped");
        let out = bytemuck::cast_slice::<u8, f32>(&view)[..words].to_vec();
        drop(view);
        staging.unmap();
        out
    }

    /// Run a per-piece kernel (texel_errors, projection) over every chunk's pieces, in
    /// batches that keep the output binding within limits. Its bindings are the uniforms
    /// (lobes, pieces, `k`), the chunk's samples, the parameters, the pieces and one
    /// output of `words_per_piece` f32 per piece, which `add(entry, values)` receives.
    #[allow(clippy::too_many_arguments)]
    fn run_pieces(
        &self,
        kernel: &Kernel,
        up: &Uploaded,
        per_chunk: &[Vec<(usize, GpuSegment)>],
        lobes: usize,
        k: usize,
        params: &wgpu::Buffer,
        threads_per_piece: usize,
        words_per_piece: usize,
        mut add: impl FnMut(usize, &[f32]),
    ) {
        let max_batch = (self.max_words() / words_per_piece.max(1)).max(1);
        for (chunk, pieces) in up.chunks.iter().zip(per_chunk) {
            for batch in pieces.chunks(max_batch) {
                let segments: Vec<GpuSegment> = batch.iter().map(|p| p.1).collect();
                let uniforms = self.uniform(GpuUniforms {
                    a: lobes as u32,
                    b: segments.len() as u32,
                    c: k as u32,
                    pad: 0,
                });
                let list = self.storage("pieces", bytemuck::cast_slice(&segments));
                let out_words = segments.len() * words_per_piece;
                let out = self.output("out", out_words);
                let mut encoder = self.encoder();
                self.dispatch(
                    kernel,
                    &[
                        uniforms.as_entire_binding(),
                        wgpu::BindingResource::TextureView(&chunk.samples.view),
                        params.as_entire_binding(),
                        list.as_entire_binding(),
                        out.as_entire_binding(),
                    ],
                    segments.len() * threads_per_piece,
                    &mut encoder,
                );
                let values = self.read_back(encoder, &out, out_words);
                for (&(entry, _), v) in batch.iter().zip(values.chunks(words_per_piece.max(1))) {
                    add(entry, v);
                }
            }
        }
    }

    fn encoder(&self) -> wgpu::CommandEncoder {
        self.ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }

    /// Per chunk, the pieces of the listed texels' sample ranges that lie in it, each as
    /// (index into `texels`, chunk-local start, count), split at most `max_piece` samples.
    fn pieces(
        up: &Uploaded,
        data: &Lumitexels,
        texels: &[u32],
        max_piece: usize,
    ) -> Vec<Vec<(usize, GpuSegment)>> {
        let mut out = vec![Vec::new(); up.chunks.len()];
        for (i, &t) in texels.iter().enumerate() {
            let range = data.range(t as usize);
            let mut s = range.start;
            while s < range.end {
                let c = up.chunks.partition_point(|ch| ch.base + ch.len <= s);
                let chunk = &up.chunks[c];
                let count = (range.end - s)
                    .min(chunk.base + chunk.len - s)
                    .min(max_piece);
                out[c].push((
                    i,
                    GpuSegment {
                        start: (s - chunk.base) as u32,
                        count: count as u32,
                    },
                ));
                s += count;
            }
        }
        out
    }
}

fn params_words(params: &[ClusterParams]) -> Vec<f32> {
    params
        .iter()
        .flat_map(|cp| cp.iter().flat_map(|ch| ch.p.iter().map(|&v| v as f32)))
        .collect()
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
        let clusters = job.params.len();
        let lobes = job.params.first().map_or(0, |p| p[0].lobes);
        let mut totals = vec![[NormalEquations::default(); 3]; clusters];
        let guard = self.ensure_job(data, job);
        let uploaded = guard.as_ref().expect("uploaded");
        let params = self.storage("params", bytemuck::cast_slice(&params_words(job.params)));
        let kernels = &self.kernels[lobes];
        let words = clusters * 3 * SUMS;
        for chunk in &uploaded.chunks {
            for batch in &chunk.batches {
                let uniforms = self.uniform(GpuUniforms {
                    a: lobes as u32,
                    b: batch.tile_count as u32,
                    c: clusters as u32,
                    pad: 0,
                });
                let partials = self.output("partials", batch.tile_count * 3 * SUMS);
                let sums = self.output("sums", words);
                let mut encoder = self.encoder();
                self.dispatch(
                    &kernels.tile_sums,
                    &[
                        uniforms.as_entire_binding(),
                        wgpu::BindingResource::TextureView(&chunk.samples.view),
                        params.as_entire_binding(),
                        batch.tiles.as_entire_binding(),
                        partials.as_entire_binding(),
                    ],
                    batch.tile_count * 3,
                    &mut encoder,
                );
                self.dispatch(
                    &kernels.reduce_tiles,
                    &[
                        uniforms.as_entire_binding(),
                        partials.as_entire_binding(),
                        batch.cluster_tiles.as_entire_binding(),
                        sums.as_entire_binding(),
                    ],
                    words,
                    &mut encoder,
                );
                let values = self.read_back(encoder, &sums, words);
                for k in 0..clusters {
                    for ch in 0..3 {
                        let v = &values[(k * 3 + ch) * SUMS..(k * 3 + ch + 1) * SUMS];
                        let ne = &mut totals[k][ch];
                        ne.cost += v[0] as f64;
                        for i in 0..MAX_PARAMS {
                            ne.jtr[i] += v[1 + i] as f64;
                            for j in i..MAX_PARAMS {
                                let idx = 1 + MAX_PARAMS + i * MAX_PARAMS - i * (i + 1) / 2 + j;
                                ne.jtj[i][j] += v[idx] as f64;
                            }
                        }
                    }
                }
            }
        }
        for (k, t) in totals.iter_mut().enumerate() {
            for ne in t.iter_mut() {
                ne.samples = uploaded.samples[k];
                ne.symmetrise();
            }
        }
        totals
    }

    fn texel_errors(
        &self,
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
        let guard = self.ensure_uploaded(data);
        let up = guard.as_ref().expect("uploaded");
        let params = self.storage("params", bytemuck::cast_slice(&params_words(candidates)));
        let per_chunk = Self::pieces(up, data, texels, SEGMENT_SAMPLES as usize);
        self.run_pieces(
            &self.kernels[lobes].texel_errors,
            up,
            &per_chunk,
            lobes,
            k,
            &params,
            k,
            k,
            |j, values| {
                for (o, v) in out[j * k..(j + 1) * k].iter_mut().zip(values) {
                    *o += *v as f64;
                }
            },
        );
        crate::backend::divide_by_sample_counts(&mut out, data, texels, k);
        out
    }

    fn projection(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
    ) -> ProjectionSystems {
        let k = basis.len();
        if k > MAX_BASIS {
            // The kernel holds at most MAX_BASIS columns; more go to the CPU reference.
            return crate::backend::cpu::projection(data, texels, basis);
        }
        let stride = k * k + k + 1;
        let mut sys = ProjectionSystems {
            k,
            gram: vec![0.0; texels.len() * k * k],
            atb: vec![0.0; texels.len() * k],
            btb: vec![0.0; texels.len()],
        };
        if k == 0 || texels.is_empty() {
            return sys;
        }
        let lobes = basis[0][0].lobes;
        let guard = self.ensure_uploaded(data);
        let up = guard.as_ref().expect("uploaded");
        let params = self.storage("params", bytemuck::cast_slice(&params_words(basis)));
        // Loop iterations per sample in the kernel: pieces stay under LOOP_LIMIT.
        let per_sample = 1 + 3 * (1 + 2 * k + k * (k + 1) / 2);
        let max_piece = (LOOP_LIMIT / 2 / per_sample).max(1);
        let per_chunk = Self::pieces(up, data, texels, max_piece);
        // A lumitexel's pieces add up (the sums are over its samples).
        self.run_pieces(
            &self.kernels[lobes].projection,
            up,
            &per_chunk,
            lobes,
            k,
            &params,
            1,
            stride,
            |j, v| {
                for m in 0..k * k {
                    sys.gram[j * k * k + m] += v[m] as f64;
                }
                for m in 0..k {
                    sys.atb[j * k + m] += v[k * k + m] as f64;
                }
                sys.btb[j] += v[k * k + k] as f64;
            },
        );
        sys
    }
}
