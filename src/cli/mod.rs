//! The `lumifit` command line.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};

use crate::backend::cpu::CpuBackend;
use crate::backend::gpu::device::GpuContext;
use crate::backend::gpu::GpuBackend;
use crate::backend::Backend;
use crate::fit::inspect::inspect;
use crate::fit::outputs::write_fit;
use crate::fit::pipeline::prepare;
use crate::fit::render::render_fit;
use crate::fit::samples::fit_samples;
use crate::fit::{fit_scan, FitOptions};
use crate::io::samples_csv::read_samples_csv;
use crate::io::scan::{Scan, ScanLoadOptions};
use crate::lab::evaluate::{against_ground_truth, image_error, RelativeRms};
use crate::lab::synth::check::{resampling_accuracy, GroundTruth};
use crate::lab::synth::SynthOptions;
use crate::model::visibility::{VisibilityOptions, VisibilityPath};
use crate::stages::cluster::ClusterOptions;
use crate::stages::resample::ResampleOptions;

#[derive(Parser)]
#[command(
    name = "lumifit",
    version,
    about = "Spatially varying BRDFs (Lafortune) from HDR photographs of a scanned object"
)]
struct Cli {
    /// No progress bars.
    #[arg(long, global = true)]
    quiet: bool,
    /// GPU adapter to use: part of its name (also LUMIFIT_ADAPTER).
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a synthetic scan (SPEC format) with ground truth.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        options: SynthOptions,
        #[command(flatten)]
        calibration: CalibrationSynthArgs,
    },
    /// Light positions from photographs of mirror spheres (a calibration JSON); writes
    /// them into a scan.json's lights.
    CalibrateLights {
        calibration: PathBuf,
        /// scan.json (or its folder) whose lights get the positions.
        #[arg(long)]
        scan: Option<PathBuf>,
        /// Where the report (positions, rays, residuals, skips) goes as JSON.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Place the cameras: validate gantry poses, pose from 2D-3D points, or silhouette
    /// registration; writes the refined world_to_camera into scan.json.
    Register {
        scan: PathBuf,
        #[arg(long, value_enum)]
        method: crate::stages::register::Method,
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
        /// Where the per-camera report goes as JSON.
        #[arg(long)]
        report: Option<PathBuf>,
        #[command(flatten)]
        load: LoadArgs,
    },
    /// Summarise a scan before fitting, and draw registration and coverage pictures.
    Inspect {
        scan: PathBuf,
        /// Where the pictures go (default SCAN/inspect).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Which photograph to draw the registration check on (index in scan.json).
        #[arg(long, default_value_t = 0)]
        image: usize,
        #[command(flatten)]
        load: LoadArgs,
        #[command(flatten)]
        visibility: VisibilityArgs,
    },
    /// Fit basis BRDFs and per-texel blend weights to a scan (SPEC section 3 outputs).
    Fit {
        scan: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        fit: FitArgs,
        #[command(flatten)]
        load: LoadArgs,
        #[command(flatten)]
        visibility: VisibilityArgs,
    },
    /// Fit a scan on the CPU and on the GPU and print, per stage, the largest and mean
    /// differences of their answers and the speed ratio.
    Compare {
        scan: PathBuf,
        /// Number of basis BRDFs; by default chosen by the projected-error criterion.
        #[arg(long)]
        clusters: Option<usize>,
        /// Lobes per basis BRDF (1-3).
        #[arg(long, default_value_t = 1)]
        lobes: usize,
        /// Timed calls per kernel (the best is reported).
        #[arg(long, default_value_t = 3)]
        repeat: usize,
        #[command(flatten)]
        load: LoadArgs,
        #[command(flatten)]
        visibility: VisibilityArgs,
    },
    /// Render a fit for every image entry of a scan (its cameras and lights) into EXRs.
    Render {
        fit: PathBuf,
        scan: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Samples per pixel (a square grid at cell centres).
        #[arg(long, default_value_t = 4)]
        spp: usize,
        #[command(flatten)]
        load: LoadArgs,
    },
    /// Fit one BRDF to samples of a homogeneous material (SPEC section 4).
    FitSamples {
        csv: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        lobes: usize,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
        /// Exponent starts (1-3); the best per channel is kept.
        #[arg(long, default_value_t = 3)]
        starts: usize,
    },
    /// Synthesise the default scan, fit it, and print how close the fit is to the truth.
    Demo {
        #[arg(long, default_value = "lumifit-demo")]
        out: PathBuf,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
    },
    /// Benchmarks that print their figures (see README).
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Synthesis and resampling of a synthetic scan: seconds and samples per second.
    Resample {
        #[command(flatten)]
        options: SynthOptions,
        /// Resampling repetitions (the best is reported).
        #[arg(long, default_value_t = 3)]
        repeat: usize,
        /// Paths to run (comma-separated); with gpu, both paths run side by side on the
        /// same scan and their decisions and values are compared.
        #[arg(long, value_delimiter = ',', value_enum, default_values = ["cpu"])]
        visibility: Vec<VisibilityPath>,
    },
    /// A full fit of a synthetic scan: seconds per stage.
    Fit {
        #[command(flatten)]
        options: SynthOptions,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
    },
    /// Samples per second of lm_normal_equations and texel_errors on each backend.
    Kernels {
        /// Sample counts to run (comma-separated).
        #[arg(long, value_delimiter = ',', default_values_t = [100_000usize, 1_000_000, 10_000_000])]
        samples: Vec<usize>,
        #[arg(long, default_value_t = 2)]
        lobes: usize,
        /// Clusters of lm_normal_equations and candidates of texel_errors.
        #[arg(long, default_value_t = 4)]
        clusters: usize,
        /// Samples per lumitexel.
        #[arg(long, default_value_t = 30)]
        per_texel: usize,
        /// Timed calls after the first (the best is reported).
        #[arg(long, default_value_t = 3)]
        repeat: usize,
        /// Backends to compare (comma-separated).
        #[arg(long, value_delimiter = ',', value_enum, default_values = ["cpu", "gpu"])]
        backends: Vec<BackendChoice>,
    },
    /// The normal fit on a detailed synthetic scene: normal, BRDF and re-rendering errors
    /// with and without it, GPU against CPU normals, per-texel fits per second.
    Normals {
        #[command(flatten)]
        options: SynthOptions,
        /// Backends to time (comma-separated); the fits run on the first.
        #[arg(long, value_delimiter = ',', value_enum, default_values = ["cpu", "gpu"])]
        backends: Vec<BackendChoice>,
        /// Timed calls of the kernel per backend (the best is reported).
        #[arg(long, default_value_t = 3)]
        repeat: usize,
        /// Keep the scans and fits here (default: a temporary folder).
        #[arg(long)]
        keep: Option<PathBuf>,
    },
    /// Calibration figures: lights from mirror spheres, poses from points and from
    /// silhouettes, and a full fit after registration against one with the true poses.
    Calibrate {
        #[command(flatten)]
        options: SynthOptions,
        /// Image noise of the mirror-sphere photographs (comma-separated).
        #[arg(long, value_delimiter = ',', default_values_t = [0.0f32, 0.02])]
        light_noise: Vec<f32>,
        #[arg(long, default_value_t = 12)]
        points: usize,
        #[arg(long, default_value_t = 0.5)]
        point_noise: f64,
        /// Pose perturbation: degrees and fraction of the distance.
        #[arg(long, default_value = "2,0.02", value_parser = parse_pair)]
        perturb: (f64, f64),
        /// Skip the two full fits.
        #[arg(long)]
        no_fit: bool,
        /// Skip the mirror spheres.
        #[arg(long)]
        no_lights: bool,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
    },
    /// fit-samples on generated samples of the peers' two-lobe material.
    FitSamples {
        #[arg(long, default_value_t = 1_000_000)]
        n: usize,
        #[arg(long, default_value_t = 2)]
        lobes: usize,
        #[arg(long, default_value_t = 0.02)]
        noise: f64,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
    },
}

