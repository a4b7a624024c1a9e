//! The mesh's silhouette on the GPU (shaders/silhouette.wgsl), a small render pipeline
//! on the run's [`GpuContext`]; the CPU reference is [`crate::backend::cpu::silhouette::silhouette`].
//!
//! The XOR with the object mask, and the box filter of a supersampled render into
//! coverage ([`crate::backend::SilhouetteRenderer::coverage`], shared with the CPU
//! reference), run on the CPU after reading the r8unorm target back: the target is one
//! byte a pixel (1.2 MB at 4x 320x240) and each a single pass over it, while a compute
//! reduction would need a second pass, a mask texture and atomics per evaluation for the
//! same 4-byte answer (not measured against one).

use std::collections::HashMap;
use std::sync::Mutex;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use crate::backend::gpu::device::GpuContext;
use crate::backend::SilhouetteRenderer;
use crate::model::camera::{Intrinsics, Pose};
use crate::model::mask::Mask;
use crate::model::mesh::Mesh;

/// The pose and intrinsics (`SilhouetteCamera` in shaders/silhouette.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuSilhouetteCamera {
    pub row0: [f32; 4],
    pub row1: [f32; 4],
    pub row2: [f32; 4],
    pub focal: [f32; 4],
    pub size: [f32; 4],
}

impl GpuSilhouetteCamera {
    pub fn new(k: &Intrinsics, pose: &Pose) -> Self {
        let m = pose.to_rows();
        let row = |r: usize| m[r].map(|v| v as f32);
        GpuSilhouetteCamera {
            row0: row(0),
            row1: row(1),
            row2: row(2),
            focal: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
            size: [k.width as f32, k.height as f32, 0.0, 0.0],
        }
    }
}

struct Target {
    view: wgpu::TextureView,
    texture: wgpu::Texture,
    staging: wgpu::Buffer,
    padded_row: u32,
}

/// Silhouettes of one mesh (uploaded once) on the GPU.
pub struct GpuSilhouette<'a> {
    ctx: &'a GpuContext,
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    /// The mesh, for cameras with a lens: the rasteriser draws straight edges, which a
    /// lens curves, so those silhouettes are the CPU's exact per-pixel test
    /// ([`crate::backend::cpu::silhouette::silhouette_through_lens`]).
    mesh: &'a Mesh,
    /// Render targets and read-back buffers per image size (one per search level).
    targets: Mutex<HashMap<(u32, u32), Target>>,
}

const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R8Unorm;

/// The silhouette renderer of a run: the GPU render pass on `ctx` when there is one,
/// else the CPU reference.
pub fn silhouette_renderer<'a>(
    ctx: Option<&'a GpuContext>,
    mesh: &'a Mesh,
) -> Box<dyn SilhouetteRenderer + 'a> {
    match ctx {
        Some(ctx) => Box::new(GpuSilhouette::new(ctx, mesh)),
        None => Box::new(crate::backend::cpu::silhouette::CpuSilhouette(mesh)),
    }
}

impl<'a> GpuSilhouette<'a> {
    pub fn new(ctx: &'a GpuContext, mesh: &'a Mesh) -> Self {
        let device = &ctx.device;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("silhouette"),
            source: wgpu::ShaderSource::Wgsl(super::shaders::SILHOUETTE.into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("silhouette"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("silhouette"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let attributes = [wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Float32x3,
            offset: 0,
            shader_location: 0,
        }];
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("silhouette"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("silhouette_vertex"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: 12,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &attributes,
                })],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("silhouette_fragment"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let positions: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();
        let vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("silhouette vertices"),
            contents: bytemuck::cast_slice(&positions),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("silhouette indices"),
            contents: bytemuck::cast_slice(&mesh.triangles),
            usage: wgpu::BufferUsages::INDEX,
        });
        GpuSilhouette {
            ctx,
            pipeline,
            layout,
            vertices,
            indices,
            index_count: 3 * mesh.triangles.len() as u32,
            mesh,
            targets: Mutex::new(HashMap::new()),
        }
    }

    fn target(&self, width: u32, height: u32) -> Target {
        let device = &self.ctx.device;
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("silhouette target"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let padded_row =
            width.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let staging = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("silhouette read back"),
            size: (padded_row * height) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Target {
            view: texture.create_view(&Default::default()),
            texture,
            staging,
            padded_row,
        }
    }
}

impl SilhouetteRenderer for GpuSilhouette<'_> {
    fn name(&self) -> String {
        format!("gpu ({})", self.ctx.adapter.name)
    }

    fn silhouette(&self, k: &Intrinsics, pose: &Pose) -> Mask {
        if k.lens.is_some() {
            return crate::backend::cpu::silhouette::silhouette_through_lens(self.mesh, k, pose);
        }
        let device = &self.ctx.device;
        let mut targets = self.targets.lock().expect("silhouette targets");
        let target = targets
            .entry((k.width, k.height))
            .or_insert_with(|| self.target(k.width, k.height));
        let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("silhouette camera"),
            contents: bytemuck::bytes_of(&GpuSilhouetteCamera::new(k, pose)),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("silhouette"),
            layout: &self.layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: uniform.as_entire_binding(),
            }],
        });
        let mut encoder = device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("silhouette"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &target.view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &group, &[]);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..self.index_count, 0, 0..1);
        }
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &target.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &target.staging,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(target.padded_row),
                    rows_per_image: Some(k.height),
                },
            },
            wgpu::Extent3d {
                width: k.width,
                height: k.height,
                depth_or_array_layers: 1,
            },
        );
        self.ctx.queue.submit(Some(encoder.finish()));
        let (tx, rx) = std::sync::mpsc::channel();
        target.staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .expect("GPU device lost while waiting");
        rx.recv()
            .expect("map callback ran")
            .expect("GPU buffer mapping failed");
        let (w, h) = (k.width as usize, k.height as usize);
        let mut inside = Vec::with_capacity(w * h);
        {
            let view = target.staging.get_mapped_range(..).expect("mapped");
            for row in view.chunks_exact(target.padded_row as usize).take(h) {
                inside.extend(row[..w].iter().map(|&v| v > 127));
            }
        }
        target.staging.unmap();
        Mask {
            width: w,
            height: h,
            inside,
        }
    }
}
