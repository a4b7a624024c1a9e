//! Normal fitting end to end: the detailed synthetic scene (`--scene engraved`), whose
//! photographs show detail the mesh lacks, fitted with and without normal fitting.

mod common;

use common::write_scan;
use lumifit::fit::outputs::write_fit;
use lumifit::fit::{fit_scan, FitOptions};
use lumifit::io::scan::{Scan, ScanLoadOptions};
use lumifit::lab::bench::normals::normal_errors;
use lumifit::lab::evaluate::against_ground_truth;
use lumifit::lab::synth::check::GroundTruth;
use lumifit::lab::synth::{SceneKind, SynthOptions};

/// A small scan of `scene` (24 photographs of 320x240, atlas 64) in a temporary folder.
fn small_scan(scene: SceneKind) -> (tempfile::TempDir, Scan, GroundTruth) {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = dir.path().join("scan");
    let options = SynthOptions {
        scene,
        views: 24,
        width: 320,
        height: 240,
        atlas: 64,
        spp: 1,
        ..SynthOptions::default()
    };
    write_scan(&options, &scan_dir);
    let scan = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    let truth = GroundTruth::load(&scan_dir.join("ground_truth")).unwrap();
    (dir, scan, truth)
}

#[test]
fn fitted_normals_recover_the_engraved_detail_and_lower_the_texels_error() {
    let (dir, scan, truth) = small_scan(SceneKind::Engraved);

    let plain_options = FitOptions {
        normal_fit: false,
        ..FitOptions::default()
    };
    let (plain, prepared) = fit_scan(
        &scan,
        lumifit::backend::cpu::device(),
        &plain_options,
        0.0,
        &lumifit::progress::Quiet,
    )
    .unwrap();
    let fit_options = FitOptions::default();
    let (mut fitted, prepared_again) = fit_scan(
        &scan,
        lumifit::backend::cpu::device(),
        &fit_options,
        0.0,
        &lumifit::progress::Quiet,
    )
    .unwrap();
    let fit_dir = dir.path().join("fit");
    write_fit(
        &fit_dir,
        &scan,
        &prepared_again,
        &mut fitted,
        &fit_options,
        &lumifit::progress::Quiet,
    )
    .unwrap();

    // The ground truth holds the detail: the mesh normals are off by degrees.
    let before = normal_errors(&prepared, &plain.maps.normals, &truth, 8);
    let after = normal_errors(&prepared_again, &fitted.maps.normals, &truth, 8);
    let e_plain = against_ground_truth(&plain, &prepared, &truth);
    let e_fitted = against_ground_truth(&fitted, &prepared_again, &truth);
    println!(
        "{} texels: mesh normals {:.2} deg, fitted {:.2} deg (median {:.2}); BRDF error {:.3}% -> {:.3}%",
        before.count,
        before.mean,
        after.mean,
        after.median,
        100.0 * e_plain.overall,
        100.0 * e_fitted.overall
    );
    assert!(before.count > 500 && before.mean > 3.0, "{before:?}");
    assert!(after.mean < 0.55 * before.mean, "{after:?} vs {before:?}");
    // The materials are recovered better with the fitted normals. (Before the sharp
    // materials' texels fitted their normals without their highlight samples, the
    // error rose with normal fitting: one highlight sample set a normal wrong against
    // the first, too-broad lobe, and the basis refit then learnt that lobe again.)
    assert!(
        e_fitted.overall < e_plain.overall,
        "BRDF error {:.3}% with normal fitting, {:.3}% without",
        100.0 * e_fitted.overall,
        100.0 * e_plain.overall
    );
    // The photographs are explained better: the texels' projected error drops.
    let (err_plain, err_fitted) = (
        plain.projection.total_error(),
        fitted.projection.total_error(),
    );
    println!("texels' projected error {err_plain:.4e} -> {err_fitted:.4e}");
    assert!(err_fitted < 0.8 * err_plain, "{err_fitted} vs {err_plain}");

    // Every round lowered the texels' cost; the report says what was done.
    let report = fitted.report.normal_fit.as_ref().expect("normal fit ran");
    // The rounds, and one more after clustering again.
    let extra = usize::from(fit_options.normals.recluster);
    assert_eq!(report.rounds.len(), fit_options.normals.rounds + extra);
    for r in &report.rounds {
        assert!(r.cost_after <= r.cost_before, "{r:?}");
        assert!(r.texels_fitted > 0);
    }
    // The detail is real: the check after the last round keeps most fitted normals.
    let fitted_texels = report.rounds.last().unwrap().texels_fitted;
    println!(
        "{} of {fitted_texels} texels back to the mesh normal",
        report.texels_back_to_mesh_normal
    );
    assert!(report.texels_back_to_mesh_normal < fitted_texels / 2);
    assert!(plain.report.normal_fit.is_none());

    // normals.exr holds the fitted normals; the normal map is the atlas's size.
    let (w, h, n) =
        lumifit::io::exr::read_exr_channels(&fit_dir.join("normals.exr"), &["X", "Y", "Z"])
            .unwrap();
    assert_eq!((w, h), (64, 64));
    let cell = prepared_again.atlas.cell(&prepared_again.atlas.texels[0]);
    assert_eq!(n[0][cell], fitted.maps.normals[cell][0]);
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(fit_dir.join("normal_map.png")).unwrap(),
    ));
    let info = decoder.read_info().unwrap().info().clone();
    assert_eq!((info.width, info.height), (64, 64));
}

