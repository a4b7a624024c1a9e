//! Writing outputs: every file goes to a temporary file beside its target and is renamed
//! into place, so a crash never leaves a half-written result.

use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{path}: cannot write: {source}", path = .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot encode EXR: {source}", path = .path.display())]
    Exr {
        path: PathBuf,
        #[source]
        source: exr::error::Error,
    },
    #[error("{path}: cannot encode PNG: {source}", path = .path.display())]
    Png {
        path: PathBuf,
        #[source]
        source: png::EncodingError,
    },
    #[error("{path}: cannot encode JSON: {source}", path = .path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Write `bytes` to `path` atomically (temp file in the same folder, fsync, rename).
/// Creates missing parent folders.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).map_err(io_err(path))?;
    let mut tmp = tempfile::Builder::new()
        .prefix(".lumifit-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(io_err(path))?;
    tmp.write_all(bytes).map_err(io_err(path))?;
    tmp.as_file().sync_all().map_err(io_err(path))?;
    tmp.persist(path).map_err(|e| ExportError::Io {
        path: path.to_path_buf(),
        source: e.error,
    })?;
    Ok(())
}

/// Serialise as pretty JSON, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), ExportError> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|source| ExportError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Write a float EXR with the named channels, each `width * height` values in row-major
/// order with row 0 at the top.
pub fn write_exr_channels(
    path: &Path,
    width: usize,
    height: usize,
    channels: &[(&str, &[f32])],
) -> Result<(), ExportError> {
    use exr::prelude::*;
    let list: Vec<AnyChannel<FlatSamples>> = channels
        .iter()
        .map(|(name, data)| {
            assert_eq!(
                data.len(),
                width * height,
                "channel {name} has the wrong length"
            );
            AnyChannel::new(*name, FlatSamples::F32(data.to_vec()))
        })
        .collect();
    let layer = Layer::new(
        (width, height),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(list)),
    );
    let image = Image::from_layer(layer);
    let mut buf = std::io::Cursor::new(Vec::new());
    image
        .write()
        .to_buffered(&mut buf)
        .map_err(|source| ExportError::Exr {
            path: path.to_path_buf(),
            source,
        })?;
    write_atomic(path, buf.get_ref())
}

/// Write an RGB float EXR (channels R, G, B) from interleaved pixels, row 0 at the top.
pub fn write_exr_rgb(
    path: &Path,
    width: usize,
    height: usize,
    rgb: &[[f32; 3]],
) -> Result<(), ExportError> {
    let split = |c: usize| rgb.iter().map(|p| p[c]).collect::<Vec<f32>>();
    let (r, g, b) = (split(0), split(1), split(2));
    write_exr_channels(path, width, height, &[("R", &r), ("G", &g), ("B", &b)])
}

/// Read named float channels of an EXR written by [`write_exr_channels`] (or any EXR):
/// (width, height, channels in the order asked). Missing channels are an error.
pub fn read_exr_channels(
    path: &Path,
    names: &[&str],
) -> Result<(usize, usize, Vec<Vec<f32>>), crate::scan::ScanError> {
    use exr::prelude::*;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|source| crate::scan::ScanError::Exr {
            path: path.to_path_buf(),
            source,
        })?;
    let layer = &image.layer_data;
    let mut out = Vec::with_capacity(names.len());
    for name in names {
        let c = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name.eq(name))
            .ok_or_else(|| crate::scan::ScanError::Invalid {
                path: path.to_path_buf(),
                problem: format!("EXR has no channel {name}"),
            })?;
        out.push(c.sample_data.values_as_f32().collect());
    }
    Ok((layer.size.0, layer.size.1, out))
}

/// Names of all channels of an EXR's first layer, sorted as stored.
pub fn exr_channel_names(path: &Path) -> Result<Vec<String>, crate::scan::ScanError> {
    let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|source| {
        crate::scan::ScanError::Exr {
            path: path.to_path_buf(),
            source,
        }
    })?;
    Ok(meta
        .headers
        .first()
        .map(|h| h.channels.list.iter().map(|c| c.name.to_string()).collect())
        .unwrap_or_default())
}

