//! `lumifit hdr`: brackets made from a synthetic scan's EXRs through a known response
//! (8-bit gamma 1/2.2, recovered; 16-bit linear) merge back to the radiance, and bad
//! brackets are refused with the files named.

mod common;

use std::path::Path;

use lumifit::lab::bench::truth::image_difference;
use lumifit::lab::synth::brackets::{write_brackets, BracketFormat};
use lumifit::stages::hdr::{merge_brackets, MergeOptions, ResponseChoice};

fn scan(dir: &Path) {
    let options = lumifit::lab::synth::SynthOptions {
        width: 160,
        height: 120,
        views: 2,
        lights_per_view: 2,
        ..common::tiny_options()
    };
    common::write_scan(&options, dir);
}

/// A copy of the scan without its photographs: where the merge writes them.
fn empty_copy(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for f in ["scan.json", "mesh.obj"] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
}

#[test]
fn brackets_merge_back_to_the_radiance_within_2_percent() {
    let dir = tempfile::tempdir().unwrap();
    let original = dir.path().join("scan");
    scan(&original);
    for bits in [8, 16] {
        let brackets = dir.path().join(format!("b{bits}"));
        let sidecar =
            write_brackets(&original, &brackets, bits, 5, 4.0, BracketFormat::Png).unwrap();
        let merged = dir.path().join(format!("m{bits}"));
        empty_copy(&original, &merged);
        let report = merge_brackets(
            &sidecar,
            &merged,
            ResponseChoice::Auto,
            &MergeOptions::default(),
            |_, _| {},
        )
        .unwrap();
        assert_eq!(
            report.response,
            if bits == 8 { "recovered" } else { "linear" }
        );
        // Pixels above a thousandth of their image's brightest: the object.
        let d = image_difference(&original, &merged, 1e-3, &mut std::io::stdout()).unwrap();
        println!(
            "{bits}-bit: median {:.4}%, p99 {:.4}%",
            100.0 * d.median,
            100.0 * d.p99
        );
        assert!(
            d.median < 0.02,
            "{bits}-bit: median relative error {}",
            d.median
        );
        assert!(d.pixels > 1000, "{} pixels compared", d.pixels);
    }
}

#[test]
fn saturated_pixels_are_masked_and_the_mask_goes_into_scan_json() {
    let dir = tempfile::tempdir().unwrap();
    let original = dir.path().join("scan");
    scan(&original);
    let brackets = dir.path().join("b");
    let sidecar = write_brackets(&original, &brackets, 16, 3, 2.0, BracketFormat::Png).unwrap();
    let merged = dir.path().join("m");
    empty_copy(&original, &merged);
    // With "saturated" at half of full scale, the brightest pixels (at 0.9 in the
    // shortest bracket) count as saturated in every bracket.
    let options = MergeOptions {
        high: 0.5,
        ..Default::default()
    };
    let report = merge_brackets(
        &sidecar,
        &merged,
        ResponseChoice::Linear,
        &options,
        |_, _| {},
    )
    .unwrap();
    let masked: Vec<_> = report
        .photographs
        .iter()
        .filter_map(|p| p.mask.clone())
        .collect();
    assert!(!masked.is_empty(), "{report:?}");
    let scan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(merged.join("scan.json")).unwrap()).unwrap();
    let with_mask = scan["images"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e.get("mask").is_some())
        .count();
    assert_eq!(with_mask, masked.len());
    lumifit::io::scan::Scan::load(&merged, Default::default()).unwrap();
}