#[derive(Args)]
struct CalibrationSynthArgs {
    /// Also write photographs of mirror spheres under the scan's lights into
    /// OUT/calibration (calibration.json for calibrate-lights).
    #[arg(long)]
    mirror_spheres: bool,
    /// Perturb the camera poses by DEG degrees and FRAC of their distance (true poses in
    /// ground_truth/cameras.json, object masks in silhouettes/).
    #[arg(long, value_name = "DEG,FRAC", value_parser = parse_pair)]
    perturb_poses: Option<(f64, f64)>,
}

fn parse_pair(s: &str) -> std::result::Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected two numbers A,B, got \"{s}\""))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x >= 0.0)
            .ok_or_else(|| format!("\"{v}\" is not a finite number >= 0"))
    };
    Ok((parse(a)?, parse(b)?))
}

/// A silhouette renderer for `register`: the GPU render pass, or the CPU reference.
fn silhouette_context(choice: BackendChoice) -> Result<Option<GpuContext>> {
    match choice {
        BackendChoice::Cpu => Ok(None),
        BackendChoice::Gpu => Ok(Some(GpuContext::new(adapter_choice())?)),
        BackendChoice::Auto => match GpuContext::new(adapter_choice()) {
            Ok(ctx) => Ok(Some(ctx)),
            Err(e) => {
                eprintln!("warning: {e}; rendering silhouettes on the CPU");
                Ok(None)
            }
        },
    }
}

fn silhouette_renderer<'a>(
    ctx: Option<&'a GpuContext>,
    mesh: &'a crate::model::mesh::Mesh,
) -> Box<dyn crate::backend::SilhouetteRenderer + 'a> {
    match ctx {
        Some(ctx) => Box::new(crate::backend::gpu::silhouette::GpuSilhouette::new(
            ctx, mesh,
        )),
        None => Box::new(crate::backend::cpu::silhouette::CpuSilhouette(mesh)),
    }
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum BackendChoice {
    Auto,
    Cpu,
    Gpu,
}

