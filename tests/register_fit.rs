//! `register --fit`: the photometric term rendered with a previous fit's materials,
//! weights and normals (issue 21). The synth scans' ground truth is a fit folder, and
//! their photographs are rendered from it, so the fit's prediction must equal the
//! renderer's at the true pose, and explain the photographs where Lambert cannot.

mod common;

use glam::{DVec3, Vec2};
use lumifit::backend::cpu::silhouette::CpuSilhouette;
use lumifit::fit::render::{FitAppearance, FitReflectance, Renderer};
use lumifit::io::scan::{Scan, ScanFile, ScanLoadOptions};
use lumifit::lab::synth::calibration::{perturb_scan, true_poses};
use lumifit::lab::synth::{SynthOptions, SynthScene};
use lumifit::model::camera::{Intrinsics, Pose};
use lumifit::model::visibility::MeshBvh;
use lumifit::stages::register::photometric::{Photometry, Reflectance, Scene};
use lumifit::stages::register::points::mean_reprojection_error;
use lumifit::stages::register::silhouette::{MaskSource, PhotometryUse, SilhouetteOptions};
use lumifit::stages::register::{register_scan, Method};

const LUMA: [f32; 3] = [0.2126, 0.7152, 0.0722];

fn options() -> SynthOptions {
    SynthOptions {
        views: 2,
        lights: 4,
        lights_per_view: 2,
        width: 160,
        height: 120,
        atlas: 64,
        spp: 4,
        ..common::tiny_options()
    }
}

fn pose_of(scan: &Scan, camera: usize) -> (Intrinsics, Pose) {
    let file: ScanFile =
        serde_json::from_str(&std::fs::read_to_string(&scan.json_path).unwrap()).unwrap();
    let cf = &file.cameras[&scan.cameras[camera].id];
    (
        Intrinsics::from_camera(cf),
        Pose::from_rows(&cf.world_to_camera),
    )
}

#[test]
fn the_fits_prediction_is_its_rendering_at_the_true_pose() {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = common::write_scan(&options(), dir.path());
    let scan = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    let fit = FitReflectance::load(&scan_dir.join("ground_truth"), &scan).unwrap();
    assert!(fit.name().contains("ground_truth"), "{}", fit.name());
    let bvh = MeshBvh::build(&scan.mesh);
    let scene = Scene::new(&scan.mesh, &bvh);
    let appearance = FitAppearance {
        materials: &fit.materials,
        maps: &fit.maps,
    };
    let renderer = Renderer {
        mesh: &scan.mesh,
        bvh: &bvh,
        appearance: &appearance,
    };
    let camera = 0;
    let (k, pose) = pose_of(&scan, camera);
    let with_fit = Photometry::build(&scan, &scene, camera, &k, &pose, Some(&fit))
        .unwrap()
        .unwrap();
    let lambert = Photometry::build(&scan, &scene, camera, &k, &pose, None)
        .unwrap()
        .unwrap();
    assert!(with_fit.points() > 500, "{}", with_fit.points());
    assert_eq!(with_fit.model(), fit.name());
    assert_eq!(lambert.model(), "lambertian");
    let predicted = with_fit.predicted(&pose);
    let lambertian = lambert.predicted(&pose);
    let images: Vec<_> = scan.images.iter().filter(|e| e.camera == camera).collect();
    assert_eq!(predicted.len(), images.len());
    let cam = &scan.cameras[camera];
    let mut corner_of = vec![[0u32; 3]; scan.mesh.positions.len()];
    for t in &scan.mesh.triangles {
        for &i in t {
            corner_of[i as usize] = *t;
        }
    }
    for ((entry, fit_values), lambert_values) in images.iter().zip(&predicted).zip(&lambertian) {
        let light = &scan.lights[entry.light];
        // The renderer's value where the camera ray through the vertex's image meets the
        // surface: the vertex, up to f32 rounding.
        let mut worst = 0.0f32;
        let (mut close, mut lit, mut missed) = (0, 0, 0);
        let (mut rr, mut rl, mut ll) = (0.0f64, 0.0f64, 0.0f64);
        for (p, (f, l)) in with_fit
            .positions()
            .iter()
            .zip(fit_values.iter().zip(lambert_values))
        {
            // Aimed a hair inside a triangle of the vertex (a ray exactly through a
            // vertex may slip between its triangles).
            let v = scan
                .mesh
                .positions
                .iter()
                .position(|q| q.as_dvec3() == *p)
                .unwrap();
            let t = corner_of[v];
            let centroid = t
                .map(|i| scan.mesh.positions[i as usize])
                .iter()
                .sum::<glam::Vec3>()
                / 3.0;
            let aim = *p + (centroid.as_dvec3() - *p) * 1e-4;
            let px = k.project(&pose, aim).unwrap();
            let hit = renderer.trace(cam, light, Vec2::new(px.x as f32, px.y as f32));
            let Some(hit) = hit.filter(|h| h.position.as_dvec3().distance(*p) < 1e-3) else {
                missed += 1;
                continue;
            };
            let rgb = renderer.shade(cam, light, &hit);
            let r = LUMA[0] * rgb[0] + LUMA[1] * rgb[1] + LUMA[2] * rgb[2];
            if r > 0.0 {
                lit += 1;
            }
            let error = (f - r).abs() / r.abs().max(1e-3 * light.intensity[1]);
            // Vertices on a seam of the atlas read the other side's texels when the ray
            // lands in the neighbouring triangle; they are few.
            if error < 1e-3 {
                close += 1;
            }
            worst = worst.max(error);
            rr += (r * r) as f64;
            rl += (r * l) as f64;
            ll += (l * l) as f64;
        }
        let n = with_fit.points();
        let unexplained = 1.0 - rl * rl / (rr * ll);
        eprintln!(
            "{}: {close} of {n} points within 1e-3 of the renderer, worst {worst:.2e}, {missed} missed, {lit} lit; Lambert leaves {unexplained:.3} unexplained",
            entry.name
        );
        assert!(lit > n / 3, "{lit} of {n} lit");
        assert!(missed * 50 < n, "{missed} of {n} rays missed their vertex");
        assert!(
            close as f64 >= 0.98 * n as f64,
            "{}: {close} of {n} points within 1e-3 of the renderer (worst {worst})",
            entry.name
        );
        // The Lambertian shading is not that rendering under any gain: the synth's three
        // materials differ in albedo and gloss.
        assert!(
            unexplained > 0.02,
            "{}: Lambert leaves {unexplained} of the rendering unexplained",
            entry.name
        );
    }
    // Against the photographs (jittered renders of the same fit): the fit explains them
    // up to the pixel integration, Lambert does not.
    let (f, l) = (with_fit.cost(&k, &pose), lambert.cost(&k, &pose));
    eprintln!("photometric cost at the true pose: fit {f:.3e}, Lambert {l:.3e}");
    assert!(f < 0.2 * l, "fit {f}, Lambert {l}");
}

