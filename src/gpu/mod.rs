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

pub mod normal_fit;
pub mod shaders;
pub mod silhouette;
pub mod visibility;

use bytemuck::{Pod, Zeroable};
use std::sync::Mutex;
use wgpu::util::DeviceExt;

use crate::backend::{
    Backend, ClusterJob, ClusterParams, NormalEquations, ProjectionSystems, ProjectionWeights,
};
use crate::lafortune::MAX_PARAMS;
use crate::resample::{DataIdentity, Lumitexels};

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

/// Samples per `gather_samples` thread (GATHER_RUN in shaders/gather_samples.wgsl).
const GATHER_RUN: usize = 16;

/// Environment variable choosing where the samples a GPU fit derives from its data set
/// are made: `device` (the default: `gather_samples` copies LM member uploads and `relit`
/// relights the samples on the device, from the samples already there) or `host` (the
/// CPU references make them from the lumitexels, and they are uploaded).
pub const SAMPLES_ENV: &str = "LUMIFIT_SAMPLES";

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
/// Most samples per tile of `lm_normal_equations` (one thread per tile and channel).
const TILE_SAMPLES: usize = 1024;
/// Tiles a job aims for at least: small jobs get shorter tiles (down to
/// [`MIN_TILE_SAMPLES`]) so that their few workgroups spread evenly over the cores, but
/// not so short that summing the tiles' partials costs more than it saves.
const TARGET_TILES: usize = 2048;
const MIN_TILE_SAMPLES: usize = 512;
/// Samples `tile_sums` takes per loop iteration: tiles are multiples of it.
const SAMPLE_STEP: usize = 8;
/// Tiles per `lm_normal_equations` batch: `reduce_tiles` loops over a cluster's tiles,
/// which must stay under [`LOOP_LIMIT`].
const MAX_BATCH_TILES: usize = 32768;
/// Most basis BRDFs the vector projection kernel holds (VECTOR_BASIS in projection.wgsl).
const VECTOR_BASIS: usize = 8;
/// Most basis BRDFs the projection kernels hold (MAX_BASIS in projection.wgsl).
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
    /// The same samples' directions (`SampleExtra` of shaders/resample_image.wgsl: w_i and
    /// image, w_o), for relighting and the normal fit; shared by a data set and its
    /// relit copies. None until needed when the data came from the host.
    extras: Option<std::sync::Arc<SampleTexture>>,
}

struct Uploaded {
    key: DataIdentity,
    chunks: Vec<Chunk>,
}

/// Data sets kept on the device, most recently used last: the normal fit alternates
/// between the lumitexels and their relit copy.
const KEPT_DATA_SETS: usize = 2;

/// One data set on the device, held locked while a call uses it.
struct UploadedGuard<'a> {
    guard: std::sync::MutexGuard<'a, Vec<Uploaded>>,
}

impl std::ops::Deref for UploadedGuard<'_> {
    type Target = Uploaded;
    fn deref(&self) -> &Uploaded {
        self.guard.last().expect("ensured")
    }
}

/// Member lists (each a cluster's lumitexels, in job order) uploaded together as
/// `tile_sums` reads them: each list a run padded with zero samples to whole steps, the
/// runs back to back in textures of at most [`GpuBackend::max_chunk_samples`].
struct MemberUpload {
    textures: Vec<SampleTexture>,
    /// Per list: the list, its first sample (over the textures, each holding
    /// `max_chunk_samples`), padded length and real samples (what enters the sums).
    runs: Vec<MemberRun>,
    bytes: usize,
    /// The call that last used it (for eviction).
    last_used: u64,
}

struct MemberRun {
    key: MemberKey,
    start: usize,
    len: usize,
    samples: u64,
}

/// A member list is its own key (texel indices in order): no hash collision can give a
/// cluster another list's sums.
type MemberKey = std::sync::Arc<[u32]>;

/// LM uploads by member list. The unit of reuse is the member list, not the job: a
/// cluster's starts share one list, and the job shrinks as problems converge while the
/// lists stay the same. Lists a call needs that are not uploaded yet go up together.
#[derive(Default)]
struct MemberCache {
    data: Option<DataIdentity>,
    uploads: Vec<MemberUpload>,
    /// Where each list is: (upload, run).
    index: std::collections::HashMap<MemberKey, (usize, usize)>,
    calls: u64,
}

/// Bytes of member uploads kept beyond those the current call uses (least recently used
/// go first).
const SPARE_MEMBER_BYTES: usize = 512 << 20;

/// The kernels for one lobe count (the `LOBES` override of the shaders).
struct Kernels {
    tile_sums: Kernel,
    reduce_tiles: Kernel,
    texel_errors: Kernel,
    projection: Kernel,
    projection_wide: Kernel,
    projection_nnls: Kernel,
}

