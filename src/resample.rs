//! Resampling: photographs → lumitexels.
//!
//! For every (texel, image) pair that [`visibility::classify`] accepts, the radiance is
//! read bilinearly at the projected point and turned into a BRDF sample per channel,
//! `r = L_o d² / I = f_r(w_i, w_o) cos_i` (SPEC section 1).
//!
//! Lumitexels are stored flat: `offsets[t]..offsets[t + 1]` are the samples of texel `t`
//! (the atlas texel of the same index) in structure-of-arrays columns, ordered by image.
//! That is the layout the GPU consumes.

use glam::Vec2;
use rayon::prelude::*;

use crate::atlas::Atlas;
use crate::scan::{Photo, PixelStatus, Scan, ScanError};
use crate::visibility::{classify, MeshBvh, Rejection, RejectionCounts, VisibilityOptions};

/// All lumitexels of a scan, CSR over the atlas texels.
#[derive(Clone, Debug, Default)]
pub struct Lumitexels {
    /// `texels + 1` entries; texel `t` owns samples `offsets[t]..offsets[t+1]`.
    pub offsets: Vec<u32>,
    /// Per sample: the image it came from.
    pub image: Vec<u32>,
    /// World-space unit directions to the light and to the camera.
    pub w_i: Vec<[f32; 3]>,
    pub w_o: Vec<[f32; 3]>,
    /// Local-frame quantities: `dot(n, w_i)`, `dot(n, w_o)`, `dot(w_i, w_o)`.
    pub cos_i: Vec<f32>,
    pub cos_o: Vec<f32>,
    pub cos_io: Vec<f32>,
    /// `L_o d² / I` per channel.
    pub r: Vec<[f32; 3]>,
}

/// A data set's identity, cheap to take: its address, sizes, and a sample of its values.
/// The GPU backend keys what it holds on the device by it.
pub type DataIdentity = (usize, usize, usize, u64);

impl Lumitexels {
    pub fn identity(&self) -> DataIdentity {
        let mut h: u64 = 1469598103934665603;
        let n = self.r.len();
        for i in (0..n).step_by((n / 64).max(1)) {
            h = (h ^ self.r[i][0].to_bits() as u64 ^ (self.cos_i[i].to_bits() as u64) << 32)
                .wrapping_mul(1099511628211);
        }
        (self.r.as_ptr() as usize, n, self.offsets.len(), h)
    }

    pub fn texel_count(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
    pub fn sample_count(&self) -> usize {
        self.image.len()
    }
    pub fn range(&self, texel: usize) -> std::ops::Range<usize> {
        self.offsets[texel] as usize..self.offsets[texel + 1] as usize
    }
    pub fn samples_of(&self, texel: usize) -> usize {
        (self.offsets[texel + 1] - self.offsets[texel]) as usize
    }
}

/// Where a continuous pixel position reads: four taps and their bilinear weights
/// (pixel centres at +0.5, clamped to the edge).
#[inline]
pub fn bilinear_taps(pixel: Vec2, width: usize, height: usize) -> [(usize, f32); 4] {
    let fx = pixel.x - 0.5;
    let fy = pixel.y - 0.5;
    let x0 = fx.floor();
    let y0 = fy.floor();
    let (tx, ty) = (fx - x0, fy - y0);
    let clamp_x = |x: f32| (x.max(0.0) as usize).min(width - 1);
    let clamp_y = |y: f32| (y.max(0.0) as usize).min(height - 1);
    let (xa, xb) = (clamp_x(x0), clamp_x(x0 + 1.0));
    let (ya, yb) = (clamp_y(y0), clamp_y(y0 + 1.0));
    [
        (ya * width + xa, (1.0 - tx) * (1.0 - ty)),
        (ya * width + xb, tx * (1.0 - ty)),
        (yb * width + xa, (1.0 - tx) * ty),
        (yb * width + xb, tx * ty),
    ]
}

impl Photo {
    /// The worst status among the pixels a bilinear read at `pixel` uses (weight > 0).
    pub fn tap_status(&self, pixel: Vec2) -> PixelStatus {
        let mut worst = PixelStatus::Ok;
        for (i, w) in bilinear_taps(pixel, self.width, self.height) {
            if w > 0.0 && (self.status[i] as u8) > (worst as u8) {
                worst = self.status[i];
            }
        }
        worst
    }

