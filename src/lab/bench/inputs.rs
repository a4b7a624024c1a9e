//! `bench inputs`: how fast the inputs are read. A samples CSV (`fit-samples`' reader,
//! best of `repeat`) and a scan's photographs (scan.json and headers, then every
//! photograph decoded: one at a time, and in parallel batches as the CPU resampler
//! decodes them).

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};

use crate::io::samples_csv::read_samples_csv;
use crate::io::scan::{Scan, ScanLoadOptions};

/// Best wall time of `repeat` runs of `f` (its last result kept).
fn best_of<T>(repeat: usize, mut f: impl FnMut() -> Result<T>) -> Result<(f64, T)> {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        let v = f()?;
        best = best.min(t.elapsed().as_secs_f64());
        last = Some(v);
    }
    Ok((best, last.expect("at least one run")))
}

/// `bench inputs --csv FILE`: rows, seconds and MB/s of the samples CSV reader.
pub fn read_samples(csv: &Path, repeat: usize, out: &mut dyn Write) -> Result<()> {
    let bytes = std::fs::metadata(csv)
        .with_context(|| format!("{}", csv.display()))?
        .len();
    let (seconds, set) = best_of(repeat, || Ok(read_samples_csv(csv)?))?;
    writeln!(
        out,
        "samples csv {}: {} rows ({:.1} MB) read in {:.3} s ({:.0} MB/s, best of {repeat})",
        csv.display(),
        set.rows,
        bytes as f64 / 1e6,
        seconds,
        bytes as f64 / 1e6 / seconds
    )?;
    Ok(())
}

/// `bench inputs --scan DIR`: scan.json and headers, then every photograph decoded one
/// at a time (what the CPU resampler did before it decoded in batches).
pub fn load_scan(scan: &Path, repeat: usize, out: &mut dyn Write) -> Result<()> {
    let (load, scan) = best_of(repeat, || Ok(Scan::load(scan, ScanLoadOptions::default())?))?;
    let n = scan.images.len();
    let (serial, pixels) = best_of(repeat, || {
        let mut pixels = 0usize;
        for k in 0..n {
            pixels += scan.load_photo(k)?.rgb.len();
        }
        Ok(pixels)
    })?;
    // As the CPU resampler decodes them: as many at a time as there are threads.
    let batch = rayon::current_num_threads().max(1);
    let (parallel, pixels_parallel) = best_of(repeat, || {
        let mut pixels = 0usize;
        for start in (0..n).step_by(batch) {
            let photos = scan.load_photos(start..(start + batch).min(n))?;
            pixels += photos.iter().map(|p| p.rgb.len()).sum::<usize>();
        }
        Ok(pixels)
    })?;
    anyhow::ensure!(pixels == pixels_parallel, "the two reads differ");
    writeln!(
        out,
        "scan {}: {n} photographs ({:.1} Mpixel): scan.json and headers {:.3} s; decoded one at a time {:.3} s, {batch} at a time in parallel {:.3} s ({:.2}x) (best of {repeat})",
        scan.dir.display(),
        pixels as f64 / 1e6,
        load,
        serial,
        parallel,
        serial / parallel
    )?;
    Ok(())
}
