//! Self-validation: hold out some photographs, fit candidate models on the rest, choose
//! the one that re-renders the held-out photographs best, refit it on everything, and
//! report the held-out error — on a real scan the only error a user can trust.
//!
//! What is held out: whole cameras (every photograph they took), evenly spread over the
//! scan's camera order, so the held-out error is that of views the fit never saw, like
//! a novel view. A scan with fewer than [`MIN_CAMERAS_TO_HOLD_OUT`] cameras holds out
//! single photographs instead (every k-th), which measures new lighting only.

use std::time::Instant;

use serde::Serialize;

use crate::backend::Device;
use crate::fit::pipeline::{prepare, Prepared};
use crate::fit::render::{FitAppearance, PixelSampling, Renderer};
use crate::fit::{fit_prepared, FitError, FitOptions, FitOutcome};
use crate::io::scan::Scan;
use crate::model::lafortune::BasisModel;
use crate::model::photo::PixelStatus;

/// Options of validation (`fit --validate FRACTION`).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ValidationOptions {
    /// Share of the photographs held out. Default 0.1; 0 turns validation off.
    pub fraction: f64,
    /// Lobe counts tried, an inclusive range within 1–3. Default (1, 3); `--lobes K`
    /// fixes it to (K, K).
    pub lobes: (usize, usize),
    /// Which basis models are candidates: Lafortune (with each lobe count of `lobes`)
    /// and the GGX model. Default both.
    pub lafortune: bool,
    pub ggx: bool,
    /// Whether the projection's sparsity prior ([`SPARSITY`]) is a candidate for the
    /// chosen model. Default true (`fit --projection-sparsity` fixes it instead).
    pub try_sparsity: bool,
    /// Samples per pixel of the held-out renderings. Default 4.
    pub spp: usize,
}

impl Default for ValidationOptions {
    fn default() -> Self {
        ValidationOptions {
            fraction: 0.1,
            lobes: (1, crate::model::lafortune::MAX_LOBES),
            lafortune: true,
            ggx: true,
            try_sparsity: true,
            spp: 4,
        }
    }
}

/// The projection sparsity validation tries on the chosen model
/// ([`crate::fit::FitOptions::projection_sparsity`]).
pub const SPARSITY: f64 = 0.1;

/// Fewest cameras for holding out whole cameras.
pub const MIN_CAMERAS_TO_HOLD_OUT: usize = 5;

/// Fewest photographs for validation at all: below it, every photograph is needed.
pub const MIN_IMAGES_TO_VALIDATE: usize = 8;

/// One candidate model and how well it re-rendered the held-out photographs.
#[derive(Clone, Debug, Serialize)]
pub struct Candidate {
    pub model: BasisModel,
    /// Lafortune lobes (1 for the GGX model).
    pub lobes: usize,
    /// Whether per-texel normals were fitted (else the mesh's are kept).
    pub normal_fit: bool,
    /// The final projection's sparsity prior.
    pub projection_sparsity: f64,
    pub clusters: usize,
    /// `f64::MAX` when its rendering was not finite.
    pub rel_rmse: f64,
    pub seconds: f64,
}

/// `report.json`'s `"validation"` (docs/format.md).
#[derive(Clone, Debug, Serialize)]
pub struct ValidationReport {
    pub fraction: f64,
    /// Photographs held out.
    pub images: usize,
    /// The cameras held out (empty when single photographs were).
    pub cameras: Vec<String>,
    /// `sqrt(sum (render - photo)² / sum photo²)` over the held-out photographs' usable
    /// pixels, of the chosen model fitted without them.
    pub rel_rmse: f64,
    pub chosen_model: BasisModel,
    pub chosen_lobes: usize,
    /// Whether the chosen model fits per-texel normals: the mesh's normals are a candidate
    /// too, since where they are right normal fitting can only follow noise and the
    /// model's misfit (a GGX scan's novel-view error was 18.9% with it and 13.5% without).
    pub chosen_normal_fit: bool,
    /// The chosen projection sparsity: [`SPARSITY`] when it re-rendered the held-out
    /// photographs better than none.
    pub chosen_projection_sparsity: f64,
    pub candidates: Vec<Candidate>,
}

