//! calibrate-lights and register on synthetic inputs with known truth, the GPU
//! silhouette against its CPU reference, and bad input.

mod common;

use glam::DVec3;
use lumifit::backend::cpu::silhouette::{silhouette, CpuSilhouette};
use lumifit::backend::gpu::device::GpuContext;
use lumifit::backend::gpu::silhouette::GpuSilhouette;
use lumifit::backend::SilhouetteRenderer;
use lumifit::io::scan::{Scan, ScanFile, ScanLoadOptions};
use lumifit::lab::synth::calibration::{perturb_scan, true_poses, write_mirror_spheres, MirrorRig};
use lumifit::lab::synth::{SynthOptions, SynthScene};
use lumifit::model::camera::{Intrinsics, Pose};
use lumifit::stages::calibrate_lights::update_scan_lights;
use lumifit::stages::calibrate_lights::{calibrate_lights, load_calibration};
use lumifit::stages::register::points::mean_reprojection_error;
use lumifit::stages::register::silhouette::{MaskSource, SilhouetteOptions};
use lumifit::stages::register::{register_scan, write_registration, Method};

fn gpu() -> GpuContext {
    GpuContext::new(None).unwrap_or_else(|e| {
        panic!("GPU tests need a Vulkan adapter: {e}. On Debian: apt-get install mesa-vulkan-drivers (lavapipe)")
    })
}

fn small_scan() -> SynthOptions {
    SynthOptions {
        views: 3,
        lights: 4,
        lights_per_view: 1,
        width: 160,
        height: 120,
        atlas: 32,
        spp: 1,
        ..common::tiny_options()
    }
}

#[test]
fn mirror_spheres_give_the_lights_and_update_the_scan() {
    let dir = tempfile::tempdir().unwrap();
    let options = small_scan();
    let scan_dir = common::write_scan(&options, &dir.path().join("scan"));
    let scene = SynthScene::build(&options).unwrap();
    let rig = MirrorRig::default();
    let cal_dir = dir.path().join("calibration");
    write_mirror_spheres(&cal_dir, &scene.scan, 1.09, &rig).unwrap();
    let (file, base) = load_calibration(&cal_dir.join("calibration.json")).unwrap();
    let cal = calibrate_lights(&file, &base, &Default::default(), |_, _| {}).unwrap();
    assert_eq!(cal.lights.len(), 4);
    for l in &cal.lights {
        let truth = DVec3::from_array(scene.scan.lights[&l.light].position);
        let err = DVec3::from_array(l.position).distance(truth) / truth.length();
        // Four lights only (fewer rays than the bench's sixteen): 1% of the distance.
        assert!(
            err < 0.01,
            "light {} off by {:.3}% ({:?})",
            l.light,
            100.0 * err,
            l
        );
        assert!(l.rays >= 2);
    }
    // Move a light, add a user field: calibration restores the position, keeps the rest.
    common::edit_json(&scan_dir, |v| {
        v["lights"]["light00"]["position"] = serde_json::json!([9.0, 9.0, 9.0]);
        v["lights"]["light00"]["note"] = serde_json::json!("bulb A");
        v["operator"] = serde_json::json!("kept");
    });
    update_scan_lights(&scan_dir.join("scan.json"), &cal, &file.intensities).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scan_dir.join("scan.json")).unwrap())
            .unwrap();
    assert_eq!(v["operator"], "kept");
    assert_eq!(v["lights"]["light00"]["note"], "bulb A");
    let p: Vec<f64> = serde_json::from_value(v["lights"]["light00"]["position"].clone()).unwrap();
    let truth = scene.scan.lights["light00"].position;
    assert!((p[0] - truth[0]).abs() < 0.1, "{p:?} vs {truth:?}");
    Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
}

