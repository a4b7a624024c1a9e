//! The GPU backend (wgpu): the bulk questions of [`crate::backend::Backend`] answered by
//! WGSL compute kernels, one file per stage in `shaders/`, each mirroring the CPU
//! reference function of the same name in `src/backend/cpu.rs`.
//!
//! Lumitexels are uploaded once per data set (a compact 24-byte sample: `cos_i`, `cos_o`,
//! `cos_io` and RGB) and reused by every call; they are split into chunks at texel
//! boundaries so no binding exceeds `max_storage_buffer_binding_size`, and dispatches use
//! a second grid dimension beyond 65535 workgroups. Only the small per-cluster sums come
//! back from `lm_normal_equations`.

pub mod shaders;

use bytemuck::{Pod, Zeroable};
use std::sync::Mutex;
use wgpu::util::DeviceExt;

use crate::backend::{Backend, ClusterJob, ClusterParams, NormalEquations, ProjectionSystems};
use crate::lafortune::MAX_PARAMS;
use crate::resample::Lumitexels;

/// One sample as the kernels read it (`Sample` in shaders/lafortune.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuSample {
    pub cos_i: f32,
    pub cos_o: f32,
    pub cos_io: f32,
    pub r: f32,
    pub g: f32,
    pub b: f32,
}

/// A run of samples of one cluster (`Tile` in shaders/lm_normal_equations.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuTile {
    pub cluster: u32,
    pub entry: u32,
    pub skip: u32,
    pub count: u32,
}

/// A run of at most [`SEGMENT_SAMPLES`] samples of one texel (`Segment` in
/// shaders/texel_errors.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuSegment {
    pub texel: u32,
    pub start: u32,
    pub count: u32,
    pub pad: u32,
}

/// llvmpipe (lavapipe) ends any shader loop after 65535 iterations, counted over the
/// whole invocation: every kernel bounds its loops well below that.
pub const LOOP_LIMIT: usize = 65535;
/// Samples per segment of `texel_errors` (3 channels × 2048 × 3 lobes stays under the limit).
const SEGMENT_SAMPLES: u32 = 2048;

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
const TILE_SAMPLES: u32 = 256;
/// Most basis BRDFs the projection kernel holds (MAX_BASIS in projection.wgsl).
pub const MAX_BASIS: usize = 16;
const WORKGROUP: u32 = 64;

#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter{filter}: install a Vulkan driver (Debian: apt-get install mesa-vulkan-drivers) or use --backend cpu", filter = .0.as_ref().map(|f| format!(" matching \"{f}\"")).unwrap_or_default())]
    NoAdapter(Option<String>),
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
            },
            limits,
        })
    }
}

struct Kernel {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
}

/// Explicit layout: binding 0 uniform, then storage buffers (read-only unless listed).
fn kernel(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    entry: &str,
    storage: usize,
    writable: &[u32],
    lobes: usize,
) -> Kernel {
    let mut entries = vec![wgpu::BindGroupLayoutEntry {
        binding: 0,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }];
    for b in 1..=storage as u32 {
        entries.push(wgpu::BindGroupLayoutEntry {
            binding: b,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage {
                    read_only: !writable.contains(&b),
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        });
    }
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(entry),
        entries: &entries,
    });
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
    Kernel { pipeline, layout }
}

/// A slice of the lumitexels on the GPU: texels from `first` on, their samples, and
/// chunk-local offsets.
struct Chunk {
    first: usize,
    samples: wgpu::Buffer,
    offsets: wgpu::Buffer,
}

