//! How good a fit folder is, from what lies on disk: per-texel BRDF error against a
//! ground truth in the fit format (`materials.json`, `weights.exr`; any renderer's scan
//! can carry one), and re-rendering error on views the fit never saw (a second scan with
//! the same mesh and other cameras and lights, e.g. rendered by Mitsuba 3).

use std::path::Path;

use crate::fit::render::{load_fit, render_fit};
use crate::fit::FitError;
use crate::io::scan::Scan;
use crate::lab::evaluate::{evaluate, image_error, Evaluation, RelativeRms};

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