#[test]
fn a_light_without_rays_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let scene = SynthScene::build(&small_scan()).unwrap();
    let rig = MirrorRig {
        cameras: 2,
        width: 160,
        height: 120,
        spp: 1,
        ..MirrorRig::default()
    };
    let mut file = write_mirror_spheres(dir.path(), &scene.scan, 1.09, &rig).unwrap();
    // Only one photograph of light01 and only one sphere: one ray cannot place a light.
    file.images
        .retain(|i| i.light != "light01" || i.camera == "calib00");
    file.spheres.truncate(1);
    match calibrate_lights(&file, dir.path(), &Default::default(), |_, _| {}) {
        Err(e) => assert!(e.to_string().contains("light"), "{e}"),
        Ok(c) => panic!("expected an error, got {:?}", c.lights),
    }
}

#[test]
fn gpu_silhouette_matches_the_cpu_reference() {
    let ctx = gpu();
    let scene = SynthScene::build(&SynthOptions {
        scene: lumifit::lab::synth::SceneKind::Torus,
        ..small_scan()
    })
    .unwrap();
    let renderer = GpuSilhouette::new(&ctx, &scene.mesh);
    for (id, cam) in &scene.scan.cameras {
        let k = Intrinsics {
            width: 320,
            height: 240,
            ..Intrinsics::from_camera(cam)
        };
        let k = Intrinsics {
            cx: cam.cx * 2.0,
            cy: cam.cy * 2.0,
            fx: cam.fx * 2.0,
            fy: cam.fy * 2.0,
            ..k
        };
        let pose = Pose::from_rows(&cam.world_to_camera);
        let cpu = silhouette(&scene.mesh, &k, &pose);
        let gpu = renderer.silhouette(&k, &pose);
        let differ: Vec<usize> = (0..cpu.inside.len())
            .filter(|&i| cpu.inside[i] != gpu.inside[i])
            .collect();
        // f32 vertex transform on the GPU against f64 here, and the rasteriser's tie rule
        // on edges through pixel centres: a few pixels of the outline may differ.
        let allowed = (cpu.count() as f64).sqrt() as usize / 4 + 2;
        assert!(
            cpu.count() > 1000,
            "{id}: silhouette of {} pixels",
            cpu.count()
        );
        assert!(
            differ.len() <= allowed,
            "{id}: {} of {} pixels differ (allowed {allowed}); first at {:?}",
            differ.len(),
            cpu.count(),
            differ
                .iter()
                .take(5)
                .map(|i| (i % 320, i / 320))
                .collect::<Vec<_>>()
        );
    }
}

#[test]
fn gpu_coverage_matches_the_cpu_reference() {
    let ctx = gpu();
    let scene = SynthScene::build(&SynthOptions {
        scene: lumifit::lab::synth::SceneKind::Lumpy,
        ..small_scan()
    })
    .unwrap();
    let renderer = GpuSilhouette::new(&ctx, &scene.mesh);
    let cpu = CpuSilhouette(&scene.mesh);
    for (id, cam) in &scene.scan.cameras {
        let k = Intrinsics::from_camera(cam);
        let pose = Pose::from_rows(&cam.world_to_camera);
        let a = cpu.coverage(&k, &pose, 4);
        let b = renderer.coverage(&k, &pose, 4);
        let (worst, at) = (0..a.values.len())
            .map(|i| ((a.values[i] - b.values[i]).abs(), i))
            .fold((0.0f32, 0), |m, x| if x.0 > m.0 { x } else { m });
        let total = a.mismatch(&b);
        // The binary renders differ on a few sub-pixels of the outline (f32 against f64,
        // tie rules); each is 1/16 of a pixel here: at most 2 in one pixel, and in all at
        // most about a pixel per 100 of the outline.
        let outline = a.values.iter().filter(|v| **v > 0.0 && **v < 1.0).count();
        assert!(a.area() > 3000.0, "{id}: area {}", a.area());
        assert!(
            worst <= 2.0 / 16.0 + 1e-6 && total <= 0.01 * outline as f64 + 0.25,
            "{id}: coverage differs by {total:.4} px in all over {outline} outline pixels, most {worst} at ({}, {}): cpu {} gpu {}",
            at % a.width,
            at / a.width,
            a.values[at],
            b.values[at]
        );
    }
}

