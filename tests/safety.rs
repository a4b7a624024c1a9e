//! One test per finding of issue 17 (docs/safety.md): inputs never written, output sets
//! all-or-nothing, bounded memory, no silent wrong result, the path policy. (The
//! `register` and `calibrate-lights` findings are tested with those commands.)

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{edit_json, error_chain as message, tiny_options, write_scan};
use lumifit::fit::outputs::write_fit;
use lumifit::fit::{fit_scan, FitError, FitOptions};
use lumifit::io::error::{ExportError, ScanError};
use lumifit::io::scan::{Scan, ScanLoadOptions};

fn lumifit(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lumifit"))
        .args(args)
        .arg("--quiet")
        .env("XDG_RUNTIME_DIR", "/tmp")
        .output()
        .expect("the binary runs")
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A small scan a fit can use: 6 views, 2 lights each (the tiny fixture has at most 3
/// samples a texel, fewer than a fit needs).
fn scan_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let options = lumifit::lab::synth::SynthOptions {
        views: 6,
        lights: 4,
        lights_per_view: 2,
        width: 64,
        height: 48,
        ..tiny_options()
    };
    write_scan(&options, &dir.path().join("scan"));
    dir
}

fn load(dir: &Path) -> Result<Scan, ScanError> {
    Scan::load(dir, ScanLoadOptions::default())
}

fn quiet() -> &'static lumifit::progress::Quiet {
    &lumifit::progress::Quiet
}

fn fit(scan: &Scan, options: &FitOptions) -> Result<lumifit::fit::FitOutcome, FitError> {
    fit_scan(scan, lumifit::backend::cpu::device(), options, 0.0, quiet()).map(|(o, _)| o)
}

fn fit_into(scan: &Scan, out: &Path, options: &FitOptions) -> Result<Vec<PathBuf>, FitError> {
    let (mut outcome, prepared) =
        fit_scan(scan, lumifit::backend::cpu::device(), options, 0.0, quiet())?;
    write_fit(out, scan, &prepared, &mut outcome, options, quiet())
}

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

// ---------------------------------------------------------------------------------------
// Data loss

#[test]
fn render_into_the_scan_folder_is_refused_before_any_work() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let scan = load(&scan_path).unwrap();
    let fit_dir = dir.path().join("fit");
    fit_into(&scan, &fit_dir, &FitOptions::default()).unwrap();
    let before = snapshot(&scan_path);
    let o = lumifit(&[
        "render",
        fit_dir.to_str().unwrap(),
        scan_path.to_str().unwrap(),
        "--out",
        scan_path.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("would overwrite or replace the input"),
        "{}",
        stderr(&o)
    );
    assert_eq!(snapshot(&scan_path), before, "the scan was written");
    // Into the fit folder: its materials.json is an input of render.
    let o = lumifit(&[
        "render",
        fit_dir.to_str().unwrap(),
        scan_path.to_str().unwrap(),
        "--out",
        fit_dir.to_str().unwrap(),
    ]);
    assert!(stderr(&o).contains("materials.json"), "{}", stderr(&o));
}

