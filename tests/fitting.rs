//! Fitting end to end: fit-samples on known materials, and `fit` on synthetic scans
//! against their ground truth.

mod common;

use common::write_scan;
use lumifit::backend::cpu::CpuBackend;
use lumifit::fit::outputs::write_fit;
use lumifit::fit::render::render_fit;
use lumifit::fit::samples::{cost_of, fit_samples, fit_samples_model};
use lumifit::fit::{fit_scan, FitOptions};
use lumifit::io::samples_csv::{read_samples_csv, write_samples_csv, SampleSet, SamplesError};
use lumifit::io::scan::{Scan, ScanLoadOptions};
use lumifit::lab::evaluate::{against_ground_truth, brdf_distance};
use lumifit::lab::synth::check::GroundTruth;
use lumifit::lab::synth::samples::synthetic_samples;
use lumifit::lab::synth::{SceneKind, SynthOptions};
use lumifit::model::lafortune::{BasisModel, GgxLobe, Lafortune};

fn one_lobe() -> Lafortune {
    lumifit::lab::synth::samples::peers_material(1)
}

fn two_lobes() -> Lafortune {
    lumifit::lab::synth::samples::peers_material(2)
}

#[test]
fn fit_samples_recovers_known_one_and_two_lobe_materials() {
    for (truth, lobes) in [(one_lobe(), 1), (two_lobes(), 2)] {
        let set = SampleSet::from_rows(&synthetic_samples(&truth, 100_000, 0.0, 5));
        let fit = fit_samples(&CpuBackend, &set, lobes, 3, &Default::default());
        let d = brdf_distance(&fit.material, &truth);
        println!(
            "{lobes} lobe(s): BRDF relative RMS {d:.3e}, cost {:.3e}, iterations {:?}",
            fit.cost,
            fit.lm.map(|s| s.iterations)
        );
        assert!(
            d <= 1e-4,
            "{lobes} lobes: relative RMS {d:e}\n{:?}",
            fit.material
        );
    }
}

/// A gold-like metal and a glossy plastic in the GGX model: `fit-samples --model ggx`
/// recovers them, the fits conserve energy, and the best Lafortune lobe cannot follow
/// them (the reason the GGX model exists).
#[test]
fn fit_samples_recovers_known_ggx_materials() {
    let metal = Lafortune {
        rho_d: [0.0; 3],
        lobes: vec![],
        ggx: Some(GgxLobe {
            f0: [0.95, 0.78, 0.35],
            alpha: [0.12; 3],
        }),
    };
    let plastic = Lafortune {
        rho_d: [0.06, 0.3, 0.1],
        lobes: vec![],
        ggx: Some(GgxLobe {
            f0: [0.04; 3],
            alpha: [0.07, 0.08, 0.09],
        }),
    };
    for (name, truth) in [("metal", metal), ("plastic", plastic)] {
        assert!(truth.is_admissible(), "{name}: the truth conserves energy");
        let set = SampleSet::from_rows(&synthetic_samples(&truth, 60_000, 0.0, 9));
        let fit = fit_samples_model(
            &CpuBackend,
            &set,
            BasisModel::Ggx,
            1,
            3,
            &Default::default(),
        );
        let d = brdf_distance(&fit.material, &truth);
        let lafortune = fit_samples(&CpuBackend, &set, 1, 3, &Default::default());
        let d_lafortune = brdf_distance(&lafortune.material, &truth);
        println!(
            "{name}: GGX fit {d:.3e} ({:?}), one Lafortune lobe {d_lafortune:.3e}",
            fit.material.ggx
        );
        assert!(d <= 1e-3, "{name}: relative RMS {d:e}\n{:?}", fit.material);
        assert!(fit.material.is_admissible(), "{name}: {:?}", fit.material);
        assert!(d_lafortune > 20.0 * d, "{name}: {d_lafortune} vs {d}");
    }
}

#[test]
fn fit_samples_with_noise_reaches_the_cost_at_the_true_parameters() {
    let truth = two_lobes();
    let set = SampleSet::from_rows(&synthetic_samples(&truth, 100_000, 0.02, 6));
    let fit = fit_samples(&CpuBackend, &set, 2, 3, &Default::default());
    let at_truth = cost_of(&CpuBackend, &set, &truth);
    println!("cost {:.6e}, at truth {at_truth:.6e}", fit.cost);
    assert!(
        fit.cost <= 1.005 * at_truth,
        "cost {} vs {at_truth}",
        fit.cost
    );
}