/// The backend asked for. `gpu` needs an adapter (lavapipe counts) and fails without
/// one; `auto` takes a GPU adapter when one exists and otherwise the CPU, with a
/// one-line warning.
fn backend(choice: BackendChoice, adapter: Option<&str>) -> Result<Box<dyn Backend>> {
    match choice {
        BackendChoice::Cpu => Ok(Box::new(CpuBackend)),
        BackendChoice::Gpu => Ok(Box::new(GpuBackend::new(GpuContext::new(adapter)?))),
        BackendChoice::Auto => match GpuContext::new(adapter) {
            Ok(ctx) => Ok(Box::new(GpuBackend::new(ctx))),
            Err(e) => {
                eprintln!("warning: {e}; using the CPU backend");
                Ok(Box::new(CpuBackend))
            }
        },
    }
}

#[derive(Args)]
struct FitArgs {
    /// Number of basis BRDFs; by default chosen by the projected-error criterion.
    #[arg(long)]
    clusters: Option<usize>,
    /// Lobes per basis BRDF (1-3).
    #[arg(long, default_value_t = 1)]
    lobes: usize,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendChoice,
    /// Keep the mesh normals: skip the per-texel normal fit.
    #[arg(long)]
    no_normal_fit: bool,
}

impl FitArgs {
    fn options(&self, visibility: &VisibilityArgs) -> Result<FitOptions> {
        if !(1..=crate::model::lafortune::MAX_LOBES).contains(&self.lobes) {
            anyhow::bail!("--lobes must be 1, 2 or 3");
        }
        if self.clusters == Some(0) {
            anyhow::bail!("--clusters must be at least 1");
        }
        Ok(FitOptions {
            cluster: ClusterOptions {
                lobes: self.lobes,
                clusters: self.clusters,
                ..ClusterOptions::default()
            },
            resample: visibility.options(),
            normal_fit: !self.no_normal_fit,
            ..FitOptions::default()
        })
    }
}

#[derive(Args)]
struct LoadArgs {
    /// Drop degenerate triangles (zero area in 3D or UV) instead of failing; they are counted.
    #[arg(long)]
    skip_degenerate: bool,
}

impl LoadArgs {
    fn options(&self) -> ScanLoadOptions {
        ScanLoadOptions {
            mesh: crate::model::mesh::MeshLoadOptions {
                skip_degenerate: self.skip_degenerate,
            },
        }
    }
}

#[derive(Args)]
struct VisibilityArgs {
    /// Minimum cosine between normal and view direction for a sample.
    #[arg(long, default_value_t = VisibilityOptions::default().min_cos_view)]
    min_cos_view: f32,
    /// Minimum cosine between normal and light direction for a sample.
    #[arg(long, default_value_t = VisibilityOptions::default().min_cos_light)]
    min_cos_light: f32,
    /// Where visibility and resampling run: cpu (ray casting, the reference) or gpu (depth
    /// and shadow maps); default: the fit's backend.
    #[arg(long, value_enum)]
    visibility: Option<VisibilityPath>,
}

impl VisibilityArgs {
    fn options(&self) -> ResampleOptions {
        ResampleOptions {
            visibility: VisibilityOptions {
                min_cos_view: self.min_cos_view,
                min_cos_light: self.min_cos_light,
                ..VisibilityOptions::default()
            },
            path: self.visibility,
            ..ResampleOptions::default()
        }
    }
}

/// `--adapter`, set once in main.
static ADAPTER: std::sync::OnceLock<Option<String>> = std::sync::OnceLock::new();

fn adapter_choice() -> Option<&'static str> {
    ADAPTER.get().and_then(|a| a.as_deref())
}

