//! Resampling, the stage: photographs → lumitexels on the chosen [`Resampler`], with
//! progress.
//!
//! For every (texel, image) pair that the visibility rules
//! ([`crate::model::visibility::classify`]) accept, the radiance is read bilinearly at the
//! projected point and turned into a BRDF sample per channel,
//! `r = L_o d² / I = f_r(w_i, w_o) cos_i` (SPEC section 1); see
//! [`crate::model::lumitexels`] for the layout.

use crate::backend::{Resampled, Resampler};
use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::model::atlas::Atlas;
use crate::model::visibility::{MeshBvh, VisibilityOptions};

#[derive(Clone, Copy, Debug, Default)]
pub struct ResampleOptions {
    pub visibility: VisibilityOptions,
}

/// Resample `scan` on `resampler`, its progress shown by `progress`.
pub fn resample(
    scan: &Scan,
    atlas: &Atlas,
    bvh: &MeshBvh,
    resampler: &dyn Resampler,
    options: &ResampleOptions,
    progress: &dyn crate::progress::Progress,
) -> Result<Resampled, ScanError> {
    let label = match resampler.path() {
        crate::model::visibility::VisibilityPath::Gpu => "resampling (GPU)",
        crate::model::visibility::VisibilityPath::Cpu => "resampling",
    };
    let bar = progress.bar(resampler.steps(scan.images.len()), label);
    let out = resampler.resample(scan, atlas, bvh, &options.visibility, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use crate::backend::cpu::resample_image::RawSample;
    use crate::backend::cpu::resample_image::{assemble, ImageOrder};
    use crate::model::lumitexels::Lumitexels;
    use crate::model::photo::Photo;
    use crate::model::photo::PixelStatus;
    use glam::Vec2;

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
            spread: v / 10.0,
        };
        let lt = column_sort(3, &[vec![s(0, 1.0), s(2, 2.0)], vec![s(2, 3.0), s(0, 4.0)]]);
        assert_eq!(lt.offsets, vec![0, 2, 2, 4]);
        assert_eq!(lt.image, vec![0, 1, 0, 1]);
        assert_eq!(lt.spread, vec![0.1, 0.4, 0.2, 0.3]);
        assert_eq!(
            lt.r.iter().map(|r| r[0]).collect::<Vec<_>>(),
            vec![1.0, 4.0, 2.0, 3.0]
        );
        assert_eq!(lt.samples_of(1), 0);
    }

    fn column_sort(texels: usize, per_image: &[Vec<RawSample>]) -> Lumitexels {
        let mut order = ImageOrder::default();
        for samples in per_image {
            order.push_image(samples);
        }
        order.into_csr(texels)
    }

    /// Every column's bits, so that equal means bit-identical.
    fn bits(lt: &Lumitexels) -> Vec<Vec<u32>> {
        let flat3 = |c: &[[f32; 3]]| c.iter().flatten().map(|v| v.to_bits()).collect();
        let flat = |c: &[f32]| c.iter().map(|v| v.to_bits()).collect();
        vec![
            lt.offsets.clone(),
            lt.image.to_vec(),
            flat3(&lt.w_i),
            flat3(&lt.w_o),
            flat(&lt.cos_i),
            flat(&lt.cos_o),
            flat(&lt.cos_io),
            flat3(&lt.r),
            flat(&lt.spread),
        ]
    }

    #[test]
    fn the_column_by_column_sort_gives_the_copying_sorts_lumitexels_bit_for_bit() {
        // Images of uneven sizes (one empty), texels in order within each, some texels
        // seen by none: every column of both sorts must agree.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let texels = 500;
        let mut per_image: Vec<Vec<RawSample>> = vec![Vec::new(); 7];
        for (k, image) in per_image.iter_mut().enumerate() {
            for texel in 0..texels as u32 {
                if k == 3 || next() % 3 != 0 {
                    continue;
                }
                let mut v = || (next() % 1_000_000) as f32 / 7.0;
                image.push(RawSample {
                    texel,
                    w_i: [v(), v(), v()],
                    w_o: [v(), v(), v()],
                    cos_i: v(),
                    cos_o: v(),
                    cos_io: v(),
                    r: [v(), v(), v()],
                    spread: v(),
                });
            }
        }
        let reference = assemble(texels, &per_image);
        let sorted = column_sort(texels, &per_image);
        assert!(reference.sample_count() > 500);
        assert_eq!(bits(&sorted), bits(&reference));
    }
}
