//! The mirror spheres found from ring-flash photographs (issue 18): centres and radii
//! against the rig's truth, the lights calibrated with the spheres found, and bad input.

mod common;

use glam::DVec3;
use lumifit::lab::synth::calibration::{write_mirror_spheres, MirrorRig};
use lumifit::lab::synth::ring_flash::write_flash_photographs;
use lumifit::lab::synth::{SynthOptions, SynthScene};
use lumifit::stages::calibrate_lights::load_calibration;
use lumifit::stages::calibrate_lights::spheres::{
    calibrate_from_flash, find_spheres, SphereOptions,
};

fn options() -> SynthOptions {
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

/// Largest centre error (fraction of the rig's size), largest radius error (fraction)
/// and the lights' mean and largest error (fraction of the distance) with the spheres
/// found, refined with the lights `rounds` times.
fn rig_errors(noise: f32, rounds: usize) -> (f64, f64, f64, f64) {
    let dir = tempfile::tempdir().unwrap();
    let scene = SynthScene::build(&options()).unwrap();
    let rig = MirrorRig {
        noise,
        ..MirrorRig::default()
    };
    let truth = write_mirror_spheres(dir.path(), &scene.scan, 1.09, &rig).unwrap();
    let flash = write_flash_photographs(dir.path(), &truth, 1.09, &rig).unwrap();
    assert!(flash.spheres.is_empty());
    let json = dir.path().join("calibration_flash.json");
    std::fs::write(&json, serde_json::to_string(&flash).unwrap()).unwrap();
    let (mut file, base) = load_calibration(&json).unwrap();
    let (found, cal, summaries) = calibrate_from_flash(
        &mut file,
        &base,
        &Default::default(),
        &SphereOptions {
            refine_rounds: rounds,
            ..Default::default()
        },
        |_, _, _| {},
    )
    .unwrap();
    assert_eq!(summaries.len(), rounds);
    for f in &found {
        assert_eq!(f.refined.is_some(), rounds > 0, "{f:?}");
    }
    assert_eq!(found.len(), truth.spheres.len(), "{found:?}");
    let centroid = truth
        .spheres
        .iter()
        .map(|s| DVec3::from_array(s.centre))
        .sum::<DVec3>()
        / truth.spheres.len() as f64;
    let size = 2.0
        * truth
            .spheres
            .iter()
            .map(|s| DVec3::from_array(s.centre).distance(centroid) + s.radius)
            .fold(0.0, f64::max);
    let (mut centre_error, mut radius_error) = (0.0f64, 0.0f64);
    for f in &found {
        let c = DVec3::from_array(f.centre);
        let t = truth
            .spheres
            .iter()
            .min_by(|a, b| {
                DVec3::from_array(a.centre)
                    .distance(c)
                    .total_cmp(&DVec3::from_array(b.centre).distance(c))
            })
            .unwrap();
        centre_error = centre_error.max(c.distance(DVec3::from_array(t.centre)) / size);
        radius_error = radius_error.max((f.radius - t.radius).abs() / t.radius);
        assert!(f.residual_rms.is_finite() && f.views >= 2);
    }
    let errors: Vec<f64> = cal
        .lights
        .iter()
        .map(|l| {
            let t = DVec3::from_array(scene.scan.lights[&l.light].position);
            DVec3::from_array(l.position).distance(t) / t.distance(centroid)
        })
        .collect();
    (
        centre_error,
        radius_error,
        errors.iter().sum::<f64>() / errors.len() as f64,
        errors.iter().copied().fold(0.0, f64::max),
    )
}

#[test]
fn spheres_from_the_ring_flash_noise_free_and_with_2_percent_noise() {
    for noise in [0.0, 0.02] {
        let mut runs = Vec::new();
        for rounds in [0, 1] {
            let (c, r, mean, max) = rig_errors(noise, rounds);
            eprintln!(
                "noise {noise}, {rounds} refinement round(s): centres within {:.4}% of the rig, radii within {:.3}%, lights {:.3}% mean, {:.3}% max",
                100.0 * c,
                100.0 * r,
                100.0 * mean,
                100.0 * max
            );
            runs.push((c, r, mean, max));
        }
        let ((_, r0, mean0, _), (c, r, mean, max)) = (runs[0], runs[1]);
        assert!(
            c < 0.002,
            "noise {noise}: centre error {:.4}% of the rig",
            100.0 * c
        );
        assert!(r < 0.01, "noise {noise}: radius error {:.3}%", 100.0 * r);
        // The outline alone reads the radius 0.4-0.8% off on this rig; the lights'
        // highlights bring it within a few hundredths.
        assert!(
            r < 0.002 && r < 0.5 * r0,
            "noise {noise}: radius error {:.3}% refined, {:.3}% from the outline",
            100.0 * r,
            100.0 * r0
        );
        // Four lights only (as tests/calibration.rs with the true spheres): 1% each,
        // 0.5% mean, and better than with the outline's radii.
        assert!(
            max < 0.01 && mean < 0.005 && mean < mean0,
            "noise {noise}: light error {:.3}% mean ({:.3}% unrefined), {:.3}% max",
            100.0 * mean,
            100.0 * mean0,
            100.0 * max
        );
    }
}

#[test]
fn bad_ring_flash_input_names_the_file_and_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let scene = SynthScene::build(&options()).unwrap();
    let rig = MirrorRig {
        cameras: 2,
        width: 160,
        height: 120,
        spp: 1,
        ..MirrorRig::default()
    };
    let truth = write_mirror_spheres(dir.path(), &scene.scan, 1.09, &rig).unwrap();
    let flash = write_flash_photographs(dir.path(), &truth, 1.09, &rig).unwrap();
    let write = |name: &str, v: &serde_json::Value| {
        let p = dir.path().join(name);
        std::fs::write(&p, serde_json::to_string(v).unwrap()).unwrap();
        p
    };
    let v = serde_json::to_value(&flash).unwrap();
    // Neither spheres nor flash photographs.
    let mut none = v.clone();
    none.as_object_mut().unwrap().remove("flash_images");
    let e = load_calibration(&write("none.json", &none))
        .unwrap_err()
        .to_string();
    assert!(e.contains("none.json") && e.contains("no spheres"), "{e}");
    // A flash photograph of an unknown camera.
    let mut unknown = v.clone();
    unknown["flash_images"][0]["camera"] = serde_json::json!("nope");
    let (file, base) = load_calibration(&write("unknown.json", &unknown)).unwrap();
    let e = find_spheres(
        &file.cameras,
        &file.flash_images,
        &base,
        &SphereOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("unknown camera") && e.contains("nope"), "{e}");
    // A missing flash photograph.
    let mut missing = v.clone();
    missing["flash_images"][0]["file"] = serde_json::json!("images/gone.exr");
    let (file, base) = load_calibration(&write("missing.json", &missing)).unwrap();
    let e = common::error_chain(
        &find_spheres(
            &file.cameras,
            &file.flash_images,
            &base,
            &SphereOptions::default(),
        )
        .unwrap_err(),
    );
    assert!(e.contains("gone.exr"), "{e}");
    // Flash photographs without a flash (black): no sphere, said so.
    for f in &flash.flash_images {
        let cam = &flash.cameras[&f.camera];
        let (w, h) = (cam.width as usize, cam.height as usize);
        lumifit::io::exr::write_exr_rgb(&dir.path().join(&f.file), w, h, &vec![[0.0; 3]; w * h])
            .unwrap();
    }
    let (file, base) = load_calibration(&write("dark.json", &v)).unwrap();
    let e = find_spheres(
        &file.cameras,
        &file.flash_images,
        &base,
        &SphereOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no sphere found"), "{e}");
}
