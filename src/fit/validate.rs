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
use crate::fit::render::{Appearance, FitAppearance, PixelSampling, Renderer};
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
    /// Whether lobe shapes shared across the colour channels are a candidate for the
    /// chosen model. Default true (`fit --lobe-shapes` fixes it instead).
    pub try_shared_shape: bool,
    /// Whether one cluster fewer and one more than the chosen fit found are candidates.
    /// Default true (`fit --clusters` fixes the count instead).
    pub try_cluster_counts: bool,
    /// Disjoint sets of held-out cameras the chosen model's error is measured on (the
    /// first also chooses). Default 3: one set of two or three cameras says more about
    /// which cameras were held out than about the fit (one camera alone saw part of the
    /// Mitsuba `ggx` scene's sphere, and its set's error was five times another's).
    pub folds: usize,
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
            try_shared_shape: true,
            try_cluster_counts: true,
            folds: 3,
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
    /// Lobe shapes shared across the colour channels.
    pub shared_shape: bool,
    /// The cluster count it was given (None: found by the split criterion).
    pub fixed_clusters: Option<usize>,
    pub clusters: usize,
    /// `f64::MAX` when its rendering was not finite.
    pub rel_rmse: f64,
    /// For a cluster count: the error over all folds, by which it was judged.
    pub all_folds_rel_rmse: Option<f64>,
    pub seconds: f64,
}

/// One held-out set the chosen model was measured on.
#[derive(Clone, Debug, Serialize)]
pub struct Fold {
    /// The cameras held out (empty when single photographs were).
    pub cameras: Vec<String>,
    pub images: usize,
    pub rel_rmse: f64,
    /// Share of the held-out photographs' object pixels left out because the surface they
    /// show had no sample in the kept photographs.
    pub unobserved: f64,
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
    /// pixels of every fold, each fold's photographs re-rendered by the chosen model
    /// fitted without them. Pixels of surface no kept photograph sampled are left out:
    /// no model could know them, and the fit on all photographs has them.
    pub rel_rmse: f64,
    /// The first fold's error, the one the candidates were chosen by (biased low by
    /// the choice).
    pub choice_rel_rmse: f64,
    pub folds: Vec<Fold>,
    /// Folds left out because their kept photographs left no texel well sampled enough
    /// to fit (`FitError::TooFewSamples`).
    pub skipped_folds: usize,
    pub chosen_model: BasisModel,
    pub chosen_lobes: usize,
    /// Whether the chosen model fits per-texel normals: the mesh's normals are a candidate
    /// too, since where they are right normal fitting can only follow noise and the
    /// model's misfit (a GGX scan's novel-view error was 18.9% with it and 13.5% without).
    pub chosen_normal_fit: bool,
    /// The chosen projection sparsity: [`SPARSITY`] when it re-rendered the held-out
    /// photographs better than none.
    pub chosen_projection_sparsity: f64,
    pub chosen_shared_shape: bool,
    /// The cluster count validation fixed, or None when the split criterion's count won.
    pub chosen_fixed_clusters: Option<usize>,
    pub candidates: Vec<Candidate>,
}

