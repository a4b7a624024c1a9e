//! Exposure brackets on disk for `lumifit hdr`: the sidecar JSON that lists each
//! photograph's brackets and exposure times, 8- and 16-bit PNG and TIFF and 8-bit JPEG
//! reading (every size checked against [`crate::io::limits`] from the header, before
//! the pixels are decoded), exposure times from EXIF where the sidecar gives none, and
//! the 8-bit masks of pixels saturated in every bracket.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::io::error::{ExportError, ScanError};

/// One bracket: a photograph at exposure time `exposure` (seconds), RGB levels in
/// `0..=max_level` (255 for 8-bit, 65535 for 16-bit), row by row.
#[derive(Clone, Debug)]
pub struct Bracket {
    pub exposure: f64,
    pub width: usize,
    pub height: usize,
    pub max_level: u16,
    pub pixels: Vec<[u16; 3]>,
}

pub const BRACKETS_FORMAT: &str = "lumifit-brackets/1";

/// The sidecar: `{"format": "lumifit-brackets/1", "response": "recover"|"linear",
/// "photographs": [{"out": "images/x.exr", "brackets": [{"file": "x_0.png",
/// "exposure": 0.01}, ...]}, ...]}`. Bracket files are relative to the sidecar's folder,
/// `out` to the scan's.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BracketsFile {
    pub format: String,
    /// "recover" (Debevec–Malik, 8-bit) or "linear"; default: recover for 8-bit
    /// brackets, linear for 16-bit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub response: Option<String>,
    pub photographs: Vec<PhotographBrackets>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhotographBrackets {
    pub out: String,
    pub brackets: Vec<BracketFile>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BracketFile {
    pub file: String,
    /// Exposure time, seconds; absent: the file's EXIF `ExposureTime`. Given, it
    /// overrides the EXIF (a camera's EXIF rounds times, e.g. 1/3 s for 0.3125 s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure: Option<f64>,
}

/// Where a bracket's exposure time came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ExposureSource {
    Sidecar,
    Exif,
}

