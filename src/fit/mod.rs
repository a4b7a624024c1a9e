//! `lumifit fit`: scan → lumitexels → basis BRDFs (split–recluster–fit) → per-texel
//! blend weights (projection), with every output of SPEC section 3 and the previews.

pub mod checks;
pub mod confidence;
pub mod export;
pub mod inspect;
pub mod normal_rounds;
pub mod outputs;
pub mod pipeline;
pub mod render;
pub mod report_html;
pub mod samples;
pub mod validate;
pub mod view;

use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::Vec3;
use serde::Serialize;

use crate::backend::{Backend, Device};
use crate::fit::pipeline::{prepare, Prepared};
use crate::io::error::ScanError;
use crate::io::exr::write_exr_channels;
use crate::io::scan::Scan;
use crate::math::lm::Summary;
use crate::model::lafortune::{ClusterParams, Lafortune};
use crate::stages::cluster::{split_recluster_fit, ClusterOptions, Clustering, CountTried};
use crate::stages::projection::{fill_sparse, project, Projection};
use crate::stages::resample::ResampleOptions;

#[derive(Clone, Copy, Debug, Serialize)]
pub struct FitOptions {
    pub cluster: ClusterOptions,
    #[serde(skip)]
    pub resample: ResampleOptions,
    /// Lumitexels with fewer samples do not shape the basis BRDFs. Default 4.
    pub min_fit_samples: usize,
    /// Lumitexels with fewer samples are not projected: they take the mean weights of
    /// their well-sampled neighbours in a 5x5 atlas window, or with none their nearest
    /// cluster. Default 3.
    pub min_projection_samples: usize,
    /// Photographs shown beside their re-renderings. Default 3.
    pub previews: usize,
    /// Fit a normal per texel after the projection (`--no-normal-fit` skips it). Default on.
    pub normal_fit: bool,
    pub normals: crate::backend::normal_problems::NormalFitOptions,
    pub relief: ReliefOptions,
    /// The final projection's sparsity prior: an L1 penalty `s bᵀb/m` on every weight but
    /// the texel's nearest cluster's ([`crate::stages::projection::project`]). Clustering
    /// never uses it. Default 0; validation tries [`crate::fit::validate::SPARSITY`].
    pub projection_sparsity: f64,
}

/// The relief passes of a fit (with normal fitting on): integrate the fitted normals to a
/// height per texel ([`crate::stages::height`]), displace the mesh by it, resample the
/// photographs against the displaced surface (positions move along the mesh normal:
/// parallax; shadows, occlusion and the edge guard see the relief) and fit again.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct ReliefOptions {
    /// Passes after the first fit; 0 fits on the mesh only and writes no `height.exr`.
    /// Default 0: on the `displaced` scene one pass lowered the BRDF and held-out errors
    /// but raised the normal error (4.21° → 4.94°) and its heights are far from the truth
    /// (docs/measurements.md, issue 16), so it is not on by default yet.
    pub passes: usize,
    pub heights: crate::stages::height::HeightOptions,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            cluster: ClusterOptions::default(),
            resample: ResampleOptions::default(),
            min_fit_samples: 4,
            min_projection_samples: 3,
            previews: 3,
            normal_fit: true,
            normals: crate::backend::normal_problems::NormalFitOptions::default(),
            relief: ReliefOptions::default(),
            projection_sparsity: 0.0,
        }
    }
}

/// Per-texel results on the atlas grid (row 0 at the top).
#[derive(Clone, Debug)]
pub struct FitMaps {
    pub width: usize,
    pub height: usize,
    pub clusters: usize,
    /// `cells × clusters` blend weights; zero without surface or samples.
    pub weights: Vec<f32>,
    /// Unit shading normals in object coordinates; zero without surface.
    pub normals: Vec<[f32; 3]>,
    /// The seed's error of the projected BRDF (mean over samples); zero without samples.
    pub error: Vec<f32>,
    /// Displacement along the mesh normal, scene units (the relief passes); zero without
    /// surface. None: not fitted (no `height.exr`).
    pub displacement: Option<Vec<f32>>,
}