/// The photographs to hold out: `(kept, held out, cameras held out)`, or None when the
/// scan is too small to spare any. Fold 0 holds out the middle camera of each of `k`
/// equal runs; fold `f` the cameras `f · s` further on (`s` = the run length over
/// `folds`), so the folds are disjoint while there are cameras enough.
pub fn split(
    scan: &Scan,
    fraction: f64,
    fold: usize,
    folds: usize,
) -> Option<(Scan, Scan, Vec<String>)> {
    let n = scan.images.len();
    if fraction.is_nan() || fraction <= 0.0 || n < MIN_IMAGES_TO_VALIDATE {
        return None;
    }
    let mut cameras: Vec<usize> = scan.images.iter().map(|e| e.camera).collect();
    cameras.sort_unstable();
    cameras.dedup();
    let folds = folds.max(1);
    let held: Vec<bool> = if cameras.len() >= MIN_CAMERAS_TO_HOLD_OUT {
        let k = ((fraction * cameras.len() as f64).round() as usize).clamp(1, cameras.len() / 2);
        let shift = fold * (cameras.len() / (k * folds)).max(1);
        // Evenly spread: the middle camera of each of k equal runs (shifted per fold).
        let chosen: Vec<usize> = (0..k)
            .map(|i| cameras[((2 * i + 1) * cameras.len() / (2 * k) + shift) % cameras.len()])
            .collect();
        scan.images
            .iter()
            .map(|e| chosen.contains(&e.camera))
            .collect()
    } else {
        // Every m-th photograph, from the middle of the first run (shifted per fold).
        let m = ((1.0 / fraction).round() as usize).clamp(2, n);
        let shift = fold * (m / folds).max(1);
        (0..n).map(|i| i % m == (m / 2 + shift) % m).collect()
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

/// A fit's re-rendering of the photographs of `held`, summed over their usable pixels.
#[derive(Clone, Copy, Debug, Default)]
pub struct HeldOutSums {
    /// `Σ (render − photo)²` and `Σ photo²`.
    pub squared_error: f64,
    pub squared_photo: f64,
    /// Object pixels, and those left out: the surface they show (at the pixel centre)
    /// has no weight in the fit, because no kept photograph sampled it.
    pub object_pixels: usize,
    pub unobserved_pixels: usize,
}

impl HeldOutSums {
    pub fn rel_rmse(&self) -> f64 {
        (self.squared_error / self.squared_photo.max(f64::MIN_POSITIVE)).sqrt()
    }
    pub fn unobserved(&self) -> f64 {
        self.unobserved_pixels as f64 / self.object_pixels.max(1) as f64
    }
    fn add(&mut self, o: &HeldOutSums) {
        self.squared_error += o.squared_error;
        self.squared_photo += o.squared_photo;
        self.object_pixels += o.object_pixels;
        self.unobserved_pixels += o.unobserved_pixels;
    }
}

/// How a fit re-renders the photographs of `held` (usable pixels of observed surface).
pub fn held_out_error(
    held: &Scan,
    outcome: &FitOutcome,
    prepared: &Prepared,
    spp: usize,
) -> Result<HeldOutSums, FitError> {
    let appearance = FitAppearance {
        materials: &outcome.materials,
        maps: &outcome.maps,
    };
    let renderer = Renderer {
        mesh: &held.mesh,
        bvh: &prepared.bvh,
        appearance: &appearance,
    };
    let mut sums = HeldOutSums::default();
    for (k, entry) in held.images.iter().enumerate() {
        let photo = held.load_photo(k)?;
        let camera = &held.cameras[entry.camera];
        let light = &held.lights[entry.light];
        let rendered = renderer.render(camera, light, spp, PixelSampling::Stratified, 0.0);
        let width = camera.width as usize;
        for (i, ((r, p), status)) in rendered
            .iter()
            .zip(&photo.rgb)
            .zip(&photo.status)
            .enumerate()
        {
            if *status != PixelStatus::Ok {
                continue;
            }
            let centre = glam::Vec2::new((i % width) as f32 + 0.5, (i / width) as f32 + 0.5);
            if let Some(hit) = renderer.trace(camera, light, centre) {
                sums.object_pixels += 1;
                let (weights, _) = appearance.shading(&hit);
                if weights.iter().all(|&w| w <= 0.0) {
                    sums.unobserved_pixels += 1;
                    continue;
                }
            }
            for c in 0..3 {
                sums.squared_error += (r[c] as f64 - p[c] as f64).powi(2);
                sums.squared_photo += (p[c] as f64).powi(2);
            }
        }
    }
    Ok(sums)
}

/// One candidate configuration.
#[derive(Clone, Copy, Debug)]
struct Config {
    model: BasisModel,
    lobes: usize,
    normal_fit: bool,
    sparsity: f64,
    shared_shape: bool,
    clusters: Option<usize>,
}

impl Config {
    fn apply(&self, options: &FitOptions) -> FitOptions {
        let mut o = *options;
        o.cluster.model = self.model;
        o.cluster.lobes = self.lobes;
        o.cluster.shared_shape = self.shared_shape;
        o.cluster.clusters = self.clusters;
        o.normal_fit = self.normal_fit;
        o.projection_sparsity = self.sparsity;
        o
    }
}

/// One split of the scan: the kept photographs (resampled) and the held-out ones.
struct Split<'a> {
    kept: &'a Scan,
    held: &'a Scan,
    prepared: &'a Prepared,
}

/// Fit `config` on the kept photographs and re-render the held-out ones.
fn fit_and_render(
    split: &Split<'_>,
    device: Device<'_>,
    options: &FitOptions,
    config: &Config,
    spp: usize,
    progress: &dyn crate::progress::Progress,
) -> Result<(FitOutcome, HeldOutSums), FitError> {
    let outcome = fit_prepared(
        split.kept,
        split.prepared,
        device.backend,
        &config.apply(options),
        0.0,
        progress,
    )?;
    let sums = held_out_error(split.held, &outcome, split.prepared, spp)?;
    Ok((outcome, sums))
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
    let folds = validation.folds.max(1);
    if let Some((kept, held, cameras)) = split(scan, validation.fraction, 0, folds) {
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
        let score = |config: Config| {
            let t = Instant::now();
            let split = Split {
                kept: &kept,
                held: &held,
                prepared: &prepared,
            };
            let (outcome, sums) =
                fit_and_render(&split, device, options, &config, validation.spp, progress)?;
            // A candidate whose rendering overflows is out of the running (and no
            // non-finite number goes into report.json).
            let rel_rmse = sums.rel_rmse();
            let rel_rmse = if rel_rmse.is_finite() {
                rel_rmse
            } else {
                f64::MAX
            };
            let smallest = outcome.clustering.sizes.iter().copied().min();
            Ok::<(Candidate, HeldOutSums, Option<usize>), FitError>((
                Candidate {
                    model: config.model,
                    lobes: config.lobes,
                    normal_fit: config.normal_fit,
                    projection_sparsity: config.sparsity,
                    shared_shape: config.shared_shape,
                    fixed_clusters: config.clusters,
                    clusters: outcome.materials.len(),
                    rel_rmse,
                    all_folds_rel_rmse: None,
                    seconds: t.elapsed().as_secs_f64(),
                },
                sums,
                smallest,
            ))
        };
        let base = Config {
            model: BasisModel::Lafortune,
            lobes: 1,
            normal_fit: options.normal_fit,
            sparsity: options.projection_sparsity,
            shared_shape: options.cluster.shared_shape,
            clusters: options.cluster.clusters,
        };
        let mut scored: Vec<(Config, Candidate, HeldOutSums)> = Vec::new();
        for (model, lobes) in tried {
            let config = Config {
                model,
                lobes,
                ..base
            };
            let (c, sums, _) = score(config)?;
            scored.push((config, c, sums));
        }
        // The fewest parameters within 1% of the best: more must earn their keep.
        let best = scored
            .iter()
            .map(|c| c.1.rel_rmse)
            .fold(f64::INFINITY, f64::min);
        let mut chosen = scored
            .iter()
            .find(|c| c.1.rel_rmse <= best * 1.01)
            .expect("at least one candidate")
            .clone();
        candidates.extend(scored.iter().map(|c| c.1.clone()));
        let keep = |candidates: &mut Vec<Candidate>,
                    chosen: &mut (Config, Candidate, HeldOutSums),
                    config: Config,
                    better: &dyn Fn(f64, f64) -> bool|
         -> Result<bool, FitError> {
            let (c, sums, _) = score(config)?;
            candidates.push(c.clone());
            if better(c.rel_rmse, chosen.1.rel_rmse) {
                *chosen = (config, c, sums);
                return Ok(true);
            }
            Ok(false)
        };
        // The chosen model with the mesh's normals: kept when clearly better (by more
        // than 1%); a tie goes to normal fitting, the product's default.
        if options.normal_fit {
            let config = Config {
                normal_fit: false,
                ..chosen.0
            };
            keep(&mut candidates, &mut chosen, config, &|new, old| {
                new < old / 1.01
            })?;
        }
        // And with the sparsity prior: kept only when better (it is a prior, not fewer
        // unknowns; genuine blends lose by it).
        if validation.try_sparsity {
            let config = Config {
                sparsity: SPARSITY,
                ..chosen.0
            };
            keep(&mut candidates, &mut chosen, config, &|new, old| new < old)?;
        }
        // Lobe shapes shared across the channels: fewer unknowns, so kept within 1%.
        if validation.try_shared_shape && !chosen.0.shared_shape {
            let config = Config {
                shared_shape: true,
                ..chosen.0
            };
            keep(&mut candidates, &mut chosen, config, &|new, old| {
                new <= old * 1.01
            })?;
        }
        // The other folds, resampled once: the chosen model is measured on them, and
        // a cluster count is judged on all of them (on one fold a fourth cluster of the
        // Mitsuba `ggx` scene scored 10% better and re-rendered novel views twice as badly).
        let mut others = Vec::new();
        for fold in 1..folds {
            let Some((kept_f, held_f, cameras_f)) = split(scan, validation.fraction, fold, folds)
            else {
                break;
            };
            // Folds repeat once the shifts wrap around (few cameras, large fractions).
            let names =
                |h: &Scan| -> Vec<String> { h.images.iter().map(|e| e.name.clone()).collect() };
            if names(&held_f) == names(&held)
                || others
                    .iter()
                    .any(|o: &(Scan, Scan, Vec<String>, Prepared)| names(&o.1) == names(&held_f))
            {
                break;
            }
            let prepared_f = prepare(&kept_f, device.resampler, &options.resample, progress)?;
            others.push((kept_f, held_f, cameras_f, prepared_f));
        }
        let on_other_folds = |config: &Config,
                              folds: &[(Scan, Scan, Vec<String>, Prepared)]|
         -> Result<Vec<HeldOutSums>, FitError> {
            folds
                .iter()
                .map(|(kept_f, held_f, _, prepared_f)| {
                    let split = Split {
                        kept: kept_f,
                        held: held_f,
                        prepared: prepared_f,
                    };
                    fit_and_render(&split, device, options, config, validation.spp, progress)
                        .map(|(_, sums)| sums)
                })
                .collect()
        };
        let pooled_of = |first: &HeldOutSums, rest: &[HeldOutSums]| {
            let mut p = *first;
            for r in rest {
                p.add(r);
            }
            p
        };
        // A fold whose kept photographs leave no texel well sampled (a sparse scan
        // without one of its few cameras) cannot be fitted: it is left out, and counted.
        let mut chosen_others = Vec::new();
        let mut usable = Vec::new();
        for (f, fold) in others.iter().enumerate() {
            match on_other_folds(&chosen.0, std::slice::from_ref(fold)) {
                Ok(sums) => {
                    chosen_others.extend(sums);
                    usable.push(f);
                }
                Err(FitError::TooFewSamples { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        let skipped_folds = others.len() - usable.len();
        let others: Vec<_> = others
            .into_iter()
            .enumerate()
            .filter(|(f, _)| usable.contains(f))
            .map(|(_, o)| o)
            .collect();
        // One cluster fewer (kept within 1%), else one more (kept when better by 1%), by
        // the error over all folds.
        if validation.try_cluster_counts && chosen.0.clusters.is_none() {
            let k = chosen.1.clusters;
            let mut tries: Vec<(usize, bool)> = Vec::new();
            if k > 1 {
                tries.push((k - 1, true));
            }
            if k < options.cluster.max_clusters {
                tries.push((k + 1, false));
            }
            for (count, fewer) in tries {
                let config = Config {
                    clusters: Some(count),
                    ..chosen.0
                };
                // A count the data cannot hold (splitting stopped short, or a cluster left
                // with no texel) is not chosen.
                let (mut c, sums, smallest) = match score(config) {
                    Ok(v) => v,
                    Err(FitError::ClustersNotPossible { .. }) => continue,
                    Err(e) => return Err(e),
                };
                if smallest == Some(0) {
                    candidates.push(c);
                    continue;
                }
                let rest = match on_other_folds(&config, &others) {
                    Ok(rest) => rest,
                    // Not judged on every fold, not chosen.
                    Err(FitError::TooFewSamples { .. } | FitError::ClustersNotPossible { .. }) => {
                        candidates.push(c);
                        continue;
                    }
                    Err(e) => return Err(e),
                };
                let all = pooled_of(&sums, &rest).rel_rmse();
                let current = pooled_of(&chosen.2, &chosen_others).rel_rmse();
                c.all_folds_rel_rmse = Some(all);
                candidates.push(c.clone());
                let better = if fewer {
                    all <= current * 1.01
                } else {
                    all < current / 1.01
                };
                if better {
                    chosen = (config, c, sums);
                    chosen_others = rest;
                }
                if better && fewer {
                    break;
                }
            }
        }
        let mut fold_reports = vec![Fold {
            cameras: cameras.clone(),
            images: held.images.len(),
            rel_rmse: chosen.2.rel_rmse(),
            unobserved: chosen.2.unobserved(),
        }];
        for ((_, held_f, cameras_f, _), sums) in others.iter().zip(&chosen_others) {
            fold_reports.push(Fold {
                cameras: cameras_f.clone(),
                images: held_f.images.len(),
                rel_rmse: sums.rel_rmse(),
                unobserved: sums.unobserved(),
            });
        }
        let pooled = pooled_of(&chosen.2, &chosen_others);
        let rel_rmse = pooled.rel_rmse();
        let rel_rmse = if rel_rmse.is_finite() {
            rel_rmse
        } else {
            f64::MAX
        };
        chosen_options = chosen.0.apply(options);
        report = Some(ValidationReport {
            fraction: validation.fraction,
            images: fold_reports.iter().map(|f| f.images).sum(),
            cameras: fold_reports
                .iter()
                .flat_map(|f| f.cameras.clone())
                .collect(),
            rel_rmse,
            choice_rel_rmse: chosen.1.rel_rmse,
            folds: fold_reports,
            skipped_folds,
            chosen_model: chosen.0.model,
            chosen_lobes: chosen.0.lobes,
            chosen_normal_fit: chosen.0.normal_fit,
            chosen_projection_sparsity: chosen.0.sparsity,
            chosen_shared_shape: chosen.0.shared_shape,
            chosen_fixed_clusters: chosen.0.clusters,
            candidates,
        });
    }
    let (mut outcome, prepared) =
        crate::fit::fit_scan(scan, device, &chosen_options, load_seconds, progress)?;
    outcome.report.validation = report;
    Ok((outcome, prepared))
}
