//! The `lumifit` binary: synth → inspect, and errors reported with context.

use std::process::Command;

fn lumifit(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lumifit"))
        .args(args)
        .env("XDG_RUNTIME_DIR", "/tmp")
        .output()
        .expect("the binary runs")
}

#[test]
fn synth_then_inspect_prints_the_summary_and_writes_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let scan = dir.path().join("scan");
    let scan_s = scan.to_str().unwrap();
    let out = lumifit(&[
        "synth", "--out", scan_s, "--scene", "torus", "--views", "4", "--lights", "3", "--width",
        "80", "--height", "60", "--atlas", "32", "--spp", "1", "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("8 images"));

    let pictures = dir.path().join("pics");
    let out = lumifit(&[
        "inspect",
        scan_s,
        "--out",
        pictures.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "8 (4 cameras, 3 lights; sizes 80x60)",
        "atlas         32x32: 1024 texels covered",
        "per texel min",
        "occluded",
        "shadowed",
        "bad pixels    0",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
    for png in ["registration.png", "samples_per_texel.png"] {
        let bytes = std::fs::read(pictures.join(png)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png} is a PNG");
    }
}

#[test]
fn a_bad_scan_fails_with_the_file_and_problem_and_exit_code_1() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("scan.json"), "{}").unwrap();
    let out = lumifit(&["inspect", dir.path().to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("loading the scan")
            && err.contains("scan.json")
            && err.contains("missing field"),
        "{err}"
    );
}

#[test]
fn fit_render_and_fit_samples_commands_write_the_spec_files() {
    let dir = tempfile::tempdir().unwrap();
    let scan = dir.path().join("scan");
    let fit = dir.path().join("fit");
    let render = dir.path().join("render");
    let (scan_s, fit_s, render_s) = (
        scan.to_str().unwrap(),
        fit.to_str().unwrap(),
        render.to_str().unwrap(),
    );
    let out = lumifit(&[
        "synth", "--out", scan_s, "--views", "6", "--lights", "4", "--width", "96", "--height",
        "72", "--atlas", "32", "--spp", "1", "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = lumifit(&[
        "fit",
        scan_s,
        "--out",
        fit_s,
        "--clusters",
        "2",
        "--backend",
        "cpu",
        "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("2 clusters from") && text.contains("seconds: load"),
        "{text}"
    );
    for f in [
        "materials.json",
        "weights.exr",
        "normals.exr",
        "report.json",
        "previews/clusters.png",
    ] {
        assert!(fit.join(f).is_file(), "{f}");
    }
    let out = lumifit(&["render", fit_s, scan_s, "--out", render_s, "--quiet"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let scan_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scan.join("scan.json")).unwrap()).unwrap();
    for img in scan_json["images"].as_array().unwrap() {
        let name = img["file"].as_str().unwrap();
        let photo = lumifit::io::exr::read_exr_rgb(&render.join(name)).unwrap();
        assert_eq!(
            (photo.width, photo.height),
            (96, 72),
            "{name} rendered at the camera's size"
        );
    }
    // A fit of another atlas size does not render silently wrong.
    let mut bad = scan_json.clone();
    bad["texture_size"] = serde_json::json!([64, 64]);
    std::fs::write(scan.join("scan.json"), serde_json::to_string(&bad).unwrap()).unwrap();
    let out = lumifit(&["render", fit_s, scan_s, "--out", render_s, "--quiet"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("is 32x32 but the scan's texture_size is 64x64"));

    // fit-samples: materials.json with one cluster and a report.
    let csv = dir.path().join("s.csv");
    let truth: lumifit::model::lafortune::Lafortune = serde_json::from_str(
        r#"{"rho_d": [0.5, 0.4, 0.3], "lobes": [{"cxy": [-1.02, -1.02, -1.02], "cz": [1.0, 1.0, 1.0], "n": [30.0, 30.0, 30.0]}]}"#,
    )
    .unwrap();
    lumifit::io::samples_csv::write_samples_csv(
        &csv,
        &lumifit::lab::synth::samples::synthetic_samples(&truth, 5000, 0.0, 3),
    )
    .unwrap();
    let samples_out = dir.path().join("samples_fit");
    let out = lumifit(&[
        "fit-samples",
        csv.to_str().unwrap(),
        "--out",
        samples_out.to_str().unwrap(),
        "--backend",
        "cpu",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("samples=5000 seconds="));
    let m: lumifit::model::lafortune::MaterialsFile =
        serde_json::from_str(&std::fs::read_to_string(samples_out.join("materials.json")).unwrap())
            .unwrap();
    assert_eq!(m.clusters.len(), 1);
    assert!(lumifit::lab::evaluate::brdf_distance(&m.clusters[0], &truth) < 1e-3);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(samples_out.join("report.json")).unwrap())
            .unwrap();
    assert!(
        report["final_error"].as_f64().unwrap() >= 0.0
            && report["iterations"].as_array().unwrap().len() == 3
    );

    // Wrong columns: exit 1 with the file named.
    std::fs::write(&csv, "a,b,c\n1,2,3\n").unwrap();
    let out = lumifit(&[
        "fit-samples",
        csv.to_str().unwrap(),
        "--out",
        samples_out.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("s.csv: header is \"a,b,c\""));
}

#[test]
fn fit_fits_normals_by_default_and_no_normal_fit_keeps_the_mesh_normals() {
    let dir = tempfile::tempdir().unwrap();
    let scan = dir.path().join("scan");
    let scan_s = scan.to_str().unwrap();
    let out = lumifit(&[
        "synth", "--out", scan_s, "--scene", "engraved", "--views", "6", "--lights", "4",
        "--width", "96", "--height", "72", "--atlas", "32", "--spp", "1", "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = |name: &str, extra: &[&str]| -> serde_json::Value {
        let fit = dir.path().join(name);
        let mut args = vec![
            "fit",
            scan_s,
            "--out",
            fit.to_str().unwrap(),
            "--clusters",
            "2",
            "--backend",
            "cpu",
            "--quiet",
        ];
        args.extend_from_slice(extra);
        let out = lumifit(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(fit.join("normal_map.png").is_file());
        serde_json::from_str(&std::fs::read_to_string(fit.join("report.json")).unwrap()).unwrap()
    };
    let on = report("fit", &[]);
    assert!(
        !on["normal_fit"]["rounds"].as_array().unwrap().is_empty(),
        "{on}"
    );
    let off = report("fit_plain", &["--no-normal-fit"]);
    assert!(off["normal_fit"].is_null());
}
