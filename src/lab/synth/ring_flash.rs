//! Ring-flash photographs of the mirror-sphere rig (`synth --mirror-spheres
//! --ring-flash`): every rig camera with a flash at its centre, the room as in the
//! light photographs, so that `calibrate-lights` can find the spheres itself.

use std::path::Path;

use glam::DVec2;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use super::calibration::{trace, MirrorRig};
use crate::lab::synth::SynthError;
use crate::model::camera::{Intrinsics, Pose};
use crate::stages::calibrate_lights::spheres::FlashImage;
use crate::stages::calibrate_lights::CalibrationFile;

/// The flash's radiant intensity (per channel): its reflection is far above the room.
pub const FLASH_INTENSITY: f64 = 20.0;

/// Render `images/<camera>_flash.exr` for every camera of `file` (whose spheres are the
/// truth) into `dir`, and return the calibration file without spheres that finds them
/// from those photographs. The flash is a spherical emitter of radius `rig.emitter`
/// times `object_radius` around the camera's centre, seen only after a bounce.
pub fn write_flash_photographs(
    dir: &Path,
    file: &CalibrationFile,
    object_radius: f64,
    rig: &MirrorRig,
) -> Result<CalibrationFile, SynthError> {
    let rho = rig.emitter * object_radius;
    let radiance = [FLASH_INTENSITY / (std::f64::consts::PI * rho * rho); 3];
    let mut flash_images = Vec::new();
    for (index, (cam_id, cam)) in file.cameras.iter().enumerate() {
        let k = Intrinsics::from_camera(cam);
        let pose = Pose::from_rows(&cam.world_to_camera);
        let eye = pose.centre();
        let (w, h) = (cam.width as usize, cam.height as usize);
        let seed = rig.seed.wrapping_mul(104_729).wrapping_add(index as u64);
        let ray = |px: DVec2| (pose.rotation.transpose() * k.unproject(px).extend(1.0)).normalize();
        let pixel = |x: usize, y: usize, n: usize, rng: &mut rand_pcg::Pcg64Mcg| {
            let mut sum = 0.0f64;
            for sy in 0..n {
                for sx in 0..n {
                    let (jx, jy): (f64, f64) = (rng.random(), rng.random());
                    let px = DVec2::new(
                        x as f64 + (sx as f64 + jx) / n as f64,
                        y as f64 + (sy as f64 + jy) / n as f64,
                    );
                    sum += trace(&file.spheres, eye, rho, radiance, eye, ray(px))[0];
                }
            }
            sum / (n * n) as f64
        };
        let grid = (rig.spp as f64).sqrt().round().max(1.0) as usize;
        let first: Vec<f64> = (0..h)
            .into_par_iter()
            .flat_map_iter(|y| {
                let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ ((y as u64) << 20));
                (0..w)
                    .map(|x| pixel(x, y, grid, &mut rng))
                    .collect::<Vec<_>>()
            })
            .collect();
        // Outlines and highlights (a neighbour differing by more than 2%) get 16x16
        // samples: a sensor integrates an edge exactly, and the outline gives the radius.
        let mut pixels: Vec<[f32; 3]> = (0..h)
            .into_par_iter()
            .flat_map_iter(|y| {
                let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ ((y as u64) << 20) ^ 0xF7);
                let first = &first;
                (0..w)
                    .map(move |x| {
                        let here = first[y * w + x];
                        let edge = (y.saturating_sub(1)..(y + 2).min(h)).any(|yy| {
                            (x.saturating_sub(1)..(x + 2).min(w)).any(|xx| {
                                (first[yy * w + xx] - here).abs() > 0.02 * here.abs().max(1e-6)
                            })
                        });
                        let v = if edge {
                            pixel(x, y, 16, &mut rng)
                        } else {
                            here
                        };
                        [v as f32; 3]
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        if rig.noise > 0.0 {
            let mut noise_rng = rand_pcg::Pcg64Mcg::seed_from_u64(!seed);
            let normal = rand_distr::Normal::new(1.0f32, rig.noise).expect("finite sigma");
            for p in &mut pixels {
                for c in p.iter_mut() {
                    *c *= noise_rng.sample(normal);
                }
            }
        }
        let name = format!("images/{cam_id}_flash.exr");
        crate::io::exr::write_exr_rgb(&dir.join(&name), w, h, &pixels)?;
        flash_images.push(FlashImage {
            file: name,
            camera: cam_id.clone(),
        });
    }
    Ok(CalibrationFile {
        spheres: Vec::new(),
        flash_images,
        ..file.clone()
    })
}
