//! Samples on the device: a data set's copy there ([`DeviceSamples`], attached to the
//! data set itself, see [`crate::model::lumitexels`]), uploaded once or left there by GPU
//! resampling, and the LM member runs built from it and kept by member list.

use bytemuck::Zeroable;

use crate::backend::cpu::gather_samples::gather_samples;
use crate::backend::gpu::GpuBackend;
use crate::backend::layout::{gpu_sample, GpuSample, SAMPLES_PER_ROW, SAMPLE_STEP};
use std::sync::{Arc, OnceLock};

use crate::model::lumitexels::{find_in, DeviceCopy, Lumitexels};

/// Samples in an `rgba32float` texture ([`SAMPLES_PER_ROW`] per row).
pub(crate) struct SampleTexture {
    pub(crate) view: wgpu::TextureView,
    pub(crate) _texture: wgpu::Texture,
}

/// A slice of the data set's samples on the GPU: samples `base..base + len`. Chunks cut
/// through lumitexels where they must; every kernel sums a lumitexel's pieces.
pub(crate) struct Chunk {
    pub(crate) base: usize,
    pub(crate) len: usize,
    pub(crate) samples: SampleTexture,
    /// The same samples' directions (`SampleExtra` of shaders/resample_image.wgsl: w_i and
    /// image, w_o), for relighting and the normal fit; shared by a data set and its
    /// relit copies. Empty until needed when the data came from the host.
    pub(crate) extras: OnceLock<Arc<SampleTexture>>,
}

/// A data set's samples on one GPU context: the device copy this backend attaches to the
/// data set ([`crate::model::lumitexels::DeviceCopies`]).
pub(crate) struct DeviceSamples {
    /// The [`crate::backend::gpu::device::GpuContext::id`] it lives on.
    pub(crate) context: u64,
    pub(crate) chunks: Vec<Chunk>,
}

impl DeviceSamples {
    pub(crate) fn has_extras(&self) -> bool {
        self.chunks.iter().all(|c| c.extras.get().is_some())
    }
}

/// Member lists (each a cluster's lumitexels, in job order) uploaded together as
/// `tile_sums` reads them: each list a run padded with zero samples to whole steps, the
/// runs back to back in textures of at most [`GpuBackend::max_chunk_samples`].
pub(crate) struct MemberUpload {
    pub(crate) textures: Vec<SampleTexture>,
    /// Per list: the list, its first sample (over the textures, each holding
    /// `max_chunk_samples`), padded length and real samples (what enters the sums).
    pub(crate) runs: Vec<MemberRun>,
    pub(crate) bytes: usize,
    /// The call that last used it (for eviction).
    pub(crate) last_used: u64,
}

pub(crate) struct MemberRun {
    pub(crate) key: MemberKey,
    pub(crate) start: usize,
    pub(crate) len: usize,
    pub(crate) samples: u64,
}

/// A member list is its own key (texel indices in order): no hash collision can give a
/// cluster another list's sums.
pub(crate) type MemberKey = std::sync::Arc<[u32]>;

/// LM uploads by member list. The unit of reuse is the member list, not the job: a
/// cluster's starts share one list, and the job shrinks as problems converge while the
/// lists stay the same. Lists a call needs that are not uploaded yet go up together.
#[derive(Default)]
pub(crate) struct MemberCache {
    /// The data set ([`crate::model::lumitexels::DeviceCopies::id`]) the runs are of.
    pub(crate) data: Option<u64>,
    pub(crate) uploads: Vec<MemberUpload>,
    /// Where each list is: (upload, run).
    pub(crate) index: std::collections::HashMap<MemberKey, (usize, usize)>,
    pub(crate) calls: u64,
}

/// Bytes of member uploads kept beyond those the current call uses (least recently used
/// go first).
pub(crate) const SPARE_MEMBER_BYTES: usize = 512 << 20;

impl GpuBackend {
    /// Most samples one texture holds: rows up to the adapter's limit, and 1 GiB.
    pub(crate) fn max_chunk_samples(&self) -> usize {
        let rows = (self.ctx.limits.max_texture_dimension_2d as usize).min(self.max_chunk_rows);
        rows * SAMPLES_PER_ROW
    }
}

impl GpuBackend {
    /// A texture holding `samples` (the last row padded with zero samples).
    pub(crate) fn sample_texture(&self, samples: &[GpuSample]) -> SampleTexture {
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
}

impl GpuBackend {
    /// A sample texture of `samples` (whole rows), not written yet.
    pub(crate) fn empty_sample_texture(&self, samples: usize) -> wgpu::Texture {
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
}

impl GpuBackend {
    /// The data set's samples on this device: the copy attached to `data` (by the GPU
    /// resampler or an earlier call), or uploaded now and attached.
    pub(crate) fn ensure_uploaded(&self, data: &Lumitexels) -> Arc<DeviceSamples> {
        data.device.find_or_attach(
            |d: &DeviceSamples| d.context == self.ctx.id,
            || self.upload(data),
        )
    }

    fn upload(&self, data: &Lumitexels) -> DeviceSamples {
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
                    extras: OnceLock::new(),
                }
            })
            .collect();
        DeviceSamples {
            context: self.ctx.id,
            chunks,
        }
    }
}

impl GpuBackend {
    /// Among a data set's device copies (see
    /// [`crate::backend::normal_problems::ProblemSource::device`]), this device's, if it
    /// holds the samples' directions too.
    pub(crate) fn resident_with_extras(&self, copies: &[DeviceCopy]) -> Option<Arc<DeviceSamples>> {
        find_in(copies, |d: &DeviceSamples| {
            d.context == self.ctx.id && d.has_extras()
        })
    }
}

impl GpuBackend {
    /// As [`GpuBackend::ensure_uploaded`], with the samples' directions on the device too
    /// (uploaded from `data` when resampling did not leave them there).
    pub(crate) fn ensure_extras(&self, data: &Lumitexels) -> Arc<DeviceSamples> {
        let up = self.ensure_uploaded(data);
        for chunk in &up.chunks {
            chunk.extras.get_or_init(|| {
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
                            spread: 0.0,
                        }
                    })
                    .collect();
                Arc::new(self.sample_texture(&extras))
            });
        }
        up
    }
}

impl GpuBackend {
    /// Upload the listed member lists (distinct: the caller merges equal ones) that are
    /// not uploaded yet, together; return, per list, where it is: (upload, run). Uploads no recent call used are dropped beyond
    /// [`SPARE_MEMBER_BYTES`].
    pub(crate) fn ensure_members<'a>(
        &'a self,
        data: &Lumitexels,
        lists: &[&[u32]],
    ) -> (std::sync::MutexGuard<'a, MemberCache>, Vec<(usize, usize)>) {
        self.ensure_members_on(data, lists, self.samples_on_device)
    }
}

impl GpuBackend {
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
}

impl GpuBackend {
    pub(crate) fn ensure_members_on<'a>(
        &'a self,
        data: &Lumitexels,
        lists: &[&[u32]],
        on_device: bool,
    ) -> (std::sync::MutexGuard<'a, MemberCache>, Vec<(usize, usize)>) {
        let mut cache = self.members.lock().expect("not poisoned");
        let data_key = data.device.id();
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
}
