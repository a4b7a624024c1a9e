//! Fast inputs (issue 20): the samples CSV reader against a line-by-line reference on
//! files of several blocks, its errors (file, line, problem), and the scan's
//! photographs decoded in parallel against one at a time.

use std::path::Path;

use lumifit::io::samples_csv::{
    read_samples_csv, write_samples_csv, SampleSet, SamplesError, CSV_HEADER,
};
use lumifit::lab::synth::samples::{peers_material, synthetic_samples};

/// The reader as it was: `lines()`, `str::split`, `str::trim`, `f64::from_str`, hypot
/// lengths; the rows it keeps (only well-formed files).
fn reference_rows(path: &Path) -> Vec<([f64; 3], [f64; 3], [f64; 3])> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut rows = Vec::new();
    for line in text.lines().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let v: Vec<f64> = line.split(',').map(|f| f.trim().parse().unwrap()).collect();
        assert_eq!(v.len(), 9);
        if !v.iter().all(|x| x.is_finite()) || !v[6..].iter().all(|r| (0.0..=1e9).contains(r)) {
            continue;
        }
        let li = v[0].hypot(v[1]).hypot(v[2]);
        let lo = v[3].hypot(v[4]).hypot(v[5]);
        if !(li.is_normal() && lo.is_normal()) {
            continue;
        }
        let wi = [v[0] / li, v[1] / li, v[2] / li];
        let wo = [v[3] / lo, v[4] / lo, v[5] / lo];
        if wi[2] > 0.0 && wo[2] > 0.0 && wi[2] * wo[2] >= 1e-4 {
            rows.push((wi, wo, [v[6], v[7], v[8]]));
        }
    }
    rows
}

fn assert_same_samples(a: &SampleSet, b: &SampleSet) {
    let (x, y) = (&a.lumitexels, &b.lumitexels);
    assert_eq!(x.offsets, y.offsets);
    assert_eq!(x.image, y.image);
    let bits3 = |v: &Vec<[f32; 3]>| v.iter().map(|p| p.map(f32::to_bits)).collect::<Vec<_>>();
    let bits = |v: &Vec<f32>| v.iter().map(|p| p.to_bits()).collect::<Vec<_>>();
    assert!(bits3(&x.w_i) == bits3(&y.w_i), "w_i differs");
    assert!(bits3(&x.w_o) == bits3(&y.w_o), "w_o differs");
    assert!(bits3(&x.r) == bits3(&y.r), "r differs");
    assert!(bits(&x.cos_i) == bits(&y.cos_i), "cos_i differs");
    assert!(bits(&x.cos_o) == bits(&y.cos_o), "cos_o differs");
    assert!(bits(&x.cos_io) == bits(&y.cos_io), "cos_io differs");
}

/// 250,000 rows, about 25 MB: two blocks of the reader, each split over the threads.
fn big_csv(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("big.csv");
    let rows = synthetic_samples(&peers_material(2), 250_000, 0.02, 7);
    write_samples_csv(&path, &rows).unwrap();
    assert!(std::fs::metadata(&path).unwrap().len() > 20 << 20);
    path
}

#[test]
fn a_file_of_several_blocks_reads_as_the_line_by_line_reference() {
    let dir = tempfile::tempdir().unwrap();
    let path = big_csv(dir.path());
    let set = read_samples_csv(&path).unwrap();
    let reference = SampleSet::from_rows(&reference_rows(&path));
    assert_eq!(set.rows, 250_000);
    assert_eq!(set.rows, reference.rows);
    assert_same_samples(&set, &reference);
}

#[test]
fn a_bad_row_deep_in_the_file_is_named_by_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = big_csv(dir.path());
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    // Line numbers count the header as line 1; lines[i] is line i + 1.
    lines[212_345] = "0.1,0.2,0.97,0.0,0.1,oops,0.5,0.5,0.5";
    lines[230_000] = "0.1,0.2,0.97,0.0,0.1,0.99,0.5,0.5";
    std::fs::write(&path, lines.join("\n")).unwrap();
    let e = read_samples_csv(&path).unwrap_err().to_string();
    assert!(
        e.contains("big.csv:212346: field 6 (\"oops\") is not a number"),
        "{e}"
    );
    // With the first fixed, the second: a wrong number of fields.
    lines[212_345] = "0.1,0.2,0.97,0.0,0.1,0.99,0.5,0.5,0.5";
    std::fs::write(&path, lines.join("\n")).unwrap();
    let e = read_samples_csv(&path).unwrap_err().to_string();
    assert!(
        e.contains(&format!(
            "big.csv:230001: 8 fields, expected 9 ({CSV_HEADER})"
        )),
        "{e}"
    );
}