    /// Bilinear radiance at continuous pixel coordinates.
    pub fn bilinear(&self, pixel: Vec2) -> [f32; 3] {
        let mut out = [0.0f32; 3];
        for (i, w) in bilinear_taps(pixel, self.width, self.height) {
            for c in 0..3 {
                out[c] += w * self.rgb[i][c];
            }
        }
        out
    }
}

#[derive(Clone, Copy, Debug, Default)]
pub struct ResampleOptions {
    pub visibility: VisibilityOptions,
    /// Which path runs it; None: the GPU when the fit's backend is the GPU, else the CPU.
    pub path: Option<crate::visibility::VisibilityPath>,
    /// Settings of the GPU path.
    pub gpu: crate::gpu::visibility::GpuVisibilityOptions,
}

/// What resampling saw, for `inspect` and `report.json`.
#[derive(Clone, Debug, Default)]
pub struct ResampleStats {
    pub texels: usize,
    pub samples: usize,
    /// (texel, image) pairs tested.
    pub pairs: u64,
    pub rejected: RejectionCounts,
    /// Per image: pixels excluded for bad values, and by the mask.
    pub bad_pixels: Vec<usize>,
    pub masked_pixels: Vec<usize>,
    /// Per image: samples accepted.
    pub samples_per_image: Vec<usize>,
    pub seconds: f64,
}

/// Summary of the samples-per-texel distribution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleCountSummary {
    pub min: usize,
    pub median: usize,
    pub max: usize,
    pub zero: usize,
    /// Share of texels with fewer than 5 samples.
    pub share_below_5: f64,
}

impl Lumitexels {
    pub fn count_summary(&self) -> SampleCountSummary {
        let mut counts: Vec<usize> = (0..self.texel_count())
            .map(|t| self.samples_of(t))
            .collect();
        if counts.is_empty() {
            return SampleCountSummary {
                min: 0,
                median: 0,
                max: 0,
                zero: 0,
                share_below_5: 0.0,
            };
        }
        counts.sort_unstable();
        SampleCountSummary {
            min: counts[0],
            median: counts[counts.len() / 2],
            max: counts[counts.len() - 1],
            zero: counts.iter().filter(|&&c| c == 0).count(),
            share_below_5: counts.iter().filter(|&&c| c < 5).count() as f64 / counts.len() as f64,
        }
    }
}

/// One accepted sample before it is placed in the CSR arrays.
#[derive(Clone, Copy)]
struct RawSample {
    texel: u32,
    w_i: [f32; 3],
    w_o: [f32; 3],
    cos_i: f32,
    cos_o: f32,
    cos_io: f32,
    r: [f32; 3],
}

/// Resample every photograph of the scan into lumitexels, one photograph in memory at a
/// time. `on_image` is called after each image (progress).
pub fn resample(
    scan: &Scan,
    atlas: &Atlas,
    bvh: &MeshBvh,
    options: &ResampleOptions,
    mut on_image: impl FnMut(usize),
) -> Result<(Lumitexels, ResampleStats), ScanError> {
    let start = std::time::Instant::now();
    let mut per_image: Vec<Vec<RawSample>> = Vec::with_capacity(scan.images.len());
    let mut stats = ResampleStats {
        texels: atlas.texels.len(),
        ..Default::default()
    };
    for (k, entry) in scan.images.iter().enumerate() {
        let photo = scan.load_photo(k)?;
        let camera = &scan.cameras[entry.camera];
        let light = &scan.lights[entry.light];
        let (samples, rejected) =
            resample_image(atlas, bvh, &options.visibility, camera, light, &photo);
        stats.pairs += atlas.texels.len() as u64;
        stats.rejected.merge(&rejected);
        stats.bad_pixels.push(photo.bad_pixels);
        stats.masked_pixels.push(photo.masked_pixels);
        stats.samples_per_image.push(samples.len());
        per_image.push(samples);
        on_image(k);
    }
    let total: usize = per_image.iter().map(Vec::len).sum();
    if total > u32::MAX as usize {
        return Err(ScanError::Invalid {
            path: scan.json_path.clone(),
            problem: format!(
                "{total} samples exceed the 2^32 a lumitexel buffer can index; use a smaller atlas"
            ),
        });
    }
    let lumitexels = assemble(atlas.texels.len(), &per_image);
    stats.samples = total;
    stats.seconds = start.elapsed().as_secs_f64();
    Ok((lumitexels, stats))
}