#[test]
fn an_orbit_about_the_object_changes_the_outline() {
    // Orbit every camera by 3° about the object's centre (it keeps looking at it): the
    // vertices move by pixels, and so must the outline, or silhouettes cannot place the
    // camera (a perfect sphere's would not change at all).
    for scene in [
        lumifit::lab::synth::SceneKind::Bumpy,
        lumifit::lab::synth::SceneKind::Lumpy,
    ] {
        let built = SynthScene::build(&SynthOptions {
            scene,
            width: 320,
            height: 240,
            views: 6,
            ..small_scan()
        })
        .unwrap();
        let cpu = CpuSilhouette(&built.mesh);
        let vertices: Vec<DVec3> = built.mesh.positions.iter().map(|p| p.as_dvec3()).collect();
        for (id, cam) in &built.scan.cameras {
            let k = Intrinsics::from_camera(cam);
            let pose = Pose::from_rows(&cam.world_to_camera);
            let axis = pose.rotation.transpose() * DVec3::X;
            let turn = lumifit::model::camera::rotation_exp(axis * 3f64.to_radians());
            let orbited = Pose {
                rotation: pose.rotation * turn.transpose(),
                translation: pose.translation,
            };
            let (moved, _) = mean_reprojection_error(&k, &pose, &orbited, &vertices);
            let mismatch = cpu
                .coverage(&k, &orbited, 4)
                .mismatch(&cpu.coverage(&k, &pose, 4));
            assert!(
                moved > 1.5 && mismatch > 20.0 * moved,
                "{scene:?} {id}: a 3° orbit moved the vertices {moved:.2} px and the outline by {mismatch:.1} px"
            );
        }
    }
}

#[test]
fn silhouette_registration_undoes_a_known_perturbation() {
    // The lumpy scene: its outline pins all six pose parameters (see the test above).
    let dir = tempfile::tempdir().unwrap();
    let options = SynthOptions {
        scene: lumifit::lab::synth::SceneKind::Lumpy,
        width: 160,
        height: 120,
        ..small_scan()
    };
    let scan_dir = common::write_scan(&options, dir.path());
    let scene = SynthScene::build(&options).unwrap();
    perturb_scan(&scan_dir, &scene.mesh, 2.0, 0.02, 3).unwrap();
    let truth = true_poses(&scan_dir).unwrap();
    let scan = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    let file: ScanFile =
        serde_json::from_str(&std::fs::read_to_string(&scan.json_path).unwrap()).unwrap();
    let renderer = CpuSilhouette(&scan.mesh);
    let reports = register_scan(
        &scan,
        Method::Silhouette,
        None,
        false,
        &MaskSource::default(),
        &renderer,
        None,
        &SilhouetteOptions::default(),
        |_, _| {},
    )
    .unwrap();
    let vertices: Vec<DVec3> = scan.mesh.positions.iter().map(|p| p.as_dvec3()).collect();
    for r in &reports {
        let k = Intrinsics::from_camera(&file.cameras[&r.camera]);
        let start = Pose::from_rows(&file.cameras[&r.camera].world_to_camera);
        let (before, _) = mean_reprojection_error(&k, &truth[&r.camera], &start, &vertices);
        let (after, _) = mean_reprojection_error(&k, &truth[&r.camera], &r.pose, &vertices);
        assert!(
            before > 1.0,
            "{}: the perturbation moved vertices {before} px",
            r.camera
        );
        // Sub-pixel: anti-aliased silhouettes against the masks' partial coverage.
        assert!(
            after < 0.3,
            "{}: reprojection error {before:.2} px -> {after:.2} px ({r:?})",
            r.camera
        );
        assert!(r.xor_after.unwrap() < r.xor_before.unwrap());
        assert!(r.mismatch_after.unwrap() < 0.1 * r.mismatch_before.unwrap());
    }
    write_registration(&scan.json_path, &reports).unwrap();
    let reloaded = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    assert_eq!(reloaded.cameras.len(), reports.len());
}