#[test]
fn fit_into_the_scan_folder_is_refused_and_the_scan_still_loads() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let before = snapshot(&scan_path);
    let o = lumifit(&[
        "fit",
        scan_path.to_str().unwrap(),
        "--out",
        scan_path.to_str().unwrap(),
        "--backend",
        "cpu",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("would overwrite or replace the input"),
        "{}",
        stderr(&o)
    );
    assert!(!String::from_utf8_lossy(&o.stdout).contains("clusters from"));
    assert_eq!(snapshot(&scan_path), before);
    // A folder that holds the scan, and the images folder itself.
    for out in [dir.path().to_path_buf(), scan_path.join("images")] {
        let o = lumifit(&[
            "fit",
            scan_path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(stderr(&o).contains("input"), "{}", stderr(&o));
    }
    load(&scan_path).unwrap();
}

#[cfg(unix)]
#[test]
fn outputs_get_the_mode_the_umask_gives_and_scan_json_keeps_its_own() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let scan = load(&scan_path).unwrap();
    let out = dir.path().join("fit");
    fit_into(&scan, &out, &FitOptions::default()).unwrap();
    // The test process's umask, read back from a file std creates with 0666.
    let probe = dir.path().join("probe");
    std::fs::write(&probe, b"").unwrap();
    let want = std::fs::metadata(&probe).unwrap().permissions().mode() & 0o777;
    for f in [
        "materials.json",
        "report.json",
        "weights.exr",
        "previews/albedo.png",
    ] {
        let mode = std::fs::metadata(out.join(f)).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, want, "{f}: {mode:o}");
    }
    let json = scan_path.join("scan.json");
    std::fs::set_permissions(&json, std::fs::Permissions::from_mode(0o644)).unwrap();
    lumifit::io::scan::update_scan_json(&json, |_| Ok(())).unwrap();
    let mode = std::fs::metadata(&json).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o644);
}

// ---------------------------------------------------------------------------------------
// Unbounded memory (the bombs' peak memory is measured in scripts/bombs.sh)