/// The photographs to hold out: `(kept, held out, cameras held out)`, or None when the
/// scan is too small to spare any.
pub fn split(scan: &Scan, fraction: f64) -> Option<(Scan, Scan, Vec<String>)> {
    let n = scan.images.len();
    if fraction.is_nan() || fraction <= 0.0 || n < MIN_IMAGES_TO_VALIDATE {
        return None;
    }
    let mut cameras: Vec<usize> = scan.images.iter().map(|e| e.camera).collect();
    cameras.sort_unstable();
    cameras.dedup();
    let held: Vec<bool> = if cameras.len() >= MIN_CAMERAS_TO_HOLD_OUT {
        let k = ((fraction * cameras.len() as f64).round() as usize).clamp(1, cameras.len() / 2);
        // Evenly spread: the middle camera of each of k equal runs.
        let chosen: Vec<usize> = (0..k)
            .map(|i| cameras[(2 * i + 1) * cameras.len() / (2 * k)])
            .collect();
        scan.images
            .iter()
            .map(|e| chosen.contains(&e.camera))
            .collect()
    } else {
        // Every m-th photograph, from the middle of the first run.
        let m = ((1.0 / fraction).round() as usize).clamp(2, n);
        (0..n).map(|i| i % m == m / 2).collect()
    };
    if !held.iter().any(|&h| h) || held.iter().all(|&h| h) {
        return None;
    }
    let mut kept = scan.clone();
    let mut out = scan.clone();
    kept.images = scan
        .images
        .iter()
        .zip(&held)
        .filter(|(_, &h)| !h)
        .map(|(e, _)| e.clone())
        .collect();
    out.images = scan
        .images
        .iter()
        .zip(&held)
        .filter(|(_, &h)| h)
        .map(|(e, _)| e.clone())
        .collect();
    let mut names: Vec<String> = if cameras.len() >= MIN_CAMERAS_TO_HOLD_OUT {
        out.images
            .iter()
            .map(|e| scan.cameras[e.camera].id.clone())
            .collect()
    } else {
        Vec::new()
    };
    names.dedup();
    Some((kept, out, names))
}

/// Relative RMS error of a fit re-rendering the photographs of `held` (usable pixels).
pub fn held_out_error(
    held: &Scan,
    outcome: &FitOutcome,
    prepared: &Prepared,
    spp: usize,
) -> Result<f64, FitError> {
    let appearance = FitAppearance {
        materials: &outcome.materials,
        maps: &outcome.maps,
    };
    let renderer = Renderer {
        mesh: &held.mesh,
        bvh: &prepared.bvh,
        appearance: &appearance,
    };
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (k, entry) in held.images.iter().enumerate() {
        let photo = held.load_photo(k)?;
        let camera = &held.cameras[entry.camera];
        let light = &held.lights[entry.light];
        let rendered = renderer.render(camera, light, spp, PixelSampling::Stratified, 0.0);
        for ((r, p), status) in rendered.iter().zip(&photo.rgb).zip(&photo.status) {
            if *status != PixelStatus::Ok {
                continue;
            }
            for c in 0..3 {
                num += (r[c] as f64 - p[c] as f64).powi(2);
                den += (p[c] as f64).powi(2);
            }
        }
    }
    Ok((num / den.max(f64::MIN_POSITIVE)).sqrt())
}

