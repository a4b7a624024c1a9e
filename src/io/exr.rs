//! OpenEXR reading and writing: RGB photographs and renders, and named float channels
//! (weights, normals), written atomically.

use std::path::Path;

use crate::io::atomic::write_atomic;
use crate::io::error::{ExportError, ScanError};
use crate::model::photo::{Photo, PixelStatus};

/// Write a float EXR with the named channels, each `width * height` values in row-major
/// order with row 0 at the top.
pub fn write_exr_channels(
    path: &Path,
    width: usize,
    height: usize,
    channels: &[(&str, &[f32])],
) -> Result<(), ExportError> {
    use exr::prelude::*;
    for (name, data) in channels {
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(ExportError::NonFinite {
                path: path.to_path_buf(),
                field: format!(
                    "channel {name}, pixel ({}, {}) = {}",
                    i % width.max(1),
                    i / width.max(1),
                    data[i]
                ),
            });
        }
    }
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
) -> Result<(usize, usize, Vec<Vec<f32>>), crate::io::error::ScanError> {
    use exr::prelude::*;
    // Sizes from the headers before anything is decoded (the decoder allocates what they
    // claim).
    let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|source| {
        crate::io::error::ScanError::Exr {
            path: path.to_path_buf(),
            source,
        }
    })?;
    for h in &meta.headers {
        let (w, hh) = (h.layer_size.0 as u64, h.layer_size.1 as u64);
        if let Some(why) = crate::io::limits::image_too_large(w, hh) {
            return Err(crate::io::error::ScanError::Invalid {
                path: path.to_path_buf(),
                problem: format!("an EXR layer of {why}"),
            });
        }
    }
    let reader = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes();
    // On a rayon worker (photographs decoded in parallel, `Scan::load_photos`) this
    // file's blocks are decoded on this thread: the exr crate would otherwise build a
    // thread pool of its own for every file.
    let reader = if rayon::current_thread_index().is_some() {
        reader.non_parallel()
    } else {
        reader
    };
    let image = reader
        .from_file(path)
        .map_err(|source| crate::io::error::ScanError::Exr {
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
            .ok_or_else(|| crate::io::error::ScanError::Invalid {
                path: path.to_path_buf(),
                problem: format!("EXR has no channel {name}"),
            })?;
        out.push(c.sample_data.values_as_f32().collect());
    }
    Ok((layer.size.0, layer.size.1, out))
}

/// Names of all channels of an EXR's first layer, sorted as stored.
pub fn exr_channel_names(path: &Path) -> Result<Vec<String>, crate::io::error::ScanError> {
    let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|source| {
        crate::io::error::ScanError::Exr {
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

/// Read R, G, B of the first layer (half or float), flagging bad values.
pub fn read_exr_rgb(path: &Path) -> Result<Photo, ScanError> {
    let (width, height, channels) = crate::io::exr::read_exr_channels(path, &["R", "G", "B"])?;
    let (r, g, b) = (&channels[0], &channels[1], &channels[2]);
    let mut rgb = Vec::with_capacity(width * height);
    let mut status = Vec::with_capacity(width * height);
    let mut bad_pixels = 0;
    for i in 0..width * height {
        let px = [r[i], g[i], b[i]];
        let ok = px.iter().all(|v| v.is_finite() && *v >= 0.0);
        if !ok {
            bad_pixels += 1;
        }
        rgb.push(if ok { px } else { [0.0; 3] });
        status.push(if ok {
            PixelStatus::Ok
        } else {
            PixelStatus::Bad
        });
    }
    Ok(Photo {
        width,
        height,
        rgb,
        status,
        bad_pixels,
        masked_pixels: 0,
    })
}