#[test]
fn register_bad_input_names_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = common::write_scan(&small_scan(), dir.path());
    let scan = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    let renderer = CpuSilhouette(&scan.mesh);
    let run = |method, points: Option<&std::path::Path>| {
        register_scan(
            &scan,
            method,
            points,
            false,
            &MaskSource::default(),
            &renderer,
            None,
            &SilhouetteOptions::default(),
            |_, _| {},
        )
    };
    let e = run(Method::Points, None).unwrap_err().to_string();
    assert!(e.contains("--points"), "{e}");
    // Five points: too few for the linear pose.
    let pts = dir.path().join("points.json");
    let list: Vec<_> = (0..5)
        .map(|i| serde_json::json!({"pixel": [10.0 + i as f64, 20.0], "point": [0.1 * i as f64, 0.0, 0.3]}))
        .collect();
    std::fs::write(
        &pts,
        serde_json::json!({"cameras": {"cam00": list}}).to_string(),
    )
    .unwrap();
    let e = run(Method::Points, Some(&pts)).unwrap_err().to_string();
    assert!(e.contains("points.json") && e.contains("at least 6"), "{e}");
    std::fs::write(&pts, r#"{"cameras": {"nope": []}}"#).unwrap();
    let e = run(Method::Points, Some(&pts)).unwrap_err().to_string();
    assert!(e.contains("\"nope\""), "{e}");
    // Gantry: nothing changes, the mismatch is reported from thresholded photographs.
    let reports = run(Method::Gantry, None).unwrap();
    assert!(reports.iter().all(|r| r.xor_before == r.xor_after));
}

fn lumifit(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_lumifit"))
        .arg("--quiet")
        .args(args)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .expect("lumifit runs")
}