/// The fit of `scan` with validation: candidates fitted on the kept photographs and
/// scored on the held-out ones, the best refitted on all. Without validation (fraction 0,
/// or a scan too small to spare photographs) the plain fit of `options`.
pub fn fit_validated(
    scan: &Scan,
    device: Device<'_>,
    options: &FitOptions,
    validation: &ValidationOptions,
    load_seconds: f64,
    progress: &dyn crate::progress::Progress,
) -> Result<(FitOutcome, Prepared), FitError> {
    let (lo, hi) = validation.lobes;
    let mut chosen_options = *options;
    let mut report = None;
    if let Some((kept, held, cameras)) = split(scan, validation.fraction) {
        let prepared = prepare(&kept, device.resampler, &options.resample, progress)?;
        let mut candidates = Vec::new();
        // In order of parameters per channel: GGX 3, then Lafortune 1 + 3 per lobe.
        let mut tried: Vec<(BasisModel, usize)> = Vec::new();
        if validation.ggx {
            tried.push((BasisModel::Ggx, 1));
        }
        if validation.lafortune || tried.is_empty() {
            let lo = lo.max(1);
            for lobes in lo..=hi.min(crate::model::lafortune::MAX_LOBES).max(lo) {
                tried.push((BasisModel::Lafortune, lobes));
            }
        }
        let score = |model: BasisModel, lobes: usize, normal_fit: bool, sparsity: f64| {
            let t = Instant::now();
            let mut candidate_options = *options;
            candidate_options.cluster.model = model;
            candidate_options.cluster.lobes = lobes;
            candidate_options.normal_fit = normal_fit;
            candidate_options.projection_sparsity = sparsity;
            let outcome = fit_prepared(
                &kept,
                &prepared,
                device.backend,
                &candidate_options,
                0.0,
                progress,
            )?;
            // A candidate whose rendering overflows is out of the running (and no
            // non-finite number goes into report.json).
            let rel_rmse = held_out_error(&held, &outcome, &prepared, validation.spp)?;
            let rel_rmse = if rel_rmse.is_finite() {
                rel_rmse
            } else {
                f64::MAX
            };
            Ok::<Candidate, FitError>(Candidate {
                model,
                lobes,
                normal_fit,
                projection_sparsity: sparsity,
                clusters: outcome.materials.len(),
                rel_rmse,
                seconds: t.elapsed().as_secs_f64(),
            })
        };
        for (model, lobes) in tried {
            candidates.push(score(
                model,
                lobes,
                options.normal_fit,
                options.projection_sparsity,
            )?);
        }
        // The fewest parameters within 1% of the best: more must earn their keep.
        let best = candidates
            .iter()
            .map(|c| c.rel_rmse)
            .fold(f64::INFINITY, f64::min);
        let mut chosen = candidates
            .iter()
            .find(|c| c.rel_rmse <= best * 1.01)
            .expect("at least one candidate")
            .clone();
        // The chosen model with the mesh's normals: kept when clearly better (by more
        // than 1%); a tie goes to normal fitting, the product's default.
        if options.normal_fit {
            let plain = score(
                chosen.model,
                chosen.lobes,
                false,
                options.projection_sparsity,
            )?;
            candidates.push(plain.clone());
            if plain.rel_rmse < chosen.rel_rmse / 1.01 {
                chosen = plain;
            }
        }
        // And with the sparsity prior: kept only when better (it is a prior, not fewer
        // unknowns; genuine blends lose by it).
        if validation.try_sparsity {
            let sparse = score(chosen.model, chosen.lobes, chosen.normal_fit, SPARSITY)?;
            candidates.push(sparse.clone());
            if sparse.rel_rmse < chosen.rel_rmse {
                chosen = sparse;
            }
        }
        chosen_options.cluster.model = chosen.model;
        chosen_options.cluster.lobes = chosen.lobes;
        chosen_options.normal_fit = chosen.normal_fit;
        chosen_options.projection_sparsity = chosen.projection_sparsity;
        report = Some(ValidationReport {
            fraction: validation.fraction,
            images: held.images.len(),
            cameras,
            rel_rmse: chosen.rel_rmse,
            chosen_model: chosen.model,
            chosen_lobes: chosen.lobes,
            chosen_normal_fit: chosen.normal_fit,
            chosen_projection_sparsity: chosen.projection_sparsity,
            candidates,
        });
    }
    let (mut outcome, prepared) =
        crate::fit::fit_scan(scan, device, &chosen_options, load_seconds, progress)?;
    outcome.report.validation = report;
    Ok((outcome, prepared))
}
