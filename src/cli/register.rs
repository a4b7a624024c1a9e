//! `lumifit register`: place the cameras (gantry, points, silhouettes).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use crate::backend::gpu::silhouette::silhouette_renderer;
use crate::cli::args::LoadArgs;
use crate::cli::device::{silhouette_context, BackendChoice, Global};
use crate::cli::progress::Bars;
use crate::io::scan::Scan;
use crate::progress::Progress;
use crate::stages::register::silhouette::PhotometryUse;
use crate::stages::register::Method;

/// `--method`: which of the seed's three ways places the cameras.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// Poses given by a calibrated gantry: validate them, report the mismatch.
    Gantry,
    /// 2D–3D correspondences: DLT, then LM on the reprojection error.
    Points,
    /// Silhouette XOR minimised by downhill simplex, coarse to fine.
    Silhouette,
}

impl From<MethodArg> for Method {
    fn from(m: MethodArg) -> Method {
        match m {
            MethodArg::Gantry => Method::Gantry,
            MethodArg::Points => Method::Points,
            MethodArg::Silhouette => Method::Silhouette,
        }
    }
}

/// `--photometry`: when the silhouette search adds the photographs' shading.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PhotometryArg {
    /// Where the outline alone does not pin the pose.
    Auto,
    /// On every camera.
    Always,
    /// The outline alone.
    Never,
}

impl From<PhotometryArg> for PhotometryUse {
    fn from(p: PhotometryArg) -> PhotometryUse {
        match p {
            PhotometryArg::Auto => PhotometryUse::Auto,
            PhotometryArg::Always => PhotometryUse::Always,
            PhotometryArg::Never => PhotometryUse::Never,
        }
    }
}

#[derive(Args)]
pub struct RegisterCommand {
    scan: PathBuf,
    #[arg(long, value_enum)]
    method: MethodArg,
    /// Correspondences per camera (method points).
    #[arg(long)]
    points: Option<PathBuf>,
    /// Let LM refine the focal length too (method points).
    #[arg(long)]
    focal_free: bool,
    /// Object masks as CAMERA_ID.png, value/255 = the object's coverage of the pixel
    /// (default SCAN/silhouettes).
    #[arg(long)]
    masks: Option<PathBuf>,
    /// Without a mask: object = brightest photograph above this fraction of its
    /// 99.9th percentile.
    #[arg(long, default_value_t = 0.01)]
    threshold: f32,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendChoice,
    /// Report only; leave scan.json as it is.
    #[arg(long)]
    dry_run: bool,
    /// Method silhouette: when to refine the outline's answer with the photographs
    /// against the mesh rendered under the scan's lights: `auto` where the outline alone
    /// does not pin the pose (a near-sphere, a torus about its axis), `always` (also
    /// `--photometry` alone), `never`.
    #[arg(long, value_enum, default_value = "auto", num_args = 0..=1, default_missing_value = "always")]
    photometry: PhotometryArg,
    /// Method silhouette: render the mesh for the photometric term with the materials,
    /// weights and normals of this `lumifit fit` output folder (made for this scan)
    /// instead of Lambertian shading, so glossy and textured objects are predicted from
    /// every view; one gain per photograph stays, as its exposure.
    #[arg(long, value_name = "FIT_DIR")]
    fit: Option<PathBuf>,
    /// Where the per-camera report goes as JSON.
    #[arg(long)]
    report: Option<PathBuf>,
    #[command(flatten)]
    load: LoadArgs,
}

