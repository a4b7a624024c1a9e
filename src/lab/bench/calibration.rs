//! `lumifit bench calibrate`: the calibration figures on synthetic data with known
//! truth — light positions from mirror spheres (noise-free and noisy), camera poses from
//! 12 noisy correspondences and from silhouettes after a known perturbation, and a full
//! fit after silhouette registration against a fit with the true poses.

use std::path::Path;
use std::time::Instant;

use glam::DVec3;
use rand::{Rng, SeedableRng};

use crate::io::scan::{Scan, ScanLoadOptions};
use crate::lab::synth::calibration::{perturb_scan, true_poses, write_mirror_spheres, MirrorRig};
use crate::lab::synth::{SynthOptions, SynthScene};
use crate::model::camera::{Intrinsics, Pose};
use crate::stages::calibrate_lights::{calibrate_lights, HighlightOptions};
use crate::stages::register::points::{
    mean_reprojection_error, pose_from_points, refine_pose, Correspondence,
};
use crate::stages::register::silhouette::{MaskSource, SilhouetteOptions};
use crate::stages::register::{register_scan, update_scan_cameras, Method};

/// What the bench runs.
#[derive(Clone, Debug)]
pub struct CalibrateBench {
    pub synth: SynthOptions,
    /// Image noise levels of the mirror-sphere photographs.
    pub light_noise: Vec<f32>,
    pub points: usize,
    pub point_noise_px: f64,
    pub degrees: f64,
    pub fraction: f64,
    /// Run the two full fits (true poses, registered poses).
    pub fit: bool,
    /// Run the mirror-sphere part.
    pub lights: bool,
}

/// Errors of one scan's cameras against the true poses: (mean, max) over cameras of the
/// mean reprojection error of all mesh vertices, in pixels.
fn pose_errors(
    scan: &crate::io::scan::ScanFile,
    poses: &[(String, Pose)],
    truth: &std::collections::BTreeMap<String, Pose>,
    vertices: &[DVec3],
) -> (f64, f64) {
    let errors: Vec<f64> = poses
        .iter()
        .map(|(id, p)| {
            let k = Intrinsics::from_camera(&scan.cameras[id]);
            mean_reprojection_error(&k, &truth[id], p, vertices).0
        })
        .collect();
    (
        errors.iter().sum::<f64>() / errors.len() as f64,
        errors.iter().copied().fold(0.0, f64::max),
    )
}

fn read_scan_file(path: &Path) -> anyhow::Result<crate::io::scan::ScanFile> {
    Ok(serde_json::from_str(&std::fs::read_to_string(path)?)?)
}