pub fn main() {
    let cli = Cli::parse();
    let _ = ADAPTER.set(cli.adapter.clone());
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth {
            out,
            options,
            calibration,
        } => {
            let summary = synthesise(&options, &out, cli.quiet)?;
            synth_calibration(&options, &calibration, &out)?;
            println!(
                "wrote {} ({} images, {} triangles, {} covered texels) in {:.1} s ({:.1} s rendering)",
                out.display(),
                summary.images,
                summary.triangles,
                summary.covered_texels,
                summary.total_seconds,
                summary.render_seconds
            );
        }
        Command::CalibrateLights {
            calibration,
            scan,
            report,
        } => calibrate_lights_command(&calibration, scan.as_deref(), report.as_deref(), cli.quiet)?,
        Command::Register {
            scan,
            method,
            points,
            focal_free,
            masks,
            threshold,
            backend: choice,
            dry_run,
            report,
            load,
        } => {
            let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
            let ctx = if method == crate::stages::register::Method::Points
                && choice == BackendChoice::Auto
            {
                // Silhouettes only report the mismatch here: no warning without a GPU.
                GpuContext::new(adapter_choice()).ok()
            } else {
                silhouette_context(choice)?
            };
            let renderer = silhouette_renderer(ctx.as_ref(), &scan.mesh);
            let bar = crate::progress::bar(cli.quiet, scan.cameras.len() as u64, "registering");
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
                &Default::default(),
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
            if method != crate::stages::register::Method::Gantry && !dry_run {
                crate::stages::register::write_registration(&scan.json_path, &reports)?;
                println!(
                    "wrote the poses of {} cameras into {}",
                    reports.len(),
                    scan.json_path.display()
                );
            }
        }
        Command::Inspect {
            scan,
            out,
            image,
            load,
            visibility,
        } => {
            let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
            let out = out.unwrap_or_else(|| scan.dir.join("inspect"));
            let summary = inspect(&scan, &visibility.options(), &out, image, cli.quiet)
                .context("inspecting the scan")?;
            print!("{summary}");
        }
        Command::Fit {
            scan,
            out,
            fit,
            load,
            visibility,
        } => {
            let options = fit.options(&visibility)?;
            let backend = backend(fit.backend, adapter_choice())?;
            let t = Instant::now();
            let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
            let load_seconds = t.elapsed().as_secs_f64();
            let (mut outcome, prepared) =
                fit_scan(&scan, backend.as_ref(), &options, load_seconds, cli.quiet)
                    .context("fitting")?;
            let written = write_fit(&out, &scan, &prepared, &mut outcome, &options, cli.quiet)
                .with_context(|| format!("writing the fit to {}", out.display()))?;
            print_fit(&outcome);
            println!("wrote {} files into {}", written.len(), out.display());
        }
        Command::Compare {
            scan,
            clusters,
            lobes,
            repeat,
            load,
            visibility,
        } => {
            let mut options = FitArgs {
                clusters,
                lobes,
                backend: BackendChoice::Cpu,
                no_normal_fit: false,
            }
            .options(&visibility)?;
            // Each fit resamples on its own backend's path; both paths are compared below.
            options.resample.path = None;
            let gpu = GpuBackend::new(GpuContext::new(adapter_choice())?);
            let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
            let rows =
                crate::lab::compare::compare(&scan, &CpuBackend, &gpu, &options, repeat, cli.quiet)
                    .context("comparing the backends")?;
            println!(
                "{} against cpu ({} threads)",
                gpu.name(),
                rayon::current_num_threads()
            );
            println!(
                "{:<22} {:<42} {:>11} {:>11}  {:>9} {:>9} {:>7}  worst at",
                "stage", "difference of", "max", "mean", "cpu s", "gpu s", "speedup"
            );
            for r in &rows {
                println!(
                    "{:<22} {:<42} {:>11.3e} {:>11.3e}  {:>9.4} {:>9.4} {:>6.2}x  {}",
                    r.stage,
                    r.measure,
                    r.max_difference,
                    r.mean_difference,
                    r.reference_seconds,
                    r.other_seconds,
                    r.speedup(),
                    r.worst
                );
            }
            let cmp = crate::lab::compare_visibility::compare_visibility(
                &scan,
                &gpu.ctx,
                &visibility.options(),
            )
            .context("comparing visibility and resampling")?;
            crate::lab::compare_visibility::print_comparison(&cmp);
        }
        Command::Render {
            fit,
            scan,
            out,
            spp,
            load,
        } => {
            let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
            let n = render_fit(&fit, &scan, &out, spp, cli.quiet).context("rendering the fit")?;
            println!("rendered {n} images into {}", out.display());
        }
        Command::FitSamples {
            csv,
            out,
            lobes,
            backend: choice,
            starts,
        } => {
            if !(1..=crate::model::lafortune::MAX_LOBES).contains(&lobes) {
                anyhow::bail!("--lobes must be 1, 2 or 3");
            }
            let backend = backend(choice, adapter_choice())?;
            let set = read_samples_csv(&csv)?;
            if set.skipped_non_finite + set.skipped_below_horizon > 0 {
                eprintln!(
                    "warning: {}: skipped {} rows with NaN/inf values and {} with a direction at or below the horizon",
                    csv.display(),
                    set.skipped_non_finite,
                    set.skipped_below_horizon
                );
            }
            let fit = fit_samples(backend.as_ref(), &set, lobes, starts, &Default::default());
            crate::io::atomic::write_json(
                &out.join("materials.json"),
                &crate::model::lafortune::MaterialsFile::new(vec![fit.material.clone()]),
            )?;
            crate::io::atomic::write_json(
                &out.join("report.json"),
                &serde_json::json!({
                    "lumifit": env!("CARGO_PKG_VERSION"),
                    "samples": set.rows,
                    "skipped_non_finite": set.skipped_non_finite,
                    "skipped_below_horizon": set.skipped_below_horizon,
                    "renormalised_directions": set.renormalised,
                    "backend": backend.name(),
                    "lobes": lobes,
                    "final_error": fit.cost,
                    "iterations": fit.lm.map(|s| s.iterations),
                    "lm": fit.lm,
                    "evaluations": fit.evaluations,
                    "start_samples": fit.start_samples,
                    "start_evaluations": fit.start_evaluations,
                    "seconds": fit.seconds,
                }),
            )?;
            println!("{}", serde_json::to_string(&fit.material)?);
            println!(
                "samples={} seconds={:.3} cost={:.6e}",
                set.rows, fit.seconds, fit.cost
            );
        }
        Command::Demo {
            out,
            backend: choice,
        } => demo(&out, choice, cli.quiet)?,
        Command::Bench(b) => match b {
            BenchCommand::Resample {
                options,
                repeat,
                visibility,
            } => bench(&options, repeat, &visibility, cli.quiet)?,
            BenchCommand::Fit {
                options,
                backend: choice,
            } => bench_fit(&options, choice, cli.quiet)?,
            BenchCommand::FitSamples {
                n,
                lobes,
                noise,
                backend: choice,
            } => bench_fit_samples(n, lobes, noise, choice)?,
            BenchCommand::Kernels {
                samples,
                lobes,
                clusters,
                per_texel,
                repeat,
                backends,
            } => bench_kernels(&samples, lobes, clusters, per_texel, repeat, &backends)?,
            BenchCommand::Normals {
                options,
                backends,
                repeat,
                keep,
            } => bench_normals(&options, &backends, repeat, keep.as_deref(), cli.quiet)?,
            BenchCommand::Calibrate {
                options,
                light_noise,
                points,
                point_noise,
                perturb,
                no_fit,
                no_lights,
                backend: choice,
            } => {
                let fit_backend = backend(choice, adapter_choice())?;
                let ctx = silhouette_context(choice)?;
                let bench = crate::lab::bench::calibration::CalibrateBench {
                    synth: options,
                    light_noise,
                    points,
                    point_noise_px: point_noise,
                    degrees: perturb.0,
                    fraction: perturb.1,
                    fit: !no_fit,
                    lights: !no_lights,
                };
                crate::lab::bench::calibration::run(
                    &bench,
                    fit_backend.as_ref(),
                    ctx.as_ref(),
                    cli.quiet,
                )?;
            }
        },
    }
    Ok(())
}