/// A PNG whose header claims `w` x `h` with the first row of its data (stored, not
/// compressed), so a decoder reaches the image data.
fn png_claiming(path: &Path, w: u32, h: u32) {
    fn crc(bytes: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in bytes {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    fn chunk(out: &mut Vec<u8>, kind: &[u8], data: &[u8]) {
        out.extend((data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend(data);
        out.extend(&body);
        out.extend(crc(&body).to_be_bytes());
    }
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    let row = (w as usize + 1).min(65535);
    let mut idat = vec![0x78, 0x01, 0x00];
    idat.extend((row as u16).to_le_bytes());
    idat.extend((!(row as u16)).to_le_bytes());
    idat.extend(vec![0u8; row]);
    chunk(&mut out, b"IDAT", &idat);
    std::fs::write(path, out).unwrap();
}

#[test]
fn a_png_mask_claiming_40000_squared_is_refused_from_its_header() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    std::fs::create_dir_all(scan_path.join("masks")).unwrap();
    let mask = scan_path.join("masks/bomb.png");
    png_claiming(&mask, 40000, 40000);
    let e = lumifit::io::png::read_mask(&mask).unwrap_err();
    let m = message(&e);
    assert!(
        m.contains("bomb.png") && m.contains("40000x40000") && m.contains("40.0 GB"),
        "{m}"
    );
    edit_json(&scan_path, |v| {
        v["images"][0]["mask"] = "masks/bomb.png".into()
    });
    let m = message(&load(&scan_path).unwrap_err());
    assert!(
        m.contains("bomb.png") && m.contains("40000x40000") && m.contains("64x48"),
        "{m}"
    );
}

/// Set the data window of an EXR (written by lumifit) to `w` x `h`.
fn claim_exr_size(path: &Path, w: i32, h: i32) {
    let mut bytes = std::fs::read(path).unwrap();
    let key = b"dataWindow\0box2i\0";
    let at = bytes.windows(key.len()).position(|x| x == key).unwrap() + key.len() + 4;
    bytes[at + 8..at + 12].copy_from_slice(&(w - 1).to_le_bytes());
    bytes[at + 12..at + 16].copy_from_slice(&(h - 1).to_le_bytes());
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn an_exr_claiming_20000_squared_is_refused_from_its_header() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let scan = load(&scan_path).unwrap();
    let photo = scan.images[1].path.clone();
    claim_exr_size(&photo, 20000, 20000);
    let e = lumifit::io::exr::read_exr_rgb(&photo).unwrap_err();
    let m = message(&e);
    assert!(m.contains("20000x20000") && m.contains("10.0 GB"), "{m}");
    let m = message(&load(&scan_path).unwrap_err());
    assert!(
        m.contains(photo.file_name().unwrap().to_str().unwrap()) && m.contains("20000x20000"),
        "{m}"
    );
    // The camera set to match is refused by its own size.
    edit_json(&scan_path, |v| {
        for c in v["cameras"].as_object_mut().unwrap().values_mut() {
            c["width"] = 20000.into();
            c["height"] = 20000.into();
        }
    });
    let m = message(&load(&scan_path).unwrap_err());
    assert!(
        m.contains("20000x20000 pixels would need about 10.0 GB"),
        "{m}"
    );
}

#[test]
fn texture_size_16384_and_synth_atlas_20000_are_refused_with_the_memory() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    edit_json(&scan_path, |v| {
        v["texture_size"] = serde_json::json!([16384, 16384])
    });
    let m = message(&load(&scan_path).unwrap_err());
    assert!(
        m.contains("16384x16384 texels would need at least 27.9 GB"),
        "{m}"
    );
    let out = dir.path().join("big");
    let o = lumifit(&["synth", "--out", out.to_str().unwrap(), "--atlas", "20000"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--atlas") && stderr(&o).contains("GB"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists(), "synth left a folder behind");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn huge_cameras_and_entry_counts_are_refused_while_parsing() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    edit_json(&scan_path, |v| {
        let first = v["images"][0].clone();
        v["images"] = serde_json::Value::Array(vec![first; 100_001]);
    });
    let t = std::time::Instant::now();
    let m = message(&load(&scan_path).unwrap_err());
    assert!(m.contains("more than 100000 image entries"), "{m}");
    assert!(t.elapsed().as_secs_f64() < 10.0);
}

// ---------------------------------------------------------------------------------------
// Mixed or stale output sets (kill -9: scripts/kill_fit.sh)

#[test]
fn a_failed_refit_leaves_the_previous_set_whole_and_no_temporary_file() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let scan = load(&scan_path).unwrap();
    let out = dir.path().join("fit");
    let one = FitOptions {
        cluster: lumifit::stages::cluster::ClusterOptions {
            clusters: Some(1),
            ..Default::default()
        },
        ..FitOptions::default()
    };
    fit_into(&scan, &out, &one).unwrap();
    let before = snapshot(&out);
    // The refit fails while writing (a photograph vanishes before the previews).
    let two = FitOptions {
        cluster: lumifit::stages::cluster::ClusterOptions {
            clusters: Some(2),
            ..Default::default()
        },
        ..FitOptions::default()
    };
    let (mut outcome, prepared) =
        fit_scan(&scan, lumifit::backend::cpu::device(), &two, 0.0, quiet()).unwrap();
    std::fs::remove_file(&scan.images[0].path).unwrap();
    let e = write_fit(&out, &scan, &prepared, &mut outcome, &two, quiet()).unwrap_err();
    assert!(message(&e).contains("image"), "{e}");
    assert_eq!(snapshot(&out), before, "the previous set changed");
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(names.iter().all(|n| !n.contains("lumifit")), "{names:?}");
}

#[test]
fn a_refit_leaves_no_stale_file_of_the_old_fit() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let scan = load(&scan_path).unwrap();
    let out = dir.path().join("fit");
    fit_into(&scan, &out, &FitOptions::default()).unwrap();
    let previews = |n| {
        std::fs::read_dir(out.join("previews"))
            .unwrap()
            .filter(|e| {
                let name = e.as_ref().unwrap().file_name();
                name.to_string_lossy().starts_with("photo_vs_render")
            })
            .count()
            == n
    };
    assert!(previews(3));
    let one_preview = FitOptions {
        previews: 1,
        ..FitOptions::default()
    };
    fit_into(&scan, &out, &one_preview).unwrap();
    assert!(
        previews(1),
        "stale photo_vs_render files survived the refit"
    );
}