/// On a smooth scan (the default scene: the mesh normals are the true ones) the fitted
/// tilts only absorb the resampling's small errors; the check after the last round
/// (`NormalFitOptions::min_gain`) sends those texels back to the mesh normal.
#[test]
fn on_a_smooth_scan_the_fitted_normals_go_back_to_the_mesh_normals() {
    let (_dir, scan, truth) = small_scan(SceneKind::Bumpy);
    let fit = |normal_fit: bool, min_gain: Option<f64>| {
        let mut o = FitOptions {
            normal_fit,
            ..FitOptions::default()
        };
        o.normals.min_gain = min_gain;
        fit_scan(
            &scan,
            lumifit::backend::cpu::device(),
            &o,
            0.0,
            &lumifit::progress::Quiet,
        )
        .unwrap()
    };
    let (plain, prepared) = fit(false, None);
    let (unchecked, _) = fit(true, None);
    let (checked, _) = fit(true, FitOptions::default().normals.min_gain);
    let e = |o: &lumifit::fit::FitOutcome| against_ground_truth(o, &prepared, &truth).overall;
    let angle = |o: &lumifit::fit::FitOutcome| normal_errors(&prepared, &o.maps.normals, &truth, 8);
    let report = checked.report.normal_fit.as_ref().unwrap();
    let fitted = report.rounds.last().unwrap().texels_fitted;
    println!(
        "{} of {fitted} texels back to the mesh normal; normals vs truth: unchecked {:.3} deg, checked {:.3} deg; BRDF error without normal fitting {:.3}%, unchecked {:.3}%, checked {:.3}%",
        report.texels_back_to_mesh_normal,
        angle(&unchecked).mean,
        angle(&checked).mean,
        100.0 * e(&plain),
        100.0 * e(&unchecked),
        100.0 * e(&checked)
    );
    assert_eq!(
        unchecked
            .report
            .normal_fit
            .as_ref()
            .unwrap()
            .texels_back_to_mesh_normal,
        0
    );
    assert!(report.texels_back_to_mesh_normal as f64 > 0.8 * fitted as f64);
    assert!(angle(&checked).mean < 0.5 * angle(&unchecked).mean);
    assert!(e(&checked) <= e(&unchecked));
}

/// The floor bench fits the normals against the truth's own basis: on the engraved scene
/// (detail in the shading only, so nothing but the samples limits it) they come far closer
/// to the truth than the mesh normals, every material well below them; without
/// `height.exr` there is no true-heights fit.
#[test]
fn normals_fitted_on_the_true_basis_come_close_to_the_truth() {
    let (dir, _scan, _truth) = small_scan(SceneKind::Engraved);
    let scan_dir = dir.path().join("scan");
    let floor = lumifit::lab::bench::normals::normal_floor(
        &scan_dir,
        &scan_dir.join("ground_truth"),
        lumifit::backend::cpu::device(),
        &lumifit::progress::Quiet,
    )
    .unwrap();
    let fit = &floor.fits[0];
    println!(
        "{} texels: mesh normals {:.3} deg, true basis {:.3} deg; per material {:?}",
        floor.mesh.count,
        floor.mesh.mean,
        fit.all.mean,
        fit.per_material.iter().map(|s| s.mean).collect::<Vec<_>>()
    );
    assert_eq!(floor.fits.len(), 1);
    assert!(floor.mesh.count > 1000 && fit.all.count == floor.mesh.count);
    assert!(fit.all.mean < 0.4 * floor.mesh.mean, "{floor:?}");
    // Every material well below the mesh normals; the dark glossy one (little diffuse, a
    // broad lobe) says least about its normals (here 2.6° against the orange's 0.4°).
    for m in &fit.per_material {
        assert!(m.count > 50 && m.mean < 0.7 * floor.mesh.mean, "{floor:?}");
    }
    let best = fit
        .per_material
        .iter()
        .map(|m| m.mean)
        .fold(f64::MAX, f64::min);
    assert!(best < 0.2 * floor.mesh.mean, "{floor:?}");
}
