//! Host side of `shaders/gather_samples.wgsl`: LM member runs and the normal fit's samples
//! copied on the device from the data set's chunks.

use crate::backend::gpu::dispatch::copy_sample_rows;
use crate::backend::gpu::resident::{DeviceSamples, SampleTexture};
use crate::backend::gpu::GpuBackend;
use crate::backend::layout::{GatherSegment, GpuSample, GpuUniforms, SAMPLES_PER_ROW};
use crate::model::lumitexels::Lumitexels;

/// Samples per `gather_samples` thread (GATHER_RUN in shaders/gather_samples.wgsl).
pub(crate) const GATHER_RUN: usize = 16;

impl GpuBackend {
    /// The member samples of `copies` ((destination, source, count) per lumitexel, destinations
    /// in `0..total`) copied by `gather_samples` from the data set's chunks on the device,
    /// into textures of [`GpuBackend::max_chunk_samples`]; the device twin of
    /// [`gather_samples`]. Output pieces stay within one storage binding.
    pub(crate) fn gather_samples_on_device(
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
}

impl GpuBackend {
    /// `copies` ((destination, source, count, frame)) from `up` into sample textures of
    /// `total` samples: plain copies (`gather_samples`), or with `frames` the normal fit's
    /// samples in those frames (`gather_normal_samples`; `up` must hold the directions).
    pub(crate) fn gather_on_device(
        &self,
        up: &DeviceSamples,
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
                        let extras = up.chunks[c].extras.get().expect("directions on the device");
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
}