/// An 8-bit RGB picture.
#[derive(Clone, Debug)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[u8; 3]>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        RgbImage {
            width,
            height,
            pixels: vec![fill; width * height],
        }
    }

    #[inline]
    pub fn put(&mut self, x: i64, y: i64, colour: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            self.pixels[y as usize * self.width + x as usize] = colour;
        }
    }

    /// Nearest-neighbour enlargement, so small maps are readable.
    pub fn upscale(&self, factor: usize) -> RgbImage {
        let mut out = RgbImage::new(self.width * factor, self.height * factor, [0; 3]);
        for y in 0..out.height {
            for x in 0..out.width {
                out.pixels[y * out.width + x] = self.pixels[(y / factor) * self.width + x / factor];
            }
        }
        out
    }

    /// Side by side, with a small gap.
    pub fn beside(&self, other: &RgbImage) -> RgbImage {
        let gap = 4;
        let h = self.height.max(other.height);
        let mut out = RgbImage::new(self.width + gap + other.width, h, [32; 3]);
        for y in 0..self.height {
            for x in 0..self.width {
                out.pixels[y * out.width + x] = self.pixels[y * self.width + x];
            }
        }
        for y in 0..other.height {
            for x in 0..other.width {
                out.pixels[y * out.width + self.width + gap + x] =
                    other.pixels[y * other.width + x];
            }
        }
        out
    }

    pub fn write_png(&self, path: &Path) -> Result<(), ExportError> {
        let mut bytes = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut bytes, self.width as u32, self.height as u32);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let png_err = |source| ExportError::Png {
                path: path.to_path_buf(),
                source,
            };
            let mut writer = encoder.write_header().map_err(png_err)?;
            writer
                .write_image_data(bytemuck::cast_slice(&self.pixels))
                .map_err(|source| ExportError::Png {
                    path: path.to_path_buf(),
                    source,
                })?;
        }
        write_atomic(path, &bytes)
    }
}

/// Linear → sRGB-encoded 8 bit.
pub fn srgb8(linear: f32) -> u8 {
    let v = linear.clamp(0.0, 1.0);
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// Tone-map HDR radiance for display: scale so the 99th percentile of the non-zero
/// luminance maps to 0.9, then sRGB.
pub fn tonemap(width: usize, height: usize, rgb: &[[f32; 3]]) -> RgbImage {
    tonemap_scaled(width, height, rgb, exposure(rgb))
}

/// Linear radiance times `scale`, sRGB-encoded (share one scale to compare images).
pub fn tonemap_scaled(width: usize, height: usize, rgb: &[[f32; 3]], scale: f32) -> RgbImage {
    RgbImage {
        width,
        height,
        pixels: rgb.iter().map(|p| p.map(|v| srgb8(v * scale))).collect(),
    }
}

/// The scale [`tonemap`] uses.
pub fn exposure(rgb: &[[f32; 3]]) -> f32 {
    let mut lum: Vec<f32> = rgb
        .iter()
        .map(|p| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2])
        .filter(|l| *l > 0.0 && l.is_finite())
        .collect();
    let scale = if lum.is_empty() {
        1.0
    } else {
        let k = ((lum.len() as f32 * 0.99) as usize).min(lum.len() - 1);
        let (_, p99, _) = lum.select_nth_unstable_by(k, f32::total_cmp);
        0.9 / p99.max(1e-12)
    };
    scale
}

/// A perceptually ordered colour map (a coarse viridis), t in [0, 1].
pub fn viridis(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 6] = [
        [68.0, 1.0, 84.0],
        [65.0, 68.0, 135.0],
        [42.0, 120.0, 142.0],
        [34.0, 168.0, 132.0],
        [122.0, 209.0, 81.0],
        [253.0, 231.0, 37.0],
    ];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (t as usize).min(STOPS.len() - 2);
    let f = t - i as f32;
    [0, 1, 2].map(|c| (STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exr_round_trip_keeps_channels_and_row_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.exr");
        let (w, h) = (3, 2);
        let w0: Vec<f32> = (0..6).map(|i| i as f32).collect();
        let w1: Vec<f32> = (0..6).map(|i| -(i as f32) * 0.5).collect();
        write_exr_channels(&path, w, h, &[("w0", &w0), ("w1", &w1)]).unwrap();
        let (rw, rh, ch) = read_exr_channels(&path, &["w1", "w0"]).unwrap();
        assert_eq!((rw, rh), (w, h));
        assert_eq!(ch[0], w1);
        assert_eq!(ch[1], w0);
        // No temp files left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }
}