struct Uploaded {
    key: (usize, usize, usize, u64),
    chunks: Vec<Chunk>,
    /// Per texel: its chunk.
    chunk_of: Vec<u32>,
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
        let kernels = (0..=crate::lafortune::MAX_LOBES)
            .map(|lobes| Kernels {
                tile_sums: kernel(device, &lm, "tile_sums", 8, &[6, 8], lobes),
                reduce_tiles: kernel(device, &lm, "reduce_tiles", 8, &[6, 8], lobes),
                texel_errors: kernel(device, &errors, "texel_errors", 5, &[5], lobes),
                projection: kernel(device, &projection, "projection", 5, &[5], lobes),
            })
            .collect();
        GpuBackend {
            kernels,
            uploaded: Mutex::new(None),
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

    /// Largest number of f32 one binding may hold.
    fn max_words(&self) -> usize {
        self.ctx
            .limits
            .max_storage_buffer_binding_size
            .min(self.ctx.limits.max_buffer_size) as usize
            / 4
    }

    /// Upload the lumitexels once; later calls with the same data reuse them.
    fn ensure_uploaded(&self, data: &Lumitexels) -> std::sync::MutexGuard<'_, Option<Uploaded>> {
        let key = data_key(data);
        let mut guard = self.uploaded.lock().expect("not poisoned");
        if guard.as_ref().is_some_and(|u| u.key == key) {
            return guard;
        }
        let per_chunk = (self.max_words() * 4 / std::mem::size_of::<GpuSample>()).max(1);
        let texels = data.texel_count();
        let mut chunks = Vec::new();
        let mut chunk_of = vec![0u32; texels];
        let mut first = 0;
        while first < texels || (texels == 0 && chunks.is_empty()) {
            let base = data.offsets[first] as usize;
            let mut end = first;
            while end < texels && data.offsets[end + 1] as usize - base <= per_chunk {
                end += 1;
            }
            // A single texel larger than a chunk still gets its own chunk (and will fail
            // loudly in wgpu): lumitexels are far smaller than 128 MiB.
            if end == first && texels > 0 {
                end = first + 1;
            }
            let samples: Vec<GpuSample> = (base..data.offsets[end] as usize)
                .map(|s| GpuSample {
                    cos_i: data.cos_i[s],
                    cos_o: data.cos_o[s],
                    cos_io: data.cos_io[s],
                    r: data.r[s][0],
                    g: data.r[s][1],
                    b: data.r[s][2],
                })
                .collect();
            let offsets: Vec<u32> = data.offsets[first..=end]
                .iter()
                .map(|o| o - base as u32)
                .collect();
            for c in &mut chunk_of[first..end] {
                *c = chunks.len() as u32;
            }
            chunks.push(Chunk {
                first,
                samples: self.storage("samples", bytemuck::cast_slice(&samples)),
                offsets: self.storage("offsets", bytemuck::cast_slice(&offsets)),
            });
            if texels == 0 {
                break;
            }
            first = end;
        }
        *guard = Some(Uploaded {
            key,
            chunks,
            chunk_of,
        });
        guard
    }