impl RegisterCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        let RegisterCommand {
            scan,
            method,
            points,
            focal_free,
            masks,
            threshold,
            backend: choice,
            dry_run,
            photometry,
            fit,
            report,
            load,
        } = self;
        let method = Method::from(method);
        if fit.is_some() && (method != Method::Silhouette || photometry == PhotometryArg::Never) {
            anyhow::bail!(
                "--fit renders the photometric term of --method silhouette; it needs --method silhouette and --photometry auto or always"
            );
        }
        let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
        let reflectance = match &fit {
            Some(dir) => Some(
                crate::fit::render::FitReflectance::load(dir, &scan)
                    .with_context(|| format!("reading the fit for --fit {}", dir.display()))?,
            ),
            None => None,
        };
        let ctx = if method == Method::Points && choice == BackendChoice::Auto {
            // Silhouettes only report the mismatch here: no warning without a GPU.
            crate::backend::gpu::device::GpuContext::new(global.adapter.as_deref())
                .ok()
                .map(std::sync::Arc::new)
        } else {
            silhouette_context(choice, global)?
        };
        let renderer = silhouette_renderer(ctx.as_deref(), &scan.mesh);
        let bar = Bars::new(global.quiet).bar(scan.cameras.len() as u64, "registering");
        let reports = crate::stages::register::register_scan(
            &scan,
            method,
            points.as_deref(),
            focal_free,
            &crate::stages::register::silhouette::MaskSource {
                dir: masks,
                threshold,
            },
            renderer.as_ref(),
            reflectance
                .as_ref()
                .map(|r| r as &dyn crate::stages::register::photometric::Reflectance),
            &crate::stages::register::silhouette::SilhouetteOptions {
                photometry: photometry.into(),
                ..Default::default()
            },
            |done, _| bar.set_position(done as u64),
        )?;
        bar.finish_and_clear();
        println!("silhouettes on {}", renderer.name());
        for r in &reports {
            let xor = |v: Option<usize>| v.map_or("-".to_string(), |x| x.to_string());
            let extra = r.points.as_ref().map_or(String::new(), |p| {
                format!(
                    ", {} points: RMS {:.3} px linear, {:.3} px refined, fx {:.2}",
                    p.points, p.linear_rms_px, p.refined_rms_px, p.fx
                )
            });
            let aa = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.1}"));
            println!(
                "{:<10} silhouette mismatch {} -> {} of {} object pixels (anti-aliased {} -> {}) ({} images: {}){extra}",
                r.camera,
                xor(r.xor_before),
                xor(r.xor_after),
                xor(r.mask_pixels),
                aa(r.mismatch_before),
                aa(r.mismatch_after),
                r.images.len(),
                r.images.join(", ")
            );
        }
        if let Some(path) = report {
            crate::io::atomic::write_json(&path, &reports)?;
        }
        for r in &reports {
            if let (Some(c), Some(fit)) = (r.mask_coverage, &r.silhouette) {
                let known = r.known_fraction.map_or(String::new(), |f| {
                    format!(
                        " (over the {:.0}% of it that is lit in some photograph or far from the unlit part)",
                        100.0 * f
                    )
                });
                let photometry = match (fit.photometric_residual, fit.photometric_points) {
                    (Some(e), Some(n)) => format!(
                        "; with the {} shading of {n} vertices (residual {:.2}% of the photographs' energy)",
                        if fit.photometric_model.as_deref().is_some_and(|m| m != "lambertian") {
                            "fit's"
                        } else {
                            "Lambertian"
                        },
                        100.0 * e
                    ),
                    _ => String::new(),
                };
                println!(
                    "{:<10} mask covers {:.0}% of the mesh silhouette{known}; least pinned motion: {} (±{:.2} px){photometry}",
                    r.camera,
                    100.0 * c,
                    fit.weakest_motion,
                    fit.uncertainty_px.first().copied().unwrap_or(0.0)
                );
            }
        }
        let refused: Vec<String> = reports.iter().filter_map(|r| r.refusal.clone()).collect();
        if !refused.is_empty() {
            // Nothing is written: the poses could not be trusted.
            return Err(crate::stages::register::RegisterError::Refused {
                path: scan.json_path.clone(),
                reasons: refused,
            }
            .into());
        }
        if method != Method::Gantry && !dry_run {
            crate::stages::register::write_registration(&scan.json_path, &reports)?;
            println!(
                "wrote the poses of {} cameras into {} (the previous file kept beside it as {}.*.bak)",
                reports.len(),
                scan.json_path.display(),
                scan.json_path
                    .file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
            );
        }
        Ok(())
    }
}