#[test]
fn exponents_signs_and_spacing_read_as_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.csv");
    let text = format!(
        "{CSV_HEADER}\r\n\
         +0.0, -0.0 ,1E0,0,0,1,5e-1,+.25,2.5E-1\r\n\
         \t0.0e+0,0,1.,0,-0.0,1.000000000,1e-5,1E+2,.5\n\
         \n   \n\
         0,0,1,0,0,1,7.5e-3,0.5,0.25"
    );
    std::fs::write(&path, text).unwrap();
    let set = read_samples_csv(&path).unwrap();
    assert_eq!(set.rows, 3);
    let r = &set.lumitexels.r;
    assert_eq!(r[0], [0.5, 0.25, 0.25]);
    assert_eq!(r[1], [1e-5, 100.0, 0.5]);
    assert_eq!(r[2], [7.5e-3, 0.5, 0.25]);
    assert_eq!(set.lumitexels.w_i[0], [0.0, 0.0, 1.0]);
}

#[test]
fn non_finite_values_are_counted_and_bad_rows_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.csv");
    let good = "0,0,1,0,0,1,0.5,0.5,0.5";
    std::fs::write(
        &path,
        format!("{CSV_HEADER}\n{good}\n0,0,1,0,0,1,inf,0.5,0.5\n0,0,1,0,0,1,0.5,-Infinity,0.5\nNaN,0,1,0,0,1,0.5,0.5,0.5\n0,0,1,0,0,1,1e400,0.5,0.5\n{good}\n"),
    )
    .unwrap();
    let set = read_samples_csv(&path).unwrap();
    // 1e400 overflows to inf when read: non-finite too.
    assert_eq!((set.rows, set.skipped_non_finite), (2, 4));

    for (row, line, problem) in [
        ("0,0,1,0,0,1,0.5,0.5,0.5,0.5", 3, "10 fields, expected 9"),
        ("0,0,1,0,0,1,0.5,0.5", 3, "8 fields, expected 9"),
        (
            "0,0,1,0,0,1,0.5,0.5,0x1",
            3,
            "field 9 (\"0x1\") is not a number",
        ),
        (
            "0,0,1,0,0,1,0.5,1e,0.5",
            3,
            "field 8 (\"1e\") is not a number",
        ),
        (
            "0,0,1,0,0,1,0.5,--1,0.5",
            3,
            "field 8 (\"--1\") is not a number",
        ),
        (
            "0;0;1;0;0;1;0.5;0.5;0.5",
            3,
            "field 1 (\"0;0;1;0;0;1;0.5;0.5;0.5\") is not a number",
        ),
    ] {
        std::fs::write(&path, format!("{CSV_HEADER}\n{good}\n{row}\n{good}\n")).unwrap();
        let e = read_samples_csv(&path).unwrap_err();
        assert!(matches!(e, SamplesError::Line { .. }), "{e}");
        let e = e.to_string();
        assert!(
            e.contains(&format!("s.csv:{line}: {problem}")),
            "{row}: {e}"
        );
    }
    // Bytes that are not text: the line is named, not a read error of the whole file.
    std::fs::write(
        &path,
        [
            format!("{CSV_HEADER}\n{good}\n").as_bytes(),
            b"0,0,1,0,0,1,0.5,0.5,\xff\n",
        ]
        .concat(),
    )
    .unwrap();
    let e = read_samples_csv(&path).unwrap_err().to_string();
    assert!(e.contains("s.csv:3: not UTF-8"), "{e}");
}

#[test]
fn a_line_without_end_is_refused_before_it_is_read_whole() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.csv");
    let mut text = format!("{CSV_HEADER}\n0,0,1,0,0,1,0.5,0.5,0.5\n").into_bytes();
    text.extend(std::iter::repeat_n(b'7', 40 << 20));
    std::fs::write(&path, text).unwrap();
    let e = read_samples_csv(&path).unwrap_err().to_string();
    assert!(e.contains("s.csv:3: line longer than"), "{e}");
}
