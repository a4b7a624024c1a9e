//! Host side of `shaders/relit.wgsl`: the relit copy of a data set made on the device
//! from the samples and directions already there.

use crate::backend::gpu::dispatch::copy_sample_rows;
use crate::backend::gpu::resident::{Chunk, DeviceSamples, SampleTexture};
use crate::backend::gpu::GpuBackend;
use crate::backend::layout::{GpuSample, GpuUniforms, SAMPLES_PER_ROW};
use crate::model::lumitexels::Lumitexels;

impl GpuBackend {
    /// The device's copy of `out`, the relit `data` (see [`crate::backend::cpu::relit::relit`]):
    /// `relit` recomputes the cosines from the samples and directions on the device, and
    /// the result is kept as `out`'s upload, sharing `data`'s directions.
    pub(crate) fn relit_on_device(
        &self,
        data: &Lumitexels,
        normals: &[glam::Vec3],
        out: &Lumitexels,
    ) {
        let guard = self.ensure_extras(data);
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
            let extras = chunk.extras.get().expect("ensured");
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
                extras: extras.clone().into(),
            });
        }
        out.device.attach(std::sync::Arc::new(DeviceSamples {
            context: self.ctx.id,
            chunks,
        }));
    }
}

pub(crate) fn relit(gpu: &GpuBackend, data: &Lumitexels, normals: &[glam::Vec3]) -> Lumitexels {
    let out = crate::backend::cpu::relit::relit(data, normals);
    if gpu.samples_on_device {
        gpu.relit_on_device(data, normals, &out);
    }
    out
}
