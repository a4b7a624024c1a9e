//! How good a fit folder is, from what lies on disk: per-texel BRDF error against a
//! ground truth in the fit format (`materials.json`, `weights.exr`; any renderer's scan
//! can carry one), and re-rendering error on views the fit never saw (a second scan with
//! the same mesh and other cameras and lights, e.g. rendered by Mitsuba 3), and normals
//! and heights against a ground truth's `normals.exr` / `height.exr`.

use std::path::Path;

use crate::fit::render::{load_fit, render_fit};
use crate::fit::FitError;
use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::lab::evaluate::{
    evaluate, height_errors, image_error, normal_errors, AngleSummary, Evaluation, HeightErrors,
    RelativeRms,
};

/// Re-rendering error on novel views.
#[derive(Clone, Debug, serde::Serialize)]
pub struct NovelViews {
    pub images: usize,
    /// `sqrt(sum (render - photo)² / sum photo²)` over all images and pixels.
    pub rel_rmse: f64,
    /// Per image: relative RMS error and rendered energy over photographed energy.
    pub per_image: Vec<(String, f64, f64)>,
    /// The brightest rendered pixel value over the brightest photographed one.
    pub peak_ratio: f64,
    /// False highlights: the rendered energy above twice the photograph (per pixel and
    /// channel, `max(0, render - 2 photo)`, pixels darker in the photograph than 1% of its
    /// brightest ignored as noise), over the photographed energy. Highlights where a
    /// projection gave texels weight on a sharp basis their samples did not support.
    pub false_highlight_energy: f64,
}

/// Per-texel BRDF error of a fit folder against a ground-truth folder in the fit format,
/// over the texels where both have weight (the fit's texels with a surface and samples).
pub fn brdf_error(fit_dir: &Path, truth_dir: &Path) -> Result<BrdfError, FitError> {
    let (fit_materials, fit_maps) = load_fit(fit_dir)?;
    let (truth_materials, truth_maps) = load_fit(truth_dir)?;
    let cells: Vec<usize> = (0..fit_maps.width * fit_maps.height)
        .filter(|&i| {
            let sum = |m: &crate::fit::FitMaps| -> f32 {
                m.weights[i * m.clusters..(i + 1) * m.clusters].iter().sum()
            };
            sum(&fit_maps) > 0.0 && sum(&truth_maps) > 0.0
        })
        .collect();
    let truth_planes: Vec<Vec<f32>> = (0..truth_maps.clusters)
        .map(|c| {
            (0..truth_maps.width * truth_maps.height)
                .map(|i| truth_maps.weights[i * truth_maps.clusters + c])
                .collect()
        })
        .collect();
    let e = evaluate(
        &fit_materials,
        &fit_maps.weights,
        &truth_materials,
        &truth_planes,
        &cells,
    );
    Ok(BrdfError {
        evaluation: e,
        size: (fit_maps.width, fit_maps.height),
        cells,
    })
}

/// [`brdf_error`]'s answer: the evaluation, the atlas size and the evaluated cells
/// (row-major atlas indices, in the order of `Evaluation::per_cell`).
pub struct BrdfError {
    pub evaluation: Evaluation,
    pub size: (usize, usize),
    pub cells: Vec<usize>,
}

impl BrdfError {
    /// The per-texel errors as an atlas-sized plane (0 where not evaluated).
    pub fn error_plane(&self) -> Vec<f32> {
        let mut plane = vec![0.0f32; self.size.0 * self.size.1];
        for (&c, &v) in self.cells.iter().zip(&self.evaluation.per_cell) {
            plane[c] = v as f32;
        }
        plane
    }
}

/// Render the fit for every image of `novel` into `render_dir` and compare.
pub fn novel_views(
    fit_dir: &Path,
    novel: &Scan,
    render_dir: &Path,
    spp: usize,
    progress: &dyn crate::progress::Progress,
) -> Result<NovelViews, FitError> {
    render_fit(fit_dir, novel, render_dir, spp, progress)?;
    let mut total = RelativeRms::default();
    let mut per_image = Vec::new();
    let (mut peak_render, mut peak_photo) = (0.0f32, 0.0f32);
    let (mut false_energy, mut photo_energy) = (0.0f64, 0.0f64);
    for (k, entry) in novel.images.iter().enumerate() {
        let photo = novel.load_photo(k)?;
        let rendered = crate::io::exr::read_exr_rgb(
            &render_dir.join(crate::io::paths::inside_output(&entry.name)),
        )?;
        let e = image_error(&rendered.rgb, &photo.rgb);
        let energy = |img: &[[f32; 3]]| img.iter().flatten().map(|&v| v as f64).sum::<f64>();
        let ratio = energy(&rendered.rgb) / energy(&photo.rgb).max(f64::MIN_POSITIVE);
        per_image.push((entry.name.clone(), e.value(), ratio));
        for p in rendered.rgb.iter().flatten() {
            peak_render = peak_render.max(*p);
        }
        let brightest = photo.rgb.iter().flatten().fold(0.0f32, |m, &v| m.max(v));
        peak_photo = peak_photo.max(brightest);
        for (r, p) in rendered
            .rgb
            .iter()
            .flatten()
            .zip(photo.rgb.iter().flatten())
        {
            let floor = (2.0 * p).max(0.01 * brightest);
            false_energy += (r - floor).max(0.0) as f64;
            photo_energy += *p as f64;
        }
        total.merge(&e);
    }
    Ok(NovelViews {
        images: novel.images.len(),
        rel_rmse: total.value(),
        per_image,
        peak_ratio: peak_render as f64 / (peak_photo as f64).max(f64::MIN_POSITIVE),
        false_highlight_energy: false_energy / photo_energy.max(f64::MIN_POSITIVE),
    })
}

