//! `lumifit register`: where the cameras were relative to the object, the seed's three
//! ways. (a) `gantry`: the poses are given (a calibrated gantry); they are validated and
//! their silhouette mismatch reported. (b) `points`: from 2D–3D correspondences, a
//! linear pose (DLT on normalised coordinates) refined by LM ([`crate::math::lm`]) on the
//! reprojection error, optionally with the focal length free. (c) `silhouette`: the
//! mesh's silhouette is rendered ([`silhouette`] on the CPU, `gpu::silhouette` on the
//! GPU) at 4x the resolution and box-filtered into coverage ([`crate::model::mask::Coverage`]), its L1
//! distance to the photograph's object coverage (the anti-aliased XOR area) is minimised
//! over the six pose parameters by downhill simplex, coarse to fine.
//!
//! Poses are `world_to_camera` = `[R | t]` in f64; SPEC camera conventions.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::backend::SilhouetteRenderer;
use crate::io::error::ScanError;
use crate::io::scan::update_scan_json;
use crate::model::camera::{Intrinsics, Pose};
use crate::stages::register::points::{pose_from_points, Correspondence, PointsPose};
use crate::stages::register::silhouette::{
    object_mask, register_silhouette, MaskSource, SilhouetteFit, SilhouetteOptions,
};

pub mod photometric;
pub mod points;
pub mod silhouette;

#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    #[error("{path}: {problem}", path = .path.display())]
    Invalid { path: PathBuf, problem: String },
    #[error(transparent)]
    Scan(#[from] ScanError),
    #[error(transparent)]
    Export(#[from] crate::io::error::ExportError),
    #[error("{path}: not written, the registration cannot be trusted:\n  {}", reasons.join("\n  "), path = .path.display())]
    Refused { path: PathBuf, reasons: Vec<String> },
}

impl From<crate::io::error::Error> for RegisterError {
    fn from(e: crate::io::error::Error) -> Self {
        match e {
            crate::io::error::Error::Scan(s) => RegisterError::Scan(s),
            crate::io::error::Error::Export(x) => RegisterError::Export(x),
        }
    }
}

// ---------------------------------------------------------------------------------------
// The command

/// Which of the seed's three ways places the cameras.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Poses given by a calibrated gantry: validate them, report the mismatch.
    Gantry,
    /// 2D–3D correspondences: DLT, then LM on the reprojection error.
    Points,
    /// Silhouette XOR minimised by downhill simplex, coarse to fine.
    Silhouette,
}

/// Correspondences per camera id (the `--points` file).
#[derive(Clone, Debug, serde::Deserialize)]
pub struct PointsFile {
    pub cameras: BTreeMap<String, Vec<Correspondence>>,
}

/// What happened to one camera.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CameraReport {
    pub camera: String,
    /// The photographs taken with it.
    pub images: Vec<String>,
    pub method: Method,
    /// Silhouette mismatch (XOR area, pixels, of the binary silhouette and the mask at
    /// half coverage) before and after, where a mask exists.
    pub xor_before: Option<usize>,
    pub xor_after: Option<usize>,
    pub mask_pixels: Option<usize>,
    /// The same with anti-aliased silhouettes against the mask's coverage (the quantity
    /// `silhouette` minimises; [`SilhouetteOptions::supersample`]), in pixels.
    pub mismatch_before: Option<f64>,
    pub mismatch_after: Option<f64>,
    pub mask_source: Option<String>,
    pub points: Option<PointsPose>,
    pub silhouette_evaluations: Option<usize>,
    /// The mask's area over the mesh silhouette's at the given pose (a mask thresholded
    /// from photographs loses the object's unlit part).
    pub mask_coverage: Option<f64>,
    /// For a mask thresholded from photographs: the fraction of the mesh's silhouette
    /// (at the given pose) that the photographs can tell, i.e. not dark near where the
    /// mesh would be unlit in all of them ([`photometric::known_region`]); the
    /// coverage and the mismatches are over that part.
    pub known_fraction: Option<f64>,
    /// The silhouette search's result: mismatch, curvature, pose uncertainty.
    pub silhouette: Option<SilhouetteFit>,
    /// Why this camera's new pose must not be written, if it must not.
    pub refusal: Option<String>,
    /// The pose found (written unless refused or `--dry-run`).
    pub world_to_camera: [[f64; 4]; 4],
    #[serde(skip)]
    pub pose: Pose,
    #[serde(skip)]
    pub focal: Option<(f64, f64)>,
}