/// Large sets: the starts compete on a strided subsample, the best is refined on all
/// samples, and the cost still reaches the one at the true parameters.
#[test]
fn fit_samples_of_a_large_set_refines_the_best_start_on_all_samples() {
    let truth = two_lobes();
    let n = 4 * lumifit::fit::samples::START_SUBSAMPLE;
    let set = SampleSet::from_rows(&synthetic_samples(&truth, n, 0.02, 8));
    let fit = fit_samples(&CpuBackend, &set, 2, 3, &Default::default());
    let at_truth = cost_of(&CpuBackend, &set, &truth);
    println!(
        "cost {:.6e}, at truth {at_truth:.6e}, starts on {} samples",
        fit.cost, fit.start_samples
    );
    assert!(fit.start_samples <= n / 3, "{}", fit.start_samples);
    assert!(fit.start_evaluations > 0);
    assert!(fit.cost <= at_truth, "cost {} vs {at_truth}", fit.cost);
}

/// A job that names some channels gets exactly the sums of those channels that a job of
/// all three gets (the CPU skips the rest: no sample counted there).
#[test]
fn lm_sums_of_the_wanted_channels_are_those_of_all_channels() {
    use lumifit::backend::cpu::lm_normal_equations::lm_normal_equations;
    use lumifit::backend::ClusterJob;
    let truth = two_lobes();
    let set = SampleSet::from_rows(&synthetic_samples(&truth, 40_000, 0.02, 3));
    let params = [[0, 1, 2].map(|c| truth.channel(c))];
    let job = |channels| ClusterJob {
        texels: &[0],
        cluster: &[0],
        params: &params,
        channels,
    };
    let all = lm_normal_equations(&set.lumitexels, &job(None));
    let wanted = [[true, false, true]];
    let some = lm_normal_equations(&set.lumitexels, &job(Some(&wanted)));
    for c in [0, 2] {
        assert_eq!(some[0][c].cost, all[0][c].cost, "channel {c}");
        assert_eq!(some[0][c].jtr, all[0][c].jtr, "channel {c}");
        assert_eq!(some[0][c].jtj, all[0][c].jtj, "channel {c}");
    }
    assert_eq!(some[0][1].samples, 0);
    assert_eq!(all[0][1].samples, 40_000);
}

#[test]
fn samples_csv_round_trips_and_bad_rows_are_counted_or_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.csv");
    let rows = synthetic_samples(&one_lobe(), 50, 0.0, 1);
    write_samples_csv(&path, &rows).unwrap();
    let set = read_samples_csv(&path).unwrap();
    assert_eq!(set.rows, 50);
    assert!(
        (set.lumitexels.r[7][1] as f64 - rows[7].2[1]).abs() < 1e-6 * rows[7].2[1].abs().max(1e-3)
    );

    // NaN values and directions below the horizon: skipped and counted.
    let mut text = std::fs::read_to_string(&path).unwrap();
    text.push_str(
        "0.1,0.2,0.97,0.0,0.1,0.99,NaN,0.1,0.1\n0.1,0.2,-0.97,0.0,0.1,0.99,0.1,0.1,0.1\n\n",
    );
    std::fs::write(&path, &text).unwrap();
    let set = read_samples_csv(&path).unwrap();
    assert_eq!(
        (set.rows, set.skipped_non_finite, set.skipped_below_horizon),
        (50, 1, 1)
    );

    // Wrong columns: an error naming the file and both headers.
    std::fs::write(
        &path,
        "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,red,green,blue\n0,0,1,0,0,1,1,1,1\n",
    )
    .unwrap();
    let e = read_samples_csv(&path).unwrap_err();
    assert!(matches!(e, SamplesError::Header { .. }));
    assert!(
        e.to_string().contains("s.csv") && e.to_string().contains("red,green,blue"),
        "{e}"
    );

    // A short row: the line is named.
    std::fs::write(
        &path,
        "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b\n0,0,1,0,0,1,1,1,1\n0,0,1,0,0,1,1,1\n",
    )
    .unwrap();
    let e = read_samples_csv(&path).unwrap_err();
    assert!(
        e.to_string().contains("s.csv:3") && e.to_string().contains("8 fields"),
        "{e}"
    );

    // Nothing usable.
    std::fs::write(
        &path,
        "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b\n0,0,1,0,0,1,nan,1,1\n",
    )
    .unwrap();
    assert!(matches!(
        read_samples_csv(&path).unwrap_err(),
        SamplesError::Empty { .. }
    ));
}

/// Default images, fewer views: 16 views x 2 lights.
fn scene(scene: SceneKind, noise: f32) -> SynthOptions {
    SynthOptions {
        scene,
        views: 16,
        noise,
        ..SynthOptions::default()
    }
}

