//! Writing a fit (SPEC section 3): materials.json, weights.exr, normals.exr, report.json
//! and the previews, each file written atomically.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::fit::pipeline::Prepared;
use crate::fit::render::{FitAppearance, PixelSampling, Renderer};
use crate::fit::{
    ClusterWithStats, FitError, FitOptions, FitOutcome, MaterialsWithStats, NO_SURFACE,
};
use crate::io::atomic::OutputSet;
use crate::io::png::{tonemap_scaled, viridis, RgbImage};
use crate::io::scan::Scan;
use crate::model::atlas::NO_TEXEL;

/// Write every output into folder `out` as one output set (io/atomic.rs): the previous
/// fit there is replaced whole at the end, or left as it was on any failure.
pub fn write_fit(
    out: &Path,
    scan: &Scan,
    prepared: &Prepared,
    outcome: &mut FitOutcome,
    options: &FitOptions,
    progress: &dyn crate::progress::Progress,
) -> Result<Vec<PathBuf>, FitError> {
    let set = OutputSet::begin(out, "fit", &scan.input_paths())?;
    write_fit_set(set, scan, prepared, outcome, options, progress)
}

/// [`write_fit`] into a set begun before the fit (so an unwritable `--out` fails first).
/// Returns the files as they are after the commit.
pub fn write_fit_set(
    set: OutputSet,
    scan: &Scan,
    prepared: &Prepared,
    outcome: &mut FitOutcome,
    options: &FitOptions,
    progress: &dyn crate::progress::Progress,
) -> Result<Vec<PathBuf>, FitError> {
    let written = write_fit_files(set.dir(), scan, prepared, outcome, options, progress)?;
    let staging = set.dir().to_path_buf();
    let target = set.commit()?;
    Ok(written
        .into_iter()
        .map(|p| target.join(p.strip_prefix(&staging).unwrap_or(&p)))
        .collect())
}

/// SPEC files, then previews, `report.json` last.
fn write_fit_files(
    out: &Path,
    scan: &Scan,
    prepared: &Prepared,
    outcome: &mut FitOutcome,
    options: &FitOptions,
    progress: &dyn crate::progress::Progress,
) -> Result<Vec<PathBuf>, FitError> {
    let t = Instant::now();
    for (cluster, brdf) in outcome.materials.iter().enumerate() {
        if !brdf.is_admissible() {
            return Err(FitError::NotEnergyConserving {
                cluster,
                max_albedo: brdf.max_albedo(),
            });
        }
    }
    let materials = MaterialsWithStats {
        model: crate::model::lafortune::model_name(&outcome.materials),
        clusters: outcome
            .materials
            .iter()
            .zip(&outcome.report.clusters)
            .map(|(brdf, c)| ClusterWithStats {
                brdf,
                error: c.error,
                texels: c.texels,
                max_albedo: brdf.max_albedo(),
            })
            .collect(),
    };
    crate::io::atomic::write_json(&out.join("materials.json"), &materials)?;
    outcome.maps.write(out)?;
    let normal_map = out.join("normal_map.png");
    crate::stages::normal_fit::normal_map(&scan.mesh, &prepared.atlas, &outcome.maps.normals)
        .write_png(&normal_map)?;
    let mut written = vec![
        out.join("materials.json"),
        out.join("weights.exr"),
        out.join("normals.exr"),
        normal_map,
    ];
    written.push(crate::fit::confidence::write_confidence(
        out,
        &prepared.atlas,
        &prepared.lumitexels,
        &outcome.projection,
        &outcome.maps,
    )?);
    let (previews, rerenderings) = write_previews(out, scan, prepared, outcome, options, progress)?;
    written.extend(previews);
    outcome.report.seconds.export = t.elapsed().as_secs_f64();
    written.push(crate::fit::report_html::write_report_html(
        out,
        prepared,
        outcome,
        options,
        &rerenderings,
    )?);
    crate::io::atomic::write_json(&out.join("report.json"), &outcome.report)?;
    written.push(out.join("report.json"));
    Ok(written)
}