    fn dispatch(
        &self,
        kernel: &Kernel,
        buffers: &[&wgpu::Buffer],
        items: usize,
        encoder: &mut wgpu::CommandEncoder,
    ) {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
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

    /// Run a per-item kernel (texel_errors, projection) on one chunk: its bindings are the
    /// uniforms, the chunk, a per-batch list, the parameters and one output; returns the
    /// output as f32.
    #[allow(clippy::too_many_arguments)]
    fn run_batch(
        &self,
        kernel: &Kernel,
        chunk: &Chunk,
        uniforms: GpuUniforms,
        list: &[u8],
        params: &wgpu::Buffer,
        items: usize,
        out_words: usize,
    ) -> Vec<f32> {
        let uniforms = self.uniform(uniforms);
        let list = self.storage("list", list);
        let out = self.output("out", out_words);
        let mut encoder = self.encoder();
        self.dispatch(
            kernel,
            &[
                &uniforms,
                &chunk.samples,
                &chunk.offsets,
                &list,
                params,
                &out,
            ],
            items,
            &mut encoder,
        );
        self.read_back(encoder, &out, out_words)
    }

    fn encoder(&self) -> wgpu::CommandEncoder {
        self.ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }

    /// Entries of `texels` (job order) that lie in chunk `c`, with chunk-local indices.
    fn chunk_entries(up: &Uploaded, texels: &[u32], c: usize) -> (Vec<usize>, Vec<u32>) {
        let first = up.chunks[c].first as u32;
        texels
            .iter()
            .enumerate()
            .filter(|(_, &t)| up.chunk_of[t as usize] as usize == c)
            .map(|(i, &t)| (i, t - first))
            .unzip()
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

    fn lm_normal_equations(
        &self,
        data: &Lumitexels,
        job: &ClusterJob,
    ) -> Vec<[NormalEquations; 3]> {
        let clusters = job.params.len();
        let lobes = job.params.first().map_or(0, |p| p[0].lobes) as u32;
        let mut totals = vec![[NormalEquations::default(); 3]; clusters];
        let guard = self.ensure_uploaded(data);
        let up = guard.as_ref().expect("uploaded");
        let params = self.storage("params", bytemuck::cast_slice(&params_words(job.params)));
        let max_tiles = (self.max_words() / (3 * SUMS)).max(1);
        for (c, chunk) in up.chunks.iter().enumerate() {
            let (job_index, local) = Self::chunk_entries(up, job.texels, c);
            if job_index.is_empty() {
                continue;
            }
            // Entries grouped by cluster (stable), then tiles walking each cluster's samples.
            let mut order: Vec<usize> = (0..job_index.len()).collect();
            order.sort_by_key(|&i| job.cluster[job_index[i]]);
            let entries: Vec<u32> = order.iter().map(|&i| local[i]).collect();
            let cluster_of: Vec<u32> = order.iter().map(|&i| job.cluster[job_index[i]]).collect();
            let counts: Vec<u32> = entries
                .iter()
                .map(|&t| {
                    let t = chunk.first + t as usize;
                    data.offsets[t + 1] - data.offsets[t]
                })
                .collect();
            let mut tiles: Vec<GpuTile> = Vec::new();
            let mut e = 0;
            while e < entries.len() {
                let cluster = cluster_of[e];
                let (mut skip, mut filled) = (0u32, 0u32);
                let mut tile = GpuTile {
                    cluster,
                    entry: e as u32,
                    skip: 0,
                    count: 0,
                };
                while e < entries.len() && cluster_of[e] == cluster {
                    let left = counts[e] - skip;
                    let take = left.min(TILE_SAMPLES - filled);
                    tile.count += take;
                    filled += take;
                    skip += take;
                    if skip == counts[e] {
                        e += 1;
                        skip = 0;
                    }
                    if filled == TILE_SAMPLES {
                        if tile.count > 0 {
                            tiles.push(tile);
                        }
                        tile = GpuTile {
                            cluster,
                            entry: e as u32,
                            skip,
                            count: 0,
                        };
                        filled = 0;
                    }
                }
                if tile.count > 0 {
                    tiles.push(tile);
                }
            }
            let entries_buf = self.storage("entries", bytemuck::cast_slice(&entries));
            for batch in tiles.chunks(max_tiles) {
                let mut cluster_tiles = vec![0u32; clusters + 1];
                for t in batch {
                    cluster_tiles[t.cluster as usize + 1] += 1;
                }
                for k in 0..clusters {
                    cluster_tiles[k + 1] += cluster_tiles[k];
                }
                let uniforms = self.uniform(GpuUniforms {
                    a: lobes,
                    b: batch.len() as u32,
                    c: clusters as u32,
                    pad: 0,
                });
                let tiles_buf = self.storage("tiles", bytemuck::cast_slice(batch));
                let partials = self.output("partials", batch.len() * 3 * SUMS);
                let ranges = self.storage("cluster tiles", bytemuck::cast_slice(&cluster_tiles));
                let sums = self.output("sums", clusters * 3 * SUMS);
                let buffers = [
                    &uniforms,
                    &chunk.samples,
                    &chunk.offsets,
                    &entries_buf,
                    &tiles_buf,
                    &params,
                    &partials,
                    &ranges,
                    &sums,
                ];
                let mut encoder = self.encoder();
                self.dispatch(
                    &self.kernels[lobes as usize].tile_sums,
                    &buffers,
                    batch.len() * 3,
                    &mut encoder,
                );
                self.dispatch(
                    &self.kernels[lobes as usize].reduce_tiles,
                    &buffers,
                    clusters * 3 * SUMS,
                    &mut encoder,
                );
                let values = self.read_back(encoder, &sums, clusters * 3 * SUMS);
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
            for (i, &k) in cluster_of.iter().enumerate() {
                for ch in 0..3 {
                    totals[k as usize][ch].samples += counts[i] as u64;
                }
            }
        }
        for ne in totals.iter_mut().flatten() {
            ne.symmetrise();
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
        let lobes = candidates[0][0].lobes as u32;
        let guard = self.ensure_uploaded(data);
        let up = guard.as_ref().expect("uploaded");
        let params = self.storage("params", bytemuck::cast_slice(&params_words(candidates)));
        let max_segments = (self.max_words() / k).max(1);
        for (c, chunk) in up.chunks.iter().enumerate() {
            let (job_index, local) = Self::chunk_entries(up, texels, c);
            // Segments of at most SEGMENT_SAMPLES samples, in job order.
            let mut segments = Vec::new();
            let mut owner = Vec::new();
            for (&j, &t) in job_index.iter().zip(&local) {
                let global = chunk.first + t as usize;
                let n = data.offsets[global + 1] - data.offsets[global];
                let mut start = 0;
                while start < n {
                    let count = (n - start).min(SEGMENT_SAMPLES);
                    segments.push(GpuSegment {
                        texel: t,
                        start,
                        count,
                        pad: 0,
                    });
                    owner.push(j);
                    start += count;
                }
            }
            for (segs, own) in segments
                .chunks(max_segments)
                .zip(owner.chunks(max_segments))
            {
                let values = self.run_batch(
                    &self.kernels[lobes as usize].texel_errors,
                    chunk,
                    GpuUniforms {
                        a: lobes,
                        b: segs.len() as u32,
                        c: k as u32,
                        pad: 0,
                    },
                    bytemuck::cast_slice(segs),
                    &params,
                    segs.len() * k,
                    segs.len() * k,
                );
                for (i, &j) in own.iter().enumerate() {
                    for m in 0..k {
                        out[j * k + m] += values[i * k + m] as f64;
                    }
                }
            }
        }
        for (j, &t) in texels.iter().enumerate() {
            let n = data.samples_of(t as usize);
            if n > 0 {
                for m in 0..k {
                    out[j * k + m] /= n as f64;
                }
            }
        }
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
        // Loop iterations of one texel in the kernel (see LOOP_LIMIT): texels beyond it go to
        // the CPU reference.
        let lobes_n = basis.first().map_or(0, |b| b[0].lobes);
        let work =
            |t: u32| 3 * data.samples_of(t as usize) * (k * (k + 1) / 2 + k * (lobes_n + 1) + k);
        if texels.iter().any(|&t| work(t) >= LOOP_LIMIT) {
            let (heavy, light): (Vec<usize>, Vec<usize>) =
                (0..texels.len()).partition(|&i| work(texels[i]) >= LOOP_LIMIT);
            let pick = |idx: &[usize]| idx.iter().map(|&i| texels[i]).collect::<Vec<u32>>();
            let on_gpu = self.projection(data, &pick(&light), basis);
            let on_cpu = crate::backend::cpu::projection(data, &pick(&heavy), basis);
            let mut sys = ProjectionSystems {
                k,
                gram: vec![0.0; texels.len() * k * k],
                atb: vec![0.0; texels.len() * k],
                btb: vec![0.0; texels.len()],
            };
            for (part, idx) in [(&on_gpu, &light), (&on_cpu, &heavy)] {
                for (a, &i) in idx.iter().enumerate() {
                    sys.gram[i * k * k..(i + 1) * k * k]
                        .copy_from_slice(&part.gram[a * k * k..(a + 1) * k * k]);
                    sys.atb[i * k..(i + 1) * k].copy_from_slice(&part.atb[a * k..(a + 1) * k]);
                    sys.btb[i] = part.btb[a];
                }
            }
            return sys;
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
        let lobes = basis[0][0].lobes as u32;
        let guard = self.ensure_uploaded(data);
        let up = guard.as_ref().expect("uploaded");
        let params = self.storage("params", bytemuck::cast_slice(&params_words(basis)));
        let max_entries = (self.max_words() / stride).max(1);
        for (c, chunk) in up.chunks.iter().enumerate() {
            let (job_index, local) = Self::chunk_entries(up, texels, c);
            for (idx, loc) in job_index.chunks(max_entries).zip(local.chunks(max_entries)) {
                let values = self.run_batch(
                    &self.kernels[lobes as usize].projection,
                    chunk,
                    GpuUniforms {
                        a: lobes,
                        b: loc.len() as u32,
                        c: k as u32,
                        pad: 0,
                    },
                    bytemuck::cast_slice(loc),
                    &params,
                    loc.len(),
                    loc.len() * stride,
                );
                for (i, &j) in idx.iter().enumerate() {
                    let v = &values[i * stride..(i + 1) * stride];
                    for m in 0..k * k {
                        sys.gram[j * k * k + m] = v[m] as f64;
                    }
                    for m in 0..k {
                        sys.atb[j * k + m] = v[k * k + m] as f64;
                    }
                    sys.btb[j] = v[k * k + k] as f64;
                }
            }
        }
        sys
    }
}