struct Fitted {
    evaluation: lumifit::lab::evaluate::Evaluation,
    clusters: usize,
    dir: tempfile::TempDir,
}

fn fit_synthetic(options: &SynthOptions) -> Fitted {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = dir.path().join("scan");
    write_scan(options, &scan_dir);
    let scan = Scan::load(&scan_dir, ScanLoadOptions::default()).unwrap();
    let fit_options = FitOptions::default();
    let (mut outcome, prepared) = fit_scan(
        &scan,
        lumifit::backend::cpu::device(),
        &fit_options,
        0.0,
        &lumifit::progress::Quiet,
    )
    .unwrap();
    write_fit(
        &dir.path().join("fit"),
        &scan,
        &prepared,
        &mut outcome,
        &fit_options,
        &lumifit::progress::Quiet,
    )
    .unwrap();
    let truth = GroundTruth::load(&scan_dir.join("ground_truth")).unwrap();
    let evaluation = against_ground_truth(&outcome, &prepared, &truth);
    println!(
        "{:?} noise {}: {} clusters, basis {:?}, overall {:.3}%, regions {:?}, assignment {:.3}%",
        options.scene,
        options.noise,
        outcome.materials.len(),
        evaluation.per_basis,
        100.0 * evaluation.overall,
        evaluation.per_region,
        100.0 * evaluation.assignment_accuracy
    );
    Fitted {
        evaluation,
        clusters: outcome.materials.len(),
        dir,
    }
}

#[test]
fn fit_recovers_the_bumpy_scene_noise_free() {
    let f = fit_synthetic(&scene(SceneKind::Bumpy, 0.0));
    assert_eq!(
        f.clusters, 3,
        "three materials, three clusters by the default criterion"
    );
    for (m, e) in f.evaluation.per_basis.iter().enumerate() {
        assert!(
            e.expect("every material matched") <= 0.02,
            "material {m}: {e:?}"
        );
    }
    assert!(f.evaluation.assignment_accuracy >= 0.98);
    assert!(f.evaluation.overall <= 0.03);

    // SPEC outputs.
    let fit = f.dir.path().join("fit");
    let materials: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fit.join("materials.json")).unwrap())
            .unwrap();
    assert_eq!(materials["model"], "lafortune");
    assert_eq!(materials["clusters"].as_array().unwrap().len(), 3);
    assert!(
        materials["clusters"][0]["lobes"][0]["n"]
            .as_array()
            .unwrap()
            .len()
            == 3
    );
    assert_eq!(
        lumifit::io::exr::exr_channel_names(&fit.join("weights.exr")).unwrap(),
        ["w0", "w1", "w2"]
    );
    assert_eq!(
        lumifit::io::exr::exr_channel_names(&fit.join("normals.exr")).unwrap(),
        ["X", "Y", "Z"]
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fit.join("report.json")).unwrap()).unwrap();
    for key in [
        "backend",
        "counts",
        "seconds",
        "clusters",
        "cluster_counts_tried",
    ] {
        assert!(!report[key].is_null(), "report.json lacks {key}");
    }
    for png in ["clusters.png", "albedo.png", "error.png", "normals.png"] {
        assert!(fit.join("previews").join(png).is_file(), "{png}");
    }

    // `render` reproduces the photographs it was fitted to.
    let scan = Scan::load(&f.dir.path().join("scan"), ScanLoadOptions::default()).unwrap();
    let out = f.dir.path().join("render");
    render_fit(&fit, &scan, &out, 4, &lumifit::progress::Quiet).unwrap();
    let mut err = lumifit::lab::evaluate::RelativeRms::default();
    for (k, entry) in scan.images.iter().enumerate().step_by(7) {
        let rendered = lumifit::io::exr::read_exr_rgb(&out.join(&entry.name)).unwrap();
        err.merge(&lumifit::lab::evaluate::image_error(
            &rendered.rgb,
            &scan.load_photo(k).unwrap().rgb,
        ));
    }
    println!("re-render relative RMS {:.3}%", 100.0 * err.value());
    assert!(err.value() < 0.03, "{}", err.value());
}

#[test]
fn fit_of_the_bumpy_scene_with_two_percent_noise() {
    let f = fit_synthetic(&scene(SceneKind::Bumpy, 0.02));
    assert!(f.evaluation.overall <= 0.05, "{}", f.evaluation.overall);
}

#[test]
fn fit_of_the_self_shadowing_torus() {
    let f = fit_synthetic(&scene(SceneKind::Torus, 0.0));
    assert!(f.evaluation.overall <= 0.05, "{}", f.evaluation.overall);
}