#[test]
fn an_unwritable_out_fails_before_the_fit() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let file = dir.path().join("a_file");
    std::fs::write(&file, b"x").unwrap();
    for out in [
        file.clone(),
        PathBuf::from("/proc/lumifit"),
        file.join("sub"),
    ] {
        let t = std::time::Instant::now();
        let o = lumifit(&[
            "fit",
            scan_path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(!o.status.success());
        assert!(stderr(&o).contains(out.to_str().unwrap()), "{}", stderr(&o));
        assert!(!String::from_utf8_lossy(&o.stdout).contains("clusters from"));
        assert!(t.elapsed().as_secs_f64() < 20.0);
    }
    // A folder of the user's that lumifit did not write is never replaced.
    let mine = dir.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), b"keep").unwrap();
    let o = lumifit(&[
        "fit",
        scan_path.to_str().unwrap(),
        "--out",
        mine.to_str().unwrap(),
    ]);
    assert!(stderr(&o).contains("did not write"), "{}", stderr(&o));
    assert_eq!(std::fs::read(mine.join("notes.txt")).unwrap(), b"keep");
}

// ---------------------------------------------------------------------------------------
// Silent wrong results

#[test]
fn degenerate_and_absurd_samples_are_skipped_and_counted() {
    use lumifit::io::samples_csv::{read_samples_csv, write_samples_csv};
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("s.csv");
    let truth = lumifit::lab::synth::samples::peers_material(1);
    let rows = lumifit::lab::synth::samples::synthetic_samples(&truth, 5000, 0.0, 3);
    write_samples_csv(&csv, &rows).unwrap();
    let mut text = std::fs::read_to_string(&csv).unwrap();
    text.push_str("1,0,1e-300,0,0,1,0.5,0.5,0.5\n"); // cos_i = 1e-300
    text.push_str("0,0,1,0,0,1,1e300,0.5,0.5\n"); // r = 1e300
    text.push_str("0,0,1,0,0,1,-0.2,0.5,0.5\n"); // negative r
    text.push_str("0,0,1e-300,0,0,1,0.5,0.5,0.5\n"); // a direction of length 1e-300: fine
    std::fs::write(&csv, &text).unwrap();
    let set = read_samples_csv(&csv).unwrap();
    assert_eq!((set.rows, set.skipped_degenerate), (5001, 3));
    let out = dir.path().join("fit");
    let o = lumifit(&[
        "fit-samples",
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("3 degenerate"), "{}", stderr(&o));
    let m = read_json(&out.join("materials.json"));
    let rho = m["clusters"][0]["rho_d"][0].as_f64().unwrap();
    assert!(
        (rho - truth.rho_d[0]).abs() < 0.01 * truth.rho_d[0] + 1e-3,
        "rho_d {rho} vs {}",
        truth.rho_d[0]
    );
    let r = read_json(&out.join("report.json"));
    assert_eq!(r["skipped_degenerate"], 3);
    assert!(r["final_error"].as_f64().unwrap().is_finite());
}

#[test]
fn a_non_finite_number_is_never_written() {
    let dir = tempfile::tempdir().unwrap();
    let m =
        lumifit::model::lafortune::MaterialsFile::new(vec![lumifit::model::lafortune::Lafortune {
            rho_d: [f64::NAN, 0.1, 0.1],
            lobes: vec![],
            ggx: None,
        }]);
    let path = dir.path().join("materials.json");
    let e = lumifit::io::atomic::write_json(&path, &m).unwrap_err();
    assert!(
        matches!(e, ExportError::NonFinite { .. }) && e.to_string().contains("rho_d[0]"),
        "{e}"
    );
    assert!(!path.exists());
    let e = lumifit::io::exr::write_exr_channels(
        &dir.path().join("w.exr"),
        1,
        1,
        &[("w0", &[f32::INFINITY])],
    )
    .unwrap_err();
    assert!(e.to_string().contains("channel w0"), "{e}");
}

#[test]
fn duplicate_camera_ids_and_image_entries_are_errors() {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let json = scan_path.join("scan.json");
    let text = std::fs::read_to_string(&json).unwrap();
    // The same key twice, as an editor's copy-paste leaves it: cam02 renamed cam01.
    let doubled = text.replacen("\"cam02\":", "\"cam01\":", 1);
    assert_ne!(doubled, text);
    std::fs::write(&json, doubled).unwrap();
    let m = message(&load(&scan_path).unwrap_err());
    assert!(
        m.contains("duplicate camera id \"cam01\"") && m.contains("line"),
        "{m}"
    );
    std::fs::write(&json, &text).unwrap();
    edit_json(&scan_path, |v| {
        let first = v["images"][0].clone();
        v["images"].as_array_mut().unwrap().push(first);
    });
    let m = message(&load(&scan_path).unwrap_err());
    assert!(
        m.contains("images[12] lists") && m.contains("first as images[0]"),
        "{m}"
    );
}

#[test]
fn absurd_intrinsics_are_refused() {
    for (field, value, expect) in [
        ("fx", 1e308, "focal length fx=1e308"),
        ("cx", -1e308, "principal point"),
        ("cy", 1000.0, "outside the 64x48 image"),
        ("fy", 0.5, "focal length fy=0.5"),
    ] {
        let dir = scan_dir();
        let scan_path = dir.path().join("scan");
        edit_json(&scan_path, |v| v["cameras"]["cam01"][field] = value.into());
        let m = message(&load(&scan_path).unwrap_err());
        assert!(m.contains("cam01") && m.contains(expect), "{field}: {m}");
    }
}

fn set_all_photographs(scan: &Scan, value: f32) {
    for e in &scan.images {
        let c = &scan.cameras[e.camera];
        let px = vec![[value; 3]; (c.width * c.height) as usize];
        lumifit::io::exr::write_exr_rgb(&e.path, c.width as usize, c.height as usize, &px).unwrap();
    }
}

#[test]
fn black_or_saturated_photographs_are_errors_naming_them() {
    for (value, expect) in [
        (0.0, "is black where the object projects"),
        (1.0, "is saturated"),
    ] {
        let dir = scan_dir();
        let scan = load(&dir.path().join("scan")).unwrap();
        set_all_photographs(&scan, value);
        let e = fit(&scan, &FitOptions::default()).err().expect("an error");
        let m = message(&e);
        assert!(m.contains(expect) && m.contains("images/cam0"), "{m}");
    }
}

/// A fit folder whose materials.json or weights.exr is edited.
fn fit_folder() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = scan_dir();
    let scan_path = dir.path().join("scan");
    let scan = load(&scan_path).unwrap();
    let fit_dir = dir.path().join("fit");
    fit_into(&scan, &fit_dir, &FitOptions::default()).unwrap();
    (dir, scan_path, fit_dir)
}