/// Register every camera of a scan; `renderer` renders the scan's mesh (needed for
/// `silhouette`, and for the mismatch report of the others where masks exist);
/// `reflectance`, where given, is what the photometric term renders the mesh with (a
/// previous fit's materials) instead of Lambertian shading.
#[allow(clippy::too_many_arguments)]
pub fn register_scan(
    scan: &crate::io::scan::Scan,
    method: Method,
    points: Option<&Path>,
    focal_free: bool,
    masks: &MaskSource,
    renderer: &dyn SilhouetteRenderer,
    reflectance: Option<&dyn photometric::Reflectance>,
    options: &SilhouetteOptions,
    mut on_camera: impl FnMut(usize, usize),
) -> Result<Vec<CameraReport>, RegisterError> {
    let text = std::fs::read_to_string(&scan.json_path).map_err(|source| ScanError::Io {
        path: scan.json_path.clone(),
        source,
    })?;
    let file: crate::io::scan::ScanFile =
        serde_json::from_str(&text).map_err(|source| ScanError::Json {
            path: scan.json_path.clone(),
            source,
        })?;
    let correspondences = match (method, points) {
        (Method::Points, None) => {
            return Err(RegisterError::Invalid {
                path: scan.json_path.clone(),
                problem: "--method points needs --points FILE.json".into(),
            })
        }
        (Method::Points, Some(p)) => {
            let text = std::fs::read_to_string(p).map_err(|source| ScanError::Io {
                path: p.to_path_buf(),
                source,
            })?;
            let f: PointsFile = serde_json::from_str(&text).map_err(|source| ScanError::Json {
                path: p.to_path_buf(),
                source,
            })?;
            for id in f.cameras.keys() {
                if !file.cameras.contains_key(id) {
                    return Err(RegisterError::Invalid {
                        path: p.to_path_buf(),
                        problem: format!("camera \"{id}\" is not in the scan"),
                    });
                }
            }
            Some((p.to_path_buf(), f))
        }
        _ => None,
    };
    // Light and view tests of the photometric term and the unlit region.
    let bvh = (method == Method::Silhouette)
        .then(|| crate::model::visibility::MeshBvh::build(&scan.mesh));
    let mut reports = Vec::new();
    for (index, cam) in scan.cameras.iter().enumerate() {
        let cf = &file.cameras[&cam.id];
        let k = Intrinsics::from_camera(cf);
        let start = Pose::from_rows(&cf.world_to_camera);
        let images: Vec<String> = scan
            .images
            .iter()
            .filter(|e| e.camera == index)
            .map(|e| e.name.clone())
            .collect();
        let mask = match object_mask(scan, index, masks) {
            Ok(m) => Some(m),
            Err(e) if method == Method::Silhouette => return Err(e),
            Err(_) => None,
        };
        let mut report = CameraReport {
            camera: cam.id.clone(),
            images,
            method,
            xor_before: None,
            xor_after: None,
            mask_pixels: mask.as_ref().map(|(m, _)| m.thresholded().count()),
            mismatch_before: None,
            mismatch_after: None,
            mask_source: mask.as_ref().map(|(_, s)| s.clone()),
            points: None,
            silhouette_evaluations: None,
            mask_coverage: None,
            known_fraction: None,
            silhouette: None,
            refusal: None,
            world_to_camera: start.to_rows(),
            pose: start,
            focal: None,
        };
        // Where a thresholded mask can be told from background (None: everywhere).
        let mut known: Option<crate::model::mask::Coverage> = None;
        match method {
            Method::Gantry => {}
            Method::Points => {
                let (path, f) = correspondences.as_ref().expect("read above");
                if let Some(list) = f.cameras.get(&cam.id) {
                    let fit = pose_from_points(&k, list, focal_free).map_err(|problem| {
                        RegisterError::Invalid {
                            path: path.clone(),
                            problem: format!("camera \"{}\": {problem}", cam.id),
                        }
                    })?;
                    report.pose = fit.pose;
                    if focal_free {
                        report.focal = Some((fit.fx, fit.fy));
                    }
                    report.points = Some(fit);
                }
            }
            Method::Silhouette => {
                let (m, source) = mask.as_ref().expect("required above");
                let scene = photometric::Scene::new(&scan.mesh, bvh.as_ref().expect("built above"));
                // object_mask names a thresholded mask so; a PNG mask is the object's.
                let thresholded = source.starts_with("threshold ");
                let region = thresholded.then(|| {
                    photometric::known_region(
                        scan,
                        &scene,
                        index,
                        &k,
                        &start,
                        m,
                        options.unlit_margin_px,
                    )
                });
                known = region.as_ref().map(|(w, _)| w.clone());
                report.known_fraction = region.as_ref().map(|(_, f)| *f);
                let weighted_area = |c: &crate::model::mask::Coverage| match &known {
                    Some(w) => c
                        .values
                        .iter()
                        .zip(&w.values)
                        .map(|(a, b)| (a * b) as f64)
                        .sum::<f64>(),
                    None => c.area(),
                };
                let area = weighted_area(m);
                let silhouette_area =
                    weighted_area(&renderer.coverage(&k, &start, options.supersample));
                report.mask_coverage = Some(area / silhouette_area.max(1e-9));
                let coverage = area / silhouette_area.max(1e-9);
                let (lo, hi) = options.mask_coverage;
                if area < 1.0 {
                    // Nothing to register against: keep the pose, refuse.
                    report.refusal = Some(format!(
                        "camera \"{}\": the object mask has no object pixels (black, non-finite or unlit photographs?); give masks with --masks",
                        cam.id
                    ));
                } else if !(lo..=hi).contains(&coverage) {
                    // Not the object's silhouette: a search would fit the pose to the wrong
                    // outline, so none is made.
                    report.refusal = Some(format!(
                        "camera \"{}\": the mask covers {:.0}% of the mesh's silhouette at the given pose{} (allowed {:.0}% to {:.0}%): {}",
                        cam.id,
                        100.0 * coverage,
                        report.known_fraction.map_or(String::new(), |f| format!(
                            " over the {:.0}% of it the photographs can tell from background",
                            100.0 * f
                        )),
                        100.0 * lo,
                        100.0 * hi,
                        if coverage < lo {
                            "the photographs leave part of the object unlit; give object masks (--masks) or photographs that light all of it"
                        } else {
                            "the mask takes in more than the object; give object masks (--masks) or a higher --threshold"
                        }
                    ));
                } else {
                    let mut fit = register_silhouette(
                        renderer,
                        &scan.mesh,
                        &k,
                        &start,
                        m,
                        known.as_ref(),
                        options,
                    );
                    if options.photometry.wanted(&fit, options) {
                        if let Some(term) = photometric::Photometry::build(
                            scan,
                            &scene,
                            index,
                            &k,
                            &fit.pose,
                            reflectance,
                        )? {
                            fit = photometric::refine_with_photometry(
                                renderer,
                                &scan.mesh,
                                &k,
                                m,
                                known.as_ref(),
                                &term,
                                &fit,
                                options,
                            );
                        }
                    }
                    report.pose = fit.pose;
                    report.silhouette_evaluations = Some(fit.evaluations);
                    report.refusal = silhouette_refusal(&cam.id, &fit, thresholded, options);
                    report.silhouette = Some(fit);
                }
            }
        }
        if let Some((m, _)) = &mask {
            let k_after = match report.focal {
                Some((fx, fy)) => Intrinsics { fx, fy, ..k },
                None => k,
            };
            let binary = m.thresholded();
            report.xor_before = Some(renderer.silhouette(&k, &start).xor_area(&binary));
            report.xor_after = Some(
                renderer
                    .silhouette(&k_after, &report.pose)
                    .xor_area(&binary),
            );
            let ss = options.supersample;
            let w = known.as_ref();
            report.mismatch_before = Some(silhouette::weighted_mismatch(
                &renderer.coverage(&k, &start, ss),
                m,
                w,
            ));
            report.mismatch_after = Some(silhouette::weighted_mismatch(
                &renderer.coverage(&k_after, &report.pose, ss),
                m,
                w,
            ));
            if method == Method::Silhouette
                && report.refusal.is_none()
                && report.mismatch_after > report.mismatch_before
            {
                report.refusal = Some(format!(
                    "camera \"{}\": the silhouette mismatch got worse ({:.1} -> {:.1} pixels)",
                    cam.id,
                    report.mismatch_before.unwrap_or(0.0),
                    report.mismatch_after.unwrap_or(0.0)
                ));
            }
        }
        report.world_to_camera = report.pose.to_rows();
        reports.push(report);
        on_camera(index + 1, scan.cameras.len());
    }
    Ok(reports)
}

