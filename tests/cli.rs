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
