//! Exposure brackets made from a scan's linear EXR photographs through a known camera
//! response (`synth --brackets 8|16`): what `lumifit hdr` must merge back.

use std::path::{Path, PathBuf};

use crate::io::brackets::{
    write_bracket_jpeg, write_bracket_png, write_bracket_tiff, Bracket, BracketFile, BracketsFile,
    PhotographBrackets, BRACKETS_FORMAT,
};
use crate::io::error::Error;
use crate::io::scan::Scan;

/// The known response of the synthetic camera: 8-bit brackets go through a gamma of
/// 1/2.2 (a JPEG-like curve the merge must recover), 16-bit ones are linear (developed
/// from RAW); both clip at `E t = 1`.
pub fn synthetic_level(exposure: f64, bits: u32) -> u16 {
    let x = exposure.clamp(0.0, 1.0);
    if bits == 8 {
        (255.0 * x.powf(1.0 / 2.2)).round() as u16
    } else {
        (65535.0 * x).round() as u16
    }
}

/// Exposures of the brackets: `count` times, `ratio` apart, the shortest putting the
/// brightest pixel of all photographs at 90% of full scale (of `E t`).
pub fn exposures(brightest: f64, count: usize, ratio: f64) -> Vec<f64> {
    let shortest = 0.9 / brightest.max(f64::MIN_POSITIVE);
    (0..count)
        .map(|k| shortest * ratio.powi(k as i32))
        .collect()
}

/// File formats of synthetic brackets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BracketFormat {
    Png,
    /// Uncompressed TIFF.
    Tiff,
    /// JPEG of this quality (1–100; 4:4:4 from 90 up), its exposure time in EXIF only
    /// (the sidecar omits it).
    Jpeg(u8),
}

impl BracketFormat {
    pub fn parse(s: &str) -> Option<BracketFormat> {
        match s {
            "png" => Some(BracketFormat::Png),
            "tiff" => Some(BracketFormat::Tiff),
            "jpeg" => Some(BracketFormat::Jpeg(JPEG_QUALITY)),
            _ => None,
        }
    }
    fn extension(self) -> &'static str {
        match self {
            BracketFormat::Png => "png",
            BracketFormat::Tiff => "tif",
            BracketFormat::Jpeg(_) => "jpg",
        }
    }
}

/// Default JPEG quality of synthetic brackets.
pub const JPEG_QUALITY: u8 = 95;

/// Write `count` brackets of every photograph of the scan at `scan_dir` into `out`
/// (`<stem>_e<k>.png`, `.tif` or `.jpg`) and the sidecar `out/brackets.json` (outputs
/// named as the scan's image entries). Returns the sidecar's path. JPEG is 8-bit only.
pub fn write_brackets(
    scan_dir: &Path,
    out: &Path,
    bits: u32,
    count: usize,
    ratio: f64,
    format: BracketFormat,
) -> Result<PathBuf, Error> {
    let scan = Scan::load(scan_dir, Default::default())?;
    let mut brightest = 0.0f64;
    for k in 0..scan.images.len() {
        let photo = scan.load_photo(k)?;
        for p in &photo.rgb {
            brightest = brightest.max(p.iter().fold(0.0f32, |m, v| m.max(*v)) as f64);
        }
    }
    let times = exposures(brightest, count, ratio);
    let max_level = if bits == 8 { 255 } else { 65535 };
    let mut photographs = Vec::with_capacity(scan.images.len());
    for (k, entry) in scan.images.iter().enumerate() {
        let photo = scan.load_photo(k)?;
        let stem = crate::io::import::stem(&entry.name);
        let mut brackets = Vec::with_capacity(count);
        for (j, &t) in times.iter().enumerate() {
            let file = format!("{stem}_e{j}.{}", format.extension());
            let bracket = Bracket {
                exposure: t,
                width: photo.width,
                height: photo.height,
                max_level,
                pixels: photo
                    .rgb
                    .iter()
                    .map(|p| p.map(|v| synthetic_level(v as f64 * t, bits)))
                    .collect(),
            };
            let path = out.join(&file);
            let exposure = match format {
                BracketFormat::Png => {
                    write_bracket_png(&path, &bracket)?;
                    Some(t)
                }
                BracketFormat::Tiff => {
                    write_bracket_tiff(&path, &bracket)?;
                    Some(t)
                }
                BracketFormat::Jpeg(quality) => {
                    write_bracket_jpeg(&path, &bracket, quality)?;
                    None
                }
            };
            brackets.push(BracketFile { file, exposure });
        }
        photographs.push(PhotographBrackets {
            out: entry.name.clone(),
            brackets,
        });
    }
    let sidecar = out.join("brackets.json");
    crate::io::atomic::write_json(
        &sidecar,
        &BracketsFile {
            format: BRACKETS_FORMAT.into(),
            response: None,
            photographs,
        },
    )?;
    Ok(sidecar)
}
