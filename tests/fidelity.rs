//! Fidelity guarantees of a fit (issue 15): basis BRDFs conserve energy whatever the data,
//! a sparse scan does not grow lobes that blow up where no photograph looked, and `fit`
//! validates itself on held-out cameras and reports it.

use std::process::Command;

fn lumifit(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lumifit"))
        .args(args)
        .env("XDG_RUNTIME_DIR", "/tmp")
        .output()
        .expect("the binary runs")
}

fn ok(out: &std::process::Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The sparse scan: 8 views, 2 lights, 160x120, a 64² atlas. Before, it exited 0
/// with a lobe `cxy -1.906, cz -4.266, n 131` and re-rendered pixels of 6e18 where the
/// brightest photograph was 0.235.
#[test]
fn a_sparse_scan_gives_energy_conserving_lobes_and_bounded_renderings() {
    let dir = tempfile::tempdir().unwrap();
    let scan = dir.path().join("scan");
    let fit = dir.path().join("fit");
    let figures = dir.path().join("figures.json");
    let (scan_s, fit_s) = (scan.to_str().unwrap(), fit.to_str().unwrap());
    ok(&lumifit(&[
        "synth", "--out", scan_s, "--views", "8", "--lights", "2", "--width", "160", "--height",
        "120", "--atlas", "64", "--quiet",
    ]));
    let text = ok(&lumifit(&[
        "fit",
        scan_s,
        "--out",
        fit_s,
        "--backend",
        "cpu",
        "--quiet",
    ]));
    let materials = json(&fit.join("materials.json"));
    let clusters = materials["clusters"].as_array().unwrap();
    for (c, cluster) in clusters.iter().enumerate() {
        let brdf: lumifit::model::lafortune::Lafortune =
            serde_json::from_value(cluster.clone()).unwrap();
        let max = brdf.max_albedo();
        assert!(
            brdf.is_admissible() && max.iter().all(|&a| a <= 1.0),
            "cluster {c}: largest directional albedo {max:?} in {cluster}"
        );
        for lobe in &brdf.lobes {
            assert!(lobe.cz.iter().all(|&v| v >= 0.0), "{cluster}");
        }
    }
    // Thin data: no split into clusters of a handful of texels (it had 4 from 8 texels).
    let report = json(&fit.join("report.json"));
    let sizes: Vec<u64> = report["clusters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["texels"].as_u64().unwrap())
        .collect();
    assert!(
        sizes.len() == 1 || sizes.iter().all(|&n| n >= 16),
        "{sizes:?}\n{text}"
    );
    // Re-rendered against the photographs: nothing beyond twice the brightest.
    ok(&lumifit(&[
        "evaluate",
        fit_s,
        "--novel",
        scan_s,
        "--json",
        figures.to_str().unwrap(),
        "--quiet",
    ]));
    let peak = json(&figures)["novel"]["peak_ratio"].as_f64().unwrap();
    assert!(
        peak <= 2.0,
        "brightest rendered pixel {peak}x the brightest photographed"
    );
    // Asked for more materials than the 8 fittable texels tell apart: one cluster would
    // end with no texel (a material nothing uses), so it is refused and nothing written.
    let forced = dir.path().join("forced");
    let o = lumifit(&[
        "fit",
        scan_s,
        "--out",
        forced.to_str().unwrap(),
        "--backend",
        "cpu",
        "--validate",
        "0",
        "--clusters",
        "2",
        "--quiet",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("2 clusters were asked for") && err.contains("ends with no lumitexel"),
        "{err}"
    );
    assert!(!forced.exists());
}

#[test]
fn fit_holds_out_cameras_chooses_the_lobe_count_and_reports_the_error() {
    let dir = tempfile::tempdir().unwrap();
    let scan = dir.path().join("scan");
    let fit = dir.path().join("fit");
    let (scan_s, fit_s) = (scan.to_str().unwrap(), fit.to_str().unwrap());
    ok(&lumifit(&[
        "synth", "--out", scan_s, "--views", "10", "--lights", "4", "--width", "96", "--height",
        "72", "--atlas", "32", "--spp", "1", "--quiet",
    ]));
    let text = ok(&lumifit(&[
        "fit",
        scan_s,
        "--out",
        fit_s,
        "--backend",
        "cpu",
        "--quiet",
    ]));
    assert!(
        text.contains("validation: 6 held-out photographs in 3 set(s)"),
        "{text}"
    );
    let report = json(&fit.join("report.json"));
    let v = &report["validation"];
    assert_eq!(v["fraction"].as_f64(), Some(0.1), "{report}");
    assert_eq!(v["images"].as_u64(), Some(6), "{v}");
    // Three folds of one camera each, all different.
    let mut cameras: Vec<&str> = v["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    cameras.sort_unstable();
    cameras.dedup();
    assert_eq!(cameras.len(), 3, "{v}");
    assert_eq!(v["folds"].as_array().unwrap().len(), 3, "{v}");
    // The GGX model, Lafortune with 1–3 lobes, then the chosen one on the mesh's normals,
    // with the sparsity prior, with shared lobe shapes, and with a cluster count.
    let candidates = v["candidates"].as_array().unwrap();
    assert!((8..=9).contains(&candidates.len()), "{v}");
    let models: Vec<&str> = candidates
        .iter()
        .map(|c| c["model"].as_str().unwrap())
        .collect();
    assert_eq!(
        &models[..4],
        &["ggx", "lafortune", "lafortune", "lafortune"],
        "{v}"
    );
    assert_eq!(candidates[4]["normal_fit"].as_bool(), Some(false), "{v}");
    assert!(
        candidates[5]["projection_sparsity"].as_f64().unwrap() > 0.0,
        "{v}"
    );
    assert_eq!(candidates[6]["shared_shape"].as_bool(), Some(true), "{v}");
    assert!(candidates[7]["fixed_clusters"].as_u64().is_some(), "{v}");
    let chosen = v["chosen_lobes"].as_u64().unwrap();
    let rel = v["rel_rmse"].as_f64().unwrap();
    // This tiny scan (32² atlas, 96x72 pictures) re-renders poorly, worst without the
    // camera that alone saw part of it; the figure must be a real, finite error of the
    // chosen candidate over the three folds, none of them left out.
    assert!(rel.is_finite() && rel > 0.0 && rel < 10.0, "{v}");
    assert_eq!(v["skipped_folds"].as_u64(), Some(0), "{v}");
    // Judged on the first fold, the choice is within 1% of the best there; a cluster
    // count is judged over all folds, and then the error reported is that one's.
    let best = candidates
        .iter()
        .filter(|c| c["all_folds_rel_rmse"].is_null())
        .map(|c| c["rel_rmse"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min);
    let choice = v["choice_rel_rmse"].as_f64().unwrap();
    match v["chosen_fixed_clusters"].as_u64() {
        None => assert!(choice <= best * 1.01, "{v}"),
        Some(k) => {
            let count = candidates
                .iter()
                .find(|c| c["fixed_clusters"].as_u64() == Some(k))
                .unwrap();
            assert_eq!(count["all_folds_rel_rmse"].as_f64(), Some(rel), "{v}");
        }
    }
    assert_eq!(v["folds"][0]["rel_rmse"].as_f64(), Some(choice), "{v}");
    // The final fit is on every photograph, with the chosen lobe count.
    assert_eq!(report["counts"]["images"].as_u64(), Some(20), "{report}");
    let materials = json(&fit.join("materials.json"));
    if v["chosen_model"] == "ggx" {
        assert_eq!(materials["model"], "ggx", "{materials}");
        assert!(materials["clusters"][0]["ggx"].is_object(), "{materials}");
    } else {
        assert_eq!(
            materials["clusters"][0]["lobes"].as_array().unwrap().len() as u64,
            chosen
        );
    }

    // --validate 0 turns it off; --lobes fixes the candidates to one.
    let off = dir.path().join("off");
    let text = ok(&lumifit(&[
        "fit",
        scan_s,
        "--out",
        off.to_str().unwrap(),
        "--backend",
        "cpu",
        "--validate",
        "0",
        "--quiet",
    ]));
    assert!(!text.contains("validation:"), "{text}");
    assert!(json(&off.join("report.json")).get("validation").is_none());
    let bad = lumifit(&[
        "fit",
        scan_s,
        "--out",
        fit_s,
        "--validate",
        "0.9",
        "--quiet",
    ]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--validate"));
}

/// `evaluate --truth` on a truth with normals.exr and height.exr but no materials.json
/// (a Mitsuba relief scan's): the normals of the well-sampled texels are 5° off, those of
/// the thin ones 30°; the heights 1 mm off where the truth's rms is 2 mm.
#[test]
fn evaluate_scores_normals_and_heights_and_skips_what_the_truth_lacks() {
    let dir = tempfile::tempdir().unwrap();
    let (fit, truth) = (dir.path().join("fit"), dir.path().join("truth"));
    std::fs::create_dir_all(&fit).unwrap();
    std::fs::create_dir_all(&truth).unwrap();
    let (w, h) = (8usize, 4usize);
    // Per texel: truth X, Y, Z; fit X, Y, Z; samples; truth height; fit height.
    let texel = |i: usize| -> [f32; 9] {
        let a = (i as f32 * 2.0).to_radians();
        let thin = i % 4 == 3;
        let b = a + if thin { 30f32 } else { 5.0 }.to_radians();
        let surface = if i == 0 { 0.0 } else { 1.0 }; // texel 0: no surface in the truth
                                                      // Truth heights ±2 mm; the fit's 1 mm higher.
        let height = if i.is_multiple_of(2) { 0.002 } else { -0.002 };
        [
            surface * a.sin(),
            0.0,
            surface * a.cos(),
            b.sin(),
            0.0,
            b.cos(),
            if thin { 3.0 } else { 12.0 },
            height,
            height + 0.001,
        ]
    };
    let rows: Vec<[f32; 9]> = (0..w * h).map(texel).collect();
    let planes: Vec<Vec<f32>> = (0..9)
        .map(|k| rows.iter().map(|r| r[k]).collect())
        .collect();
    let write = |path: std::path::PathBuf, names: &[&str], from: usize| {
        let ch: Vec<(&str, &[f32])> = names
            .iter()
            .enumerate()
            .map(|(k, n)| (*n, planes[from + k].as_slice()))
            .collect();
        lumifit::io::exr::write_exr_channels(&path, w, h, &ch).unwrap();
    };
    write(truth.join("normals.exr"), &["X", "Y", "Z"], 0);
    write(fit.join("normals.exr"), &["X", "Y", "Z"], 3);
    write(fit.join("confidence.exr"), &["samples"], 6);
    write(truth.join("height.exr"), &["H"], 7);
    let figures = dir.path().join("figures.json");
    let args = |f: &std::path::Path| {
        vec![
            "evaluate".to_string(),
            fit.to_str().unwrap().into(),
            "--truth".into(),
            truth.to_str().unwrap().into(),
            "--json".into(),
            f.to_str().unwrap().into(),
        ]
    };
    let run = |a: Vec<String>| ok(&lumifit(&a.iter().map(String::as_str).collect::<Vec<_>>()));
    // No height.exr in the fit yet: heights skipped, as is the BRDF error.
    let text = run(args(&figures));
    let j = json(&figures);
    // 31 texels with a surface in both, 8 of them thin: 23 scored, all 5° off.
    assert_eq!(j["normals"]["count"], 23, "{text}");
    for key in ["mean", "median", "p90"] {
        let v = j["normals"][key].as_f64().unwrap();
        assert!((v - 5.0).abs() < 1e-3, "{key} {v}\n{text}");
    }
    let skipped = j["skipped"].to_string();
    assert!(
        skipped.contains("materials.json") && skipped.contains("height.exr"),
        "{skipped}"
    );
    assert!(
        j.get("brdf_error").is_none() && j.get("heights").is_none(),
        "{j}"
    );

    write(fit.join("height.exr"), &["H"], 8);
    run(args(&figures));
    let j = json(&figures);
    let rel = j["heights"]["relative"].as_f64().unwrap();
    assert!((rel - 0.5).abs() < 1e-4, "{j}");
    assert!(
        (j["heights"]["rms_error"].as_f64().unwrap() - 0.001).abs() < 1e-6,
        "{j}"
    );
    assert!(!j["skipped"].to_string().contains("height.exr"), "{j}");

    // Without sample counts every texel covered in both counts: 23 at 5°, 8 at 30°.
    std::fs::remove_file(fit.join("confidence.exr")).unwrap();
    let text = run(args(&figures));
    let j = json(&figures);
    let mean = j["normals"]["mean"].as_f64().unwrap();
    assert_eq!(j["normals"]["count"], 31, "{text}");
    assert!(
        (mean - (23.0 * 5.0 + 8.0 * 30.0) / 31.0).abs() < 1e-3,
        "{mean}"
    );
    assert!(
        j["relief_texels"]
            .as_str()
            .unwrap()
            .contains("no confidence.exr"),
        "{j}"
    );

    // A truth with nothing to score is an error naming it, not a silent pass.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let mut a = args(&figures);
    a[3] = empty.to_str().unwrap().into();
    let out = lumifit(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("nothing to score"),
        "{err}"
    );
}