impl FitMaps {
    pub fn weights_at(&self, cell: usize) -> &[f32] {
        &self.weights[cell * self.clusters..(cell + 1) * self.clusters]
    }

    /// Write `weights.exr` (w0, w1, ...) and `normals.exr` (X, Y, Z).
    pub fn write(&self, dir: &Path) -> Result<(), crate::io::error::ExportError> {
        self.write_weights(&dir.join("weights.exr"))?;
        let axis = |a: usize| self.normals.iter().map(|n| n[a]).collect::<Vec<f32>>();
        let (x, y, z) = (axis(0), axis(1), axis(2));
        write_exr_channels(
            &dir.join("normals.exr"),
            self.width,
            self.height,
            &[("X", &x), ("Y", &y), ("Z", &z)],
        )?;
        if let Some(h) = &self.displacement {
            write_exr_channels(
                &dir.join("height.exr"),
                self.width,
                self.height,
                &[("H", h)],
            )?;
        }
        Ok(())
    }

    /// Write the weights as an EXR with channels w0, w1, ... at `path`.
    pub fn write_weights(&self, path: &Path) -> Result<(), crate::io::error::ExportError> {
        let cells = self.width * self.height;
        let names: Vec<String> = (0..self.clusters).map(|c| format!("w{c}")).collect();
        let planes: Vec<Vec<f32>> = (0..self.clusters)
            .map(|c| {
                (0..cells)
                    .map(|i| self.weights[i * self.clusters + c])
                    .collect()
            })
            .collect();
        let channels: Vec<(&str, &[f32])> = names
            .iter()
            .map(String::as_str)
            .zip(planes.iter().map(Vec::as_slice))
            .collect();
        write_exr_channels(path, self.width, self.height, &channels)
    }

    /// Weights finite and >= 0, normals finite: what a render needs to give finite,
    /// non-negative radiance.
    pub fn check_renderable(&self, dir: &Path) -> Result<(), ScanError> {
        if let Some(i) = self
            .weights
            .iter()
            .position(|w| !(w.is_finite() && *w >= 0.0))
        {
            return Err(ScanError::Invalid {
                path: dir.join("weights.exr"),
                problem: format!(
                    "weight w{} of texel ({}, {}) is {}; weights must be finite and >= 0",
                    i % self.clusters,
                    (i / self.clusters) % self.width,
                    (i / self.clusters) / self.width,
                    self.weights[i]
                ),
            });
        }
        if let Some(i) = self
            .normals
            .iter()
            .position(|n| !n.iter().all(|v| v.is_finite()))
        {
            return Err(ScanError::Invalid {
                path: dir.join("normals.exr"),
                problem: format!(
                    "normal of texel ({}, {}) is {:?}; normals must be finite",
                    i % self.width,
                    i / self.width,
                    self.normals[i]
                ),
            });
        }
        Ok(())
    }

    /// Read a fit's maps (for `render`): `clusters` weight channels and the normals.
    pub fn load(dir: &Path, clusters: usize) -> Result<FitMaps, ScanError> {
        let names: Vec<String> = (0..clusters).map(|c| format!("w{c}")).collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let (width, height, planes) =
            crate::io::exr::read_exr_channels(&dir.join("weights.exr"), &refs)?;
        let (nw, nh, n) =
            crate::io::exr::read_exr_channels(&dir.join("normals.exr"), &["X", "Y", "Z"])?;
        if (nw, nh) != (width, height) {
            return Err(ScanError::Invalid {
                path: dir.join("normals.exr"),
                problem: format!("is {nw}x{nh} but weights.exr is {width}x{height}"),
            });
        }
        let cells = width * height;
        let mut weights = vec![0.0; cells * clusters];
        for (c, plane) in planes.iter().enumerate() {
            for i in 0..cells {
                weights[i * clusters + c] = plane[i];
            }
        }
        Ok(FitMaps {
            width,
            height,
            clusters,
            weights,
            normals: (0..cells).map(|i| [n[0][i], n[1][i], n[2][i]]).collect(),
            error: vec![0.0; cells],
            displacement: None,
        })
    }
}