fn synthesise(
    options: &SynthOptions,
    out: &Path,
    quiet: bool,
) -> Result<crate::lab::synth::SynthSummary> {
    let scene = crate::lab::synth::SynthScene::build(options)?;
    let bar = crate::progress::bar(quiet, scene.scan.images.len() as u64, "rendering");
    let summary =
        crate::lab::synth::generate(options, out, |done, _| bar.set_position(done as u64))
            .with_context(|| format!("writing the synthetic scan to {}", out.display()))?;
    bar.finish_and_clear();
    Ok(summary)
}

/// `synth --mirror-spheres` and `--perturb-poses`, after the scan is written.
fn synth_calibration(
    options: &SynthOptions,
    args: &CalibrationSynthArgs,
    out: &Path,
) -> Result<()> {
    if !args.mirror_spheres && args.perturb_poses.is_none() {
        return Ok(());
    }
    let scene = crate::lab::synth::SynthScene::build(options)?;
    if args.mirror_spheres {
        let radius = scene
            .mesh
            .positions
            .iter()
            .map(|p| p.length())
            .fold(0.0, f32::max);
        let rig = crate::lab::synth::calibration::MirrorRig {
            noise: options.noise,
            seed: options.seed,
            ..Default::default()
        };
        let dir = out.join("calibration");
        let file = crate::lab::synth::calibration::write_mirror_spheres(
            &dir,
            &scene.scan,
            radius as f64,
            &rig,
        )?;
        println!(
            "wrote {} mirror-sphere photographs and {}",
            file.images.len(),
            dir.join("calibration.json").display()
        );
    }
    if let Some((degrees, fraction)) = args.perturb_poses {
        crate::lab::synth::calibration::perturb_scan(
            out,
            &scene.mesh,
            degrees,
            fraction,
            options.seed,
        )?;
        println!(
            "perturbed the camera poses by {degrees}° and {fraction} of their distance (true poses in ground_truth/cameras.json, object masks in silhouettes/)"
        );
    }
    Ok(())
}