/// Samples of one image for all texels, in texel order, plus the rejections.
fn resample_image(
    atlas: &Atlas,
    bvh: &MeshBvh,
    options: &VisibilityOptions,
    camera: &crate::scan::Camera,
    light: &crate::scan::Light,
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

/// Counting sort of per-image samples into CSR order (per texel, by image).
fn assemble(texels: usize, per_image: &[Vec<RawSample>]) -> Lumitexels {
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
        image: vec![0; total],
        w_i: vec![[0.0; 3]; total],
        w_o: vec![[0.0; 3]; total],
        cos_i: vec![0.0; total],
        cos_o: vec![0.0; total],
        cos_io: vec![0.0; total],
        r: vec![[0.0; 3]; total],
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
        }
    }
    lt
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_reads_pixel_centres_exactly_and_interpolates_between() {
        let photo = Photo {
            width: 2,
            height: 2,
            rgb: vec![[0.0; 3], [1.0; 3], [2.0; 3], [3.0; 3]],
            status: vec![PixelStatus::Ok; 4],
            bad_pixels: 0,
            masked_pixels: 0,
        };
        assert_eq!(photo.bilinear(Vec2::new(0.5, 0.5))[0], 0.0);
        assert_eq!(photo.bilinear(Vec2::new(1.5, 0.5))[0], 1.0);
        assert_eq!(photo.bilinear(Vec2::new(0.5, 1.5))[0], 2.0);
        assert!((photo.bilinear(Vec2::new(1.0, 1.0))[0] - 1.5).abs() < 1e-6);
        // Edge clamp: outside the centres, the border value.
        assert_eq!(photo.bilinear(Vec2::new(0.1, 0.2))[0], 0.0);
    }

    #[test]
    fn a_bad_tap_with_weight_is_reported_but_not_one_without() {
        let mut status = vec![PixelStatus::Ok; 4];
        status[1] = PixelStatus::Bad;
        let photo = Photo {
            width: 2,
            height: 2,
            rgb: vec![[0.0; 3]; 4],
            status,
            bad_pixels: 1,
            masked_pixels: 0,
        };
        assert_eq!(photo.tap_status(Vec2::new(1.0, 0.5)), PixelStatus::Bad);
        assert_eq!(photo.tap_status(Vec2::new(0.5, 0.5)), PixelStatus::Ok);
    }

    #[test]
    fn assemble_orders_by_texel_then_image() {
        let s = |texel, v| RawSample {
            texel,
            w_i: [0.0; 3],
            w_o: [0.0; 3],
            cos_i: 0.0,
            cos_o: 0.0,
            cos_io: 0.0,
            r: [v; 3],
        };
        let lt = assemble(3, &[vec![s(0, 1.0), s(2, 2.0)], vec![s(2, 3.0), s(0, 4.0)]]);
        assert_eq!(lt.offsets, vec![0, 2, 2, 4]);
        assert_eq!(lt.image, vec![0, 1, 0, 1]);
        assert_eq!(
            lt.r.iter().map(|r| r[0]).collect::<Vec<_>>(),
            vec![1.0, 4.0, 2.0, 3.0]
        );
        assert_eq!(lt.samples_of(1), 0);
    }
}
