//! Compute kernels on the GPU: pipelines with explicit bind-group layouts, buffers,
//! dispatches beyond 65535 workgroups, and the one read-back path.

use wgpu::util::DeviceExt;

use crate::backend::gpu::device::GpuContext;
use crate::backend::gpu::resident::DeviceSamples;
use crate::backend::gpu::GpuBackend;
use crate::backend::layout::{GpuSample, GpuSegment, GpuUniforms, SAMPLES_PER_ROW};
use crate::model::lafortune::ClusterParams;
use crate::model::lumitexels::Lumitexels;

pub(crate) const WORKGROUP: u32 = 64;

pub(crate) struct Kernel {
    pub(crate) pipeline: wgpu::ComputePipeline,
    pub(crate) layout: wgpu::BindGroupLayout,
    /// Binding numbers, in the order `dispatch` gets its resources.
    pub(crate) bindings: Vec<u32>,
}

/// What one binding of a kernel is.
#[derive(Clone, Copy)]
pub(crate) enum Slot {
    Uniform,
    Samples,
    Read,
    Write,
}

/// A kernel with an explicit bind group layout of (binding, slot) pairs.
pub(crate) fn kernel(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    entry: &str,
    slots: &[(u32, Slot)],
    variant: usize,
) -> Kernel {
    // Variant MAX_LOBES + 1 is the GGX model (ChannelParams::variant).
    let ggx = variant == crate::model::lafortune::MAX_LOBES + 1;
    let lobes = if ggx { 1 } else { variant };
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
            constants: &[
                ("LOBES", lobes as f64),
                ("GGX", if ggx { 1.0 } else { 0.0 }),
            ],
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
    encoder: wgpu::CommandEncoder,
    buffer: &wgpu::Buffer,
    bytes: u64,
) -> Vec<u8> {
    read_back_range(ctx, encoder, buffer, 0, bytes)
}

/// As [`read_back_bytes`], `buffer[offset..offset + bytes]` (`offset` a multiple of 4):
/// what reads a large buffer back in pieces, each piece's staging copy freed before the
/// next (a whole-buffer read-back holds the buffer's size twice more on the host, in
/// the staging buffer and the copy).
pub(crate) fn read_back_range(
    ctx: &GpuContext,
    mut encoder: wgpu::CommandEncoder,
    buffer: &wgpu::Buffer,
    offset: u64,
    bytes: u64,
) -> Vec<u8> {
    let size = bytes.max(4).next_multiple_of(4);
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("read back"),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    encoder.copy_buffer_to_buffer(buffer, offset, &staging, 0, size);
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
pub(crate) fn copy_sample_rows(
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

pub(crate) fn params_words(params: &[ClusterParams]) -> Vec<f32> {
    params
        .iter()
        .flat_map(|cp| cp.iter().flat_map(|ch| ch.p.iter().map(|&v| v as f32)))
        .collect()
}

impl GpuBackend {
    pub(crate) fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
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
}

impl GpuBackend {
    pub(crate) fn uniform(&self, u: GpuUniforms) -> wgpu::Buffer {
        self.ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("uniforms"),
                contents: bytemuck::bytes_of(&u),
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }
}

impl GpuBackend {
    pub(crate) fn output(&self, label: &str, words: usize) -> wgpu::Buffer {
        self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (words.max(1) * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }
}

impl GpuBackend {
    /// Largest number of f32 one storage binding may hold.
    pub(crate) fn max_words(&self) -> usize {
        self.ctx
            .limits
            .max_storage_buffer_binding_size
            .min(self.ctx.limits.max_buffer_size) as usize
            / 4
    }
}

impl GpuBackend {
    pub(crate) fn dispatch(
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
}

impl GpuBackend {
    /// Run the encoder and read `buffer` back as f32.
    pub(crate) fn read_back(
        &self,
        encoder: wgpu::CommandEncoder,
        buffer: &wgpu::Buffer,
        words: usize,
    ) -> Vec<f32> {
        let bytes = read_back_bytes(&self.ctx, encoder, buffer, (words * 4) as u64);
        bytemuck::pod_collect_to_vec(&bytes)
    }
}

impl GpuBackend {
    /// Run a per-piece kernel (texel_errors, projection) over every chunk's pieces, in
    /// batches that keep the output binding within limits. Its bindings are the uniforms
    /// (lobes, pieces, `k`), the chunk's samples, the parameters, the pieces and one
    /// output of `words_per_piece` f32 per piece, which `add(entry, values)` receives.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn run_pieces(
        &self,
        kernel: &Kernel,
        up: &DeviceSamples,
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
}

impl GpuBackend {
    pub(crate) fn encoder(&self) -> wgpu::CommandEncoder {
        self.ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }
}

impl GpuBackend {
    /// Per chunk, the pieces of the listed texels' sample ranges that lie in it, each as
    /// (index into `texels`, chunk-local start, count), split at most `max_piece` samples.
    pub(crate) fn pieces(
        up: &DeviceSamples,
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