/// Run the bench and print its figures; silhouettes on `gpu` when given, else the CPU.
pub fn run(
    bench: &CalibrateBench,
    device: crate::backend::Device<'_>,
    gpu: Option<&crate::backend::gpu::device::GpuContext>,
    progress: &dyn crate::progress::Progress,
    out: &mut dyn std::io::Write,
) -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let scene = SynthScene::build(&bench.synth)?;
    let radius = scene
        .mesh
        .positions
        .iter()
        .map(|p| p.length())
        .fold(0.0, f32::max) as f64;

    // 1. Lights from mirror spheres.
    for &noise in bench.light_noise.iter().filter(|_| bench.lights) {
        let rig = MirrorRig {
            noise,
            seed: bench.synth.seed,
            ..MirrorRig::default()
        };
        let t = Instant::now();
        let cal_dir = dir.path().join(format!("mirror_{noise}"));
        let file = write_mirror_spheres(&cal_dir, &scene.scan, radius, &rig)?;
        let synth_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let cal = calibrate_lights(&file, &cal_dir, &HighlightOptions::default(), |_, _| {})?;
        let centroid = file
            .spheres
            .iter()
            .map(|s| DVec3::from_array(s.centre))
            .sum::<DVec3>()
            / file.spheres.len() as f64;
        let mut errors = Vec::new();
        for s in &cal.lights {
            let truth = DVec3::from_array(scene.scan.lights[&s.light].position);
            errors.push(
                100.0 * DVec3::from_array(s.position).distance(truth) / truth.distance(centroid),
            );
        }
        let worst_residual = cal
            .lights
            .iter()
            .map(|l| l.residual_rms)
            .fold(0.0, f64::max);
        let rays: usize = cal.lights.iter().map(|l| l.rays).sum();
        writeln!(
            out,
            "lights     noise {:>4.1}%: {} lights from {} rays ({} photographs of {}x{}, {} spheres): position error mean {:.3}%, max {:.3}% of the distance to the spheres' centroid; worst RMS ray residual {:.4}; skipped {:?}; {:.1} s synth, {:.1} s calibrate",
            100.0 * noise,
            cal.lights.len(),
            rays,
            file.images.len(),
            rig.width,
            rig.height,
            file.spheres.len(),
            errors.iter().sum::<f64>() / errors.len() as f64,
            errors.iter().copied().fold(0.0, f64::max),
            worst_residual,
            cal.skipped,
            synth_s,
            t.elapsed().as_secs_f64()
        )?;
    }

    // 2. Poses from 12 correspondences with pixel noise.
    let vertices: Vec<DVec3> = scene.mesh.positions.iter().map(|p| p.as_dvec3()).collect();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(bench.synth.seed ^ 0xC0FFEE);
    let normal = rand_distr::Normal::new(0.0, bench.point_noise_px.max(1e-300))?;
    let mut point_errors = Vec::new();
    let mut seen_errors = Vec::new();
    let mut from_truth = Vec::new();
    let bvh = crate::model::visibility::MeshBvh::build(&scene.mesh);
    for cam in scene.scan.cameras.values() {
        let k = Intrinsics::from_camera(cam);
        let truth = Pose::from_rows(&cam.world_to_camera);
        let centre = truth.centre();
        // The vertices the camera sees: facing it, not hidden by the object (the ray
        // from the camera meets the mesh first within 0.1% of the distance), in the image.
        let visible = |p: DVec3, n: DVec3, min_cos: f64| {
            let to_camera = centre - p;
            let distance = to_camera.length();
            n.dot(to_camera / distance) > min_cos
                && k.project(&truth, p).is_some_and(|px| {
                    px.x >= 0.0 && px.y >= 0.0 && px.x < k.width as f64 && px.y < k.height as f64
                })
                && bvh
                    .closest_hit(
                        centre.as_vec3(),
                        (-to_camera / distance).as_vec3(),
                        0.0,
                        f32::INFINITY,
                    )
                    .is_none_or(|h| h.t as f64 >= distance * 0.999)
        };
        let in_view: Vec<DVec3> = vertices
            .iter()
            .zip(&scene.mesh.normals)
            .filter(|(p, n)| visible(**p, n.as_dvec3(), 0.0))
            .map(|(p, _)| *p)
            .collect();
        // Markers where a person can place and find them (seen at less than 78° from the
        // normal), spread over the visible surface: farthest-point sampling from a random
        // first one.
        let seen: Vec<DVec3> = vertices
            .iter()
            .zip(&scene.mesh.normals)
            .filter(|(p, n)| visible(**p, n.as_dvec3(), 0.2))
            .map(|(p, _)| *p)
            .collect();
        let mut chosen = vec![seen[rng.random_range(0..seen.len())]];
        while chosen.len() < bench.points.min(seen.len()) {
            let next = seen
                .iter()
                .copied()
                .max_by(|a, b| {
                    let da = chosen
                        .iter()
                        .map(|c| c.distance(*a))
                        .fold(f64::INFINITY, f64::min);
                    let db = chosen
                        .iter()
                        .map(|c| c.distance(*b))
                        .fold(f64::INFINITY, f64::min);
                    da.total_cmp(&db)
                })
                .expect("non-empty");
            chosen.push(next);
        }
        let mut list = Vec::new();
        for p in chosen {
            let px = k.project(&truth, p).expect("in front");
            let e: (f64, f64) = if bench.point_noise_px > 0.0 {
                (rng.sample(normal), rng.sample(normal))
            } else {
                (0.0, 0.0)
            };
            list.push(Correspondence {
                pixel: [px.x + e.0, px.y + e.1],
                point: p.to_array(),
            });
        }
        let fit = pose_from_points(&k, &list, false).map_err(anyhow::Error::msg)?;
        point_errors.push(mean_reprojection_error(&k, &truth, &fit.pose, &vertices).0);
        seen_errors.push(mean_reprojection_error(&k, &truth, &fit.pose, &in_view).0);
        // Whether LM found the least-squares (maximum-likelihood) pose: LM started at the
        // true pose on the same data must end at the same pose.
        let ml = refine_pose(&k, &truth, &list, false);
        from_truth.push(mean_reprojection_error(&k, &ml.pose, &fit.pose, &vertices).0);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let worst = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    writeln!(
        out,
        "points     {} cameras, {} correspondences each with {} px noise: mean reprojection error of the {} mesh vertices {:.3} px (mean over cameras), worst camera {:.3} px; of the vertices each camera sees {:.3} px (worst {:.3}); LM from the DLT pose vs LM from the true pose: {:.2e} px apart (worst {:.2e})",
        point_errors.len(),
        bench.points,
        bench.point_noise_px,
        vertices.len(),
        mean(&point_errors),
        worst(&point_errors),
        mean(&seen_errors),
        worst(&seen_errors),
        mean(&from_truth),
        worst(&from_truth),
    )?;

    // 3. Silhouette registration of a perturbed scan.
    let t = Instant::now();
    let scan_dir = dir.path().join("scan");
    crate::lab::synth::generate(&bench.synth, &scan_dir, |_, _| {})?;
    std::fs::copy(scan_dir.join("scan.json"), scan_dir.join("true.json"))?;
    perturb_scan(
        &scan_dir,
        &scene.mesh,
        bench.degrees,
        bench.fraction,
        bench.synth.seed,
    )?;
    let synth_s = t.elapsed().as_secs_f64();
    let truth = true_poses(&scan_dir)?;
    let perturbed_file = read_scan_file(&scan_dir.join("scan.json"))?;
    let perturbed: Vec<(String, Pose)> = perturbed_file
        .cameras
        .iter()
        .map(|(id, c)| (id.clone(), Pose::from_rows(&c.world_to_camera)))
        .collect();
    let before = pose_errors(&perturbed_file, &perturbed, &truth, &vertices);
    let scan = Scan::load(&scan_dir, ScanLoadOptions::default())?;
    let renderer = crate::backend::gpu::silhouette::silhouette_renderer(gpu, &scan.mesh);
    let t = Instant::now();
    let reports = register_scan(
        &scan,
        Method::Silhouette,
        None,
        false,
        &MaskSource::default(),
        renderer.as_ref(),
        None,
        &SilhouetteOptions::default(),
        |_, _| {},
    )?;
    let register_s = t.elapsed().as_secs_f64();
    // The bench measures the poses whether or not `register` would trust them, and says
    // which it would refuse.
    for r in reports.iter().filter(|r| r.refusal.is_some()) {
        writeln!(
            out,
            "silhouette refused: {}",
            r.refusal.as_deref().unwrap_or("")
        )?;
    }
    let poses = reports
        .iter()
        .map(|r| (r.camera.clone(), (r.pose.to_rows(), r.focal)))
        .collect();
    update_scan_cameras(&scan.json_path, &poses)?;
    let registered: Vec<(String, Pose)> =
        reports.iter().map(|r| (r.camera.clone(), r.pose)).collect();
    let after = pose_errors(&perturbed_file, &registered, &truth, &vertices);
    let xor_before: usize = reports.iter().filter_map(|r| r.xor_before).sum();
    let xor_after: usize = reports.iter().filter_map(|r| r.xor_after).sum();
    let evaluations: usize = reports
        .iter()
        .filter_map(|r| r.silhouette_evaluations)
        .sum();
    writeln!(
        out,
        "silhouette {} cameras of {}x{} perturbed by {}° and {}% of the distance: mean reprojection error {:.3} px before (worst camera {:.3}), {:.3} px after (worst camera {:.3}); XOR {} -> {} pixels in all; {} silhouettes on {} in {:.1} s ({:.1} s synth)",
        reports.len(),
        bench.synth.width,
        bench.synth.height,
        bench.degrees,
        100.0 * bench.fraction,
        before.0,
        before.1,
        after.0,
        after.1,
        xor_before,
        xor_after,
        evaluations,
        renderer.name(),
        register_s,
        synth_s
    )?;

    // 4. Full fits: true poses and registered poses.
    if bench.fit {
        let ground = crate::lab::synth::check::GroundTruth::load(&scan_dir.join("ground_truth"))?;
        let mut results = Vec::new();
        for (label, file) in [("true poses", "true.json"), ("registered", "scan.json")] {
            let t = Instant::now();
            let scan = Scan::load(&scan_dir.join(file), ScanLoadOptions::default())?;
            let options = crate::fit::FitOptions::default();
            let (outcome, prepared) = crate::fit::fit_scan(&scan, device, &options, 0.0, progress)?;
            let e = crate::lab::evaluate::against_ground_truth(&outcome, &prepared, &ground);
            writeln!(
                out,
                "fit        {label:<11}: overall per-texel BRDF error {:.3}% over {} texels, {} clusters, {:.1} s on {}",
                100.0 * e.overall,
                e.texels,
                outcome.report.counts.clusters,
                t.elapsed().as_secs_f64(),
                device.backend.name()
            )?;
            results.push(100.0 * e.overall);
            if !e.overall.is_finite() {
                // Say why: a lobe whose peak over the hemisphere, max(|C_xy|, C_z)^n,
                // overflows where the photographs never sampled it.
                for (c, m) in outcome.materials.iter().enumerate() {
                    for (l, lobe) in m.lobes.iter().enumerate() {
                        for ch in 0..3 {
                            let peak = lobe.cxy[ch].abs().max(lobe.cz[ch]).powf(lobe.n[ch]);
                            if peak.is_nan() || peak >= 1e6 {
                                writeln!(
                                    out,
                                    "fit        {label:<11}: cluster {c} lobe {l} channel {ch}: C_xy {:.4}, C_z {:.4}, n {:.1}: peak {peak:.3e}",
                                    lobe.cxy[ch], lobe.cz[ch], lobe.n[ch]
                                )?;
                            }
                        }
                    }
                }
            }
        }
        writeln!(
            out,
            "fit        registered minus true poses: {:+.3} percentage points",
            results[1] - results[0]
        )?;
    }
    Ok(())
}