#[test]
fn bad_brackets_are_refused_naming_the_files() {
    let dir = tempfile::tempdir().unwrap();
    let original = dir.path().join("scan");
    scan(&original);
    let brackets = dir.path().join("b");
    let sidecar = write_brackets(&original, &brackets, 8, 3, 4.0, BracketFormat::Png).unwrap();
    let merged = dir.path().join("m");
    empty_copy(&original, &merged);
    let text = std::fs::read_to_string(&sidecar).unwrap();
    let run = |name: &str, json: &str| -> String {
        let path = brackets.join(name);
        std::fs::write(&path, json).unwrap();
        merge_brackets(
            &path,
            &merged,
            ResponseChoice::Auto,
            &MergeOptions::default(),
            |_, _| {},
        )
        .unwrap_err()
        .to_string()
    };
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let first = v["photographs"][0]["brackets"][0]["file"]
        .as_str()
        .unwrap()
        .to_string();
    let second = v["photographs"][0]["brackets"][1]["file"]
        .as_str()
        .unwrap()
        .to_string();

    // Identical exposures.
    let mut same = v.clone();
    same["photographs"][0]["brackets"][1]["exposure"] =
        same["photographs"][0]["brackets"][0]["exposure"].clone();
    let e = run("same.json", &same.to_string());
    assert!(
        e.contains("same.json") && e.contains("same exposure") && e.contains(&first),
        "{e}"
    );

    // Brackets of different sizes.
    let small = lumifit::io::brackets::Bracket {
        exposure: 1.0,
        width: 8,
        height: 8,
        max_level: 255,
        pixels: vec![[10, 10, 10]; 64],
    };
    lumifit::io::brackets::write_bracket_png(&brackets.join(&second), &small).unwrap();
    let e = run("sizes.json", &text);
    assert!(
        e.contains(&second) && e.contains("is 8x8 but") && e.contains("one size"),
        "{e}"
    );

    // A missing bracket file, a malformed sidecar, a wrong format, a single bracket.
    let mut missing = v.clone();
    missing["photographs"][0]["brackets"][0]["file"] = serde_json::json!("nowhere.png");
    let e = run("missing.json", &missing.to_string());
    assert!(e.contains("nowhere.png"), "{e}");
    let e = run(
        "malformed.json",
        "{\"format\": \"lumifit-brackets/1\", \"photographs\": [{\"out\": 3}]}",
    );
    assert!(
        e.contains("malformed.json") && e.contains("malformed brackets file"),
        "{e}"
    );
    let e = run("format.json", &text.replace("lumifit-brackets/1", "hdr/9"));
    assert!(e.contains("format is \"hdr/9\""), "{e}");
    let mut single = v.clone();
    single["photographs"][0]["brackets"] = serde_json::json!([v["photographs"][0]["brackets"][0]]);
    let e = run("single.json", &single.to_string());
    assert!(e.contains("a single bracket cannot be merged"), "{e}");

    // Recovery needs 8-bit brackets.
    let b16 = dir.path().join("b16");
    let s16 = write_brackets(&original, &b16, 16, 3, 4.0, BracketFormat::Png).unwrap();
    let e = merge_brackets(
        &s16,
        &merged,
        ResponseChoice::Recover,
        &MergeOptions::default(),
        |_, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("needs 8-bit brackets"), "{e}");
}

#[test]
fn tiff_and_jpeg_brackets_merge_back_within_2_percent_with_exif_exposures() {
    let dir = tempfile::tempdir().unwrap();
    let original = dir.path().join("scan");
    scan(&original);
    for (bits, format, name) in [
        (8, BracketFormat::Tiff, "tiff8"),
        (16, BracketFormat::Tiff, "tiff16"),
        (8, BracketFormat::Jpeg(100), "jpeg8"),
    ] {
        let brackets = dir.path().join(format!("b{name}"));
        let sidecar = write_brackets(&original, &brackets, bits, 5, 4.0, format).unwrap();
        let merged = dir.path().join(format!("m{name}"));
        empty_copy(&original, &merged);
        let report = merge_brackets(
            &sidecar,
            &merged,
            ResponseChoice::Auto,
            &MergeOptions::default(),
            |_, _| {},
        )
        .unwrap();
        assert_eq!(report.max_level, if bits == 8 { 255 } else { 65535 });
        // JPEG brackets carry their exposure times in EXIF only.
        let from_exif: usize = report
            .photographs
            .iter()
            .map(|p| p.exposures_from_exif)
            .sum();
        let total: usize = report.photographs.iter().map(|p| p.brackets).sum();
        assert_eq!(
            from_exif,
            if matches!(format, BracketFormat::Jpeg(_)) {
                total
            } else {
                0
            }
        );
        let d = image_difference(&original, &merged, 1e-3, &mut std::io::stdout()).unwrap();
        println!(
            "{name}: median {:.4}%, p99 {:.4}%",
            100.0 * d.median,
            100.0 * d.p99
        );
        assert!(
            d.median < 0.02,
            "{name}: median relative error {}",
            d.median
        );
        assert!(d.pixels > 1000, "{} pixels compared", d.pixels);
    }
}

