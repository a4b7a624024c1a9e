//! Synthetic inputs of the calibration commands: photographs of mirror spheres under the
//! scan's lights (`synth --mirror-spheres`), and a scan whose camera poses carry a known
//! error (`synth --perturb-poses DEG,FRAC`) with the true poses in `ground_truth/`.

use std::collections::BTreeMap;
use std::path::Path;

use glam::{DVec2, DVec3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::io::png::RgbImage;
use crate::io::scan::{CameraFile, ScanFile};
use crate::lab::synth::SynthError;
use crate::model::camera::{Intrinsics, Pose};
use crate::model::mesh::Mesh;
use crate::model::visibility::MeshBvh;
use crate::stages::calibrate_lights::{
    CalibrationFile, CalibrationImage, SphereFile, CALIBRATION_FORMAT,
};

/// The mirror-sphere rig, in units of the object's radius `R` (origin-centred):
/// four chrome spheres of radius 0.35 R on a tetrahedron 1.2 R from the centre, and
/// `cameras` calibrated cameras at 4.5 R looking at the centre. Each light is a small
/// spherical emitter (radius `emitter` R) seen only in reflections (a bulb in front of a
/// sphere would hide it; real rigs keep it out of frame).
#[derive(Clone, Debug, serde::Serialize)]
pub struct MirrorRig {
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    /// Samples per pixel (a square grid, jittered); highlight pixels and their
    /// neighbours get 256.
    pub spp: usize,
    pub emitter: f64,
    pub noise: f32,
    pub seed: u64,
    /// The rig cameras' lens (zero: pinholes); photographs are rendered through it.
    pub lens: crate::model::camera::Distortion,
}

impl Default for MirrorRig {
    fn default() -> Self {
        MirrorRig {
            cameras: 6,
            width: 640,
            height: 480,
            spp: 4,
            emitter: 0.12,
            noise: 0.0,
            seed: 1,
            lens: crate::model::camera::Distortion::default(),
        }
    }
}

/// Chrome reflectance and the dim room around the rig.
const CHROME: f64 = 0.9;

fn environment(d: DVec3) -> f64 {
    0.02 + 0.02 * (0.5 + 0.5 * d.y)
}

fn hit_sphere(o: DVec3, d: DVec3, c: DVec3, r: f64) -> Option<f64> {
    let oc = o - c;
    let b = oc.dot(d);
    let disc = b * b - (oc.length_squared() - r * r);
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t > 1e-9).then_some(t)
}

/// Radiance along a ray: mirrors reflect (up to three bounces, so spheres show each
/// other's highlights: second reflections), the emitter is seen only after a bounce.
pub(crate) fn trace(
    spheres: &[SphereFile],
    light: DVec3,
    emitter_radius: f64,
    radiance: [f64; 3],
    mut o: DVec3,
    mut d: DVec3,
) -> [f64; 3] {
    let mut weight = 1.0;
    for bounce in 0..4 {
        let mut nearest = f64::INFINITY;
        let mut which = None;
        for (i, s) in spheres.iter().enumerate() {
            if let Some(t) = hit_sphere(o, d, DVec3::from_array(s.centre), s.radius) {
                if t < nearest {
                    nearest = t;
                    which = Some(i);
                }
            }
        }
        if bounce > 0 {
            if let Some(t) = hit_sphere(o, d, light, emitter_radius) {
                if t < nearest {
                    return radiance.map(|v| weight * v);
                }
            }
        }
        let Some(i) = which else {
            return [weight * environment(d); 3];
        };
        let c = DVec3::from_array(spheres[i].centre);
        let p = o + d * nearest;
        let n = (p - c) / spheres[i].radius;
        d = d - 2.0 * d.dot(n) * n;
        o = p;
        weight *= CHROME;
    }
    [0.0; 3]
}

