//! The samples CSV of `fit-samples` (SPEC section 4): reading with rows that have a
//! non-finite value or a direction at or below the horizon skipped and counted (a
//! measurement glitch should not cost the whole file); a header other than the SPEC's
//! columns, or a row with the wrong number of fields, is an error naming the file and
//! line.

use std::io::{Read, Write};

use rayon::prelude::*;
use std::path::{Path, PathBuf};

use crate::model::lafortune::SampleGeometry;
use crate::model::lumitexels::Lumitexels;

pub const CSV_HEADER: &str = "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b";

/// A sample is degenerate, skipped and counted, when `cos_i · cos_o` is below this floor
/// (both directions within about 0.6° of the horizon, or one of them closer): its `r`
/// would be divided by a near-zero cosine and dominate the fit.
pub const MIN_COS_PRODUCT: f64 = 1e-4;
/// ...or when a value of `r` is negative or above this (1000 times the largest lobe peak
/// a fit represents, `model::lafortune::MAX_LOBE_PEAK`): no measurement of reflectance
/// times cosine reads either.
pub const MAX_R: f64 = 1e9;
/// Rows read at most (about 64 bytes each in memory).
pub const MAX_ROWS: usize = 20_000_000;

#[derive(Debug, thiserror::Error)]
pub enum SamplesError {
    #[error("{path}: cannot read: {source}", path = .path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: header is \"{found}\", expected \"{CSV_HEADER}\"", path = .path.display())]
    Header { path: PathBuf, found: String },
    #[error("{path}:{line}: {problem}", path = .path.display())]
    Line {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    #[error("{path}: no usable sample ({skipped_non_finite} rows with NaN/inf, {skipped_below_horizon} below the horizon, {skipped_degenerate} degenerate)", path = .path.display())]
    Empty {
        path: PathBuf,
        skipped_non_finite: usize,
        skipped_below_horizon: usize,
        skipped_degenerate: usize,
    },
    #[error("{path}: more than {MAX_ROWS} rows, the documented maximum", path = .path.display())]
    TooManyRows { path: PathBuf },
}

/// Samples read from a CSV, as one lumitexel.
#[derive(Clone, Debug)]
pub struct SampleSet {
    pub lumitexels: Lumitexels,
    pub rows: usize,
    pub skipped_non_finite: usize,
    pub skipped_below_horizon: usize,
    /// Rows with `cos_i · cos_o` below [`MIN_COS_PRODUCT`], a zero-length direction, or
    /// an `r` value negative or above [`MAX_R`].
    pub skipped_degenerate: usize,
    /// Directions that were not unit length (off by more than 1e-3) and were normalised.
    pub renormalised: usize,
}

impl SampleSet {
    /// Build from (w_i, w_o, rgb) rows in the local frame; rows already validated.
    pub fn from_rows(rows: &[([f64; 3], [f64; 3], [f64; 3])]) -> SampleSet {
        let mut lt = Lumitexels {
            offsets: vec![0, rows.len() as u32],
            ..Default::default()
        };
        for row in rows {
            push_row(&mut lt, row);
        }
        SampleSet {
            lumitexels: lt,
            rows: rows.len(),
            skipped_non_finite: 0,
            skipped_below_horizon: 0,
            skipped_degenerate: 0,
            renormalised: 0,
        }
    }
}

/// Append one (w_i, w_o, rgb) row in the local frame as a sample of image 0.
pub(crate) fn push_row(lt: &mut Lumitexels, (wi, wo, rgb): &([f64; 3], [f64; 3], [f64; 3])) {
    let g = SampleGeometry::from_local(*wi, *wo);
    lt.image.push(0);
    lt.w_i.push(wi.map(|v| v as f32));
    lt.w_o.push(wo.map(|v| v as f32));
    lt.cos_i.push(g.cos_i as f32);
    lt.cos_o.push(g.cos_o as f32);
    lt.cos_io.push(g.cos_io as f32);
    lt.r.push(rgb.map(|v| v as f32));
}

/// Bytes of the file parsed at a time: the reader holds one block beside the samples,
/// whatever the file's size, and splits it at line ends over the CPU's threads.
const BLOCK: usize = 16 << 20;
/// A line longer than this is refused (nine numbers take a few hundred bytes; without
/// the bound a file with no line end would be read whole into memory).
pub const MAX_LINE: usize = 1 << 20;
/// Parts a block is split into per thread, so that uneven parts even out.
const PARTS_PER_THREAD: usize = 4;

/// Read a samples CSV (SPEC section 4).
///
/// The file is read a block at a time; each block's lines are parsed in parallel, and
/// the parts are joined in file order, so the samples, the counts and the first error
/// (with its line number) are those a line-by-line read gives.
pub fn read_samples_csv(path: &Path) -> Result<SampleSet, SamplesError> {
    let io = |source| SamplesError::Io {
        path: path.to_path_buf(),
        source,
    };
    let line_error = |line: usize, problem: String| SamplesError::Line {
        path: path.to_path_buf(),
        line,
        problem,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let file_len = file.metadata().map_err(io)?.len();
    let mut buf: Vec<u8> = Vec::new();
    // The header: the first line, at most MAX_LINE bytes of it.
    let mut header_end = None;
    let mut eof = false;
    while header_end.is_none() && !eof && buf.len() <= MAX_LINE {
        eof = fill(&mut file, &mut buf, MAX_LINE + 1).map_err(io)?;
        header_end = buf.iter().position(|&b| b == b'\n');
    }
    let header_len = header_end.unwrap_or(buf.len());
    let header_bytes = strip_cr(&buf[..header_len]);
    let header = String::from_utf8_lossy(header_bytes).into_owned();
    let normalised: String = header
        .split(',')
        .map(str::trim)
        .collect::<Vec<_>>()
        .join(",");
    if normalised != CSV_HEADER {
        return Err(SamplesError::Header {
            path: path.to_path_buf(),
            found: header,
        });
    }
    buf.drain(..(header_len + 1).min(buf.len()));

    let mut lt = Lumitexels {
        offsets: vec![0, 0],
        ..Default::default()
    };
    let mut counts = Counts::default();
    // The number of the first line in `buf`.
    let mut line = 2;
    let threads = rayon::current_num_threads().max(1);
    loop {
        if !eof {
            eof = fill(&mut file, &mut buf, BLOCK).map_err(io)?;
        }
        // Whole lines only, unless the file has ended.
        let end = if eof {
            buf.len()
        } else {
            match buf.iter().rposition(|&b| b == b'\n') {
                Some(i) => i + 1,
                None if buf.len() > MAX_LINE => {
                    return Err(line_error(
                        line,
                        format!("line longer than {MAX_LINE} bytes"),
                    ))
                }
                None => continue,
            }
        };
        let block = &buf[..end];
        let parts: Vec<Part> = split_lines(block, threads * PARTS_PER_THREAD)
            .into_par_iter()
            .map(parse_part)
            .collect();
        if lt.image.capacity() == 0 && end > 0 {
            // Room for the whole file at the first block's bytes per row (no copies as
            // the columns grow), bounded by MAX_ROWS.
            let rows: usize = parts.iter().map(|p| p.samples.image.len()).sum();
            let estimate = (file_len as f64 / end as f64 * rows as f64 * 1.01) as usize;
            reserve(&mut lt, estimate.min(MAX_ROWS));
        }
        for part in parts {
            if let Some((offset, problem)) = part.error {
                return Err(line_error(line + offset, problem));
            }
            line += part.lines;
            counts.add(&part.counts);
            append(&mut lt, &part.samples);
            if lt.image.len() > MAX_ROWS {
                return Err(SamplesError::TooManyRows {
                    path: path.to_path_buf(),
                });
            }
        }
        buf.drain(..end);
        if eof {
            break;
        }
    }
    if lt.image.is_empty() {
        return Err(SamplesError::Empty {
            path: path.to_path_buf(),
            skipped_non_finite: counts.non_finite,
            skipped_below_horizon: counts.below,
            skipped_degenerate: counts.degenerate,
        });
    }
    let rows = lt.image.len();
    lt.offsets = vec![0, rows as u32];
    Ok(SampleSet {
        lumitexels: lt,
        rows,
        skipped_non_finite: counts.non_finite,
        skipped_below_horizon: counts.below,
        skipped_degenerate: counts.degenerate,
        renormalised: counts.renormalised,
    })
}

/// Read until `buf` holds `target` bytes or the file ends; true at the end.
fn fill(file: &mut std::fs::File, buf: &mut Vec<u8>, target: usize) -> std::io::Result<bool> {
    let want = target.saturating_sub(buf.len()).max(1 << 16);
    let got = file.take(want as u64).read_to_end(buf)?;
    Ok(got < want)
}

fn strip_cr(line: &[u8]) -> &[u8] {
    line.strip_suffix(b"\r").unwrap_or(line)
}

/// Rows skipped, and directions normalised, by one part or the whole file.
#[derive(Clone, Copy, Debug, Default)]
struct Counts {
    non_finite: usize,
    below: usize,
    degenerate: usize,
    renormalised: usize,
}

impl Counts {
    fn add(&mut self, o: &Counts) {
        self.non_finite += o.non_finite;
        self.below += o.below;
        self.degenerate += o.degenerate;
        self.renormalised += o.renormalised;
    }
}

/// One part of a block, parsed: its samples (offsets unused), its counts, its number of
/// lines, and its first bad line (offset from the part's first line, problem).
struct Part {
    samples: Lumitexels,
    counts: Counts,
    lines: usize,
    error: Option<(usize, String)>,
}

/// Split `block` into at most `parts` pieces of whole lines (each but the last ends
/// with a line end).
fn split_lines(block: &[u8], parts: usize) -> Vec<&[u8]> {
    // Parts below this are not worth a task.
    const MIN_PART: usize = 1 << 16;
    let size = (block.len() / parts.max(1)).max(MIN_PART);
    let mut out = Vec::with_capacity(parts + 1);
    let mut rest = block;
    while rest.len() > size {
        match rest[size..].iter().position(|&b| b == b'\n') {
            Some(i) => {
                let (head, tail) = rest.split_at(size + i + 1);
                out.push(head);
                rest = tail;
            }
            None => break,
        }
    }
    if !rest.is_empty() {
        out.push(rest);
    }
    out
}

fn reserve(lt: &mut Lumitexels, rows: usize) {
    lt.image.reserve(rows);
    lt.w_i.reserve(rows);
    lt.w_o.reserve(rows);
    lt.cos_i.reserve(rows);
    lt.cos_o.reserve(rows);
    lt.cos_io.reserve(rows);
    lt.r.reserve(rows);
}

fn append(lt: &mut Lumitexels, part: &Lumitexels) {
    lt.image.extend_from_slice(&part.image);
    lt.w_i.extend_from_slice(&part.w_i);
    lt.w_o.extend_from_slice(&part.w_o);
    lt.cos_i.extend_from_slice(&part.cos_i);
    lt.cos_o.extend_from_slice(&part.cos_o);
    lt.cos_io.extend_from_slice(&part.cos_io);
    lt.r.extend_from_slice(&part.r);
}

fn parse_part(part: &[u8]) -> Part {
    let ends = memchr::memchr_iter(b'\n', part).count();
    let lines = ends + usize::from(part.last().is_some_and(|&b| b != b'\n'));
    let mut out = Part {
        samples: Lumitexels::default(),
        counts: Counts::default(),
        lines,
        error: None,
    };
    let mut start = 0;
    for i in 0..lines {
        let end = memchr::memchr(b'\n', &part[start..]).map_or(part.len(), |e| start + e);
        match parse_line(&part[start..end]) {
            Ok(None) => {}
            Ok(Some(v)) => {
                if let Some(row) = check_row(v, &mut out.counts) {
                    push_row(&mut out.samples, &row);
                }
            }
            Err(problem) => {
                out.error = Some((i, problem));
                break;
            }
        }
        start = end + 1;
    }
    out
}

/// The whitespace `str::trim` removes, for ASCII bytes.
fn is_space(b: u8) -> bool {
    b.is_ascii_whitespace() || b == 0x0b
}

fn trim_start(mut field: &[u8]) -> &[u8] {
    while let [b, rest @ ..] = field {
        if !is_space(*b) {
            break;
        }
        field = rest;
    }
    field
}

fn trim(field: &[u8]) -> &[u8] {
    let start = field
        .iter()
        .position(|&b| !is_space(b))
        .unwrap_or(field.len());
    let end = field
        .iter()
        .rposition(|&b| !is_space(b))
        .map_or(start, |i| i + 1);
    &field[start..end]
}

/// A number as Rust's `f64::from_str` reads it (the same grammar, correctly rounded):
/// `fast_float2` on the bytes, with the standard parser as the fallback for anything it
/// refuses, so no spelling the line-by-line reader took is refused.
pub fn parse_number(field: &[u8]) -> Option<f64> {
    match fast_float2::parse::<f64, _>(field) {
        Ok(v) => Some(v),
        Err(_) => std::str::from_utf8(field).ok()?.parse().ok(),
    }
}

/// One line's nine numbers; None for a blank line; the problem for a bad one.
fn parse_line(line: &[u8]) -> Result<Option<[f64; 9]>, String> {
    match parse_line_fast(line) {
        Some(v) => Ok(Some(v)),
        None => parse_line_reference(line),
    }
}

/// The common line, in one pass: nine numbers between optional spaces, separated by
/// commas. None for anything else (a blank line, a bad field, non-ASCII text), which
/// [`parse_line_reference`] then reads and names.
fn parse_line_fast(line: &[u8]) -> Option<[f64; 9]> {
    let mut v = [0.0f64; 9];
    let mut rest = line;
    for (k, value) in v.iter_mut().enumerate() {
        rest = trim_start(rest);
        let (x, used) = fast_float2::parse_partial::<f64, _>(rest).ok()?;
        *value = x;
        rest = trim_start(&rest[used..]);
        if k < 8 {
            rest = rest.strip_prefix(b",")?;
        }
    }
    rest.is_empty().then_some(v)
}

/// The line as `str::split(',')` and `str::trim` read it: fields left to right, the
/// first that is not a number named before the count is checked.
fn parse_line_reference(line: &[u8]) -> Result<Option<[f64; 9]>, String> {
    if !line.is_ascii() {
        return parse_line_text(line);
    }
    if line.iter().all(|&b| is_space(b)) {
        return Ok(None);
    }
    let mut v = [0.0f64; 9];
    let mut count = 0;
    for field in line.split(|&b| b == b',') {
        if count < 9 {
            let field = trim(field);
            v[count] = parse_number(field).ok_or_else(|| {
                format!(
                    "field {} (\"{}\") is not a number",
                    count + 1,
                    String::from_utf8_lossy(field)
                )
            })?;
        }
        count += 1;
    }
    if count != 9 {
        return Err(format!("{count} fields, expected 9 ({CSV_HEADER})"));
    }
    Ok(Some(v))
}

/// A line with non-ASCII bytes: as text, trimmed of Unicode whitespace.
fn parse_line_text(line: &[u8]) -> Result<Option<[f64; 9]>, String> {
    let line = std::str::from_utf8(line).map_err(|e| format!("not UTF-8 text ({e})"))?;
    if line.trim().is_empty() {
        return Ok(None);
    }
    let mut v = [0.0f64; 9];
    let mut count = 0;
    for field in line.split(',') {
        if count < 9 {
            let field = field.trim();
            v[count] = field
                .parse()
                .map_err(|_| format!("field {} (\"{field}\") is not a number", count + 1))?;
        }
        count += 1;
    }
    if count != 9 {
        return Err(format!("{count} fields, expected 9 ({CSV_HEADER})"));
    }
    Ok(Some(v))
}

/// A row's (w_i, w_o, rgb) with the directions normalised, or None when it is skipped
/// (and counted).
fn check_row(v: [f64; 9], counts: &mut Counts) -> Option<([f64; 3], [f64; 3], [f64; 3])> {
    if !v.iter().all(|x| x.is_finite()) {
        counts.non_finite += 1;
        return None;
    }
    let rgb = [v[6], v[7], v[8]];
    if rgb.iter().any(|r| !(0.0..=MAX_R).contains(r)) {
        counts.degenerate += 1;
        return None;
    }
    let length = |d: [f64; 3]| {
        // The sum of squares where it can neither underflow nor overflow (a direction
        // written to 9 digits is near unit length); hypot, five times slower, for tiny
        // or huge components, which must not become a zero or infinite length.
        let s = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        if (1e-200..1e200).contains(&s) {
            s.sqrt()
        } else {
            d[0].hypot(d[1]).hypot(d[2])
        }
    };
    let (li, lo) = (length([v[0], v[1], v[2]]), length([v[3], v[4], v[5]]));
    if !(li.is_normal() && lo.is_normal()) {
        counts.degenerate += 1;
        return None;
    }
    counts.renormalised +=
        usize::from((li - 1.0).abs() > 1e-3) + usize::from((lo - 1.0).abs() > 1e-3);
    let wi = [v[0] / li, v[1] / li, v[2] / li];
    let wo = [v[3] / lo, v[4] / lo, v[5] / lo];
    if !(wi[2] > 0.0 && wo[2] > 0.0) {
        counts.below += 1;
        return None;
    }
    if wi[2] * wo[2] < MIN_COS_PRODUCT {
        counts.degenerate += 1;
        return None;
    }
    Some((wi, wo, rgb))
}

/// Write a samples CSV (atomically).
pub fn write_samples_csv(
    path: &Path,
    rows: &[([f64; 3], [f64; 3], [f64; 3])],
) -> Result<(), crate::io::error::ExportError> {
    let mut out = Vec::with_capacity(rows.len() * 100);
    writeln!(out, "{CSV_HEADER}").expect("in memory");
    for (wi, wo, rgb) in rows {
        writeln!(
            out,
            "{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9e},{:.9e},{:.9e}",
            wi[0], wi[1], wi[2], wo[0], wo[1], wo[2], rgb[0], rgb[1], rgb[2]
        )
        .expect("in memory");
    }
    crate::io::atomic::write_atomic(path, &out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the line-by-line reader took: `str::trim`, then `f64::from_str`.
    fn std_number(field: &str) -> Option<f64> {
        field.trim().parse().ok()
    }

    fn same(a: Option<f64>, b: Option<f64>) -> bool {
        match (a, b) {
            (Some(x), Some(y)) => x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()),
            (None, None) => true,
            _ => false,
        }
    }

    /// Spellings the standard parser takes or refuses: exponents, signs, inf/nan,
    /// missing digits, hexadecimal, separators.
    const SPELLINGS: &[&str] = &[
        "0",
        "-0",
        "+0",
        "1",
        "+1",
        "-1",
        "1.",
        ".5",
        "-.5",
        "+.5e3",
        "1e5",
        "1E5",
        "1e+5",
        "1e-5",
        "1E-05",
        "-2.5e-3",
        "1e308",
        "1e309",
        "-1e309",
        "1e-320",
        "4.9e-324",
        "2.2250738585072014e-308",
        "0.1",
        "0.30000000000000004",
        "123456789012345678901234567890",
        "inf",
        "+inf",
        "-inf",
        "Inf",
        "INF",
        "infinity",
        "-Infinity",
        "INFINITY",
        "nan",
        "NaN",
        "-nan",
        "+NaN",
        "infin",
        "nana",
        "1e",
        "1e+",
        "e5",
        ".",
        "-",
        "+",
        "",
        " ",
        "1..2",
        "1.2.3",
        "0x10",
        "1_000",
        "1,5",
        "1 2",
        "--1",
        "+-1",
        "1e5.5",
        "١",
        "NaN(1)",
        " 7 ",
        "\t-3.25e2\r",
        "0.000000001",
        "9.999999999e-1",
    ];

    #[test]
    fn numbers_read_as_the_standard_parser_reads_them() {
        for s in SPELLINGS {
            let t = s.trim();
            assert!(
                same(parse_number(t.as_bytes()), std_number(s)),
                "{s:?}: {:?} against {:?}",
                parse_number(t.as_bytes()),
                std_number(s)
            );
        }
    }

    /// Random strings over the characters numbers are made of: the one-pass line reader
    /// takes exactly what the reference reader takes, with the same values.
    #[test]
    fn one_pass_lines_agree_with_the_reference_on_random_fields() {
        use rand::{Rng, SeedableRng};
        let alphabet: Vec<char> = "0123456789.eE+-infatyINFATY ,\t".chars().collect();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(20);
        let mut taken = 0;
        for _ in 0..200_000 {
            // Eight well-formed fields and one random one somewhere.
            let at = rng.random_range(0..9);
            let mut fields: Vec<String> = (0..9)
                .map(|k| format!("{}", 0.1 * k as f64 + 0.05))
                .collect();
            let len = rng.random_range(0..8);
            fields[at] = (0..len)
                .map(|_| alphabet[rng.random_range(0..alphabet.len())])
                .collect();
            let line = fields.join(",");
            let fast = parse_line_fast(line.as_bytes());
            let reference = parse_line_reference(line.as_bytes());
            if let Some(v) = fast {
                taken += 1;
                let r = reference
                    .clone()
                    .unwrap_or_else(|e| panic!("{line:?}: fast {v:?}, reference {e}"))
                    .expect("not blank");
                for k in 0..9 {
                    assert!(same(Some(v[k]), Some(r[k])), "{line:?} field {k}");
                }
            }
            // The reference is the old reader: std parsing of split, trimmed fields.
            let old: Result<Vec<f64>, ()> = line
                .split(',')
                .take(9)
                .map(|f| std_number(f).ok_or(()))
                .collect();
            let old_ok = old.is_ok() && line.split(',').count() == 9;
            assert_eq!(reference.is_ok(), old_ok, "{line:?}: {reference:?}");
            if let (Ok(Some(r)), Ok(o)) = (&reference, &old) {
                for k in 0..9 {
                    assert!(same(Some(r[k]), Some(o[k])), "{line:?} field {k}");
                }
            }
        }
        // The random field is often a number or empty: both paths were exercised.
        assert!(taken > 1000, "{taken}");
    }

    #[test]
    fn bad_lines_are_named_field_first_then_count() {
        let e = |l: &str| parse_line(l.as_bytes()).unwrap_err();
        assert_eq!(e("1,x,1,1,1,1,1,1,1"), "field 2 (\"x\") is not a number");
        // Fields past the ninth are not read: the count is named.
        assert_eq!(
            e("1,2,3,4,5,6,7,8,9,x,11").as_str(),
            "11 fields, expected 9 (wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b)"
        );
        assert_eq!(e("1,2,,4,5,6,7,8,9,10"), "field 3 (\"\") is not a number");
        assert_eq!(
            e("1,2,3,4,5,6,7,8"),
            format!("8 fields, expected 9 ({CSV_HEADER})")
        );
        assert_eq!(
            e("1,2,3,4,5,6,7,8,9,"),
            format!("10 fields, expected 9 ({CSV_HEADER})")
        );
        assert_eq!(
            e("1,2,3,4,5,6,7,8,9 9"),
            "field 9 (\"9 9\") is not a number"
        );
        assert!(e("1,2,3,4,5,6,7,8,\u{fffd}\u{ff}").starts_with("field 9"));
        assert!(parse_line(b"1,2,3,4,5,6,7,8,\xff")
            .unwrap_err()
            .contains("not UTF-8"));
        // Blank lines, with any whitespace `str::trim` removes: None.
        for blank in ["", " ", "\t\r", "\x0b\x0c", "\u{a0}\u{2003}"] {
            assert_eq!(parse_line(blank.as_bytes()), Ok(None), "{blank:?}");
        }
        // Unicode spaces around a number are trimmed, as before.
        assert_eq!(
            parse_line("\u{a0}1,2,3,4,5,6,7,8,9\u{2003}".as_bytes())
                .unwrap()
                .unwrap()[0],
            1.0
        );
    }

    #[test]
    fn parts_are_whole_lines_and_count_every_line() {
        let text: String = (0..50_000)
            .map(|i| format!("{i},1,1,0,0,1,1,1,1\n"))
            .collect();
        let bytes = text.as_bytes();
        let parts = split_lines(&bytes[..bytes.len() - 1], 7);
        assert!(parts.len() > 1, "{}", parts.len());
        assert_eq!(parts.concat(), &bytes[..bytes.len() - 1]);
        for p in &parts[..parts.len() - 1] {
            assert_eq!(p.last(), Some(&b'\n'));
        }
        let lines: usize = parts.iter().map(|p| parse_part(p).lines).sum();
        assert_eq!(lines, 50_000);
    }
}