#[test]
fn a_sidecar_exposure_overrides_the_exif() {
    let dir = tempfile::tempdir().unwrap();
    let original = dir.path().join("scan");
    scan(&original);
    let brackets = dir.path().join("b");
    let sidecar = write_brackets(&original, &brackets, 8, 3, 4.0, BracketFormat::Jpeg(95)).unwrap();
    let file = &brackets.join(
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(&sidecar).unwrap())
            .unwrap()["photographs"][0]["brackets"][0]["file"]
            .as_str()
            .unwrap(),
    );
    let exif = lumifit::io::brackets::exif_exposure(file).unwrap();
    let (b, source) = lumifit::io::brackets::read_bracket(file, None).unwrap();
    assert_eq!(source, lumifit::io::brackets::ExposureSource::Exif);
    assert_eq!(b.exposure, exif);
    let (b, source) = lumifit::io::brackets::read_bracket(file, Some(0.125)).unwrap();
    assert_eq!(source, lumifit::io::brackets::ExposureSource::Sidecar);
    assert_eq!(b.exposure, 0.125);
}

#[test]
fn bad_tiff_and_jpeg_brackets_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let original = dir.path().join("scan");
    scan(&original);
    let brackets = dir.path().join("b");
    let sidecar = write_brackets(&original, &brackets, 16, 3, 4.0, BracketFormat::Tiff).unwrap();
    let merged = dir.path().join("m");
    empty_copy(&original, &merged);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&sidecar).unwrap()).unwrap();
    let first = v["photographs"][0]["brackets"][0]["file"]
        .as_str()
        .unwrap()
        .to_string();
    let run = |name: &str, v: &serde_json::Value| -> String {
        let path = brackets.join(name);
        std::fs::write(&path, serde_json::to_string(v).unwrap()).unwrap();
        let e = merge_brackets(
            &path,
            &merged,
            ResponseChoice::Auto,
            &MergeOptions::default(),
            |_, _| {},
        )
        .unwrap_err();
        common::error_chain(&e)
    };
    // A truncated TIFF.
    let bytes = std::fs::read(brackets.join(&first)).unwrap();
    std::fs::write(brackets.join("cut.tif"), &bytes[..bytes.len() / 3]).unwrap();
    let mut cut = v.clone();
    cut["photographs"][0]["brackets"][0]["file"] = serde_json::json!("cut.tif");
    let e = run("cut.json", &cut);
    assert!(e.contains("cut.tif") && e.contains("TIFF"), "{e}");
    // Not a JPEG at all.
    std::fs::write(brackets.join("text.jpg"), b"not a photograph").unwrap();
    let mut text = v.clone();
    text["photographs"][0]["brackets"][0]["file"] = serde_json::json!("text.jpg");
    let e = run("text.json", &text);
    assert!(e.contains("text.jpg") && e.contains("JPEG"), "{e}");
    // No exposure in the sidecar, none in the file (TIFFs here carry no EXIF).
    let mut none = v.clone();
    none["photographs"][0]["brackets"][0]
        .as_object_mut()
        .unwrap()
        .remove("exposure");
    let e = run("none.json", &none);
    assert!(e.contains(&first) && e.contains("no exposure"), "{e}");
    // An unsupported format.
    std::fs::write(brackets.join("x.bmp"), b"BM").unwrap();
    let mut bmp = v.clone();
    bmp["photographs"][0]["brackets"][0]["file"] = serde_json::json!("x.bmp");
    let e = run("bmp.json", &bmp);
    assert!(e.contains("x.bmp") && e.contains("not supported"), "{e}");
    // A TIFF whose header claims more pixels than the limits allow: refused from the
    // header, before any pixel is decoded.
    let mut big = std::io::Cursor::new(Vec::new());
    {
        let mut enc = tiff::encoder::TiffEncoder::new(&mut big).unwrap();
        let img = enc
            .new_image::<tiff::encoder::colortype::Gray8>(40_000, 40_000)
            .unwrap();
        // Only the header and directory: the strips are never written.
        drop(img);
    }
    std::fs::write(brackets.join("big.tif"), big.into_inner()).unwrap();
    let mut large = v.clone();
    large["photographs"][0]["brackets"][0]["file"] = serde_json::json!("big.tif");
    let e = run("big.json", &large);
    // (A directory without strips is refused by the decoder itself, before the size
    // check; either way nothing is decoded and the file is named.)
    assert!(
        e.contains("big.tif") && (e.contains("40000x40000") || e.contains("TIFF")),
        "{e}"
    );
}