/// Write `calibration/calibration.json` and its photographs: every rig camera under
/// every light of `scan`, in `dir`. The mesh radius sets the rig's size.
pub fn write_mirror_spheres(
    dir: &Path,
    scan: &ScanFile,
    object_radius: f64,
    rig: &MirrorRig,
) -> Result<CalibrationFile, SynthError> {
    if rig.cameras == 0 || rig.spp == 0 || rig.width < 8 || rig.height < 8 {
        return Err(SynthError::Options(
            "the mirror rig needs cameras, samples and images of at least 8 pixels".into(),
        ));
    }
    let r = object_radius;
    let tetra = [
        DVec3::new(1.0, 1.0, 1.0),
        DVec3::new(1.0, -1.0, -1.0),
        DVec3::new(-1.0, 1.0, -1.0),
        DVec3::new(-1.0, -1.0, 1.0),
    ];
    let spheres: Vec<SphereFile> = tetra
        .iter()
        .map(|v| SphereFile {
            centre: (v.normalize() * 1.2 * r).to_array(),
            radius: 0.35 * r,
        })
        .collect();
    let distance = 4.5 * r;
    let reach = 1.2 * r + 0.35 * r;
    let half_fov = (reach / distance).asin() * 1.15;
    let f = 0.5 * rig.width.min(rig.height) as f64 / half_fov.tan();
    let mut cameras = BTreeMap::new();
    for (i, d) in super::scenes::fibonacci_sphere(rig.cameras, 0.29)
        .iter()
        .enumerate()
    {
        cameras.insert(
            format!("calib{i:02}"),
            CameraFile {
                width: rig.width,
                height: rig.height,
                fx: f,
                fy: f,
                cx: rig.width as f64 / 2.0 - 1.5,
                cy: rig.height as f64 / 2.0 + 0.5,
                world_to_camera: super::look_at(*d * distance as f32),
                distortion: (!rig.lens.is_zero())
                    .then(|| crate::io::scan::DistortionFile::opencv(&rig.lens)),
            },
        );
    }
    let mut images = Vec::new();
    let mut intensities = BTreeMap::new();
    let mut index = 0u64;
    for (cam_id, cam) in &cameras {
        let k = Intrinsics::from_camera(cam);
        let pose = Pose::from_rows(&cam.world_to_camera);
        let centre = pose.centre();
        for (light_id, light) in &scan.lights {
            index += 1;
            intensities.insert(light_id.clone(), light.intensity);
            let lpos = DVec3::from_array(light.position);
            let rho = rig.emitter * r;
            // Radiance of a uniform spherical emitter of that intensity.
            let radiance = light
                .intensity
                .map(|i| i / (std::f64::consts::PI * rho * rho));
            let (w, h) = (rig.width as usize, rig.height as usize);
            let seed = rig.seed.wrapping_mul(7919).wrapping_add(index);
            let ray =
                |px: DVec2| (pose.rotation.transpose() * k.unproject(px).extend(1.0)).normalize();
            // Mean radiance of pixel (x, y) over an n x n jittered grid.
            let pixel = |x: usize, y: usize, n: usize, rng: &mut rand_pcg::Pcg64Mcg| {
                let mut sum = [0.0f64; 3];
                for sy in 0..n {
                    for sx in 0..n {
                        let (jx, jy): (f64, f64) = (rng.random(), rng.random());
                        let px = DVec2::new(
                            x as f64 + (sx as f64 + jx) / n as f64,
                            y as f64 + (sy as f64 + jy) / n as f64,
                        );
                        let v = trace(&spheres, lpos, rho, radiance, centre, ray(px));
                        for c in 0..3 {
                            sum[c] += v[c];
                        }
                    }
                }
                sum.map(|v| v / (n * n) as f64)
            };
            // Pass 1: `spp` samples per pixel; a pixel whose samples saw the emitter is
            // part of a highlight.
            let grid = (rig.spp as f64).sqrt().round().max(1.0) as usize;
            let first: Vec<([f64; 3], bool)> = (0..h)
                .into_par_iter()
                .flat_map_iter(|y| {
                    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ ((y as u64) << 20));
                    (0..w)
                        .map(|x| {
                            let v = pixel(x, y, grid, &mut rng);
                            (v, v.iter().any(|c| *c > 1.0))
                        })
                        .collect::<Vec<_>>()
                })
                .collect();
            // Pass 2: highlights and two pixels around them with 16x16 samples, since a
            // real sensor integrates the blob's edge exactly and the centroid is only as
            // good as the edge pixels.
            let mut pixels: Vec<[f32; 3]> = (0..h)
                .into_par_iter()
                .flat_map_iter(|y| {
                    let mut rng =
                        rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ ((y as u64) << 20) ^ 0xF1);
                    let first = &first;
                    (0..w)
                        .map(move |x| {
                            let near = (y.saturating_sub(2)..(y + 3).min(h)).any(|yy| {
                                (x.saturating_sub(2)..(x + 3).min(w)).any(|xx| first[yy * w + xx].1)
                            });
                            let v = if near {
                                pixel(x, y, 16, &mut rng)
                            } else {
                                first[y * w + x].0
                            };
                            v.map(|c| c as f32)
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
            let file = format!("images/{cam_id}_{light_id}.exr");
            crate::io::exr::write_exr_rgb(&dir.join(&file), w, h, &pixels)?;
            images.push(CalibrationImage {
                file,
                camera: cam_id.clone(),
                light: light_id.clone(),
            });
        }
    }
    let calibration = CalibrationFile {
        format: CALIBRATION_FORMAT.to_string(),
        cameras,
        spheres,
        images,
        flash_images: Vec::new(),
        intensities,
    };
    crate::io::atomic::write_json(&dir.join("calibration.json"), &calibration)?;
    Ok(calibration)
}

/// The object coverage of every camera at its true pose, as an 8-bit gray PNG per camera
/// id (value / 255 = the fraction of the pixel the object covers, as an anti-aliased
/// segmentation would give), row 0 at the top. Every pixel is probed with 3x3
/// stratified rays; where those of a pixel or its 8 neighbours disagree (the outline),
/// the pixel gets a 16x16 grid, which measures its coverage to 1/256.
pub fn write_silhouettes(dir: &Path, mesh: &Mesh, scan: &ScanFile) -> Result<(), SynthError> {
    let bvh = MeshBvh::build(mesh);
    for (id, cam) in &scan.cameras {
        let k = Intrinsics::from_camera(cam);
        let pose = Pose::from_rows(&cam.world_to_camera);
        let origin = pose.centre().as_vec3();
        let (w, h) = (cam.width as usize, cam.height as usize);
        // Fraction of an n x n grid of rays through pixel (x, y) that hit the mesh.
        let coverage = |x: usize, y: usize, n: usize| {
            let mut hits = 0;
            for s in 0..n * n {
                let (sx, sy) = (
                    ((s % n) as f64 + 0.5) / n as f64,
                    ((s / n) as f64 + 0.5) / n as f64,
                );
                let px = DVec2::new(x as f64 + sx, y as f64 + sy);
                let d = k.unproject(px).extend(1.0);
                let d = (pose.rotation.transpose() * d).normalize().as_vec3();
                if bvh.closest_hit(origin, d, 0.0, f32::INFINITY).is_some() {
                    hits += 1;
                }
            }
            hits as f64 / (n * n) as f64
        };
        let first: Vec<f64> = (0..h)
            .into_par_iter()
            .flat_map_iter(|y| (0..w).map(move |x| (x, y)).collect::<Vec<_>>())
            .map(|(x, y)| coverage(x, y, 3))
            .collect();
        let mut image = RgbImage::new(w, h, [0; 3]);
        image
            .pixels
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(y, row)| {
                for (x, out) in row.iter_mut().enumerate() {
                    let here = first[y * w + x];
                    let outline = (y.saturating_sub(1)..(y + 2).min(h)).any(|yy| {
                        (x.saturating_sub(1)..(x + 2).min(w)).any(|xx| {
                            let v = first[yy * w + xx];
                            v != here || (v > 0.0 && v < 1.0)
                        })
                    });
                    let c = if outline { coverage(x, y, 16) } else { here };
                    *out = [(255.0 * c).round() as u8; 3];
                }
            });
        image.write_png(&dir.join(format!("{id}.png")))?;
    }
    Ok(())
}

/// The true and the perturbed pose of every camera: each turned by `degrees` about a
/// random axis through its centre and its centre moved by `fraction` of its distance to
/// the object's centre in a random direction (seeded).
pub fn perturbed_poses(
    scan: &ScanFile,
    object_centre: DVec3,
    degrees: f64,
    fraction: f64,
    seed: u64,
) -> BTreeMap<String, (Pose, Pose)> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x5EED_CA11);
    let unit = |rng: &mut rand_pcg::Pcg64Mcg| loop {
        let v = DVec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let l = v.length();
        if l > 0.1 && l <= 1.0 {
            return v / l;
        }
    };
    scan.cameras
        .iter()
        .map(|(id, cam)| {
            let truth = Pose::from_rows(&cam.world_to_camera);
            let axis = unit(&mut rng);
            let shift = unit(&mut rng) * fraction * truth.centre().distance(object_centre);
            let perturbed = truth.perturbed(axis, degrees.to_radians(), shift);
            (id.clone(), (truth, perturbed))
        })
        .collect()
}