/// Why a silhouette registration cannot be trusted, if it cannot: a pose the outline
/// does not pin, or a mismatch that stays large. (Empty and partial masks are refused
/// before the search.)
fn silhouette_refusal(
    camera: &str,
    fit: &SilhouetteFit,
    thresholded: bool,
    options: &SilhouetteOptions,
) -> Option<String> {
    let mut reasons = Vec::new();
    let worst = fit.uncertainty_px.first().copied().unwrap_or(0.0);
    if worst.is_nan() || worst > options.max_uncertainty_px {
        let shading = fit.photometric_residual.is_some();
        reasons.push(format!(
            "the {} not pin the pose: a {} of {} pixels changes {} by no more than its noise (curvature {:.3}; allowed {:.1} px); the object's outline is nearly the same from nearby poses (a near-sphere, a body of revolution), so use --method points{}",
            if shading { "outline and the photographs' shading do" } else { "outline does" },
            fit.weakest_motion,
            if worst.is_finite() { format!("{worst:.1}") } else { "any number of".into() },
            if shading { "their sum" } else { "the mismatch" },
            fit.curvature.first().copied().unwrap_or(0.0),
            options.max_uncertainty_px,
            match (thresholded, shading) {
                (true, _) => ", object masks (--masks: a mask thresholded from photographs is binary and loses the unlit part) or photographs lit from more sides",
                (false, true) => " or photographs lit from more sides",
                (false, false) => ", or --photometry always with photographs lit from more sides",
            }
        ));
    }
    if fit.final_mismatch_fraction > options.max_mismatch_fraction {
        reasons.push(format!(
            "the final mismatch is {:.1}% of the mask's area (allowed {:.1}%)",
            100.0 * fit.final_mismatch_fraction,
            100.0 * options.max_mismatch_fraction
        ));
    }
    (!reasons.is_empty()).then(|| format!("camera \"{camera}\": {}", reasons.join("; ")))
}