/// The GPU backend.
pub struct GpuBackend {
    pub ctx: GpuContext,
    /// Index = lobes (0..=MAX_LOBES).
    kernels: Vec<Kernels>,
    uploaded: Mutex<Vec<Uploaded>>,
    members: Mutex<MemberCache>,
    /// Where `projection_weights` solves the NNLS (see [`PROJECTION_SOLVE_ENV`]).
    pub solve_projection_on_gpu: bool,
    normal_fit: normal_fit::NormalFitKernels,
    gather: Kernel,
    gather_normal: Kernel,
    relit: Kernel,
    /// Derive samples on the device (see [`SAMPLES_ENV`]).
    pub samples_on_device: bool,
    /// Most texture rows per sample chunk (default 8192: 1 GiB) and per gather output
    /// piece (default: what one storage binding holds). Tests lower them to cross the
    /// boundaries with small data.
    pub max_chunk_rows: usize,
    pub max_gather_piece_rows: usize,
    /// Sample bytes uploaded from the host so far (see [`GpuBackend::host_sample_bytes`]).
    host_sample_bytes: std::sync::atomic::AtomicU64,
    /// Time spent making member runs, and their samples (see [`GpuBackend::member_uploads`]).
    member_upload_nanos: std::sync::atomic::AtomicU64,
    member_upload_samples: std::sync::atomic::AtomicU64,
}