/// `report.json`.
#[derive(Clone, Debug, Serialize)]
pub struct FitReport {
    pub lumifit: &'static str,
    pub scan: PathBuf,
    pub backend: String,
    pub adapter: Option<serde_json::Value>,
    /// Where visibility and resampling ran, and the GPU path's shadow map side.
    pub visibility: crate::model::visibility::VisibilityPath,
    pub shadow_map_size: Option<u32>,
    pub counts: Counts,
    pub seconds: Stages,
    pub clusters: Vec<ClusterReport>,
    pub cluster_counts_tried: Vec<CountTried>,
    pub lm_evaluations: usize,
    pub reassignment_passes: usize,
    pub reseeded_clusters: usize,
    pub rejected_pairs: std::collections::BTreeMap<&'static str, u64>,
    /// What the normal fit did per round; None with `--no-normal-fit`.
    pub normal_fit: Option<crate::stages::normal_fit::NormalFitReport>,
    /// The held-out photographs' re-rendering error and the model it chose; absent when
    /// validation is off (`--validate 0`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validation: Option<validate::ValidationReport>,
    /// The relief passes (heights integrated from the fitted normals, then a refit on
    /// the displaced surface), one entry each; empty without them.
    pub relief: Vec<crate::stages::height::HeightReport>,
    pub options: FitOptions,
    /// What the fit could not stand fully behind, each with what to do (e.g. thin data).
    pub warnings: Vec<checks::FitWarning>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Counts {
    pub texels_covered: usize,
    pub texels_with_samples: usize,
    pub texels_fitted: usize,
    pub texels_projection_fallback: usize,
    pub texels_without_samples: usize,
    pub samples: usize,
    pub images: usize,
    pub clusters: usize,
    pub bad_pixels: usize,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Stages {
    pub load: f64,
    pub atlas: f64,
    pub visibility_and_resampling: f64,
    pub clustering: f64,
    pub projection: f64,
    pub normal_fit: f64,
    pub export: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ClusterReport {
    /// `sum_t error_t` over the lumitexels assigned to it.
    pub error: f64,
    pub texels: usize,
    pub lm: [Summary; 3],
}

/// A finished fit, before it is written.
pub struct FitOutcome {
    pub materials: Vec<Lafortune>,
    pub params: Vec<ClusterParams>,
    pub clustering: Clustering,
    pub projection: Projection,
    pub maps: FitMaps,
    pub report: FitReport,
}

#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error(transparent)]
    Scan(#[from] ScanError),
    #[error(transparent)]
    Export(#[from] crate::io::error::ExportError),
    #[error("{path}: no lumitexel has at least {min} samples ({with} have any): check the visibility thresholds, masks and camera registration (lumifit inspect shows the rejections)", path = .path.display())]
    TooFewSamples {
        path: PathBuf,
        min: usize,
        with: usize,
    },
    /// The fit's invariant broke: LM keeps every basis BRDF energy-conserving.
    #[error("internal error: basis BRDF {cluster} reflects more than it receives (largest directional albedo {max_albedo:?}); nothing was written")]
    NotEnergyConserving {
        cluster: usize,
        max_albedo: [f64; 3],
    },
    #[error("invalid fit options: {0}")]
    Options(String),
    #[error("{path}: {clusters} clusters were asked for, but {reason}", path = .path.display())]
    ClustersNotPossible {
        path: PathBuf,
        clusters: usize,
        reason: String,
    },
    #[error("{path}: unusable photographs: {list}", path = .path.display())]
    BadPhotographs { path: PathBuf, list: String },
}

/// A clustering held to an asked count can end with a cluster no lumitexel belongs to (too
/// few distinct texels for that many materials): writing it would give a material that no
/// texel uses, so the fit that is written (every photograph) gets the same refusal as a
/// split that stopped short. Validation's fits on part of the photographs may score such a
/// candidate; its cluster-count tries skip it. (A count chosen by the fit never keeps a
/// cluster below `min_cluster_texels`.)
fn empty_cluster_check(
    scan: &Scan,
    asked: Option<usize>,
    clustering: &Clustering,
) -> Result<(), FitError> {
    match (asked, clustering.sizes.iter().position(|&n| n == 0)) {
        (Some(k), Some(empty)) => Err(FitError::ClustersNotPossible {
            path: scan.json_path.clone(),
            clusters: k,
            reason: format!(
                "cluster {empty} ends with no lumitexel (the {} fittable lumitexels do not \
                 tell {k} materials apart); ask for fewer",
                clustering.texels.len()
            ),
        }),
        _ => Ok(()),
    }
}

/// Fit a loaded scan. `load_seconds` is reported as the load stage.
pub fn fit_scan(
    scan: &Scan,
    device: Device<'_>,
    options: &FitOptions,
    load_seconds: f64,
    progress: &dyn crate::progress::Progress,
) -> Result<(FitOutcome, Prepared), FitError> {
    let prepared = prepare(scan, device.resampler, &options.resample, progress)?;
    let mut outcome = fit_prepared(
        scan,
        &prepared,
        device.backend,
        options,
        load_seconds,
        progress,
    )?;
    empty_cluster_check(scan, options.cluster.clusters, &outcome.clustering)?;
    if !options.normal_fit || options.relief.passes == 0 {
        return Ok((outcome, prepared));
    }
    let base = prepared;
    let mut prepared_now = None;
    let mut heights_report = Vec::new();
    let mut heights = Vec::new();
    for _ in 0..options.relief.passes {
        let t = Instant::now();
        let normals: Vec<Vec3> = base
            .atlas
            .texels
            .iter()
            .map(|texel| Vec3::from_array(outcome.maps.normals[base.atlas.cell(texel)]))
            .collect();
        let (h, mut report) = crate::stages::height::integrate_heights(
            &base.atlas,
            &normals,
            &options.relief.heights,
        );
        let relief = crate::fit::pipeline::prepare_relief(
            scan,
            &base,
            &h,
            device.resampler,
            &options.resample,
            progress,
        )?;
        let mut next = fit_prepared(
            scan,
            &relief,
            device.backend,
            options,
            load_seconds,
            progress,
        )?;
        empty_cluster_check(scan, options.cluster.clusters, &next.clustering)?;
        report.seconds = t.elapsed().as_secs_f64();
        heights_report.push(report);
        // Seconds of the whole fit: the first pass's preparation and fit are in it.
        next.report.seconds.visibility_and_resampling +=
            outcome.report.seconds.visibility_and_resampling;
        next.report.seconds.normal_fit += outcome.report.seconds.normal_fit;
        next.report.seconds.clustering += outcome.report.seconds.clustering;
        outcome = next;
        heights = h;
        prepared_now = Some(relief);
    }
    let prepared = prepared_now.unwrap_or(base);
    let mut cells = vec![0.0f32; outcome.maps.width * outcome.maps.height];
    for (texel, h) in prepared.atlas.texels.iter().zip(&heights) {
        cells[prepared.atlas.cell(texel)] = *h;
    }
    outcome.maps.displacement = Some(cells);
    outcome.report.relief = heights_report;
    Ok((outcome, prepared))
}

/// Fit a scan whose samples are prepared (so several fits can share one preparation).
pub fn fit_prepared(
    scan: &Scan,
    prepared: &Prepared,
    backend: &dyn Backend,
    options: &FitOptions,
    load_seconds: f64,
    progress: &dyn crate::progress::Progress,
) -> Result<FitOutcome, FitError> {
    options.validate().map_err(FitError::Options)?;
    checks::check_photographs(scan, prepared)?;
    let lt = &prepared.lumitexels;
    let with_samples = (0..lt.texel_count())
        .filter(|&t| lt.samples_of(t) > 0)
        .count();
    let fittable = (0..lt.texel_count())
        .filter(|&t| lt.samples_of(t) >= options.min_fit_samples.max(1))
        .count();
    if fittable == 0 {
        return Err(FitError::TooFewSamples {
            path: scan.json_path.clone(),
            min: options.min_fit_samples,
            with: with_samples,
        });
    }
    let asked = options.cluster.clusters;
    if let Some(k) = asked.filter(|&k| k > fittable) {
        return Err(FitError::ClustersNotPossible {
            path: scan.json_path.clone(),
            clusters: k,
            reason: format!(
                "only {fittable} lumitexels have at least {} samples (each cluster needs one)",
                options.min_fit_samples
            ),
        });
    }
    let t = Instant::now();
    let spinner = progress.spinner("clustering");
    let mut clustering = split_recluster_fit(
        backend,
        lt,
        options.min_fit_samples,
        &options.cluster,
        |m| spinner.set_message(m.to_string()),
    );
    spinner.finish_and_clear();
    if let Some(k) = asked.filter(|&k| clustering.params.len() < k) {
        return Err(FitError::ClustersNotPossible {
            path: scan.json_path.clone(),
            clusters: k,
            reason: format!(
                "splitting stopped at {} (no cluster could be split further); ask for fewer",
                clustering.params.len()
            ),
        });
    }
    let clustering_seconds = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let atlas = &prepared.atlas;
    let mut projection = project_and_fill(
        backend,
        atlas,
        lt,
        &clustering.params,
        options.min_projection_samples,
        options.projection_sparsity,
    );
    let projection_seconds = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let mut params = clustering.params.clone();
    let mut normals: Vec<Vec3> = atlas.texels.iter().map(|t| t.normal).collect();
    let mut normal_report = None;
    if options.normal_fit {
        let spinner = progress.spinner("normal fit");
        let refine = |data: &crate::model::lumitexels::Lumitexels,
                      params: &[ClusterParams],
                      projection: &Projection,
                      tilts: Vec<[f32; 2]>,
                      rounds: usize| {
            crate::fit::normal_rounds::refine(
                backend,
                atlas,
                data,
                params,
                projection,
                tilts,
                options.min_fit_samples,
                options.cluster.purity,
                &options.cluster,
                &crate::backend::normal_problems::NormalFitOptions {
                    rounds,
                    ..options.normals
                },
                |data, basis| {
                    project_and_fill(
                        backend,
                        atlas,
                        data,
                        basis,
                        options.min_projection_samples,
                        options.projection_sparsity,
                    )
                },
                |m| spinner.set_message(m.to_string()),
            )
        };
        let start = vec![[0.0f32; 2]; lt.texel_count()];
        let mut refined = refine(lt, &params, &projection, start, options.normals.rounds);
        if options.normals.recluster {
            // The mesh normals blurred the highlights, so the first clustering may have
            // split one material by its detail: cluster again on the relit samples, then
            // one more normal round with the new basis.
            spinner.set_message("clustering again with the fitted normals".to_string());
            let relit = refined.lumitexels.as_ref().unwrap_or(lt);
            clustering = split_recluster_fit(
                backend,
                relit,
                options.min_fit_samples,
                &options.cluster,
                |m| spinner.set_message(format!("clustering again: {m}")),
            );
            let projection = project_and_fill(
                backend,
                atlas,
                relit,
                &clustering.params,
                options.min_projection_samples,
                options.projection_sparsity,
            );
            let earlier = refined.report.rounds.clone();
            refined = refine(lt, &clustering.params, &projection, refined.tilts, 1);
            refined.report.rounds.splice(0..0, earlier);
        }
        spinner.finish_and_clear();
        params = refined.params;
        projection = refined.projection;
        normals = refined.normals;
        normal_report = Some(refined.report);
    }
    let normal_fit_seconds = t.elapsed().as_secs_f64();

    let (w, h) = (atlas.width as usize, atlas.height as usize);
    let k = params.len();
    let mut maps = FitMaps {
        width: w,
        height: h,
        clusters: k,
        weights: vec![0.0; w * h * k],
        normals: vec![[0.0; 3]; w * h],
        error: vec![0.0; w * h],
        displacement: None,
    };
    for (t, texel) in atlas.texels.iter().enumerate() {
        let cell = atlas.cell(texel);
        maps.normals[cell] = normals[t].to_array();
        maps.weights[cell * k..(cell + 1) * k].copy_from_slice(projection.of(t));
        maps.error[cell] = projection.error[t] as f32;
    }
    let materials: Vec<Lafortune> = params.iter().map(Lafortune::from_channels).collect();
    let report = FitReport {
        lumifit: env!("CARGO_PKG_VERSION"),
        scan: scan.json_path.clone(),
        backend: backend.name(),
        adapter: backend.adapter(),
        visibility: prepared.visibility_path,
        shadow_map_size: prepared.shadow_map_size,
        counts: Counts {
            texels_covered: atlas.texels.len(),
            texels_with_samples: with_samples,
            texels_fitted: clustering.texels.len(),
            texels_projection_fallback: projection.fallback,
            texels_without_samples: projection.empty,
            samples: lt.sample_count(),
            images: scan.images.len(),
            clusters: k,
            bad_pixels: prepared.stats.bad_pixels.iter().sum(),
        },
        seconds: Stages {
            load: load_seconds,
            atlas: prepared.atlas_seconds,
            visibility_and_resampling: prepared.stats.seconds + prepared.bvh_seconds,
            clustering: clustering_seconds,
            projection: projection_seconds,
            normal_fit: normal_fit_seconds,
            export: 0.0,
        },
        clusters: (0..k)
            .map(|c| ClusterReport {
                error: clustering.errors[c],
                texels: clustering.sizes[c],
                lm: clustering.summaries[c],
            })
            .collect(),
        cluster_counts_tried: clustering.tried.clone(),
        lm_evaluations: clustering.evaluations,
        reassignment_passes: clustering.reassignments,
        reseeded_clusters: clustering.reseeded,
        rejected_pairs: crate::model::visibility::Rejection::ALL
            .iter()
            .map(|r| (r.name(), prepared.stats.rejected.get(*r)))
            .collect(),
        normal_fit: normal_report,
        validation: None,
        relief: Vec::new(),
        options: *options,
        warnings: checks::thin_data(
            atlas.texels.len(),
            clustering.texels.len(),
            projection.fallback,
            projection.empty,
        )
        .into_iter()
        .collect(),
    };
    Ok(FitOutcome {
        materials,
        params,
        clustering,
        projection,
        maps,
        report,
    })
}

/// Project every lumitexel onto `basis`; texels too sparse to project take the blend of
/// one of their surface neighbours in the 5x5 atlas window, or the neighbours' mean,
/// whichever their own samples fit best ([`fill_sparse`],
/// [`crate::model::atlas::Atlas::surface_window`]).
pub fn project_and_fill(
    backend: &dyn Backend,
    atlas: &crate::model::atlas::Atlas,
    lt: &crate::model::lumitexels::Lumitexels,
    basis: &[ClusterParams],
    min_projection_samples: usize,
    sparsity: f64,
) -> Projection {
    let mut projection = project(backend, lt, basis, min_projection_samples, sparsity);
    fill_sparse(&mut projection, backend, lt, basis, |t| {
        atlas.surface_window(t, 2)
    });
    projection
}

/// A candidate model in words: "GGX" or "K lobe(s)".
fn model_label(model: crate::model::lafortune::BasisModel, lobes: usize) -> String {
    match model {
        crate::model::lafortune::BasisModel::Ggx => "the GGX model".to_string(),
        crate::model::lafortune::BasisModel::Lafortune => format!("{lobes} lobe(s)"),
    }
}

/// `materials.json` with each cluster's error and texel count beside its parameters.
#[derive(Serialize)]
pub(crate) struct MaterialsWithStats<'a> {
    pub(crate) model: &'static str,
    pub(crate) clusters: Vec<ClusterWithStats<'a>>,
}

#[derive(Serialize)]
pub(crate) struct ClusterWithStats<'a> {
    #[serde(flatten)]
    pub(crate) brdf: &'a Lafortune,
    pub(crate) error: f64,
    pub(crate) texels: usize,
    /// Per channel, the largest directional albedo over all incident directions (at most
    /// 1: every basis BRDF conserves energy).
    pub(crate) max_albedo: [f64; 3],
}

pub(crate) const NO_SURFACE: [u8; 3] = [40, 40, 40];

impl FitOutcome {
    /// The fit in a few lines, as `fit` and `demo` print it: clusters, the counts tried,
    /// seconds per stage.
    pub fn summary(&self) -> String {
        let r = &self.report;
        let mut text = String::new();
        text += &format!(
            "{} clusters from {} lumitexels ({} samples) on {}\n",
            r.counts.clusters, r.counts.texels_fitted, r.counts.samples, r.backend
        );
        for t in &r.cluster_counts_tried {
            text += &format!(
                "  {} clusters: error {:.4e}, projected {:.4e}{}\n",
                t.clusters,
                t.total_error,
                t.projected_error,
                if t.kept { "" } else { " (split not kept)" }
            );
        }
        if let Some(v) = &r.validation {
            let tried: Vec<String> = v
                .candidates
                .iter()
                .map(|c| {
                    format!(
                        "{}{}{}{}, {} clusters{}: {}",
                        model_label(c.model, c.lobes),
                        if c.normal_fit {
                            ""
                        } else {
                            " on the mesh's normals"
                        },
                        if c.projection_sparsity > 0.0 {
                            format!(", projection sparsity {}", c.projection_sparsity)
                        } else {
                            String::new()
                        },
                        if c.shared_shape {
                            ", lobe shapes shared"
                        } else {
                            ""
                        },
                        c.clusters,
                        if c.fixed_clusters.is_some() {
                            " (fixed)"
                        } else {
                            ""
                        },
                        // f64::MAX marks a rendering that was not finite (excluded).
                        if c.rel_rmse == f64::MAX {
                            "rendering not finite, excluded".to_string()
                        } else {
                            format!("{:.2}%", 100.0 * c.rel_rmse)
                        }
                    )
                })
                .collect();
            let folds: Vec<String> = v
                .folds
                .iter()
                .map(|f| {
                    format!(
                        "{} {:.2}%{}",
                        if f.cameras.is_empty() {
                            format!("{} photographs", f.images)
                        } else {
                            f.cameras.join("+")
                        },
                        100.0 * f.rel_rmse,
                        if f.unobserved > 0.0005 {
                            format!(
                                " ({:.1}% of its pixels unobserved, left out)",
                                100.0 * f.unobserved
                            )
                        } else {
                            String::new()
                        }
                    )
                })
                .collect();
            text += &format!(
                "validation: {} held-out photographs in {} set(s) ({}), re-rendering error {:.2}% with {}{}{}{}{}\n  chosen by the first set [{}]\n",
                v.images,
                v.folds.len(),
                folds.join(", "),
                100.0 * v.rel_rmse,
                model_label(v.chosen_model, v.chosen_lobes),
                if v.chosen_normal_fit { ", normals fitted" } else { " on the mesh's normals" },
                if v.chosen_projection_sparsity > 0.0 { format!(", projection sparsity {}", v.chosen_projection_sparsity) } else { String::new() },
                if v.chosen_shared_shape { ", lobe shapes shared" } else { "" },
                v.chosen_fixed_clusters.map_or(String::new(), |k| format!(", {k} clusters")),
                tried.join("; ")
            );
        }
        for w in &r.warnings {
            text += &format!("warning: {}\n  what to do: {}\n", w.message, w.advice);
        }
        let s = &r.seconds;
        text += &format!(
            "seconds: load {:.2}, atlas {:.2}, visibility+resampling {:.2}, clustering {:.2}, projection {:.2}, export {:.2}\n",
            s.load, s.atlas, s.visibility_and_resampling, s.clustering, s.projection, s.export
        );
        text
    }
}
