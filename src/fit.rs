//! `lumifit fit`: scan → lumitexels → basis BRDFs (split–recluster–fit) → per-texel
//! blend weights (projection), with every output of SPEC section 3 and the previews.

use glam::Vec3;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::atlas::NO_TEXEL;
use crate::backend::{Backend, ClusterParams};
use crate::cluster::{split_recluster_fit, ClusterOptions, Clustering, CountTried};
use crate::export::{self, tonemap_scaled, viridis, write_exr_channels, RgbImage};
use crate::lafortune::{Lafortune, MaterialsFile};
use crate::lm::Summary;
use crate::pipeline::{prepare_on, Prepared};
use crate::projection::{fill_sparse, project, Projection};
use crate::render::{Appearance, PixelSampling, PixelTrace, Renderer};
use crate::resample::ResampleOptions;
use crate::scan::{Scan, ScanError};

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
    pub normals: crate::normal_fit::NormalFitOptions,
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
            normals: crate::normal_fit::NormalFitOptions::default(),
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
}

impl FitMaps {
    pub fn weights_at(&self, cell: usize) -> &[f32] {
        &self.weights[cell * self.clusters..(cell + 1) * self.clusters]
    }

    /// Write `weights.exr` (w0, w1, ...) and `normals.exr` (X, Y, Z).
    pub fn write(&self, dir: &Path) -> Result<(), export::ExportError> {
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
        write_exr_channels(&dir.join("weights.exr"), self.width, self.height, &channels)?;
        let axis = |a: usize| self.normals.iter().map(|n| n[a]).collect::<Vec<f32>>();
        let (x, y, z) = (axis(0), axis(1), axis(2));
        write_exr_channels(
            &dir.join("normals.exr"),
            self.width,
            self.height,
            &[("X", &x), ("Y", &y), ("Z", &z)],
        )
    }

    /// Read a fit's maps (for `render`): `clusters` weight channels and the normals.
    pub fn load(dir: &Path, clusters: usize) -> Result<FitMaps, ScanError> {
        let names: Vec<String> = (0..clusters).map(|c| format!("w{c}")).collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let (width, height, planes) = export::read_exr_channels(&dir.join("weights.exr"), &refs)?;
        let (nw, nh, n) = export::read_exr_channels(&dir.join("normals.exr"), &["X", "Y", "Z"])?;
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
        })
    }
}

/// A fitted object as the renderer sees it: weights and normals interpolated bilinearly
/// between texel centres (cells without surface left out).
pub struct FitAppearance<'a> {
    pub materials: &'a [Lafortune],
    pub maps: &'a FitMaps,
}