/// Write the registered poses (and free focal lengths) of `reports` into scan.json,
/// keeping the file it replaces as a backup ([`crate::io::scan::update_scan_json`]);
/// refused (and scan.json left as it is) when any camera's registration cannot be
/// trusted (`CameraReport::refusal`).
pub fn write_registration(json_path: &Path, reports: &[CameraReport]) -> Result<(), RegisterError> {
    let reasons: Vec<String> = reports.iter().filter_map(|r| r.refusal.clone()).collect();
    if !reasons.is_empty() {
        return Err(RegisterError::Refused {
            path: json_path.to_path_buf(),
            reasons,
        });
    }
    let poses = reports
        .iter()
        .map(|r| (r.camera.clone(), (r.pose.to_rows(), r.focal)))
        .collect();
    update_scan_cameras(json_path, &poses)
}

/// Per camera id: its `world_to_camera` and, where refined, `(fx, fy)`.
pub type CameraUpdates = BTreeMap<String, ([[f64; 4]; 4], Option<(f64, f64)>)>;

/// Replace `world_to_camera` (and fx, fy where given) of the named cameras in
/// `scan.json`, keeping every other field as the user wrote it; the new file is written
/// beside the old one, loaded with the scan loader, and only then renamed over it; the
/// old one is kept as a backup.
pub fn update_scan_cameras(json_path: &Path, poses: &CameraUpdates) -> Result<(), RegisterError> {
    update_scan_json(json_path, |value| {
        let cameras = value
            .get_mut("cameras")
            .and_then(|c| c.as_object_mut())
            .ok_or_else(|| "has no \"cameras\" object".to_string())?;
        for (id, (m, focal)) in poses {
            let cam = cameras
                .get_mut(id)
                .and_then(|c| c.as_object_mut())
                .ok_or_else(|| format!("has no camera \"{id}\""))?;
            cam.insert("world_to_camera".into(), serde_json::json!(m));
            if let Some((fx, fy)) = focal {
                cam.insert("fx".into(), serde_json::json!(fx));
                cam.insert("fy".into(), serde_json::json!(fy));
            }
        }
        Ok(())
    })
    .map_err(RegisterError::from)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::cpu::silhouette::silhouette;
    use crate::backend::cpu::silhouette::CpuSilhouette;
    use crate::math::linalg::nearest_rotation;
    use crate::math::linalg::symmetric_eigen;
    use crate::math::lm::LmParameters;
    use crate::math::simplex::downhill_simplex;
    use crate::model::camera::rotation_exp;
    use crate::model::lafortune::MAX_PARAMS;
    use crate::model::mask::Coverage;
    use crate::model::mesh::Mesh;
    use crate::stages::register::points::dlt_pose;
    use crate::stages::register::points::mean_reprojection_error;
    use crate::stages::register::points::reprojection_residuals;
    use crate::stages::register::points::PoseParams;
    use glam::{DMat3, DVec3};
    use rand::{Rng, SeedableRng};

    fn camera() -> Intrinsics {
        Intrinsics {
            width: 320,
            height: 240,
            fx: 404.0,
            fy: 400.0,
            cx: 162.5,
            cy: 118.5,
            lens: None,
        }
    }

    fn pose() -> Pose {
        Pose {
            rotation: rotation_exp(DVec3::new(0.3, -0.5, 0.2)),
            translation: DVec3::new(0.1, -0.2, 3.2),
        }
    }

    fn correspondences(
        k: &Intrinsics,
        pose: &Pose,
        n: usize,
        noise: f64,
        seed: u64,
    ) -> Vec<Correspondence> {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let normal = rand_distr::Normal::new(0.0, noise.max(1e-300)).unwrap();
        (0..n)
            .map(|_| {
                let p = DVec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                let px = k.project(pose, p).unwrap();
                let e: (f64, f64) = if noise > 0.0 {
                    (rng.sample(normal), rng.sample(normal))
                } else {
                    (0.0, 0.0)
                };
                Correspondence {
                    pixel: [px.x + e.0, px.y + e.1],
                    point: p.to_array(),
                }
            })
            .collect()
    }

    #[test]
    fn dlt_recovers_an_exact_pose() {
        let k = camera();
        let truth = pose();
        let pts = correspondences(&k, &truth, 8, 0.0, 1);
        let found = dlt_pose(&k, &pts).unwrap();
        let dr = (found.rotation - truth.rotation)
            .to_cols_array()
            .iter()
            .map(|v| v.abs())
            .fold(0.0, f64::max);
        assert!(dr < 1e-9, "rotation off by {dr}");
        assert!(
            found.translation.distance(truth.translation) < 1e-9,
            "{found:?}"
        );
    }

    #[test]
    fn coplanar_points_are_refused() {
        let k = camera();
        let truth = pose();
        let mut pts = correspondences(&k, &truth, 10, 0.0, 2);
        for c in &mut pts {
            c.point[2] = 0.0;
            let px = k.project(&truth, DVec3::from_array(c.point)).unwrap();
            c.pixel = [px.x, px.y];
        }
        let e = dlt_pose(&k, &pts).unwrap_err();
        assert!(e.contains("coplanar"), "{e}");
    }

    #[test]
    fn reprojection_jacobian_matches_finite_differences() {
        let k = camera();
        let truth = pose();
        let pts = correspondences(&k, &truth, 5, 0.3, 3);
        for focal_free in [false, true] {
            let mut p = PoseParams {
                focal_free,
                p: [0.0; MAX_PARAMS],
            };
            p.p[..7].copy_from_slice(&[0.05, -0.3, 0.2, 0.1, 0.05, 0.2, 410.0]);
            p.p[3..6].copy_from_slice(&(truth.translation + DVec3::new(0.1, 0.05, 0.2)).to_array());
            let mut jac = Vec::new();
            let e0 = reprojection_residuals(&k, truth.rotation, &p, &pts, Some(&mut jac));
            for i in 0..p.count() {
                let h = 1e-6 * p.p[i].abs().max(1.0);
                let (mut a, mut b) = (p, p);
                a.p[i] += h;
                b.p[i] -= h;
                let ea = reprojection_residuals(&k, truth.rotation, &a, &pts, None);
                let eb = reprojection_residuals(&k, truth.rotation, &b, &pts, None);
                for r in 0..e0.len() {
                    let fd = (ea[r] - eb[r]) / (2.0 * h);
                    let an = jac[r][i];
                    assert!(
                        (fd - an).abs() <= 1e-5 * fd.abs().max(1.0),
                        "focal_free {focal_free}: d residual {r} / d p{i}: analytic {an}, finite difference {fd}"
                    );
                }
            }
        }
    }

    #[test]
    fn points_pose_refines_to_sub_pixel_with_noise_and_free_focal() {
        let k = camera();
        let truth = pose();
        let pts = correspondences(&k, &truth, 12, 0.5, 4);
        let grid: Vec<DVec3> = correspondences(&k, &truth, 200, 0.0, 5)
            .iter()
            .map(|c| DVec3::from_array(c.point))
            .collect();
        let fit = pose_from_points(&k, &pts, false).unwrap();
        let (err, _) = mean_reprojection_error(&k, &truth, &fit.pose, &grid);
        assert!(err < 0.5, "mean reprojection error {err} px: {fit:?}");
        assert!(fit.refined_rms_px <= fit.linear_rms_px + 1e-12);
        // A wrong focal length given: with the focal length free, LM recovers it.
        let wrong = Intrinsics {
            fx: 380.0,
            fy: 380.0 * 400.0 / 404.0,
            ..k
        };
        let exact = correspondences(&k, &truth, 12, 0.0, 6);
        let fit = pose_from_points(&wrong, &exact, true).unwrap();
        assert!((fit.fx - 404.0).abs() < 1e-3, "{fit:?}");
        assert!(fit.refined_rms_px < 1e-6, "{fit:?}");
    }

    #[test]
    fn simplex_finds_a_quadratic_minimum() {
        let (x, v, _) = downhill_simplex(
            |p| (p[0] - 1.0).powi(2) + 10.0 * (p[1] + 2.0).powi(2) + (p[0] * p[1] + 2.0).powi(2),
            &[0.0, 0.0],
            &[0.5, 0.5],
            2000,
            1e-9,
        );
        assert!(
            (x[0] - 1.0).abs() < 1e-5 && (x[1] + 2.0).abs() < 1e-5,
            "{x:?} {v}"
        );
    }

    /// A unit sphere's silhouette from 4 units away, panned by `px` pixels.
    fn sphere_view(px: f64) -> (Mesh, Intrinsics, Pose) {
        let mesh = crate::lab::synth::scenes::bumpy_sphere(96, 48);
        let k = Intrinsics {
            width: 80,
            height: 60,
            fx: 120.0,
            fy: 120.0,
            cx: 40.3,
            cy: 29.8,
            lens: None,
        };
        // Moved sideways by px / fx of its depth: the image shifts by px.
        let pose = Pose {
            rotation: DMat3::IDENTITY,
            translation: DVec3::new(px * 4.0 / k.fx, 0.0, 4.0),
        };
        (mesh, k, pose)
    }

    #[test]
    fn coverage_is_the_box_filter_of_the_supersampled_silhouette() {
        let (mesh, k, pose) = sphere_view(0.0);
        let cpu = CpuSilhouette(&mesh);
        let fine = silhouette(&mesh, &k.supersampled(4), &pose);
        let c = cpu.coverage(&k, &pose, 4);
        assert_eq!((c.width, c.height), (80, 60));
        // Area is kept: the coverage sums to the fine pixel count / 16.
        assert!((c.area() - fine.count() as f64 / 16.0).abs() < 1e-3);
        // Inside pixels are 1, far pixels 0, outline pixels in between.
        assert_eq!(c.values[30 * 80 + 40], 1.0);
        assert_eq!(c.values[0], 0.0);
        let partial = c.values.iter().filter(|v| **v > 0.0 && **v < 1.0).count();
        assert!(partial > 50, "{partial} outline pixels");
        // At 1 sample a pixel it is the binary silhouette.
        assert_eq!(
            cpu.coverage(&k, &pose, 1).thresholded(),
            silhouette(&mesh, &k, &pose)
        );
        // Box filtering a coverage again averages blocks, partial blocks of what they have.
        let coarse = Coverage::box_filtered(&c, 3);
        assert_eq!((coarse.width, coarse.height), (27, 20));
        let block: f32 = (0..3)
            .flat_map(|y| (0..3).map(move |x| (x, y)))
            .map(|(x, y)| c.values[(27 + y) * 80 + 54 + x])
            .sum();
        assert!((coarse.values[9 * 27 + 18] - block / 9.0).abs() < 1e-6);
        assert_eq!(coarse.values[26], c.values[78] * 0.5 + c.values[79] * 0.5);
    }

    #[test]
    fn anti_aliased_mismatch_grows_with_every_sub_pixel_shift() {
        // The binary XOR moves in steps (an edge must cross a pixel centre); the coverage
        // mismatch against the unshifted view rises with each twentieth of a pixel, in
        // proportion to the shift.
        let (mesh, k, pose) = sphere_view(0.0);
        let cpu = CpuSilhouette(&mesh);
        let reference = cpu.coverage(&k, &pose, 4);
        let mut last = -1.0;
        let mut first = 0.0;
        for i in 1..=10 {
            let (_, _, shifted) = sphere_view(0.05 * i as f64);
            let m = cpu.coverage(&k, &shifted, 4).mismatch(&reference);
            assert!(
                m > last,
                "shift {} px: mismatch {m} after {last}",
                0.05 * i as f64
            );
            last = m;
            if i == 1 {
                first = m;
            }
        }
        // A disc of radius r shifted by s differs in about 4 r s: r is 31 px here.
        assert!((40.0..85.0).contains(&last), "{last}");
        assert!(
            (last / first - 10.0).abs() < 3.0,
            "{first} at 0.05 px, {last} at 0.5 px"
        );
    }

    #[test]
    fn eigen_and_polar_decompositions() {
        let a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 1.0];
        let (values, vectors) = symmetric_eigen(&a, 3);
        for (l, v) in values.iter().zip(&vectors) {
            for i in 0..3 {
                let av: f64 = (0..3).map(|j| a[i * 3 + j] * v[j]).sum();
                assert!((av - l * v[i]).abs() < 1e-12);
            }
        }
        assert!(values[0] <= values[1] && values[1] <= values[2]);
        let r = rotation_exp(DVec3::new(0.4, 0.1, -0.7));
        let noisy =
            r * 1.0 + DMat3::from_cols_array(&[1e-3, 0.0, 2e-3, 0.0, -1e-3, 0.0, 1e-3, 0.0, 0.0]);
        let fixed = nearest_rotation(noisy);
        let rrt = fixed * fixed.transpose() - DMat3::IDENTITY;
        assert!(rrt.to_cols_array().iter().all(|v| v.abs() < 1e-12));
        assert!((fixed.determinant() - 1.0).abs() < 1e-12);
    }
}