#[test]
fn registration_with_the_fit_beats_lambert_on_a_near_sphere() {
    let dir = tempfile::tempdir().unwrap();
    let opts = options();
    let scan_dir = common::write_scan(&opts, dir.path());
    let scene = SynthScene::build(&opts).unwrap();
    perturb_scan(&scan_dir, &scene.mesh, 2.0, 0.02, 5).unwrap();
    let truth = true_poses(&scan_dir).unwrap();
    let scan = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    let fit = FitReflectance::load(&scan_dir.join("ground_truth"), &scan).unwrap();
    let renderer = CpuSilhouette(&scan.mesh);
    let options = SilhouetteOptions {
        photometry: PhotometryUse::Always,
        ..SilhouetteOptions::default()
    };
    let run = |reflectance: Option<&dyn Reflectance>| {
        register_scan(
            &scan,
            Method::Silhouette,
            None,
            false,
            &MaskSource::default(),
            &renderer,
            reflectance,
            &options,
            |_, _| {},
        )
        .unwrap()
    };
    let vertices: Vec<DVec3> = scan.mesh.positions.iter().map(|p| p.as_dvec3()).collect();
    let error = |reports: &[lumifit::stages::register::CameraReport]| -> Vec<f64> {
        reports
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let (k, _) = pose_of(&scan, i);
                mean_reprojection_error(&k, &truth[&r.camera], &r.pose, &vertices).0
            })
            .collect()
    };
    let with_fit = run(Some(&fit));
    let lambert = run(None);
    let (ef, el) = (error(&with_fit), error(&lambert));
    for r in &with_fit {
        let s = r.silhouette.as_ref().unwrap();
        assert_eq!(s.photometric_model.as_deref(), Some(fit.name().as_str()));
    }
    eprintln!("mean vertex error: with the fit {ef:?}, Lambertian {el:?}");
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(mean(&ef) < 0.3, "with the fit {ef:?} (Lambertian {el:?})");
    assert!(
        mean(&ef) < 0.7 * mean(&el),
        "with the fit {ef:?}, Lambertian {el:?}"
    );
}

#[test]
fn a_bad_fit_folder_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = common::write_scan(
        &SynthOptions {
            atlas: 32,
            ..common::tiny_options()
        },
        &dir.path().join("scan"),
    );
    let mut scan = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    let error = |d: &std::path::Path, scan: &Scan| {
        common::error_chain(&FitReflectance::load(d, scan).err().unwrap())
    };
    let missing = dir.path().join("nofit");
    let e = error(&missing, &scan);
    assert!(e.contains("nofit") && e.contains("not a folder"), "{e}");
    std::fs::create_dir(&missing).unwrap();
    let e = error(&missing, &scan);
    assert!(
        e.contains("materials.json") && e.contains("not a fit"),
        "{e}"
    );
    // Materials for another atlas size.
    let truth = scan_dir.join("ground_truth");
    scan.texture_size = [64, 64];
    let e = error(&truth, &scan);
    assert!(
        e.contains("weights.exr") && e.contains("32x32") && e.contains("64x64"),
        "{e}"
    );
    scan.texture_size = [32, 32];
    // Not a fit: materials.json that is not one.
    std::fs::write(missing.join("materials.json"), "{\"model\": \"phong\"}").unwrap();
    let e = error(&missing, &scan);
    assert!(e.contains("materials.json"), "{e}");
    // The command line: the error names the folder, and --fit without the term it
    // renders is refused before anything is read.
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_lumifit"))
            .arg("--quiet")
            .args(args)
            .env("XDG_RUNTIME_DIR", std::env::temp_dir())
            .output()
            .unwrap()
    };
    let before = std::fs::read(scan_dir.join("scan.json")).unwrap();
    let s = scan_dir.to_str().unwrap();
    let o = run(&[
        "register",
        s,
        "--method",
        "silhouette",
        "--backend",
        "cpu",
        "--fit",
        dir.path().join("elsewhere").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("elsewhere") && err.contains("--fit"), "{err}");
    let o = run(&[
        "register",
        s,
        "--method",
        "silhouette",
        "--photometry",
        "never",
        "--fit",
        truth.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("--photometry"), "{err}");
    assert_eq!(std::fs::read(scan_dir.join("scan.json")).unwrap(), before);
}
