//! CPU reference of resampling (`shaders/resample_image.wgsl`): per photograph, every
//! texel's visibility by ray casting ([`crate::model::visibility::classify`]) and its
//! bilinear radiance read, assembled into the CSR lumitexels.

use rayon::prelude::*;

use crate::backend::ResampleStats;
use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::model::atlas::Atlas;
use crate::model::footprint::normal_spread;
use crate::model::lumitexels::Lumitexels;
use crate::model::photo::{Photo, PixelStatus};
use crate::model::visibility::{classify, MeshBvh, Rejection, RejectionCounts, VisibilityOptions};

/// One accepted sample before it is placed in the CSR arrays.
#[derive(Clone, Copy)]
pub(crate) struct RawSample {
    pub(crate) texel: u32,
    pub(crate) w_i: [f32; 3],
    pub(crate) w_o: [f32; 3],
    pub(crate) cos_i: f32,
    pub(crate) cos_o: f32,
    pub(crate) cos_io: f32,
    pub(crate) r: [f32; 3],
    pub(crate) spread: f32,
}

/// The CPU reference of resampling: visibility by ray casting ([`classify`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuResampler;

impl crate::backend::Resampler for CpuResampler {
    fn name(&self) -> String {
        "cpu ray casting".into()
    }

    fn path(&self) -> crate::model::visibility::VisibilityPath {
        crate::model::visibility::VisibilityPath::Cpu
    }

    fn steps(&self, images: usize) -> u64 {
        images as u64
    }

    fn resample(
        &self,
        scan: &Scan,
        atlas: &Atlas,
        bvh: &MeshBvh,
        visibility: &VisibilityOptions,
        on_step: &mut dyn FnMut(),
    ) -> Result<crate::backend::Resampled, ScanError> {
        let (lumitexels, stats) = resample(scan, atlas, bvh, visibility, |_| on_step())?;
        Ok(crate::backend::Resampled {
            lumitexels,
            stats,
            shadow_map_size: None,
        })
    }
}

/// Resample every photograph of the scan into lumitexels, one photograph in memory at a
/// time. `on_image` is called after each image (progress).
pub fn resample(
    scan: &Scan,
    atlas: &Atlas,
    bvh: &MeshBvh,
    visibility: &VisibilityOptions,
    mut on_image: impl FnMut(usize),
) -> Result<(Lumitexels, ResampleStats), ScanError> {
    let start = std::time::Instant::now();
    let mut samples = ImageOrder::default();
    let mut stats = ResampleStats {
        texels: atlas.texels.len(),
        ..Default::default()
    };
    // Photographs decoded in parallel, as many at a time as there are threads (each
    // header-checked first); then resampled one by one, each in parallel over texels.
    let batch = rayon::current_num_threads().max(1);
    let mut photos = Vec::new().into_iter();
    for (k, entry) in scan.images.iter().enumerate() {
        if k % batch == 0 {
            photos = scan
                .load_photos(k..(k + batch).min(scan.images.len()))?
                .into_iter();
        }
        let photo = photos.next().expect("a photograph per image of the batch");
        let camera = &scan.cameras[entry.camera];
        let light = &scan.lights[entry.light];
        let (image, rejected) = resample_image(atlas, bvh, visibility, camera, light, &photo);
        stats.pairs += atlas.texels.len() as u64;
        stats.rejected.merge(&rejected);
        stats.bad_pixels.push(photo.bad_pixels);
        stats.masked_pixels.push(photo.masked_pixels);
        stats.photo_max.push(photo.max());
        stats.samples_per_image.push(image.len());
        samples.push_image(&image);
        on_image(k);
    }
    let total = samples.len();
    if total > u32::MAX as usize {
        return Err(ScanError::Invalid {
            path: scan.json_path.clone(),
            problem: format!(
                "{total} samples exceed the 2^32 a lumitexel buffer can index; use a smaller atlas"
            ),
        });
    }
    let lumitexels = samples.into_csr(atlas.texels.len());
    stats.samples = total;
    stats.seconds = start.elapsed().as_secs_f64();
    Ok((lumitexels, stats))
}

/// Samples of one image for all texels, in texel order, plus the rejections.
pub(crate) fn resample_image(
    atlas: &Atlas,
    bvh: &MeshBvh,
    options: &VisibilityOptions,
    camera: &crate::model::camera::Camera,
    light: &crate::model::camera::Light,
    photo: &Photo,
) -> (Vec<RawSample>, RejectionCounts) {
    const CHUNK: usize = 1024;
    let parts: Vec<(Vec<RawSample>, RejectionCounts)> = atlas
        .texels
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(chunk, texels)| {
            let mut out = Vec::new();
            let mut rejected = RejectionCounts::default();
            for (k, texel) in texels.iter().enumerate() {
                let verdict = classify(bvh, options, texel, camera, light, |px| {
                    photo.tap_status(px) == PixelStatus::Masked
                });
                let v = match verdict {
                    Ok(v) => v,
                    Err(reason) => {
                        rejected.add(reason);
                        continue;
                    }
                };
                if photo.tap_status(v.pixel) == PixelStatus::Bad {
                    rejected.add(Rejection::BadPixel);
                    continue;
                }
                let radiance = photo.bilinear(v.pixel);
                let d2 = v.light_distance * v.light_distance;
                let r = [0, 1, 2].map(|c| radiance[c] * d2 / light.intensity[c]);
                out.push(RawSample {
                    texel: (chunk * CHUNK + k) as u32,
                    w_i: v.w_i.to_array(),
                    w_o: v.w_o.to_array(),
                    cos_i: v.cos_i,
                    cos_o: v.cos_o,
                    cos_io: v.w_i.dot(v.w_o),
                    r,
                    spread: normal_spread(
                        camera,
                        texel.position,
                        texel.normal,
                        v.pixel,
                        texel.curvature,
                    ),
                });
            }
            (out, rejected)
        })
        .collect();
    let mut samples = Vec::with_capacity(parts.iter().map(|p| p.0.len()).sum());
    let mut rejected = RejectionCounts::default();
    for (s, r) in parts {
        samples.extend(s);
        rejected.merge(&r);
    }
    (samples, rejected)
}

