//! Lens distortion in silhouettes, registration and light calibration (issue 18): each
//! on a scan rendered through a lens (k1 = -0.1 and more), against the truth, and with the
//! lens ignored for scale.

mod common;

use glam::{DVec2, DVec3};
use lumifit::backend::cpu::silhouette::{silhouette, CpuSilhouette};
use lumifit::io::scan::{Scan, ScanFile, ScanLoadOptions};
use lumifit::lab::synth::calibration::{perturb_scan, true_poses, write_mirror_spheres, MirrorRig};
use lumifit::lab::synth::{generate_with_lens, SynthOptions, SynthScene};
use lumifit::model::camera::{rotation_exp, Distortion, Intrinsics, Lens, Pose};
use lumifit::model::visibility::MeshBvh;
use lumifit::stages::calibrate_lights::calibrate_lights;
use lumifit::stages::register::points::{
    mean_reprojection_error, pose_from_points, Correspondence,
};
use lumifit::stages::register::silhouette::{MaskSource, SilhouetteOptions};
use lumifit::stages::register::{register_scan, Method};

fn lens() -> Distortion {
    Distortion {
        k1: -0.1,
        k2: 0.01,
        p1: 0.0008,
        p2: -0.0005,
        k3: 0.0,
    }
}

#[test]
fn the_silhouette_through_a_lens_is_the_ray_cast_one() {
    let scene = SynthScene::build(&SynthOptions {
        scene: lumifit::lab::synth::SceneKind::Lumpy,
        ..common::tiny_options()
    })
    .unwrap();
    let bvh = MeshBvh::build(&scene.mesh);
    let cam = scene.scan.cameras.values().next().unwrap();
    let k = Intrinsics {
        width: 160,
        height: 120,
        fx: cam.fx * 160.0 / cam.width as f64,
        fy: cam.fy * 120.0 / cam.height as f64,
        cx: cam.cx * 160.0 / cam.width as f64,
        cy: cam.cy * 120.0 / cam.height as f64,
        lens: Lens::new(lens()),
    };
    let pose = Pose::from_rows(&cam.world_to_camera);
    let mask = silhouette(&scene.mesh, &k, &pose);
    let eye = pose.centre().as_vec3();
    let (mut differ, mut inside) = (0, 0);
    for y in 0..120 {
        for x in 0..160 {
            let a = k.unproject(DVec2::new(x as f64 + 0.5, y as f64 + 0.5));
            let d = (pose.rotation.transpose() * a.extend(1.0))
                .normalize()
                .as_vec3();
            let hit = bvh.closest_hit(eye, d, 0.0, f32::INFINITY).is_some();
            inside += usize::from(hit);
            differ += usize::from(hit != mask.inside[y * 160 + x]);
        }
    }
    assert!(inside > 1000, "{inside} object pixels");
    // Only rays grazing a triangle edge can disagree (f32 ray cast against f64 edges).
    assert!(
        differ <= 2,
        "{differ} of {inside} pixels differ from the ray cast"
    );
    // The pinhole silhouette of the same camera is not it: the lens moves the outline.
    let pinhole = silhouette(&scene.mesh, &Intrinsics { lens: None, ..k }, &pose);
    let moved = pinhole.xor_area(&mask);
    assert!(moved > 20, "the lens moved {moved} pixels only");
}

#[test]
fn points_registration_through_a_lens_is_exact() {
    let k = Intrinsics {
        lens: Lens::new(lens()),
        ..Intrinsics::pinhole(320, 240, 404.0, 400.0, 162.5, 118.5)
    };
    let truth = Pose {
        rotation: rotation_exp(DVec3::new(0.3, -0.5, 0.2)),
        translation: DVec3::new(0.1, -0.2, 3.2),
    };
    let points: Vec<Correspondence> = (0..12)
        .map(|i| {
            let t = i as f64;
            let p = DVec3::new((t * 1.7).sin(), (t * 2.3).cos(), (t * 0.9).sin() * 0.8);
            let px = k.project(&truth, p).unwrap();
            Correspondence {
                pixel: px.to_array(),
                point: p.to_array(),
            }
        })
        .collect();
    let fit = pose_from_points(&k, &points, false).unwrap();
    assert!(fit.refined_rms_px < 1e-8, "{fit:?}");
    let grid: Vec<DVec3> = points.iter().map(|c| DVec3::from_array(c.point)).collect();
    let (err, _) = mean_reprojection_error(&k, &truth, &fit.pose, &grid);
    assert!(err < 1e-6, "{err} px");
    // The same pixels read through a pinhole give a worse pose: the lens matters here.
    let pin = Intrinsics { lens: None, ..k };
    let ignored = pose_from_points(&pin, &points, false).unwrap();
    assert!(ignored.refined_rms_px > 0.3, "{ignored:?}");
    // With the focal length free as well.
    let wrong = Intrinsics {
        fx: 390.0,
        fy: 390.0 * 400.0 / 404.0,
        ..k
    };
    let fit = pose_from_points(&wrong, &points, true).unwrap();
    assert!((fit.fx - 404.0).abs() < 1e-4, "{fit:?}");
}