/// Environment variable choosing where the GPU backend solves the projection's NNLS:
/// `gpu` (the default: the whole projection in `projection_nnls`, up to four basis BRDFs;
/// `lumifit compare` measured it 2.4x faster than the other way on lavapipe) or `cpu` (the
/// kernel returns the normal equations and the CPU solves them).
pub const PROJECTION_SOLVE_ENV: &str = "LUMIFIT_PROJECTION_SOLVE";
/// Most basis BRDFs `projection_nnls` solves (more go the normal-equation way).
const NNLS_BASIS: usize = 4;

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
        let module = |name: &str| shader_module(device, &stages, name);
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
                projection_wide: kernel(device, &projection, "projection_wide", &per_item, lobes),
                projection_nnls: kernel(
                    device,
                    &projection,
                    "projection_nnls",
                    &[
                        (0, Uniform),
                        (1, Samples),
                        (2, Read),
                        (3, Read),
                        (4, Write),
                        (5, Read),
                    ],
                    lobes,
                ),
            })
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
            samples_on_device: std::env::var(SAMPLES_ENV).map_or(true, |v| v != "host"),
            host_sample_bytes: Default::default(),
            member_upload_nanos: Default::default(),
            member_upload_samples: Default::default(),
            max_chunk_rows: 8192,
            max_gather_piece_rows: usize::MAX,
            kernels,
            uploaded: Mutex::new(Vec::new()),
            members: Mutex::new(MemberCache::default()),
            solve_projection_on_gpu: std::env::var(PROJECTION_SOLVE_ENV)
                .map_or(true, |v| v != "cpu"),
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
        let rows = (self.ctx.limits.max_texture_dimension_2d as usize).min(self.max_chunk_rows);
        rows * SAMPLES_PER_ROW
    }

    /// A texture holding `samples` (the last row padded with zero samples).
    fn sample_texture(&self, samples: &[GpuSample]) -> SampleTexture {
        self.host_sample_bytes.fetch_add(
            std::mem::size_of_val(samples) as u64,
            std::sync::atomic::Ordering::Relaxed,
        );
        let texture = self.empty_sample_texture(samples.len());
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

    /// A sample texture of `samples` (whole rows), not written yet.
    fn empty_sample_texture(&self, samples: usize) -> wgpu::Texture {
        let rows = samples.div_ceil(SAMPLES_PER_ROW).max(1);
        self.ctx.device.create_texture(&wgpu::TextureDescriptor {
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
            usage: wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_DST
                | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        })
    }

    /// Sample bytes this backend has uploaded from the host: the data set once (unless
    /// resampling wrote it on the device), member uploads when they are built on the host,
    /// and the normal fit's samples. A GPU fit on GPU visibility with the member gather
    /// keeps the first two at zero.
    pub fn host_sample_bytes(&self) -> u64 {
        self.host_sample_bytes
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    /// LM member runs made so far: (seconds, samples), on the device or the host.
    pub fn member_uploads(&self) -> (f64, u64) {
        use std::sync::atomic::Ordering::Relaxed;
        (
            self.member_upload_nanos.load(Relaxed) as f64 * 1e-9,
            self.member_upload_samples.load(Relaxed),
        )
    }

    /// Upload the lumitexels once; later calls with the same data reuse them.
    fn ensure_uploaded(&self, data: &Lumitexels) -> UploadedGuard<'_> {
        let key = data.identity();
        let mut guard = self.uploaded.lock().expect("not poisoned");
        if let Some(at) = guard.iter().position(|u| u.key == key) {
            let up = guard.remove(at);
            guard.push(up);
            return UploadedGuard { guard };
        }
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
                    extras: None,
                }
            })
            .collect();
        Self::keep(&mut guard, Uploaded { key, chunks });
        UploadedGuard { guard }
    }

    /// The data set with identity `key`, if it is on the device with its directions.
    fn resident_with_extras(&self, key: DataIdentity) -> Option<UploadedGuard<'_>> {
        let mut guard = self.uploaded.lock().expect("not poisoned");
        let at = guard
            .iter()
            .position(|u| u.key == key && u.chunks.iter().all(|c| c.extras.is_some()))?;
        let up = guard.remove(at);
        guard.push(up);
        Some(UploadedGuard { guard })
    }

    /// Keep `up` as the most recent data set, dropping the oldest beyond
    /// [`KEPT_DATA_SETS`].
    fn keep(kept: &mut Vec<Uploaded>, up: Uploaded) {
        kept.retain(|u| u.key != up.key);
        if kept.len() >= KEPT_DATA_SETS {
            kept.remove(0);
        }
        kept.push(up);
    }

    /// As [`GpuBackend::ensure_uploaded`], with the samples' directions on the device too
    /// (uploaded from `data` when resampling did not leave them there).
    fn ensure_extras(&self, data: &Lumitexels) -> UploadedGuard<'_> {
        let mut up = self.ensure_uploaded(data);
        let last = up.guard.last_mut().expect("ensured");
        for chunk in &mut last.chunks {
            if chunk.extras.is_some() {
                continue;
            }
            let extras: Vec<GpuSample> = (chunk.base..chunk.base + chunk.len)
                .map(|s| {
                    let (w_i, w_o) = (data.w_i[s], data.w_o[s]);
                    GpuSample {
                        cos_i: w_i[0],
                        cos_o: w_i[1],
                        cos_io: w_i[2],
                        weight: f32::from_bits(data.image[s]),
                        r: w_o[0],
                        g: w_o[1],
                        b: w_o[2],
                        pad: 0.0,
                    }
                })
                .collect();
            chunk.extras = Some(std::sync::Arc::new(self.sample_texture(&extras)));
        }
        up
    }

    /// Upload the listed member lists (distinct: the caller merges equal ones) that are
    /// not uploaded yet, together; return, per list, where it is: (upload, run). Uploads no recent call used are dropped beyond
    /// [`SPARE_MEMBER_BYTES`].
    fn ensure_members<'a>(
        &'a self,
        data: &Lumitexels,
        lists: &[&[u32]],
    ) -> (std::sync::MutexGuard<'a, MemberCache>, Vec<(usize, usize)>) {
        self.ensure_members_on(data, lists, self.samples_on_device)
    }

    /// Seconds to make the member runs of `lists` from scratch, on the device
    /// (`gather_samples`) or on the host and uploaded (`bench kernels`). The data set is
    /// uploaded first and not timed.
    pub fn time_member_runs(&self, data: &Lumitexels, lists: &[&[u32]], on_device: bool) -> f64 {
        drop(self.ensure_uploaded(data));
        *self.members.lock().expect("not poisoned") = MemberCache::default();
        let started = std::time::Instant::now();
        drop(self.ensure_members_on(data, lists, on_device));
        started.elapsed().as_secs_f64()
    }

    fn ensure_members_on<'a>(
        &'a self,
        data: &Lumitexels,
        lists: &[&[u32]],
        on_device: bool,
    ) -> (std::sync::MutexGuard<'a, MemberCache>, Vec<(usize, usize)>) {
        let mut cache = self.members.lock().expect("not poisoned");
        let data_key = data.identity();
        if cache.data != Some(data_key) {
            *cache = MemberCache {
                data: Some(data_key),
                ..MemberCache::default()
            };
        }
        cache.calls += 1;
        let call = cache.calls;
        // One look-up per list (this runs on every LM iteration).
        let mut found: Vec<Option<(usize, usize)>> =
            lists.iter().map(|&t| cache.index.get(t).copied()).collect();
        let upload = cache.uploads.len();
        // The new runs' layout: each list's lumitexels back to back, padded with zero
        // samples (weight 0, cos_i 0: they add exactly 0) to whole steps, so tile_sums
        // needs no remainder loop. `copies` are (destination, source, count) per lumitexel.
        let mut copies: Vec<(usize, usize, usize)> = Vec::new();
        let mut total = 0usize;
        let mut runs: Vec<MemberRun> = Vec::new();
        for (&texels, place) in lists.iter().zip(&mut found) {
            if place.is_some() {
                continue;
            }
            *place = Some((upload, runs.len()));
            let start = total;
            let mut real = 0u64;
            for &t in texels {
                let range = data.range(t as usize);
                if !range.is_empty() {
                    copies.push((total, range.start, range.len()));
                }
                real += range.len() as u64;
                total += range.len();
            }
            total = total.next_multiple_of(SAMPLE_STEP);
            runs.push(MemberRun {
                key: texels.into(),
                start,
                len: total - start,
                samples: real,
            });
        }
        if !runs.is_empty() {
            for (r, run) in runs.iter().enumerate() {
                cache.index.insert(run.key.clone(), (upload, r));
            }
            let started = std::time::Instant::now();
            let textures = if on_device {
                self.gather_samples_on_device(data, &copies, total)
            } else {
                gather_samples(data, &copies, total)
                    .chunks(self.max_chunk_samples())
                    .map(|part| self.sample_texture(part))
                    .collect()
            };
            // Wait for the copies, so the time is theirs (the next dispatch waits anyway).
            self.ctx
                .device
                .poll(wgpu::PollType::wait_indefinitely())
                .expect("GPU device lost while waiting");
            self.member_upload_nanos.fetch_add(
                started.elapsed().as_nanos() as u64,
                std::sync::atomic::Ordering::Relaxed,
            );
            self.member_upload_samples
                .fetch_add(total as u64, std::sync::atomic::Ordering::Relaxed);
            cache.uploads.push(MemberUpload {
                textures,
                runs,
                bytes: total * std::mem::size_of::<GpuSample>(),
                last_used: call,
            });
        }
        let mut found: Vec<(usize, usize)> =
            found.into_iter().map(|f| f.expect("placed")).collect();
        for &(u, _) in &found {
            cache.uploads[u].last_used = call;
        }
        // Drop the least recently used uploads this call does not need.
        let mut spare: Vec<(u64, usize)> = cache
            .uploads
            .iter()
            .filter(|u| u.last_used != call)
            .map(|u| (u.last_used, u.bytes))
            .collect();
        let mut spare_bytes: usize = spare.iter().map(|s| s.1).sum();
        if spare_bytes > SPARE_MEMBER_BYTES {
            spare.sort_unstable();
            let mut cutoff = 0;
            for (used, bytes) in spare {
                if spare_bytes <= SPARE_MEMBER_BYTES {
                    break;
                }
                spare_bytes -= bytes;
                cutoff = used;
            }
            // Where each kept upload moves; this call's are all kept.
            let mut moved = Vec::with_capacity(cache.uploads.len());
            let mut kept = 0;
            for u in &cache.uploads {
                moved.push(kept);
                kept += usize::from(u.last_used > cutoff);
            }
            for place in &mut found {
                place.0 = moved[place.0];
            }
            cache.uploads.retain(|u| u.last_used > cutoff);
            let index = cache
                .uploads
                .iter()
                .enumerate()
                .flat_map(|(u, up)| {
                    up.runs
                        .iter()
                        .enumerate()
                        .map(move |(r, run)| (run.key.clone(), (u, r)))
                })
                .collect();
            cache.index = index;
            debug_assert!(lists
                .iter()
                .zip(&found)
                .all(|(&l, f)| cache.index.get(l) == Some(f)));
        }
        (cache, found)
    }

    /// The member samples of `copies` ((destination, source, count) per lumitexel, destinations
    /// in `0..total`) copied by `gather_samples` from the data set's chunks on the device,
    /// into textures of [`GpuBackend::max_chunk_samples`]; the device twin of
    /// [`gather_samples`]. Output pieces stay within one storage binding.
    fn gather_samples_on_device(
        &self,
        data: &Lumitexels,
        copies: &[(usize, usize, usize)],
        total: usize,
    ) -> Vec<SampleTexture> {
        let guard = self.ensure_uploaded(data);
        let copies: Vec<(usize, usize, usize, u32)> =
            copies.iter().map(|&(d, s, n)| (d, s, n, 0)).collect();
        self.gather_on_device(&guard, &copies, total, None)
    }

    /// `copies` ((destination, source, count, frame)) from `up` into sample textures of
    /// `total` samples: plain copies (`gather_samples`), or with `frames` the normal fit's
    /// samples in those frames (`gather_normal_samples`; `up` must hold the directions).
    fn gather_on_device(
        &self,
        up: &Uploaded,
        copies: &[(usize, usize, usize, u32)],
        total: usize,
        frames: Option<&wgpu::Buffer>,
    ) -> Vec<SampleTexture> {
        let per_texture = self.max_chunk_samples();
        let texture_rows = per_texture / SAMPLES_PER_ROW;
        // Pieces of whole rows that divide a texture, within one storage binding.
        let mut piece_rows = (self.max_words() / 8 / SAMPLES_PER_ROW)
            .min(self.max_gather_piece_rows)
            .clamp(1, texture_rows);
        while !texture_rows.is_multiple_of(piece_rows) {
            piece_rows -= 1;
        }
        let piece = piece_rows * SAMPLES_PER_ROW;
        let pieces = total.div_ceil(piece);
        // Per output piece and source chunk, the segments to copy (cut at both edges).
        let mut buckets: Vec<std::collections::BTreeMap<usize, Vec<GatherSegment>>> =
            vec![Default::default(); pieces];
        for &(destination, source, count, frame) in copies {
            let (mut t, mut s, mut n) = (destination, source, count);
            while n > 0 {
                let c = up.chunks.partition_point(|ch| ch.base + ch.len <= s);
                let chunk = &up.chunks[c];
                let p = t / piece;
                let cut = n.min(chunk.base + chunk.len - s).min((p + 1) * piece - t);
                let list = buckets[p].entry(c).or_default();
                let work = list.last().map_or(0, |g| g.work + g.count);
                list.push(GatherSegment {
                    work,
                    source: (s - chunk.base) as u32,
                    destination: (t - p * piece) as u32,
                    count: cut as u32,
                    frame,
                    pad: [0; 3],
                });
                t += cut;
                s += cut;
                n -= cut;
            }
        }
        let textures: Vec<wgpu::Texture> = (0..total.div_ceil(per_texture).max(1))
            .map(|i| {
                self.empty_sample_texture(total.saturating_sub(i * per_texture).min(per_texture))
            })
            .collect();
        let gathered = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("gathered samples"),
            size: (piece.min(total.max(1)).next_multiple_of(SAMPLES_PER_ROW)
                * std::mem::size_of::<GpuSample>()) as u64,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        for (p, bucket) in buckets.iter().enumerate() {
            let first = p * piece;
            let len = piece.min(total - first);
            let mut encoder = self.encoder();
            // Padding between runs is never written: it must read as zero samples.
            encoder.clear_buffer(&gathered, 0, None);
            for (&c, list) in bucket {
                let last = list.last().expect("non-empty bucket");
                let work = (last.work + last.count) as usize;
                let uniforms = self.uniform(GpuUniforms {
                    a: list.len() as u32,
                    b: 0,
                    c: work as u32,
                    pad: 0,
                });
                let segments = self.storage("gather segments", bytemuck::cast_slice(list));
                let mut bindings = vec![
                    uniforms.as_entire_binding(),
                    wgpu::BindingResource::TextureView(&up.chunks[c].samples.view),
                    segments.as_entire_binding(),
                    gathered.as_entire_binding(),
                ];
                let kernel = match frames {
                    None => &self.gather,
                    Some(frames) => {
                        bindings.push(frames.as_entire_binding());
                        let extras = up.chunks[c]
                            .extras
                            .as_ref()
                            .expect("directions on the device");
                        bindings.push(wgpu::BindingResource::TextureView(&extras.view));
                        &self.gather_normal
                    }
                };
                self.dispatch(kernel, &bindings, work.div_ceil(GATHER_RUN), &mut encoder);
            }
            copy_sample_rows(
                &mut encoder,
                &gathered,
                &textures[first / per_texture],
                (first % per_texture) / SAMPLES_PER_ROW,
                len.div_ceil(SAMPLES_PER_ROW),
            );
            self.ctx.queue.submit(Some(encoder.finish()));
        }
        textures
            .into_iter()
            .map(|texture| SampleTexture {
                view: texture.create_view(&wgpu::TextureViewDescriptor::default()),
                _texture: texture,
            })
            .collect()
    }

    /// The device's copy of `out`, the relit `data` (see [`crate::normal_fit::relit`]):
    /// `relit` recomputes the cosines from the samples and directions on the device, and
    /// the result is kept as `out`'s upload, sharing `data`'s directions.
    fn relit_on_device(&self, data: &Lumitexels, normals: &[glam::Vec3], out: &Lumitexels) {
        let mut guard = self.ensure_extras(data);
        let texels = data.texel_count();
        if texels == 0 || data.sample_count() == 0 {
            return;
        }
        let offsets = self.storage("offsets", bytemuck::cast_slice(&data.offsets));
        let normals: Vec<[f32; 4]> = normals.iter().map(|n| [n.x, n.y, n.z, 0.0]).collect();
        let normals = self.storage("normals", bytemuck::cast_slice(&normals));
        let piece = (self.max_words() / 8 / SAMPLES_PER_ROW).max(1) * SAMPLES_PER_ROW;
        let largest = guard.chunks.iter().map(|c| c.len).max().unwrap_or(1);
        let buffer = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("relit samples"),
            size: (piece.min(largest.next_multiple_of(SAMPLES_PER_ROW))
                * std::mem::size_of::<GpuSample>()) as u64,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut chunks = Vec::with_capacity(guard.chunks.len());
        for chunk in &guard.chunks {
            let extras = chunk.extras.as_ref().expect("ensured");
            let texture = self.empty_sample_texture(chunk.len);
            for first in (0..chunk.len).step_by(piece) {
                let count = piece.min(chunk.len - first);
                let uniforms = self.uniform(GpuUniforms {
                    a: first as u32,
                    b: count as u32,
                    c: chunk.base as u32,
                    pad: texels as u32,
                });
                let mut encoder = self.encoder();
                // The last row's tail must read as zero samples, not an earlier piece.
                encoder.clear_buffer(&buffer, 0, None);
                self.dispatch(
                    &self.relit,
                    &[
                        uniforms.as_entire_binding(),
                        wgpu::BindingResource::TextureView(&chunk.samples.view),
                        wgpu::BindingResource::TextureView(&extras.view),
                        buffer.as_entire_binding(),
                        offsets.as_entire_binding(),
                        normals.as_entire_binding(),
                    ],
                    count,
                    &mut encoder,
                );
                copy_sample_rows(
                    &mut encoder,
                    &buffer,
                    &texture,
                    first / SAMPLES_PER_ROW,
                    count.div_ceil(SAMPLES_PER_ROW),
                );
                self.ctx.queue.submit(Some(encoder.finish()));
            }
            chunks.push(Chunk {
                base: chunk.base,
                len: chunk.len,
                samples: SampleTexture {
                    view: texture.create_view(&wgpu::TextureViewDescriptor::default()),
                    _texture: texture,
                },
                extras: Some(extras.clone()),
            });
        }
        Self::keep(
            &mut guard.guard,
            Uploaded {
                key: out.identity(),
                chunks,
            },
        );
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
        encoder: wgpu::CommandEncoder,
        buffer: &wgpu::Buffer,
        words: usize,
    ) -> Vec<f32> {
        let bytes = read_back_bytes(&self.ctx, encoder, buffer, (words * 4) as u64);
        bytemuck::pod_collect_to_vec(&bytes)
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
        per_entry: Option<&[u32]>,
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
                // Binding 5, when the kernel takes one: a u32 per piece, from its entry.
                let extra = per_entry.map(|values| {
                    let words: Vec<u32> = batch.iter().map(|p| values[p.0]).collect();
                    self.storage("per piece", bytemuck::cast_slice(&words))
                });
                let mut bindings = vec![
                    uniforms.as_entire_binding(),
                    wgpu::BindingResource::TextureView(&chunk.samples.view),
                    params.as_entire_binding(),
                    list.as_entire_binding(),
                    out.as_entire_binding(),
                ];
                if let Some(extra) = &extra {
                    bindings.push(extra.as_entire_binding());
                }
                let mut encoder = self.encoder();
                self.dispatch(
                    kernel,
                    &bindings,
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

/// The compiled module of stage `name` among `stages` ((name, full source) pairs).
pub(crate) fn shader_module(
    device: &wgpu::Device,
    stages: &[(&str, String)],
    name: &str,
) -> wgpu::ShaderModule {
    let (_, source) = stages
        .iter()
        .find(|(n, _)| *n == name)
        .expect("known stage");
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(name),
        source: wgpu::ShaderSource::Wgsl(source.as_str().into()),
    })
}

