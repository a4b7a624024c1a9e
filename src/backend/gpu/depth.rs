//! The depth pass of GPU visibility (`shaders/depth.wgsl`): the mesh's depth from a
//! camera at its image's resolution, or from a light (a shadow map), rendered into a depth
//! texture that `resample_image` reads. Its CPU reference is
//! [`crate::backend::cpu::depth::depth_map`] (ray casting through each pixel centre).

use glam::Vec3;

use crate::backend::gpu::resample_image::{GpuResampler, DEPTH_FORMAT};
use crate::backend::layout::DepthView;
use crate::model::mesh::Mesh;

impl GpuResampler {
    /// Render the mesh's depth from `view` into layer `layer` of `target`.
    pub(crate) fn render_depth(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        mesh: &(wgpu::Buffer, wgpu::Buffer, u32),
        view: &DepthView,
        pipeline: &wgpu::RenderPipeline,
        target: &wgpu::Texture,
        layer: u32,
    ) {
        let uniform = self.buffer(
            "depth view",
            bytemuck::bytes_of(view),
            wgpu::BufferUsages::UNIFORM,
        );
        let group = self
            .ctx
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("depth"),
                layout: &self.depth_layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform.as_entire_binding(),
                }],
            });
        let attachment = target.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2),
            base_array_layer: layer,
            array_layer_count: Some(1),
            ..Default::default()
        });
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("depth"),
            color_attachments: &[],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &attachment,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        // The view's own size: a smaller image than the batch's largest uses a corner.
        pass.set_viewport(0.0, 0.0, view.range[0], view.range[1], 0.0, 1.0);
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, &group, &[]);
        pass.set_vertex_buffer(0, mesh.0.slice(..));
        pass.set_index_buffer(mesh.1.slice(..), wgpu::IndexFormat::Uint32);
        pass.draw_indexed(0..mesh.2, 0, 0..1);
    }

    /// The camera depth map of `view` (no depth bias, as resampling renders it), read back
    /// as view-space depths row by row; `f32::INFINITY` where no surface is seen.
    pub fn depth_map(&self, mesh: &Mesh, view: &DepthView) -> Vec<f32> {
        use wgpu::util::DeviceExt;
        let device = &self.ctx.device;
        let positions: Vec<[f32; 3]> = mesh.positions.iter().map(|p: &Vec3| p.to_array()).collect();
        let indices: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
        let buffer = |label: &str, bytes: &[u8], usage| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage,
            })
        };
        let buffers = (
            buffer(
                "positions",
                bytemuck::cast_slice(&positions),
                wgpu::BufferUsages::VERTEX,
            ),
            buffer(
                "indices",
                bytemuck::cast_slice(&indices),
                wgpu::BufferUsages::INDEX,
            ),
            indices.len() as u32,
        );
        let (w, h) = (view.range[0] as u32, view.range[1] as u32);
        let target = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("depth map"),
            size: wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let row_bytes = (4 * w).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let staging = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("depth map"),
            size: (row_bytes * h) as u64,
            usage: wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        self.render_depth(
            &mut encoder,
            &buffers,
            view,
            &self.camera_pipeline,
            &target,
            0,
        );
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &target,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::DepthOnly,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &staging,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row_bytes),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        let bytes = crate::backend::gpu::dispatch::read_back_bytes(
            &self.ctx,
            encoder,
            &staging,
            (row_bytes * h) as u64,
        );
        let stored: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes);
        let per_row = (row_bytes / 4) as usize;
        (0..h as usize)
            .flat_map(|y| (0..w as usize).map(move |x| (x, y)))
            .map(|(x, y)| {
                let d = stored[y * per_row + x];
                // Cleared to 1 (the far plane): nothing drawn there.
                if d >= 1.0 {
                    f32::INFINITY
                } else {
                    view.linear_depth(d)
                }
            })
            .collect()
    }
}
