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
    use crate::backend::cpu::resample_image::assemble;
    use crate::backend::cpu::resample_image::RawSample;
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
        let lt = assemble(3, &[vec![s(0, 1.0), s(2, 2.0)], vec![s(2, 3.0), s(0, 4.0)]]);
        assert_eq!(lt.offsets, vec![0, 2, 2, 4]);
        assert_eq!(lt.image, vec![0, 1, 0, 1]);
        assert_eq!(lt.spread, vec![0.1, 0.4, 0.2, 0.3]);
        assert_eq!(
            lt.r.iter().map(|r| r[0]).collect::<Vec<_>>(),
            vec![1.0, 4.0, 2.0, 3.0]
        );
        assert_eq!(lt.samples_of(1), 0);
    }
}