fn calibrate_lights_command(
    calibration: &Path,
    scan: Option<&Path>,
    report: Option<&Path>,
    quiet: bool,
) -> Result<()> {
    let (file, dir) = crate::stages::calibrate_lights::load_calibration(calibration)?;
    let bar = crate::progress::bar(quiet, file.images.len() as u64, "finding highlights");
    let cal = crate::stages::calibrate_lights::calibrate_lights(
        &file,
        &dir,
        &Default::default(),
        |done, _| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    for l in &cal.lights {
        println!(
            "{:<10} position [{:.5}, {:.5}, {:.5}] from {} rays, residual RMS {:.5}, max {:.5}",
            l.light,
            l.position[0],
            l.position[1],
            l.position[2],
            l.rays,
            l.residual_rms,
            l.residual_max
        );
    }
    let s = &cal.skipped;
    println!(
        "skipped (photograph, sphere) pairs: {} sphere not visible, {} no highlight, {} grazing; {} outlier rays left out",
        s.sphere_not_visible, s.no_highlight, s.grazing, s.outliers
    );
    if let Some(path) = report {
        crate::io::atomic::write_json(path, &cal)?;
    }
    if let Some(scan) = scan {
        let json = if scan.is_dir() {
            scan.join("scan.json")
        } else {
            scan.to_path_buf()
        };
        crate::io::scan::update_scan_lights(&json, &cal, &file.intensities)?;
        println!(
            "wrote {} light positions into {}",
            cal.lights.len(),
            json.display()
        );
    }
    Ok(())
}

fn print_fit(outcome: &crate::fit::FitOutcome) {
    let r = &outcome.report;
    println!(
        "{} clusters from {} lumitexels ({} samples) on {}",
        r.counts.clusters, r.counts.texels_fitted, r.counts.samples, r.backend
    );
    for t in &r.cluster_counts_tried {
        println!(
            "  {} clusters: error {:.4e}, projected {:.4e}{}",
            t.clusters,
            t.total_error,
            t.projected_error,
            if t.kept { "" } else { " (split not kept)" }
        );
    }
    let s = &r.seconds;
    println!(
        "seconds: load {:.2}, atlas {:.2}, visibility+resampling {:.2}, clustering {:.2}, projection {:.2}, export {:.2}",
        s.load, s.atlas, s.visibility_and_resampling, s.clustering, s.projection, s.export
    );
}

/// Load a scan, fit it with the default options, write the fit and print its summary.
fn fit_and_write(
    scan_dir: &Path,
    backend: &dyn Backend,
    out: &Path,
    quiet: bool,
) -> Result<(Scan, crate::fit::FitOutcome, crate::fit::pipeline::Prepared)> {
    let t = Instant::now();
    let scan = Scan::load(scan_dir, ScanLoadOptions::default()).context("loading the scan")?;
    let options = FitOptions::default();
    let (mut outcome, prepared) =
        fit_scan(&scan, backend, &options, t.elapsed().as_secs_f64(), quiet)?;
    write_fit(out, &scan, &prepared, &mut outcome, &options, quiet)?;
    print_fit(&outcome);
    Ok((scan, outcome, prepared))
}

fn demo(out: &Path, choice: BackendChoice, quiet: bool) -> Result<()> {
    let total = Instant::now();
    let backend = backend(choice, adapter_choice())?;
    let options = SynthOptions::default();
    let scan_dir = out.join("scan");
    println!(
        "1. synthesising the default scan ({} scene, {} views x {} lights) into {}",
        options.scene.name(),
        options.views,
        options.lights_per_view,
        scan_dir.display()
    );
    let s = synthesise(&options, &scan_dir, quiet)?;
    // Held-out views: the same object from other viewpoints, not fitted.
    let held_out = SynthOptions {
        views: 6,
        lights_per_view: 1,
        camera_turn: 0.61,
        seed: 99,
        ..options.clone()
    };
    let held_dir = out.join("heldout");
    synthesise(&held_out, &held_dir, quiet)?;
    println!(
        "   {} images in {:.1} s (+ {} held-out views)",
        s.images, s.total_seconds, held_out.views
    );

    println!("2. fitting on {}", backend.name());
    let fit_dir = out.join("fit");
    let (scan, outcome, prepared) = fit_and_write(&scan_dir, backend.as_ref(), &fit_dir, quiet)?;

    println!("3. against the ground truth");
    let truth = GroundTruth::load(&scan_dir.join("ground_truth"))?;
    let e = against_ground_truth(&outcome, &prepared, &truth);
    let names = ["diffuse", "shiny", "metal"];
    for (m, name) in names.iter().enumerate().take(truth.materials.len()) {
        println!(
            "   {name:<8} basis BRDF error {:>7}   per-texel BRDF error in its region {:.3}%",
            e.per_basis[m].map_or("unmatched".to_string(), |v| format!("{:.3}%", 100.0 * v)),
            100.0 * e.per_region[m]
        );
    }
    println!(
        "   overall per-texel BRDF error {:.3}% over {} texels",
        100.0 * e.overall,
        e.texels
    );
    println!(
        "   cluster assignment accuracy {:.2}% of {} texels outside the blend bands",
        100.0 * e.assignment_accuracy,
        e.pure_texels
    );
    let accuracy = resampling_accuracy(
        &scan,
        &prepared.atlas,
        &prepared.lumitexels,
        &truth,
        &prepared.bvh,
    );
    println!(
        "   resampled samples vs f_gt cos_i: median {:.3}%, 99th percentile {:.3}% ({} samples at silhouettes/shadow edges aside)",
        100.0 * accuracy.clean.median,
        100.0 * accuracy.clean.p99,
        accuracy.edge.count
    );

    println!("4. re-rendering the held-out views");
    let held = Scan::load(&held_dir, ScanLoadOptions::default())?;
    let render_dir = out.join("heldout_render");
    render_fit(&fit_dir, &held, &render_dir, 4, quiet)?;
    let mut err = RelativeRms::default();
    for (k, entry) in held.images.iter().enumerate() {
        let photo = held.load_photo(k)?;
        let rendered = crate::io::exr::read_exr_rgb(&render_dir.join(&entry.name))?;
        err.merge(&image_error(&rendered.rgb, &photo.rgb));
    }
    println!(
        "   relative RMS error over {} held-out images: {:.3}%",
        held.images.len(),
        100.0 * err.value()
    );
    println!(
        "done in {:.1} s; pictures in {}",
        total.elapsed().as_secs_f64(),
        fit_dir.join("previews").display()
    );
    Ok(())
}

fn bench(
    options: &SynthOptions,
    repeat: usize,
    paths: &[VisibilityPath],
    quiet: bool,
) -> Result<()> {
    let dir = tempfile::tempdir().context("creating a temporary folder")?;
    let t = Instant::now();
    let s = synthesise(options, dir.path(), quiet)?;
    let synth_seconds = t.elapsed().as_secs_f64();
    println!(
        "synth     {} scene, {} images of {}x{}, {} spp, atlas {}: {:.2} s total ({:.2} s rendering, {:.2} Mray/s camera rays)",
        options.scene.name(),
        s.images,
        options.width,
        options.height,
        options.spp,
        options.atlas,
        synth_seconds,
        s.render_seconds,
        (s.images as f64 * options.width as f64 * options.height as f64 * options.spp as f64) / s.render_seconds / 1e6
    );
    let t = Instant::now();
    let scan = Scan::load(dir.path(), ScanLoadOptions::default())?;
    println!(
        "load      {:.3} s (scan.json, mesh, image headers)",
        t.elapsed().as_secs_f64()
    );
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let p = prepare(&scan, &ResampleOptions::default(), quiet)?;
        best = best.min(p.stats.seconds);
        last = Some(p);
    }
    let p = last.expect("at least one repetition");
    println!(
        "atlas     {} texels in {:.3} s; BVH {} triangles in {:.3} s",
        p.atlas.texels.len(),
        p.atlas_seconds,
        scan.mesh.triangles.len(),
        p.bvh_seconds
    );
    println!(
        "resample  {} pairs -> {} samples in {:.3} s (best of {}): {:.2} M samples/s, {:.2} M pairs/s, {} threads",
        p.stats.pairs,
        p.stats.samples,
        best,
        repeat.max(1),
        p.stats.samples as f64 / best / 1e6,
        p.stats.pairs as f64 / best / 1e6,
        rayon::current_num_threads()
    );
    if paths.contains(&VisibilityPath::Gpu) {
        let ctx = GpuContext::new(adapter_choice())?;
        println!("gpu: {} ({})", ctx.adapter.name, ctx.adapter.driver);
        let cmp = crate::lab::compare_visibility::compare_visibility(
            &scan,
            &ctx,
            &ResampleOptions::default(),
        )?;
        crate::lab::compare_visibility::print_comparison(&cmp);
    }
    Ok(())
}