#[test]
fn silhouette_registration_through_a_lens_undoes_a_perturbation() {
    let dir = tempfile::tempdir().unwrap();
    let options = SynthOptions {
        scene: lumifit::lab::synth::SceneKind::Lumpy,
        views: 3,
        lights: 4,
        lights_per_view: 1,
        width: 160,
        height: 120,
        atlas: 32,
        spp: 1,
        ..common::tiny_options()
    };
    let lens = Distortion {
        k1: -0.1,
        ..Distortion::default()
    };
    generate_with_lens(&options, &lens, dir.path(), |_, _| {}).unwrap();
    let scene = SynthScene::build(&options).unwrap();
    // Object masks through the lens, at the true poses.
    perturb_scan(dir.path(), &scene.mesh, 2.0, 0.02, 3).unwrap();
    let truth = true_poses(dir.path()).unwrap();
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    assert!(scan.cameras.iter().all(|c| c.lens.is_some()));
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
        assert!(k.lens.is_some());
        let start = Pose::from_rows(&file.cameras[&r.camera].world_to_camera);
        let (before, _) = mean_reprojection_error(&k, &truth[&r.camera], &start, &vertices);
        let (after, _) = mean_reprojection_error(&k, &truth[&r.camera], &r.pose, &vertices);
        assert!(before > 1.0, "{}: {before} px", r.camera);
        assert!(
            after < 0.3,
            "{}: reprojection error {before:.2} px -> {after:.2} px ({r:?})",
            r.camera
        );
    }
}

/// Largest light error (fraction of the light's distance from the origin) of a mirror
/// rig rendered through `lens`, calibrated with the cameras as given or with the lens
/// stripped.
fn mirror_rig_error(lens: Distortion, strip: bool) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let options = SynthOptions {
        views: 3,
        lights: 4,
        lights_per_view: 1,
        width: 160,
        height: 120,
        atlas: 32,
        spp: 1,
        ..common::tiny_options()
    };
    let scene = SynthScene::build(&options).unwrap();
    let rig = MirrorRig {
        lens,
        ..MirrorRig::default()
    };
    let mut file = write_mirror_spheres(dir.path(), &scene.scan, 1.09, &rig).unwrap();
    if strip {
        for c in file.cameras.values_mut() {
            c.distortion = None;
        }
    }
    let cal = calibrate_lights(&file, dir.path(), &Default::default(), |_, _| {}).unwrap();
    cal.lights
        .iter()
        .map(|l| {
            let truth = DVec3::from_array(scene.scan.lights[&l.light].position);
            DVec3::from_array(l.position).distance(truth) / truth.length()
        })
        .fold(0.0, f64::max)
}

#[test]
fn light_calibration_through_a_lens() {
    let lens = Distortion {
        k1: -0.1,
        ..Distortion::default()
    };
    let applied = mirror_rig_error(lens, false);
    let ignored = mirror_rig_error(lens, true);
    eprintln!(
        "mirror rig through k1 = -0.1: largest light error {:.3}% with the lens applied, {:.3}% with it ignored",
        100.0 * applied,
        100.0 * ignored
    );
    // As the pinhole rig reaches in tests/calibration.rs (four lights: 1%).
    assert!(applied < 0.01, "{:.3}%", 100.0 * applied);
    assert!(ignored > 2.0 * applied, "{ignored} vs {applied}");
}