#[test]
fn texels_without_samples_get_zero_weights_and_the_fit_goes_on() {
    // Three views only: much of the surface is never seen.
    let dir = tempfile::tempdir().unwrap();
    let options = SynthOptions {
        views: 3,
        lights_per_view: 4,
        width: 160,
        height: 120,
        atlas: 64,
        ..SynthOptions::default()
    };
    write_scan(&options, dir.path());
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    let (outcome, prepared) = fit_scan(
        &scan,
        lumifit::backend::cpu::device(),
        &FitOptions::default(),
        0.0,
        &lumifit::progress::Quiet,
    )
    .unwrap();
    let lt = &prepared.lumitexels;
    let unseen: Vec<usize> = (0..lt.texel_count())
        .filter(|&t| lt.samples_of(t) == 0)
        .collect();
    assert!(
        unseen.len() > lt.texel_count() / 5,
        "{} of {}",
        unseen.len(),
        lt.texel_count()
    );
    assert_eq!(outcome.report.counts.texels_without_samples, unseen.len());
    let k = outcome.maps.clusters;
    for &t in &unseen {
        let cell = prepared.atlas.cell(&prepared.atlas.texels[t]);
        assert!(outcome.maps.weights[cell * k..(cell + 1) * k]
            .iter()
            .all(|&w| w == 0.0));
    }
    // Seen texels have weights.
    let seen = (0..lt.texel_count())
        .find(|&t| lt.samples_of(t) >= 4)
        .unwrap();
    let cell = prepared.atlas.cell(&prepared.atlas.texels[seen]);
    assert!(outcome.maps.weights[cell * k..(cell + 1) * k]
        .iter()
        .any(|&w| w > 0.0));
}

#[test]
fn a_scan_where_no_texel_has_enough_samples_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    write_scan(&common::tiny_options(), dir.path());
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    let options = FitOptions {
        min_fit_samples: 1000,
        ..FitOptions::default()
    };
    let e = fit_scan(
        &scan,
        lumifit::backend::cpu::device(),
        &options,
        0.0,
        &lumifit::progress::Quiet,
    )
    .err()
    .expect("an error");
    let m = e.to_string();
    assert!(
        m.contains("scan.json") && m.contains("at least 1000 samples"),
        "{m}"
    );
}

#[test]
fn shared_lobe_shapes_recover_a_coloured_two_lobe_material_with_one_shape() {
    use lumifit::lab::synth::samples::synthetic_lumitexels;
    use lumifit::model::lafortune::Lobe;
    use lumifit::stages::cluster::{fit_clusters, initial_guesses};
    // One shape per lobe, coloured by its magnitude per channel (a gold-like highlight):
    // the family `--lobe-shapes shared` fits, 13 unknowns in one LM problem.
    let scale: [f64; 3] = [1.0, 0.93, 0.8];
    let truth = Lafortune {
        rho_d: [0.25, 0.15, 0.05],
        lobes: vec![
            Lobe {
                cxy: scale.map(|s| -s),
                cz: scale,
                n: [40.0; 3],
            },
            Lobe {
                cxy: [-0.5 * 0.6; 3],
                cz: [0.6; 3],
                n: [3.0; 3],
            },
        ],
        ggx: None,
    };
    let data = synthetic_lumitexels(std::slice::from_ref(&truth), 40, 50, 0.0, 11);
    let members = vec![(0..40u32).collect::<Vec<_>>()];
    let starts = initial_guesses(&CpuBackend, &data, &members, BasisModel::Lafortune, 2, 3);
    let lm = lumifit::math::lm::LmOptions::default();
    let shared = fit_clusters(&CpuBackend, &data, &members, &starts, &lm, true);
    let fitted = Lafortune::from_channels(&shared.params[0]);
    for lobe in &fitted.lobes {
        assert!(
            lobe.n[0] == lobe.n[1] && lobe.n[1] == lobe.n[2],
            "one exponent per lobe: {fitted:?}"
        );
        let ratio = |c: usize| lobe.cxy[c] / lobe.cz[c];
        assert!((ratio(0) - ratio(2)).abs() < 1e-12, "{fitted:?}");
    }
    let d = brdf_distance(&fitted, &truth);
    println!("shared fit: {d:.5} against the truth; {fitted:?}");
    assert!(d < 0.01, "{d}: {fitted:?}");
    let separate = fit_clusters(&CpuBackend, &data, &members, &starts, &lm, false);
    println!(
        "cost shared {:.3e}, per channel {:.3e}",
        shared.costs[0], separate.costs[0]
    );
}