/// Submit `encoder`, copy `buffer[..bytes]` back and return it (the one read-back path
/// of every GPU stage).
pub(crate) fn read_back_bytes(
    ctx: &GpuContext,
    mut encoder: wgpu::CommandEncoder,
    buffer: &wgpu::Buffer,
    bytes: u64,
) -> Vec<u8> {
    let size = bytes.max(4).next_multiple_of(4);
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("read back"),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
    ctx.queue.submit(Some(encoder.finish()));
    let (tx, rx) = std::sync::mpsc::channel();
    staging.map_async(wgpu::MapMode::Read, .., move |r| {
        let _ = tx.send(r);
    });
    ctx.device
        .poll(wgpu::PollType::wait_indefinitely())
        .expect("GPU device lost while waiting");
    rx.recv()
        .expect("map callback ran")
        .expect("GPU buffer mapping failed");
    let view = staging.get_mapped_range(..).expect("mapped");
    let out = view[..bytes as usize].to_vec();
    drop(view);
    staging.unmap();
    out
}

/// Copy `rows` whole rows of samples from the start of `buffer` into `texture` from row
/// `first_row`.
fn copy_sample_rows(
    encoder: &mut wgpu::CommandEncoder,
    buffer: &wgpu::Buffer,
    texture: &wgpu::Texture,
    first_row: usize,
    rows: usize,
) {
    encoder.copy_buffer_to_texture(
        wgpu::TexelCopyBufferInfo {
            buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some((SAMPLES_PER_ROW * std::mem::size_of::<GpuSample>()) as u32),
                rows_per_image: Some(rows as u32),
            },
        },
        wgpu::TexelCopyTextureInfo {
            texture,
            mip_level: 0,
            origin: wgpu::Origin3d {
                x: 0,
                y: first_row as u32,
                z: 0,
            },
            aspect: wgpu::TextureAspect::All,
        },
        wgpu::Extent3d {
            width: 2 * SAMPLES_PER_ROW as u32,
            height: rows as u32,
            depth_or_array_layers: 1,
        },
    );
}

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

    fn gpu(&self) -> Option<&GpuBackend> {
        Some(self)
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
        // Each cluster's member list, in job order; clusters with the same list (the
        // starts of one cluster) share one upload.
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); clusters];
        for (&t, &c) in job.texels.iter().zip(job.cluster) {
            lists[c as usize].push(t);
        }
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
        let (cache, found) = self.ensure_members(data, &distinct);
        // Tiles per texture: every cluster using a list gets its own tiles over the list's
        // run, cut at texture boundaries; sorted by cluster, as reduce_tiles expects, and
        // in batches under the loop limit.
        let per_texture = self.max_chunk_samples();
        let job_samples: usize = found
            .iter()
            .zip(&users)
            .map(|(&(u, r), users)| cache.uploads[u].runs[r].len * users.len())
            .sum();
        let tile_samples = (job_samples / TARGET_TILES)
            .next_multiple_of(SAMPLE_STEP)
            .clamp(MIN_TILE_SAMPLES, TILE_SAMPLES);
        let mut tiles_of: std::collections::BTreeMap<(usize, usize), Vec<GpuTile>> =
            Default::default();
        for (d, &(u, r)) in found.iter().enumerate() {
            let run = &cache.uploads[u].runs[r];
            for &cluster in &users[d] {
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
        let mut batches = Vec::new();
        for ((u, texture), mut tiles) in tiles_of {
            tiles.sort_by_key(|t| t.cluster);
            for batch in tiles.chunks(MAX_BATCH_TILES) {
                let mut cluster_tiles = vec![0u32; clusters + 1];
                for t in batch {
                    cluster_tiles[t.cluster as usize + 1] += 1;
                }
                for k in 0..clusters {
                    cluster_tiles[k + 1] += cluster_tiles[k];
                }
                batches.push((
                    &cache.uploads[u].textures[texture],
                    batch.to_vec(),
                    cluster_tiles,
                ));
            }
        }
        let mut totals = vec![[NormalEquations::default(); 3]; clusters];
        let params = self.storage("params", bytemuck::cast_slice(&params_words(job.params)));
        let kernels = &self.kernels[lobes];
        let words = clusters * 3 * SUMS;
        // A batch where no cluster has more than one tile (per-texel jobs) needs no second
        // pass: its tile partials are the sums. Each batch's results get an aligned region
        // of one buffer per submission, read back once.
        let align = (self.ctx.limits.min_storage_buffer_offset_alignment as usize / 4).max(1);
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
                if end > next && total + len > self.max_words() {
                    break;
                }
                total += len;
                end += 1;
            }
            let results = self.output("sums", total);
            let mut encoder = self.encoder();
            let mut keep_alive = Vec::new();
            let mut offset = 0;
            let mut layout = Vec::new();
            for (texture, tiles, cluster_tiles) in &batches[next..end] {
                let (direct, len) = region(tiles, cluster_tiles);
                let uniforms = self.uniform(GpuUniforms {
                    a: lobes as u32,
                    b: tiles.len() as u32,
                    c: clusters as u32,
                    pad: 0,
                });
                let tiles_buffer = self.storage("tiles", bytemuck::cast_slice(tiles));
                let cluster_tiles_buffer =
                    self.storage("cluster tiles", bytemuck::cast_slice(cluster_tiles));
                let partials = (!direct).then(|| self.output("partials", tiles.len() * 3 * SUMS));
                let at = |len: usize| {
                    wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &results,
                        offset: (offset * 4) as u64,
                        size: std::num::NonZeroU64::new((len.max(1) * 4) as u64),
                    })
                };
                self.dispatch(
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
                    ],
                    tiles.len() * 3,
                    &mut encoder,
                );
                if let Some(partials) = &partials {
                    self.dispatch(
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
            let values = self.read_back(encoder, &results, total);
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
        for (d, &(u, r)) in found.iter().enumerate() {
            for &k in &users[d] {
                for ne in totals[k].iter_mut() {
                    ne.samples = cache.uploads[u].runs[r].samples;
                    ne.symmetrise();
                }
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
        let up: &Uploaded = &guard;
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

    fn relit(&self, data: &Lumitexels, normals: &[glam::Vec3]) -> Lumitexels {
        let out = crate::normal_fit::relit(data, normals);
        if self.samples_on_device {
            self.relit_on_device(data, normals, &out);
        }
        out
    }

    fn normal_fit(
        &self,
        problems: &crate::normal_fit::NormalProblems,
        basis: &[ClusterParams],
        options: &crate::normal_fit::NormalFitOptions,
    ) -> Vec<crate::normal_fit::NormalResult> {
        normal_fit::normal_fit(self, problems, basis, options).0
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
        let up: &Uploaded = &guard;
        let params = self.storage("params", bytemuck::cast_slice(&params_words(basis)));
        // Loop iterations per sample in the kernel: pieces stay under LOOP_LIMIT.
        let (kernel, per_sample) = if k <= VECTOR_BASIS {
            (&self.kernels[lobes].projection, 1)
        } else {
            (
                &self.kernels[lobes].projection_wide,
                1 + 3 * (1 + 2 * k + k * (k + 1) / 2),
            )
        };
        let max_piece = (LOOP_LIMIT / 2 / per_sample).max(1);
        let per_chunk = Self::pieces(up, data, texels, max_piece);
        // A lumitexel's pieces add up (the sums are over its samples).
        self.run_pieces(
            kernel,
            up,
            &per_chunk,
            lobes,
            k,
            &params,
            1,
            stride,
            None,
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

    fn projection_weights(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
        nearest: &[u32],
    ) -> ProjectionWeights {
        let k = basis.len();
        if !self.solve_projection_on_gpu || k == 0 || k > NNLS_BASIS || texels.is_empty() {
            return crate::projection::projection_weights(
                data,
                texels,
                &self.projection(data, texels, basis),
                nearest,
            );
        }
        let lobes = basis[0][0].lobes;
        let guard = self.ensure_uploaded(data);
        let up: &Uploaded = &guard;
        let params = self.storage("params", bytemuck::cast_slice(&params_words(basis)));
        // A texel is solved whole: one piece, under the loop limit with the 15 supports.
        let max_piece = LOOP_LIMIT / 2 - 16;
        let mut per_chunk = Self::pieces(up, data, texels, max_piece);
        let mut pieces_of = vec![0u32; texels.len()];
        for piece in per_chunk.iter().flatten() {
            pieces_of[piece.0] += 1;
        }
        for pieces in &mut per_chunk {
            pieces.retain(|p| pieces_of[p.0] == 1);
        }
        let mut out = ProjectionWeights {
            k,
            weights: vec![0.0; texels.len() * k],
            squared_residual: vec![0.0; texels.len()],
        };
        self.run_pieces(
            &self.kernels[lobes].projection_nnls,
            up,
            &per_chunk,
            lobes,
            k,
            &params,
            1,
            k + 1,
            Some(nearest),
            |j, v| {
                for a in 0..k {
                    out.weights[j * k + a] = v[a] as f64;
                }
                out.squared_residual[j] = v[k] as f64;
            },
        );
        drop(guard);
        // Texels of more than one piece (longer than a piece, or across chunks): their
        // normal equations add up over the pieces, and the CPU solves them.
        let split: Vec<usize> = (0..texels.len()).filter(|&j| pieces_of[j] > 1).collect();
        if !split.is_empty() {
            let list: Vec<u32> = split.iter().map(|&j| texels[j]).collect();
            let ties: Vec<u32> = split.iter().map(|&j| nearest[j]).collect();
            let solved = crate::projection::projection_weights(
                data,
                &list,
                &self.projection(data, &list, basis),
                &ties,
            );
            for (i, &j) in split.iter().enumerate() {
                out.weights[j * k..(j + 1) * k]
                    .copy_from_slice(&solved.weights[i * k..(i + 1) * k]);
                out.squared_residual[j] = solved.squared_residual[i];
            }
        }
        out
    }
}