fn bench_fit(options: &SynthOptions, choice: BackendChoice, quiet: bool) -> Result<()> {
    let backend = backend(choice, adapter_choice())?;
    let dir = tempfile::tempdir().context("creating a temporary folder")?;
    let s = synthesise(options, dir.path(), quiet)?;
    println!(
        "synth     {} scene, {} images of {}x{}, atlas {}: {:.2} s",
        options.scene.name(),
        s.images,
        options.width,
        options.height,
        options.atlas,
        s.total_seconds
    );
    let timed = crate::lab::bench::TimedBackend::new(backend.as_ref());
    let (_, outcome, _) = fit_and_write(dir.path(), &timed, &dir.path().join("fit"), quiet)?;
    for (method, t) in timed.times() {
        let unit = if method == "normal_fit" {
            "texel fits"
        } else {
            "sample evaluations"
        };
        println!(
            "backend   {method:<20} {:>5} calls {:>8.2} s  {:>9.3} M {unit}/s",
            t.calls,
            t.seconds,
            t.evaluations as f64 / t.seconds.max(1e-9) / 1e6
        );
    }
    println!(
        "lm        {} normal-equation passes, {} reassignment passes, {} lumitexels, {} samples",
        outcome.report.lm_evaluations,
        outcome.report.reassignment_passes,
        outcome.report.counts.texels_fitted,
        outcome.report.counts.samples
    );
    if let Some(gpu) = backend.gpu() {
        println!(
            "uploads   {:.1} MiB of samples from the host ({} on the device; {}={})",
            gpu.host_sample_bytes() as f64 / (1 << 20) as f64,
            if gpu.samples_on_device {
                "member runs, relit and normal-fit samples made"
            } else {
                "nothing derived"
            },
            crate::backend::gpu::SAMPLES_ENV,
            if gpu.samples_on_device {
                "device"
            } else {
                "host"
            },
        );
        let (seconds, samples) = gpu.member_uploads();
        println!(
            "members   {:.2} M samples of LM member runs made in {seconds:.2} s ({:.1} M/s, on the {})",
            samples as f64 / 1e6,
            samples as f64 / seconds.max(1e-9) / 1e6,
            if gpu.samples_on_device { "device" } else { "host, uploaded" },
        );
    }
    println!("peak RSS  {:.0} MiB", peak_rss_mib());
    Ok(())
}