/// Every photograph's samples as they are made: in image order, each image's in texel
/// order, column by column. [`ImageOrder::into_csr`] sorts them into the CSR lumitexels a
/// column at a time, each column freed as its sorted copy is made, so the sort holds the
/// samples about 1.3 times (72 bytes a sample) where a copy of every sample held them
/// twice (112 bytes): 30M samples, 3.4 GB at once before.
#[derive(Default)]
pub(crate) struct ImageOrder {
    per_image: Vec<usize>,
    texel: Vec<u32>,
    w_i: Vec<[f32; 3]>,
    w_o: Vec<[f32; 3]>,
    cos_i: Vec<f32>,
    cos_o: Vec<f32>,
    cos_io: Vec<f32>,
    r: Vec<[f32; 3]>,
    spread: Vec<f32>,
}

impl ImageOrder {
    /// The next image's samples (in texel order).
    pub(crate) fn push_image(&mut self, samples: &[RawSample]) {
        self.per_image.push(samples.len());
        self.texel.extend(samples.iter().map(|s| s.texel));
        self.w_i.extend(samples.iter().map(|s| s.w_i));
        self.w_o.extend(samples.iter().map(|s| s.w_o));
        self.cos_i.extend(samples.iter().map(|s| s.cos_i));
        self.cos_o.extend(samples.iter().map(|s| s.cos_o));
        self.cos_io.extend(samples.iter().map(|s| s.cos_io));
        self.r.extend(samples.iter().map(|s| s.r));
        self.spread.extend(samples.iter().map(|s| s.spread));
    }

    pub(crate) fn len(&self) -> usize {
        self.texel.len()
    }

    /// Counting sort into CSR order (per texel, by image), one column at a time.
    pub(crate) fn into_csr(self, texels: usize) -> Lumitexels {
        let mut offsets = vec![0u32; texels + 1];
        for &t in &self.texel {
            offsets[t as usize + 1] += 1;
        }
        for t in 0..texels {
            offsets[t + 1] += offsets[t];
        }
        // Each sample's place in CSR order, written over its texel: the samples come in
        // image order, so each texel's are placed by image.
        let mut place = self.texel;
        let mut cursor = offsets[..texels].to_vec();
        for p in place.iter_mut() {
            let t = *p as usize;
            *p = cursor[t];
            cursor[t] += 1;
        }
        drop(cursor);
        let mut image = vec![0u32; place.len()];
        let mut first = 0;
        for (k, &n) in self.per_image.iter().enumerate() {
            for &p in &place[first..first + n] {
                image[p as usize] = k as u32;
            }
            first += n;
        }
        // Fields are evaluated in order: each column's source is freed before the next
        // column is sorted.
        Lumitexels {
            offsets,
            image: image.into(),
            w_i: sorted(self.w_i, &place).into(),
            w_o: sorted(self.w_o, &place).into(),
            cos_i: sorted(self.cos_i, &place),
            cos_o: sorted(self.cos_o, &place),
            cos_io: sorted(self.cos_io, &place).into(),
            r: sorted(self.r, &place).into(),
            spread: sorted(self.spread, &place).into(),
            device: Default::default(),
        }
    }
}

/// `column` moved to `place` (a permutation); `column` is freed on return.
fn sorted<T: Copy + Default>(column: Vec<T>, place: &[u32]) -> Vec<T> {
    let mut out = vec![T::default(); column.len()];
    for (&v, &p) in column.iter().zip(place) {
        out[p as usize] = v;
    }
    out
}

/// Counting sort of per-image samples into CSR order (per texel, by image): the reference
/// [`ImageOrder::into_csr`] is tested against.
#[cfg(test)]
pub(crate) fn assemble(texels: usize, per_image: &[Vec<RawSample>]) -> Lumitexels {
    let mut offsets = vec![0u32; texels + 1];
    for s in per_image.iter().flatten() {
        offsets[s.texel as usize + 1] += 1;
    }
    for t in 0..texels {
        offsets[t + 1] += offsets[t];
    }
    let total = offsets[texels] as usize;
    let mut lt = Lumitexels {
        offsets: offsets.clone(),
        image: vec![0; total].into(),
        w_i: vec![[0.0; 3]; total].into(),
        w_o: vec![[0.0; 3]; total].into(),
        cos_i: vec![0.0; total],
        cos_o: vec![0.0; total],
        cos_io: vec![0.0; total].into(),
        r: vec![[0.0; 3]; total].into(),
        spread: vec![0.0; total].into(),
        device: Default::default(),
    };
    let mut cursor = offsets;
    for (k, samples) in per_image.iter().enumerate() {
        for s in samples {
            let at = cursor[s.texel as usize] as usize;
            cursor[s.texel as usize] += 1;
            lt.image[at] = k as u32;
            lt.w_i[at] = s.w_i;
            lt.w_o[at] = s.w_o;
            lt.cos_i[at] = s.cos_i;
            lt.cos_o[at] = s.cos_o;
            lt.cos_io[at] = s.cos_io;
            lt.r[at] = s.r;
            lt.spread[at] = s.spread;
        }
    }
    lt
}