/// After `generate`: keep the true poses in `ground_truth/cameras.json`, write the
/// object masks (`silhouettes/ID.png`, at the true poses), and perturb the poses in
/// `scan.json`.
pub fn perturb_scan(
    dir: &Path,
    mesh: &Mesh,
    degrees: f64,
    fraction: f64,
    seed: u64,
) -> Result<(), SynthError> {
    let json = dir.join("scan.json");
    let text =
        std::fs::read_to_string(&json).map_err(|source| crate::io::error::ExportError::Io {
            path: json.clone(),
            source,
        })?;
    let scan: ScanFile =
        serde_json::from_str(&text).map_err(|source| crate::io::error::ExportError::Json {
            path: json.clone(),
            source,
        })?;
    write_silhouettes(&dir.join("silhouettes"), mesh, &scan)?;
    let (lo, hi) = mesh.bounds();
    let centre = ((lo + hi) * 0.5).as_dvec3();
    let poses = perturbed_poses(&scan, centre, degrees, fraction, seed);
    let truth: BTreeMap<&String, serde_json::Value> = poses
        .iter()
        .map(|(id, (t, _))| (id, serde_json::json!({ "world_to_camera": t.to_rows() })))
        .collect();
    crate::io::atomic::write_json(
        &dir.join("ground_truth").join("cameras.json"),
        &serde_json::json!({
            "perturbation": { "degrees": degrees, "fraction": fraction, "seed": seed },
            "cameras": truth,
        }),
    )?;
    let mut perturbed = scan.clone();
    for (id, (_, p)) in &poses {
        if let Some(c) = perturbed.cameras.get_mut(id) {
            c.world_to_camera = p.to_rows();
        }
    }
    crate::io::atomic::write_json(&json, &perturbed)?;
    Ok(())
}

/// The true poses kept by [`perturb_scan`].
pub fn true_poses(dir: &Path) -> Result<BTreeMap<String, Pose>, crate::io::error::ScanError> {
    let path = dir.join("ground_truth").join("cameras.json");
    let text =
        std::fs::read_to_string(&path).map_err(|source| crate::io::error::ScanError::Io {
            path: path.clone(),
            source,
        })?;
    #[derive(serde::Deserialize)]
    struct Entry {
        world_to_camera: [[f64; 4]; 4],
    }
    #[derive(serde::Deserialize)]
    struct File {
        cameras: BTreeMap<String, Entry>,
    }
    let file: File =
        serde_json::from_str(&text).map_err(|source| crate::io::error::ScanError::Json {
            path: path.clone(),
            source,
        })?;
    Ok(file
        .cameras
        .into_iter()
        .map(|(id, e)| (id, Pose::from_rows(&e.world_to_camera)))
        .collect())
}