fn bench_fit_samples(n: usize, lobes: usize, noise: f64, choice: BackendChoice) -> Result<()> {
    let backend = backend(choice, adapter_choice())?;
    let truth = crate::lab::synth::samples::peers_material(lobes);
    let t = Instant::now();
    let rows = crate::lab::synth::samples::synthetic_samples(&truth, n, noise, 1);
    let set = crate::io::samples_csv::SampleSet::from_rows(&rows);
    println!(
        "generated {n} samples ({lobes} lobes, noise {noise}) in {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let fit = fit_samples(backend.as_ref(), &set, lobes, 3, &Default::default());
    let at_truth = crate::fit::samples::cost_of(backend.as_ref(), &set, &truth);
    println!(
        "fit-samples on {}: {:.3} s, cost {:.6e} (at the true parameters {:.6e})",
        backend.name(),
        fit.seconds,
        fit.cost,
        at_truth,
    );
    println!(
        "          3 starts on {} samples: {} passes; best start on all {n}: {} passes, iterations {:?}",
        fit.start_samples,
        fit.start_evaluations,
        fit.evaluations,
        fit.lm.map(|s| s.iterations)
    );
    Ok(())
}

fn bench_kernels(
    samples: &[usize],
    lobes: usize,
    clusters: usize,
    per_texel: usize,
    repeat: usize,
    choices: &[BackendChoice],
) -> Result<()> {
    if !(1..=crate::model::lafortune::MAX_LOBES).contains(&lobes) || clusters == 0 || per_texel == 0
    {
        anyhow::bail!("--lobes must be 1-3, --clusters and --per-texel at least 1");
    }
    let backends = choices
        .iter()
        .map(|&c| backend(c, adapter_choice()))
        .collect::<Result<Vec<_>>>()?;
    let materials = crate::lab::synth::samples::peers_variants(lobes, clusters);
    let params = crate::lab::bench::perturbed(&materials);
    println!(
        "kernels: {lobes} lobes, {clusters} clusters/candidates, {per_texel} samples per lumitexel"
    );
    for &n in samples {
        let t = Instant::now();
        let data = crate::lab::synth::samples::synthetic_lumitexels(
            &materials,
            n.div_ceil(per_texel),
            per_texel,
            0.02,
            7,
        );
        println!(
            "{:>10} samples ({} lumitexels, generated in {:.1} s)",
            data.sample_count(),
            data.texel_count(),
            t.elapsed().as_secs_f64()
        );
        let mut rates: Vec<[f64; 3]> = Vec::new();
        for b in &backends {
            let figures = crate::lab::bench::kernel_throughput(b.as_ref(), &data, &params, repeat);
            for f in &figures {
                println!(
                    "  {:<20} {:<40} {:>8.4} s  {:>8.2} M samples/s  (first call {:.3} s)",
                    f.kernel,
                    f.backend,
                    f.seconds,
                    f.samples_per_second / 1e6,
                    f.first_call_seconds
                );
            }
            rates.push(figures.each_ref().map(|f| f.samples_per_second));
        }
        // LM member runs of `clusters` scattered lists (as after a split), made on the
        // device from the samples there or on the host and uploaded.
        if let Some(gpu) = backends.iter().find_map(|b| b.gpu()) {
            let mut lists = vec![Vec::new(); clusters];
            for t in 0..data.texel_count() as u32 {
                lists[(t as usize * 7) % clusters].push(t);
            }
            let lists: Vec<&[u32]> = lists.iter().map(|l| l.as_slice()).collect();
            let n = data.sample_count() as f64;
            let best = |on_device: bool| {
                (0..repeat.max(1))
                    .map(|_| gpu.time_member_runs(&data, &lists, on_device))
                    .fold(f64::INFINITY, f64::min)
            };
            let (device, host) = (best(true), best(false));
            println!(
                "  {:<20} device {device:.4} s ({:.2} M samples/s), host + upload {host:.4} s ({:.2} M samples/s): {:.2}x",
                "member runs",
                n / device / 1e6,
                n / host / 1e6,
                host / device
            );
        }
        for (i, b) in backends.iter().enumerate().skip(1) {
            println!(
                "  {} vs {}: lm_normal_equations {:.2}x, texel_errors {:.2}x, projection {:.2}x",
                b.name(),
                backends[0].name(),
                rates[i][0] / rates[0][0],
                rates[i][1] / rates[0][1],
                rates[i][2] / rates[0][2]
            );
        }
    }
    println!("peak RSS  {:.0} MiB", peak_rss_mib());
    Ok(())
}

fn bench_normals(
    options: &SynthOptions,
    choices: &[BackendChoice],
    repeat: usize,
    keep: Option<&Path>,
    quiet: bool,
) -> Result<()> {
    if choices.is_empty() {
        anyhow::bail!("--backends needs at least one backend");
    }
    let backends = choices
        .iter()
        .map(|&c| backend(c, adapter_choice()))
        .collect::<Result<Vec<_>>>()?;
    let temp = tempfile::tempdir().context("creating a temporary folder")?;
    let work = keep.unwrap_or(temp.path());
    let s = synthesise(options, &work.join("scan"), quiet)?;
    let held_out = SynthOptions {
        views: 6,
        lights_per_view: 1,
        camera_turn: 0.61,
        seed: 99,
        ..options.clone()
    };
    synthesise(&held_out, &work.join("heldout"), quiet)?;
    println!(
        "synth     {} scene, {} images of {}x{}, atlas {} (+ {} held-out views): {:.1} s",
        options.scene.name(),
        s.images,
        options.width,
        options.height,
        options.atlas,
        held_out.views,
        s.total_seconds
    );
    crate::lab::bench::normals::run(
        &work.join("scan"),
        &work.join("heldout"),
        work,
        &backends,
        repeat,
        quiet,
    )?;
    println!("peak RSS  {:.0} MiB", peak_rss_mib());
    Ok(())
}

/// Peak resident memory of this process (Linux), MiB.
fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}