/// A bracket of any supported format (by extension: `.png`, `.tif`/`.tiff`,
/// `.jpg`/`.jpeg`), its exposure the sidecar's `exposure` or else the file's EXIF.
pub fn read_bracket(
    path: &Path,
    exposure: Option<f64>,
) -> Result<(Bracket, ExposureSource), ScanError> {
    let (exposure, source) = match exposure {
        Some(t) => (t, ExposureSource::Sidecar),
        None => (exif_exposure(path)?, ExposureSource::Exif),
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let bracket = match ext.as_str() {
        "png" => read_bracket_png(path, exposure)?,
        "tif" | "tiff" => read_bracket_tiff(path, exposure)?,
        "jpg" | "jpeg" => read_bracket_jpeg(path, exposure)?,
        _ => {
            return Err(ScanError::Invalid {
                path: path.to_path_buf(),
                problem: format!(
                    "bracket format \"{ext}\" is not supported (PNG, TIFF or JPEG: .png, .tif, .tiff, .jpg, .jpeg)"
                ),
            })
        }
    };
    Ok((bracket, source))
}

/// The EXIF `ExposureTime` (seconds) of a JPEG, TIFF or PNG, or an error saying that
/// neither the sidecar nor the file gives one.
pub fn exif_exposure(path: &Path) -> Result<f64, ScanError> {
    let invalid = |problem: String| ScanError::Invalid {
        path: path.to_path_buf(),
        problem,
    };
    let file = std::fs::File::open(path).map_err(|source| ScanError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let exif = exif::Reader::new()
        .read_from_container(&mut std::io::BufReader::new(file))
        .map_err(|e| {
            invalid(format!(
                "the sidecar gives no exposure and the file's EXIF cannot be read ({e})"
            ))
        })?;
    let field = exif
        .get_field(exif::Tag::ExposureTime, exif::In::PRIMARY)
        .ok_or_else(|| {
            invalid("the sidecar gives no exposure and the file's EXIF has no ExposureTime".into())
        })?;
    let t = match &field.value {
        exif::Value::Rational(v) if !v.is_empty() => v[0].to_f64(),
        exif::Value::SRational(v) if !v.is_empty() => v[0].to_f64(),
        _ => f64::NAN,
    };
    if !(t.is_finite() && t > 0.0) {
        return Err(invalid(format!(
            "EXIF ExposureTime {} is not a positive time",
            field.display_value()
        )));
    }
    Ok(t)
}

/// Refuse an image too large to read, from its header's size.
fn check_size(path: &Path, width: u64, height: u64) -> Result<(), ScanError> {
    match crate::io::limits::image_too_large(width, height) {
        Some(problem) => Err(ScanError::Invalid {
            path: path.to_path_buf(),
            problem,
        }),
        None => Ok(()),
    }
}

/// Gray or RGB levels, with or without alpha (dropped), as RGB.
fn to_rgb(levels: &[u16], channels: usize, w: usize, h: usize) -> Vec<[u16; 3]> {
    (0..w * h)
        .map(|p| {
            let base = p * channels;
            if channels < 3 {
                [levels[base]; 3]
            } else {
                [levels[base], levels[base + 1], levels[base + 2]]
            }
        })
        .collect()
}

/// An 8- or 16-bit TIFF (gray or RGB, with or without alpha; any compression the `tiff`
/// crate decodes) as a bracket.
pub fn read_bracket_tiff(path: &Path, exposure: f64) -> Result<Bracket, ScanError> {
    let invalid = |problem: String| ScanError::Invalid {
        path: path.to_path_buf(),
        problem,
    };
    let file = std::fs::File::open(path).map_err(|source| ScanError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let tiff_err = |e: tiff::TiffError| invalid(format!("cannot read TIFF: {e}"));
    let mut decoder =
        tiff::decoder::Decoder::new(std::io::BufReader::new(file)).map_err(tiff_err)?;
    let (w, h) = decoder.dimensions().map_err(tiff_err)?;
    check_size(path, w as u64, h as u64)?;
    // The size is within the limits: let the decoder allocate that much and no more.
    let mut limits = tiff::decoder::Limits::default();
    limits.decoding_buffer_size = (w as usize * h as usize * 4 * 2).max(1 << 20);
    let mut decoder = decoder.with_limits(limits);
    let (channels, bits) = match decoder.colortype().map_err(tiff_err)? {
        tiff::ColorType::Gray(b) => (1, b),
        tiff::ColorType::GrayA(b) => (2, b),
        tiff::ColorType::RGB(b) => (3, b),
        tiff::ColorType::RGBA(b) => (4, b),
        other => {
            return Err(invalid(format!(
                "TIFF colour type {other:?} is not supported (gray or RGB, 8 or 16 bits)"
            )))
        }
    };
    let levels: Vec<u16> = match decoder.read_image().map_err(tiff_err)? {
        tiff::decoder::DecodingResult::U8(v) if bits == 8 => v.into_iter().map(u16::from).collect(),
        tiff::decoder::DecodingResult::U16(v) if bits == 16 => v,
        _ => {
            return Err(invalid(format!(
                "{bits}-bit TIFF samples are not supported (8 or 16 bits)"
            )))
        }
    };
    let (w, h) = (w as usize, h as usize);
    if levels.len() < w * h * channels {
        return Err(invalid("TIFF holds fewer samples than its size".into()));
    }
    Ok(Bracket {
        exposure,
        width: w,
        height: h,
        max_level: if bits == 16 { 65535 } else { 255 },
        pixels: to_rgb(&levels, channels, w, h),
    })
}

/// An 8-bit baseline or progressive JPEG (gray or RGB) as a bracket. Its levels are the
/// camera's tone curve, which `lumifit hdr` recovers.
pub fn read_bracket_jpeg(path: &Path, exposure: f64) -> Result<Bracket, ScanError> {
    let invalid = |problem: String| ScanError::Invalid {
        path: path.to_path_buf(),
        problem,
    };
    let file = std::fs::File::open(path).map_err(|source| ScanError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut decoder = jpeg_decoder::Decoder::new(std::io::BufReader::new(file));
    decoder
        .read_info()
        .map_err(|e| invalid(format!("cannot read JPEG: {e}")))?;
    let info = decoder
        .info()
        .ok_or_else(|| invalid("cannot read JPEG: no frame header".into()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    check_size(path, w as u64, h as u64)?;
    let channels = match info.pixel_format {
        jpeg_decoder::PixelFormat::L8 => 1,
        jpeg_decoder::PixelFormat::RGB24 => 3,
        other => {
            return Err(invalid(format!(
                "JPEG pixel format {other:?} is not supported (8-bit gray or RGB)"
            )))
        }
    };
    decoder.set_max_decoding_buffer_size((w * h * channels).max(1 << 16));
    let data = decoder
        .decode()
        .map_err(|e| invalid(format!("cannot decode JPEG: {e}")))?;
    if data.len() < w * h * channels {
        return Err(invalid("JPEG holds fewer samples than its size".into()));
    }
    let levels: Vec<u16> = data.into_iter().map(u16::from).collect();
    Ok(Bracket {
        exposure,
        width: w,
        height: h,
        max_level: 255,
        pixels: to_rgb(&levels, channels, w, h),
    })
}

/// Write a bracket as an uncompressed 8- or 16-bit RGB TIFF (the lab's synthetic
/// brackets).
pub fn write_bracket_tiff(path: &Path, bracket: &Bracket) -> Result<(), ExportError> {
    let err = |e: tiff::TiffError| ExportError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    };
    let mut bytes = std::io::Cursor::new(Vec::new());
    {
        let mut encoder = tiff::encoder::TiffEncoder::new(&mut bytes).map_err(err)?;
        let (w, h) = (bracket.width as u32, bracket.height as u32);
        if bracket.max_level > 255 {
            let data: Vec<u16> = bracket.pixels.iter().flatten().copied().collect();
            encoder
                .write_image::<tiff::encoder::colortype::RGB16>(w, h, &data)
                .map_err(err)?;
        } else {
            let data: Vec<u8> = bracket.pixels.iter().flatten().map(|&z| z as u8).collect();
            encoder
                .write_image::<tiff::encoder::colortype::RGB8>(w, h, &data)
                .map_err(err)?;
        }
    }
    crate::io::atomic::write_atomic(path, &bytes.into_inner())
}

/// Write an 8-bit bracket as an RGB JPEG of `quality` (1–100) carrying its exposure
/// time as EXIF `ExposureTime` (the lab's synthetic brackets, as a camera writes them).
pub fn write_bracket_jpeg(path: &Path, bracket: &Bracket, quality: u8) -> Result<(), ExportError> {
    let err = |problem: String| ExportError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(problem),
    };
    let data: Vec<u8> = bracket.pixels.iter().flatten().map(|&z| z as u8).collect();
    // EXIF as cameras store it: a rational of microseconds.
    let field = exif::Field {
        tag: exif::Tag::ExposureTime,
        ifd_num: exif::In::PRIMARY,
        value: exif::Value::Rational(vec![exif::Rational {
            num: (bracket.exposure * 1e6).round() as u32,
            denom: 1_000_000,
        }]),
    };
    let mut tiff_exif = std::io::Cursor::new(Vec::new());
    let mut writer = exif::experimental::Writer::new();
    writer.push_field(&field);
    writer
        .write(&mut tiff_exif, false)
        .map_err(|e| err(format!("cannot write EXIF: {e}")))?;
    let mut app1 = b"Exif\0\0".to_vec();
    app1.extend_from_slice(&tiff_exif.into_inner());
    let mut bytes = Vec::new();
    let mut encoder = jpeg_encoder::Encoder::new(&mut bytes, quality);
    encoder
        .add_app_segment(1, &app1)
        .map_err(|e| err(format!("cannot write EXIF: {e}")))?;
    encoder
        .encode(
            &data,
            bracket.width as u16,
            bracket.height as u16,
            jpeg_encoder::ColorType::Rgb,
        )
        .map_err(|e| err(format!("cannot encode JPEG: {e}")))?;
    crate::io::atomic::write_atomic(path, &bytes)
}

/// Read and check a sidecar; bracket paths are returned resolved.
pub fn read_brackets_file(path: &Path) -> Result<(BracketsFile, PathBuf), ScanError> {
    let text = std::fs::read_to_string(path).map_err(|source| ScanError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file: BracketsFile = serde_json::from_str(&text).map_err(|e| ScanError::Invalid {
        path: path.to_path_buf(),
        problem: format!("malformed brackets file: {e}"),
    })?;
    let invalid = |problem: String| ScanError::Invalid {
        path: path.to_path_buf(),
        problem,
    };
    if file.format != BRACKETS_FORMAT {
        return Err(invalid(format!(
            "format is \"{}\", expected \"{BRACKETS_FORMAT}\"",
            file.format
        )));
    }
    if let Some(r) = &file.response {
        if r != "recover" && r != "linear" {
            return Err(invalid(format!(
                "response \"{r}\" is neither \"recover\" nor \"linear\""
            )));
        }
    }
    if file.photographs.is_empty() {
        return Err(invalid("no photographs listed".into()));
    }
    let dir = path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    Ok((file, dir))
}

/// An 8- or 16-bit PNG (grey, grey+alpha, RGB or RGBA; alpha dropped) as a bracket.
pub fn read_bracket_png(path: &Path, exposure: f64) -> Result<Bracket, ScanError> {
    let png_err = |source| ScanError::Png {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(|source| ScanError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(png_err)?;
    let (hw, hh) = (reader.info().width, reader.info().height);
    check_size(path, hw as u64, hh as u64)?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(png_err)?;
    let (w, h) = (info.width as usize, info.height as usize);
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => 3,
    };
    let sixteen = info.bit_depth == png::BitDepth::Sixteen;
    let bytes = if sixteen { 2 } else { 1 };
    let level = |i: usize| -> u16 {
        if sixteen {
            u16::from_be_bytes([buf[2 * i], buf[2 * i + 1]])
        } else {
            buf[i] as u16
        }
    };
    if info.line_size < w * channels * bytes {
        return Err(ScanError::Invalid {
            path: path.to_path_buf(),
            problem: "PNG rows are shorter than the image".into(),
        });
    }
    let stride = info.line_size / bytes;
    let pixels = (0..w * h)
        .map(|p| {
            let base = (p / w) * stride + (p % w) * channels;
            if channels < 3 {
                let g = level(base);
                [g, g, g]
            } else {
                [level(base), level(base + 1), level(base + 2)]
            }
        })
        .collect();
    Ok(Bracket {
        exposure,
        width: w,
        height: h,
        max_level: if sixteen { 65535 } else { 255 },
        pixels,
    })
}

/// Write an 8-bit or 16-bit RGB PNG of levels (the lab's synthetic brackets).
pub fn write_bracket_png(path: &Path, bracket: &Bracket) -> Result<(), ExportError> {
    let sixteen = bracket.max_level > 255;
    let mut data = Vec::with_capacity(bracket.pixels.len() * 3 * if sixteen { 2 } else { 1 });
    for p in &bracket.pixels {
        for &z in p {
            if sixteen {
                data.extend_from_slice(&z.to_be_bytes());
            } else {
                data.push(z as u8);
            }
        }
    }
    let depth = if sixteen {
        png::BitDepth::Sixteen
    } else {
        png::BitDepth::Eight
    };
    encode_png(
        path,
        bracket.width,
        bracket.height,
        png::ColorType::Rgb,
        depth,
        &data,
    )
}

/// An 8-bit greyscale mask (255 usable, 0 not), as the SPEC's `mask`.
pub fn write_mask_png(
    path: &Path,
    width: usize,
    height: usize,
    usable: &[bool],
) -> Result<(), ExportError> {
    let data: Vec<u8> = usable.iter().map(|&u| if u { 255 } else { 0 }).collect();
    encode_png(
        path,
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &data,
    )
}

fn encode_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), ExportError> {
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, width as u32, height as u32);
        encoder.set_color(color);
        encoder.set_depth(depth);
        let mut writer = encoder.write_header().map_err(|source| ExportError::Png {
            path: path.to_path_buf(),
            source,
        })?;
        writer
            .write_image_data(data)
            .map_err(|source| ExportError::Png {
                path: path.to_path_buf(),
                source,
            })?;
    }
    crate::io::atomic::write_atomic(path, &bytes)
}