/// The preview PNGs, and for report.html its row of each photograph beside its
/// re-rendering (each rendered once, for both).
pub(crate) fn write_previews(
    out: &Path,
    scan: &Scan,
    prepared: &Prepared,
    outcome: &FitOutcome,
    options: &FitOptions,
    progress: &dyn crate::progress::Progress,
) -> Result<(Vec<PathBuf>, Vec<String>), FitError> {
    let dir = out.join("previews");
    let maps = &outcome.maps;
    let (w, h) = (maps.width, maps.height);
    let k = maps.clusters;
    let up = if w < 512 { 2 } else { 1 };
    let covered = |cell: usize| prepared.atlas.index[cell] != NO_TEXEL;
    let mut written = Vec::new();

    let mut clusters = RgbImage::new(w, h, NO_SURFACE);
    let mut albedo = RgbImage::new(w, h, NO_SURFACE);
    let mut error = RgbImage::new(w, h, NO_SURFACE);
    let mut normals = RgbImage::new(w, h, NO_SURFACE);
    let lt = &prepared.lumitexels;
    for cell in 0..w * h {
        if !covered(cell) {
            continue;
        }
        let t = prepared.atlas.index[cell] as usize;
        let n = maps.normals[cell];
        normals.pixels[cell] = n.map(|v| ((v * 0.5 + 0.5) * 255.0) as u8);
        let wts = maps.weights_at(cell);
        if wts.iter().all(|&v| v == 0.0) {
            clusters.pixels[cell] = [0, 0, 0];
            albedo.pixels[cell] = [0, 0, 0];
            error.pixels[cell] = [0, 0, 0];
            continue;
        }
        let best = (0..k)
            .max_by(|&a, &b| wts[a].total_cmp(&wts[b]))
            .unwrap_or(0);
        let palette = crate::io::png::cluster_palette();
        clusters.pixels[cell] = palette[best % palette.len()];
        let rho: [f32; 3] = [0, 1, 2].map(|c| {
            (0..k)
                .map(|m| wts[m] * outcome.materials[m].rho_d[c] as f32)
                .sum()
        });
        albedo.pixels[cell] = rho.map(crate::io::png::srgb8);
        // Relative RMS error of the texel: sqrt(error / mean |r|²), shown from 0 to 10%.
        let range = lt.range(t);
        let mean_sq: f64 = range
            .clone()
            .map(|s| lt.r[s].iter().map(|v| (*v as f64).powi(2)).sum::<f64>())
            .sum::<f64>()
            / range.len().max(1) as f64;
        let rel = (maps.error[cell] as f64 / mean_sq.max(1e-30)).sqrt();
        error.pixels[cell] = viridis((rel / 0.1) as f32);
    }
    for (name, img) in [
        ("clusters.png", &clusters),
        ("albedo.png", &albedo),
        ("error.png", &error),
        ("normals.png", &normals),
    ] {
        let path = dir.join(name);
        img.upscale(up).write_png(&path)?;
        written.push(path);
    }

    // Photographs beside their re-renderings, spread over the scan.
    let count = options.previews.min(scan.images.len());
    let appearance = FitAppearance {
        materials: &outcome.materials,
        maps,
    };
    let renderer = Renderer {
        mesh: &scan.mesh,
        bvh: &prepared.bvh,
        appearance: &appearance,
    };
    let bar = progress.bar(count as u64, "previews");
    let mut rows = Vec::with_capacity(count);
    for i in 0..count {
        let k = i * scan.images.len() / count.max(1);
        let entry = &scan.images[k];
        let camera = &scan.cameras[entry.camera];
        let light = &scan.lights[entry.light];
        let photo = scan.load_photo(k)?;
        let rendered = renderer.render(camera, light, 4, PixelSampling::Stratified, 0.0);
        let scale = crate::io::png::exposure(&photo.rgb);
        let shown = crate::fit::report_html::Rerendering {
            photo: &photo,
            rendered: &rendered,
            scale,
            photo_image: tonemap_scaled(photo.width, photo.height, &photo.rgb, scale),
            rendered_image: tonemap_scaled(photo.width, photo.height, &rendered, scale),
        };
        let path = dir.join(format!("photo_vs_render_{k:03}.png"));
        shown
            .photo_image
            .beside(&shown.rendered_image)
            .write_png(&path)?;
        written.push(path);
        rows.push(crate::fit::report_html::rerendering_row(
            out, scan, i, k, &shown,
        )?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok((written, rows))
}