#[test]
fn cli_synth_perturb_then_register_writes_poses() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scan");
    let o = lumifit(&[
        "synth",
        "--out",
        out.to_str().unwrap(),
        "--scene",
        "torus",
        "--views",
        "2",
        "--lights",
        "2",
        "--lights-per-view",
        "1",
        "--width",
        "96",
        "--height",
        "72",
        "--atlas",
        "16",
        "--spp",
        "1",
        "--perturb-poses",
        "2,0.02",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("ground_truth/cameras.json").is_file());
    assert!(out.join("silhouettes/cam00.png").is_file());
    let before = std::fs::read_to_string(out.join("scan.json")).unwrap();
    let o = lumifit(&[
        "register",
        out.to_str().unwrap(),
        "--method",
        "silhouette",
        "--backend",
        "cpu",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("cam00") && stdout.contains("silhouette mismatch"),
        "{stdout}"
    );
    let after = std::fs::read_to_string(out.join("scan.json")).unwrap();
    assert_ne!(before, after, "the poses were written");
    Scan::load(&out, ScanLoadOptions::default()).unwrap();
    // Bad input: a calibration file that does not exist, and one of the wrong format.
    let missing = dir.path().join("nope.json");
    let o = lumifit(&["calibrate-lights", missing.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope.json"));
    std::fs::write(
        &missing,
        r#"{"format": "other", "cameras": {}, "spheres": [], "images": []}"#,
    )
    .unwrap();
    let o = lumifit(&["calibrate-lights", missing.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("nope.json") && err.contains("lumifit-light-calibration/1"),
        "{err}"
    );
}

/// Issue 17's finding: `register --method silhouette` on black or all-NaN photographs
/// (no masks) printed "7700 -> 0 of 0 object pixels" and wrote 8 poses turned 27–64°.
/// Now it exits non-zero naming the reason and leaves scan.json as it was.
#[test]
fn register_on_black_or_nan_photographs_refuses_and_keeps_scan_json() {
    for value in [0.0f32, f32::NAN] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("scan");
        let o = lumifit(&[
            "synth",
            "--out",
            out.to_str().unwrap(),
            "--scene",
            "lumpy",
            "--views",
            "2",
            "--lights",
            "2",
            "--lights-per-view",
            "1",
            "--width",
            "96",
            "--height",
            "72",
            "--atlas",
            "16",
            "--spp",
            "1",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let file: ScanFile =
            serde_json::from_str(&std::fs::read_to_string(out.join("scan.json")).unwrap()).unwrap();
        for img in &file.images {
            let cam = &file.cameras[&img.camera];
            let (w, h) = (cam.width as usize, cam.height as usize);
            // lumifit writes no non-finite number: the NaN photographs with exr itself.
            exr::prelude::write_rgb_file(out.join(&img.file), w, h, |_, _| (value, value, value))
                .unwrap();
        }
        // A perturbed pose, so that writing anything would change the file.
        common::edit_json(&out, |v| {
            v["cameras"]["cam00"]["world_to_camera"][0][3] = serde_json::json!(0.05);
        });
        let before = std::fs::read_to_string(out.join("scan.json")).unwrap();
        let o = lumifit(&[
            "register",
            out.to_str().unwrap(),
            "--method",
            "silhouette",
            "--backend",
            "cpu",
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "value {value}: {err}");
        assert!(
            err.contains("not written") && err.contains("no object pixels"),
            "value {value}: {err}"
        );
        assert_eq!(
            before,
            std::fs::read_to_string(out.join("scan.json")).unwrap()
        );
        let backups = std::fs::read_dir(&out)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .ends_with(".bak")
            })
            .count();
        assert_eq!(backups, 0, "nothing replaced, nothing backed up");
    }
}

#[test]
fn registration_keeps_a_backup_and_refuses_a_partial_mask() {
    let dir = tempfile::tempdir().unwrap();
    let options = SynthOptions {
        scene: lumifit::lab::synth::SceneKind::Lumpy,
        width: 96,
        height: 72,
        ..small_scan()
    };
    let scan_dir = common::write_scan(&options, dir.path());
    let scene = SynthScene::build(&options).unwrap();
    perturb_scan(&scan_dir, &scene.mesh, 2.0, 0.02, 5).unwrap();
    let scan = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    let renderer = CpuSilhouette(&scan.mesh);
    let run = |masks: &MaskSource| {
        register_scan(
            &scan,
            Method::Silhouette,
            None,
            false,
            masks,
            &renderer,
            None,
            &SilhouetteOptions::default(),
            |_, _| {},
        )
        .unwrap()
    };
    // Masks with the left 40% of each silhouette cut away: the unlit part lost.
    let cut = dir.path().join("cut");
    std::fs::create_dir_all(&cut).unwrap();
    for cam in &scan.cameras {
        let path = scan_dir.join("silhouettes").join(format!("{}.png", cam.id));
        let c = lumifit::stages::register::silhouette::read_coverage(&path).unwrap();
        let (lo, hi) = (0..c.values.len())
            .filter(|&i| c.values[i] > 0.0)
            .fold((usize::MAX, 0), |(a, b), i| {
                (a.min(i % c.width), b.max(i % c.width))
            });
        let edge = lo + (hi - lo) * 2 / 5;
        let mut img = lumifit::io::png::RgbImage::new(c.width, c.height, [0; 3]);
        for (i, p) in img.pixels.iter_mut().enumerate() {
            let v = if i % c.width < edge { 0.0 } else { c.values[i] };
            *p = [(255.0 * v).round() as u8; 3];
        }
        img.write_png(&cut.join(format!("{}.png", cam.id))).unwrap();
    }
    let before = std::fs::read_to_string(&scan.json_path).unwrap();
    let partial = run(&MaskSource {
        dir: Some(cut),
        threshold: 0.01,
    });
    assert!(
        partial.iter().all(|r| r
            .refusal
            .as_deref()
            .is_some_and(|why| why.contains("unlit"))),
        "{partial:?}"
    );
    let e = write_registration(&scan.json_path, &partial)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not written") && e.contains("% of the mesh's silhouette"),
        "{e}"
    );
    assert_eq!(before, std::fs::read_to_string(&scan.json_path).unwrap());
    // Whole masks: written, the old file kept beside it.
    let whole = run(&MaskSource::default());
    assert!(whole.iter().all(|r| r.refusal.is_none()), "{whole:?}");
    write_registration(&scan.json_path, &whole).unwrap();
    let backups: Vec<_> = std::fs::read_dir(&scan_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".bak"))
        .collect();
    assert_eq!(backups.len(), 1, "{backups:?}");
    assert_eq!(std::fs::read_to_string(&backups[0]).unwrap(), before);
    assert_ne!(before, std::fs::read_to_string(&scan.json_path).unwrap());
}