/// Normals and heights of a fit folder against a ground truth that has `normals.exr`
/// and/or `height.exr`: what could be scored and what was skipped, with why.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ReliefScores {
    /// Angles (degrees) between the fit's `normals.exr` and the truth's.
    pub normals: Option<AngleSummary>,
    /// The fit's `height.exr` against the truth's.
    pub heights: Option<HeightErrors>,
    /// Which texels were scored: those with at least `min_samples` samples by the fit's
    /// `confidence.exr`, or, where the fit has none, those with a surface in both.
    pub texels: String,
    pub min_samples: usize,
    /// What the truth or the fit lacked, in words.
    pub skipped: Vec<String>,
}

/// One float plane of an EXR, refused when it is not `size` or holds a non-finite value.
fn plane(
    path: &Path,
    names: &[&str],
    size: Option<(usize, usize)>,
) -> Result<(usize, usize, Vec<Vec<f32>>), FitError> {
    let (w, h, planes) = crate::io::exr::read_exr_channels(path, names)?;
    let invalid = |problem: String| ScanError::Invalid {
        path: path.to_path_buf(),
        problem,
    };
    if let Some((sw, sh)) = size {
        if (w, h) != (sw, sh) {
            return Err(
                invalid(format!("is {w}x{h} but the fit's normals.exr is {sw}x{sh}")).into(),
            );
        }
    }
    if let Some(i) = planes.iter().flatten().position(|v| !v.is_finite()) {
        return Err(invalid(format!("non-finite value at texel {}", i % (w * h))).into());
    }
    Ok((w, h, planes))
}

/// Score the fit's normals and heights where `truth_dir` has `normals.exr` / `height.exr`
/// (see [`ReliefScores`]). Neither there is not an error: both are listed as skipped.
pub fn relief_error(
    fit_dir: &Path,
    truth_dir: &Path,
    min_samples: usize,
) -> Result<ReliefScores, FitError> {
    let mut out = ReliefScores {
        min_samples,
        ..ReliefScores::default()
    };
    let truth_normals = truth_dir.join("normals.exr");
    let truth_heights = truth_dir.join("height.exr");
    if !truth_normals.exists() {
        out.skipped.push(format!(
            "normals: {} does not exist",
            truth_normals.display()
        ));
        if truth_heights.exists() {
            out.skipped.push(
                "heights: scored only with the truth's normals.exr (it says where the surface is)"
                    .into(),
            );
        } else {
            out.skipped.push(format!(
                "heights: {} does not exist",
                truth_heights.display()
            ));
        }
        return Ok(out);
    }
    let (w, h, fit_n) = plane(&fit_dir.join("normals.exr"), &["X", "Y", "Z"], None)?;
    let (_, _, gt_n) = plane(&truth_normals, &["X", "Y", "Z"], Some((w, h)))?;
    let covered = |p: &[Vec<f32>], i: usize| p.iter().any(|c| c[i] != 0.0);
    let confidence = fit_dir.join("confidence.exr");
    let samples = if confidence.exists() {
        out.texels = format!("at least {min_samples} samples (the fit's confidence.exr)");
        Some(plane(&confidence, &["samples"], Some((w, h)))?.2.remove(0))
    } else {
        out.texels =
            "a surface in both (the fit has no confidence.exr: sample counts unknown)".into();
        None
    };
    let cells: Vec<usize> = (0..w * h)
        .filter(|&i| covered(&fit_n, i) && covered(&gt_n, i))
        .filter(|&i| samples.as_ref().is_none_or(|s| s[i] >= min_samples as f32))
        .collect();
    let fit_cells: Vec<[f32; 3]> = (0..w * h)
        .map(|i| [fit_n[0][i], fit_n[1][i], fit_n[2][i]])
        .collect();
    let [x, y, z]: [Vec<f32>; 3] = gt_n.try_into().expect("three channels asked");
    out.normals = Some(normal_errors(&fit_cells, &[x, y, z], &cells));
    let fit_heights = fit_dir.join("height.exr");
    if !truth_heights.exists() {
        out.skipped.push(format!(
            "heights: {} does not exist",
            truth_heights.display()
        ));
    } else if !fit_heights.exists() {
        out.skipped.push(format!(
            "heights: {} does not exist (a fit writes it with --relief-passes N)",
            fit_heights.display()
        ));
    } else {
        let fit_h = plane(&fit_heights, &["H"], Some((w, h)))?.2.remove(0);
        let gt_h = plane(&truth_heights, &["H"], Some((w, h)))?.2.remove(0);
        out.heights = Some(height_errors(&fit_h, &gt_h, &cells));
    }
    Ok(out)
}