#[test]
fn render_of_a_fit_with_nan_negative_or_huge_parameters_is_refused() {
    for (edit, expect) in [
        (r#""rho_d": [-0.5, 0.1, 0.1]"#, "negative rho_d"),
        (
            r#""rho_d": [0.1, 0.1, 0.1], "lobes": [{"cxy": [-1, -1, -1], "cz": [1, 1, 1], "n": [1e300, 10, 10]}]"#,
            "exponent n = 1e300",
        ),
    ] {
        let (dir, scan_path, fit_dir) = fit_folder();
        let path = fit_dir.join("materials.json");
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let patch: serde_json::Value = serde_json::from_str(&format!("{{{edit}}}")).unwrap();
        for (k, x) in patch.as_object().unwrap() {
            v["clusters"][0][k] = x.clone();
        }
        std::fs::write(&path, v.to_string()).unwrap();
        let out = dir.path().join("render");
        let o = lumifit(&[
            "render",
            fit_dir.to_str().unwrap(),
            scan_path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(
            !o.status.success() && stderr(&o).contains(expect),
            "{}",
            stderr(&o)
        );
        assert!(!out.exists());
    }
    // NaN weights (written by another tool).
    let (dir, scan_path, fit_dir) = fit_folder();
    let scan = load(&scan_path).unwrap();
    let [w, h] = scan.texture_size;
    let k = serde_json::from_str::<serde_json::Value>(
        &std::fs::read_to_string(fit_dir.join("materials.json")).unwrap(),
    )
    .unwrap()["clusters"]
        .as_array()
        .unwrap()
        .len();
    {
        use exr::prelude::*;
        let channels: Vec<AnyChannel<FlatSamples>> = (0..k)
            .map(|c| {
                AnyChannel::new(
                    format!("w{c}").as_str(),
                    FlatSamples::F32(vec![f32::NAN; (w * h) as usize]),
                )
            })
            .collect();
        let layer = Layer::new(
            (w as usize, h as usize),
            LayerAttributes::default(),
            Encoding::UNCOMPRESSED,
            AnyChannels::sort(SmallVec::from_vec(channels)),
        );
        Image::from_layer(layer)
            .write()
            .to_file(fit_dir.join("weights.exr"))
            .unwrap();
    }
    let out = dir.path().join("render");
    let o = lumifit(&[
        "render",
        fit_dir.to_str().unwrap(),
        scan_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        stderr(&o).contains("weights.exr") && stderr(&o).contains("NaN"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn rendering_a_scan_whose_images_lie_outside_it_never_writes_the_photographs() {
    // With --allow-outside-paths an image may be named by its absolute path; its rendering
    // goes inside --out, not onto the photograph (it once did: `out.join("/abs")` is
    // "/abs").
    let (dir, scan_path, fit_dir) = fit_folder();
    let scan = load(&scan_path).unwrap();
    edit_json(&scan_path, |v| {
        for (k, entry) in scan.images.iter().enumerate() {
            v["images"][k]["file"] = entry.path.to_str().unwrap().into();
        }
    });
    let before = snapshot(&scan_path);
    let out = dir.path().join("render");
    let o = lumifit(&[
        "render",
        fit_dir.to_str().unwrap(),
        scan_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--allow-outside-paths",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(snapshot(&scan_path) == before, "a photograph was written");
    let first = scan.images[0].path.strip_prefix("/").unwrap();
    assert!(out.join("outside").join(first).is_file());
}

#[test]
fn out_of_range_options_are_errors() {
    let dir = scan_dir();
    let scan = dir.path().join("scan");
    let s = scan.to_str().unwrap();
    let out = dir.path().join("o");
    let o_ = out.to_str().unwrap();
    for (args, expect) in [
        (
            vec!["fit", s, "--out", o_, "--clusters", "100000"],
            "--clusters is 100000",
        ),
        (
            vec!["fit", s, "--out", o_, "--min-cos-view", "nan"],
            "--min-cos-view is NaN",
        ),
        (
            vec!["fit", s, "--out", o_, "--min-cos-light", "1.5"],
            "--min-cos-light is 1.5",
        ),
        (
            vec!["render", s, s, "--out", o_, "--spp", "4000000000"],
            "--spp is 4000000000",
        ),
        (
            vec!["inspect", s, "--out", o_, "--image", "99"],
            "--image is 99",
        ),
        (
            vec!["synth", "--out", o_, "--width", "100000"],
            "--width/--height",
        ),
        (
            vec!["synth", "--out", o_, "--spp", "100000"],
            "spp must be at most",
        ),
    ] {
        let o = lumifit(&args);
        assert!(
            !o.status.success() && stderr(&o).contains(expect),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    let csv = dir.path().join("s.csv");
    std::fs::write(
        &csv,
        "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b\n0,0,1,0,0,1,1,1,1\n",
    )
    .unwrap();
    let o = lumifit(&[
        "fit-samples",
        csv.to_str().unwrap(),
        "--out",
        o_,
        "--starts",
        "0",
    ]);
    assert!(stderr(&o).contains("--starts is 0"), "{}", stderr(&o));
    // More clusters than the scan can form: an error, not silently fewer.
    let scan = load(&scan).unwrap();
    let options = FitOptions {
        cluster: lumifit::stages::cluster::ClusterOptions {
            clusters: Some(64),
            ..Default::default()
        },
        ..FitOptions::default()
    };
    let m = message(&fit(&scan, &options).err().expect("an error"));
    assert!(m.contains("64 clusters were asked for"), "{m}");
    assert!(!out.exists());
}

#[test]
fn thin_data_is_a_warning_with_what_to_do_in_the_summary_report_and_inspect() {
    // Three views far apart: few texels are seen often enough to be fitted.
    let dir = tempfile::tempdir().unwrap();
    let scan_path = dir.path().join("scan");
    let options = lumifit::lab::synth::SynthOptions {
        views: 3,
        lights: 6,
        lights_per_view: 4,
        width: 96,
        height: 72,
        atlas: 32,
        ..tiny_options()
    };
    write_scan(&options, &scan_path);
    let out = dir.path().join("fit");
    let o = lumifit(&[
        "fit",
        scan_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("warning: only") && text.contains("more views"),
        "{text}"
    );
    let r = read_json(&out.join("report.json"));
    assert_eq!(r["warnings"][0]["kind"], "thin_data");
    assert!(r["warnings"][0]["advice"]
        .as_str()
        .unwrap()
        .contains("more lights"));
    let o = lumifit(&[
        "inspect",
        scan_path.to_str().unwrap(),
        "--out",
        dir.path().join("i").to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("what to do") && text.contains("more views"),
        "{text}"
    );
}

// ---------------------------------------------------------------------------------------
// Path policy

#[test]
fn paths_outside_the_scan_symlinks_and_fifos_are_refused_with_the_reason() {
    for (edit, expect) in [
        ("../../etc/passwd", "goes up with .."),
        ("/etc/passwd", "is an absolute path"),
    ] {
        let dir = scan_dir();
        let scan_path = dir.path().join("scan");
        edit_json(&scan_path, |v| v["images"][0]["file"] = edit.into());
        let m = message(&load(&scan_path).unwrap_err());
        assert!(
            m.contains(expect) && m.contains("--allow-outside-paths"),
            "{m}"
        );
        // Allowed, the file is read (and is no photograph).
        let o = lumifit(&[
            "inspect",
            scan_path.to_str().unwrap(),
            "--allow-outside-paths",
        ]);
        assert!(
            !o.status.success() && !stderr(&o).contains("--allow-outside-paths"),
            "{}",
            stderr(&o)
        );
    }
    #[cfg(unix)]
    {
        let dir = scan_dir();
        let scan_path = dir.path().join("scan");
        let scan = load(&scan_path).unwrap();
        let outside = dir.path().join("elsewhere.exr");
        std::fs::rename(&scan.images[0].path, &outside).unwrap();
        std::os::unix::fs::symlink(&outside, &scan.images[0].path).unwrap();
        let m = message(&load(&scan_path).unwrap_err());
        assert!(m.contains("symbolic link"), "{m}");
        let options = ScanLoadOptions {
            paths: lumifit::io::paths::PathPolicy {
                allow_outside: true,
            },
            ..Default::default()
        };
        Scan::load(&scan_path, options).unwrap();
        // A FIFO is a FIFO, not "missing".
        std::fs::remove_file(&scan.images[0].path).unwrap();
        let c = std::ffi::CString::new(scan.images[0].path.to_str().unwrap()).unwrap();
        // SAFETY: a valid path; mkfifo only creates the node.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
        let m = message(&load(&scan_path).unwrap_err());
        assert!(m.contains("FIFO (named pipe)"), "{m}");
    }
}