impl Appearance for FitAppearance<'_> {
    fn materials(&self) -> &[Lafortune] {
        self.materials
    }

    fn shading(&self, hit: &PixelTrace) -> (Vec<f32>, Vec3) {
        let (w, h) = (self.maps.width, self.maps.height);
        // Continuous texel coordinates with centres at integers (SPEC texel convention).
        let x = hit.uv.x * w as f32 - 0.5;
        let y = (1.0 - hit.uv.y) * h as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let k = self.maps.clusters;
        let mut weights = vec![0.0f32; k];
        let mut normal = Vec3::ZERO;
        let mut total = 0.0;
        for (dx, dy, bw) in [
            (0, 0, (1.0 - fx) * (1.0 - fy)),
            (1, 0, fx * (1.0 - fy)),
            (0, 1, (1.0 - fx) * fy),
            (1, 1, fx * fy),
        ] {
            let cx = (x0 as i64 + dx).clamp(0, w as i64 - 1) as usize;
            let cy = (y0 as i64 + dy).clamp(0, h as i64 - 1) as usize;
            let cell = cy * w + cx;
            let n = Vec3::from_array(self.maps.normals[cell]);
            if n == Vec3::ZERO || bw <= 0.0 {
                continue;
            }
            total += bw;
            normal += n * bw;
            for (acc, v) in weights.iter_mut().zip(self.maps.weights_at(cell)) {
                *acc += bw * v;
            }
        }
        if total <= 0.0 {
            return (weights, hit.normal);
        }
        for v in &mut weights {
            *v /= total;
        }
        (weights, normal.try_normalize().unwrap_or(hit.normal))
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
    pub visibility: crate::visibility::VisibilityPath,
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
    pub normal_fit: Option<crate::normal_fit::NormalFitReport>,
    pub options: FitOptions,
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
    Export(#[from] export::ExportError),
    #[error("{path}: no lumitexel has at least {min} samples ({with} have any): check the visibility thresholds, masks and camera registration (lumifit inspect shows the rejections)", path = .path.display())]
    TooFewSamples {
        path: PathBuf,
        min: usize,
        with: usize,
    },
}

/// Fit a loaded scan. `load_seconds` is reported as the load stage.
pub fn fit_scan(
    scan: &Scan,
    backend: &dyn Backend,
    options: &FitOptions,
    load_seconds: f64,
    quiet: bool,
) -> Result<(FitOutcome, Prepared), FitError> {
    let prepared = prepare_on(scan, &options.resample, backend.gpu(), quiet)?;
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
    let t = Instant::now();
    let spinner = crate::progress::spinner(quiet, "clustering");
    let mut clustering = split_recluster_fit(
        backend,
        lt,
        options.min_fit_samples,
        &options.cluster,
        |m| spinner.set_message(m.to_string()),
    );
    spinner.finish_and_clear();
    let clustering_seconds = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let atlas = &prepared.atlas;
    let mut projection = project_and_fill(
        backend,
        atlas,
        lt,
        &clustering.params,
        options.min_projection_samples,
    );
    let projection_seconds = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let mut params = clustering.params.clone();
    let mut normals: Vec<Vec3> = atlas.texels.iter().map(|t| t.normal).collect();
    let mut normal_report = None;
    if options.normal_fit {
        let spinner = crate::progress::spinner(quiet, "normal fit");
        let refine = |data: &crate::resample::Lumitexels,
                      params: &[ClusterParams],
                      projection: &Projection,
                      tilts: Vec<[f32; 2]>,
                      rounds: usize| {
            crate::normal_fit::refine(
                backend,
                atlas,
                data,
                params,
                projection,
                tilts,
                options.min_fit_samples,
                options.cluster.purity,
                &options.cluster.lm,
                &crate::normal_fit::NormalFitOptions {
                    rounds,
                    ..options.normals
                },
                |data, basis| {
                    project_and_fill(backend, atlas, data, basis, options.min_projection_samples)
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
            spinner.set_message("clustering again with the fitted normals");
            clustering = split_recluster_fit(
                backend,
                &refined.lumitexels,
                options.min_fit_samples,
                &options.cluster,
                |m| spinner.set_message(format!("clustering again: {m}")),
            );
            let projection = project_and_fill(
                backend,
                atlas,
                &refined.lumitexels,
                &clustering.params,
                options.min_projection_samples,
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
        rejected_pairs: crate::visibility::Rejection::ALL
            .iter()
            .map(|r| (r.name(), prepared.stats.rejected.get(*r)))
            .collect(),
        normal_fit: normal_report,
        options: *options,
    };
    Ok((
        FitOutcome {
            materials,
            params,
            clustering,
            projection,
            maps,
            report,
        },
        prepared,
    ))
}

/// Project every lumitexel onto `basis`; texels too sparse to project take the mean
/// weights of their neighbours in the 5x5 atlas window ([`fill_sparse`]).
pub fn project_and_fill(
    backend: &dyn Backend,
    atlas: &crate::atlas::Atlas,
    lt: &crate::resample::Lumitexels,
    basis: &[ClusterParams],
    min_projection_samples: usize,
) -> Projection {
    let mut projection = project(backend, lt, basis, min_projection_samples);
    let (aw, ah) = (atlas.width as i64, atlas.height as i64);
    fill_sparse(&mut projection, backend, lt, basis, |t| {
        let texel = &atlas.texels[t as usize];
        let (c, r) = (texel.column as i64, texel.row as i64);
        let mut out = Vec::with_capacity(24);
        for y in (r - 2).max(0)..=(r + 2).min(ah - 1) {
            for x in (c - 2).max(0)..=(c + 2).min(aw - 1) {
                let u = atlas.index[(y * aw + x) as usize];
                if u != NO_TEXEL && u != t {
                    out.push(u);
                }
            }
        }
        out
    });
    projection
}

/// `materials.json` with each cluster's error and texel count beside its parameters.
#[derive(Serialize)]
struct MaterialsWithStats<'a> {
    model: &'static str,
    clusters: Vec<ClusterWithStats<'a>>,
}

#[derive(Serialize)]
struct ClusterWithStats<'a> {
    #[serde(flatten)]
    brdf: &'a Lafortune,
    error: f64,
    texels: usize,
}

/// Write every output into `out`: SPEC files, then previews, `report.json` last.
pub fn write_fit(
    out: &Path,
    scan: &Scan,
    prepared: &Prepared,
    outcome: &mut FitOutcome,
    options: &FitOptions,
    quiet: bool,
) -> Result<Vec<PathBuf>, FitError> {
    let t = Instant::now();
    let materials = MaterialsWithStats {
        model: "lafortune",
        clusters: outcome
            .materials
            .iter()
            .zip(&outcome.report.clusters)
            .map(|(brdf, c)| ClusterWithStats {
                brdf,
                error: c.error,
                texels: c.texels,
            })
            .collect(),
    };
    export::write_json(&out.join("materials.json"), &materials)?;
    outcome.maps.write(out)?;
    let normal_map = out.join("normal_map.png");
    crate::normal_fit::normal_map(&scan.mesh, &prepared.atlas, &outcome.maps.normals)
        .write_png(&normal_map)?;
    let mut written = vec![
        out.join("materials.json"),
        out.join("weights.exr"),
        out.join("normals.exr"),
        normal_map,
    ];
    written.extend(write_previews(
        out, scan, prepared, outcome, options, quiet,
    )?);
    outcome.report.seconds.export = t.elapsed().as_secs_f64();
    export::write_json(&out.join("report.json"), &outcome.report)?;
    written.push(out.join("report.json"));
    Ok(written)
}

/// Distinct colours for cluster maps.
pub const PALETTE: [[u8; 3]; 10] = [
    [230, 159, 0],
    [86, 180, 233],
    [0, 158, 115],
    [240, 228, 66],
    [0, 114, 178],
    [213, 94, 0],
    [204, 121, 167],
    [150, 150, 150],
    [120, 60, 30],
    [255, 255, 255],
];

const NO_SURFACE: [u8; 3] = [40, 40, 40];

fn write_previews(
    out: &Path,
    scan: &Scan,
    prepared: &Prepared,
    outcome: &FitOutcome,
    options: &FitOptions,
    quiet: bool,
) -> Result<Vec<PathBuf>, FitError> {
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
        clusters.pixels[cell] = PALETTE[best % PALETTE.len()];
        let rho: [f32; 3] = [0, 1, 2].map(|c| {
            (0..k)
                .map(|m| wts[m] * outcome.materials[m].rho_d[c] as f32)
                .sum()
        });
        albedo.pixels[cell] = rho.map(export::srgb8);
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
    let bar = crate::progress::bar(quiet, count as u64, "previews");
    for i in 0..count {
        let k = i * scan.images.len() / count.max(1);
        let entry = &scan.images[k];
        let camera = &scan.cameras[entry.camera];
        let light = &scan.lights[entry.light];
        let photo = scan.load_photo(k)?;
        let rendered = renderer.render(camera, light, 4, PixelSampling::Stratified, 0.0);
        let scale = export::exposure(&photo.rgb);
        let side = tonemap_scaled(photo.width, photo.height, &photo.rgb, scale)
            .beside(&tonemap_scaled(photo.width, photo.height, &rendered, scale));
        let path = dir.join(format!("photo_vs_render_{k:03}.png"));
        side.write_png(&path)?;
        written.push(path);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(written)
}

/// Render a fit (`materials.json`, `weights.exr`, `normals.exr` in `fit_dir`) for every
/// image of `scan` into `out`, under the images' own file names.
pub fn render_fit(
    fit_dir: &Path,
    scan: &Scan,
    out: &Path,
    spp: usize,
    quiet: bool,
) -> Result<usize, FitError> {
    let path = fit_dir.join("materials.json");
    let text = std::fs::read_to_string(&path).map_err(|source| ScanError::Io {
        path: path.clone(),
        source,
    })?;
    let materials: MaterialsFile =
        serde_json::from_str(&text).map_err(|source| ScanError::Json {
            path: path.clone(),
            source,
        })?;
    if materials.model != "lafortune"
        || materials.clusters.is_empty()
        || !materials.clusters.iter().all(Lafortune::is_finite)
    {
        return Err(ScanError::Invalid {
            path,
            problem: "expected model \"lafortune\" with at least one cluster of finite parameters"
                .into(),
        }
        .into());
    }
    let maps = FitMaps::load(fit_dir, materials.clusters.len())?;
    if [maps.width as u32, maps.height as u32] != scan.texture_size {
        return Err(ScanError::Invalid {
            path: fit_dir.join("weights.exr"),
            problem: format!(
                "is {}x{} but the scan's texture_size is {}x{}",
                maps.width, maps.height, scan.texture_size[0], scan.texture_size[1]
            ),
        }
        .into());
    }
    let bvh = crate::visibility::MeshBvh::build(&scan.mesh);
    let appearance = FitAppearance {
        materials: &materials.clusters,
        maps: &maps,
    };
    let renderer = Renderer {
        mesh: &scan.mesh,
        bvh: &bvh,
        appearance: &appearance,
    };
    let bar = crate::progress::bar(quiet, scan.images.len() as u64, "rendering");
    for entry in &scan.images {
        let camera = &scan.cameras[entry.camera];
        let light = &scan.lights[entry.light];
        let pixels = renderer.render(camera, light, spp, PixelSampling::Stratified, 0.0);
        export::write_exr_rgb(
            &out.join(&entry.name),
            camera.width as usize,
            camera.height as usize,
            &pixels,
        )?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(scan.images.len())
}
