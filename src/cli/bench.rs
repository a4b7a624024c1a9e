//! `lumifit bench …`: the benchmarks' flags; the runs are in [`crate::lab::bench`], which
//! write their figures to standard output (see docs/measurements.md).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use clap::Subcommand;

use crate::backend::gpu::device::GpuContext;
use crate::backend::Backend;
use crate::cli::args::{at_least_one, parse_pair, SynthArgs};
use crate::cli::device::{
    choose, kernels, synth_work, BackendChoice, Global, Kernels, VisibilityChoice, Work,
};
use crate::cli::progress::Bars;
use crate::lab::bench::commands;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Synthesis and resampling of a synthetic scan: seconds and samples per second.
    Resample {
        #[command(flatten)]
        options: SynthArgs,
        /// Resampling repetitions (the best is reported).
        #[arg(long, default_value_t = 3, value_parser = at_least_one)]
        repeat: usize,
        /// Paths to run (comma-separated); with gpu, both paths run side by side on the
        /// same scan and their decisions and values are compared.
        #[arg(long, value_delimiter = ',', value_enum, default_values = ["cpu"])]
        visibility: Vec<VisibilityChoice>,
    },
    /// A full fit of a synthetic scan: seconds per stage.
    Fit {
        #[command(flatten)]
        options: SynthArgs,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
    },
    /// Samples per second of lm_normal_equations and texel_errors on each backend.
    Kernels {
        /// Sample counts to run (comma-separated).
        #[arg(long, value_delimiter = ',', default_values_t = [100_000usize, 1_000_000, 10_000_000], value_parser = at_least_one)]
        samples: Vec<usize>,
        #[arg(long, default_value_t = 2, value_parser = lobe_count)]
        lobes: usize,
        /// Clusters of lm_normal_equations and candidates of texel_errors.
        #[arg(long, default_value_t = 4, value_parser = at_least_one)]
        clusters: usize,
        /// Samples per lumitexel.
        #[arg(long, default_value_t = 30, value_parser = at_least_one)]
        per_texel: usize,
        /// Timed calls after the first (the best is reported).
        #[arg(long, default_value_t = 3, value_parser = at_least_one)]
        repeat: usize,
        /// Backends to compare (comma-separated).
        #[arg(long, value_delimiter = ',', value_enum, default_values = ["cpu", "gpu"])]
        backends: Vec<BackendChoice>,
    },
    /// The normal fit on a detailed synthetic scene: normal, BRDF and re-rendering errors
    /// with and without it, GPU against CPU normals, per-texel fits per second.
    Normals {
        #[command(flatten)]
        options: SynthArgs,
        /// Backends to time (comma-separated); the fits run on the first.
        #[arg(long, value_delimiter = ',', value_enum, default_values = ["cpu", "gpu"])]
        backends: Vec<BackendChoice>,
        /// Timed calls of the kernel per backend (the best is reported).
        #[arg(long, default_value_t = 3, value_parser = at_least_one)]
        repeat: usize,
        /// Keep the scans and fits here (default: a temporary folder).
        #[arg(long)]
        keep: Option<PathBuf>,
    },
    /// The per-texel normal fit's floor on a synthetic scan (Lafortune ground truth): the
    /// normals fitted against the truth's own basis and, where it has heights, with the
    /// photographs resampled on the true relief.
    NormalFloor {
        scan: PathBuf,
        /// The ground truth (default SCAN/ground_truth).
        #[arg(long)]
        truth: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "cpu")]
        backend: BackendChoice,
    },
    /// Calibration figures: lights from mirror spheres, poses from points and from
    /// silhouettes, and a full fit after registration against one with the true poses.
    Calibrate {
        #[command(flatten)]
        options: SynthArgs,
        /// Image noise of the mirror-sphere photographs (comma-separated).
        #[arg(long, value_delimiter = ',', default_values_t = [0.0f32, 0.02], value_parser = noise_f32)]
        light_noise: Vec<f32>,
        #[arg(long, default_value_t = 12, value_parser = at_least_one)]
        points: usize,
        #[arg(long, default_value_t = 0.5, value_parser = non_negative)]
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
    /// Fit a synthetic scan as it is on disk and print its per-texel BRDF error against
    /// its ground truth (a scan through a lens, with imported cameras, merged from
    /// brackets, ...).
    Truth {
        scan: PathBuf,
        /// The ground truth (default SCAN/ground_truth).
        #[arg(long)]
        truth: Option<PathBuf>,
        /// Where the fit goes (default: a temporary folder).
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
    },
    /// The relative difference of the photographs of two scans with the same image
    /// entries (e.g. merged from brackets against the originals): median and 99th
    /// percentile over pixels above FLOOR of their image's largest value.
    Images {
        reference: PathBuf,
        other: PathBuf,
        #[arg(long, default_value_t = 1e-3, value_parser = noise_f32)]
        floor: f32,
    },
    /// Input reading speed: a samples CSV (rows, seconds, MB/s) and a scan's photographs
    /// (headers, then every photograph decoded).
    Inputs {
        /// A samples CSV (SPEC section 4) to read.
        #[arg(long)]
        csv: Option<PathBuf>,
        /// A scan (folder or scan.json) whose photographs to decode.
        #[arg(long)]
        scan: Option<PathBuf>,
        /// Runs of each (the best is reported).
        #[arg(long, default_value_t = 3, value_parser = at_least_one)]
        repeat: usize,
    },
    /// fit-samples on generated samples of the peers' two-lobe material.
    FitSamples {
        #[arg(long, default_value_t = 1_000_000, value_parser = at_least_one)]
        n: usize,
        #[arg(long, default_value_t = 2, value_parser = lobe_count)]
        lobes: usize,
        #[arg(long, default_value_t = 0.02, value_parser = non_negative)]
        noise: f64,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
    },
}

impl BenchCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        let bars = Bars::new(global.quiet);
        let out = &mut std::io::stdout().lock();
        match self {
            BenchCommand::Resample {
                options,
                repeat,
                visibility,
            } => {
                let gpu = if visibility.contains(&VisibilityChoice::Gpu) {
                    Some(Arc::new(GpuContext::new(global.adapter.as_deref())?))
                } else {
                    None
                };
                commands::resample(&options.options(), repeat, gpu.as_ref(), &bars, out)
            }
            BenchCommand::Fit {
                options,
                backend: choice,
            } => {
                let chosen = choose(choice, None, synth_work(&options.options()), global)?;
                let gpu = chosen.kernels.gpu();
                commands::fit(&options.options(), chosen.device(), gpu, &bars, out)
            }
            BenchCommand::Truth {
                scan,
                truth,
                out: fit_dir,
                backend: choice,
            } => {
                let chosen = choose(choice, None, Work::Unknown, global)?;
                let tmp = tempfile::tempdir()?;
                let fit_dir = fit_dir.unwrap_or_else(|| tmp.path().join("fit"));
                let truth = truth.unwrap_or_else(|| scan.join("ground_truth"));
                crate::lab::bench::truth::truth(
                    &scan,
                    &truth,
                    &fit_dir,
                    chosen.device(),
                    &bars,
                    out,
                )
                .map(|_| ())
            }
            BenchCommand::Images {
                reference,
                other,
                floor,
            } => crate::lab::bench::truth::image_difference(&reference, &other, floor, out)
                .map(|_| ()),
            BenchCommand::Inputs { csv, scan, repeat } => {
                if csv.is_none() && scan.is_none() {
                    anyhow::bail!("bench inputs needs --csv FILE and/or --scan DIR");
                }
                if let Some(csv) = csv {
                    crate::lab::bench::inputs::read_samples(&csv, repeat, out)?;
                }
                if let Some(scan) = scan {
                    crate::lab::bench::inputs::load_scan(&scan, repeat, out)?;
                }
                Ok(())
            }
            BenchCommand::FitSamples {
                n,
                lobes,
                noise,
                backend: choice,
            } => commands::fit_samples(
                n,
                lobes,
                noise,
                kernels(choice, Work::Samples { samples: n }, global)?.backend(),
                out,
            ),
            BenchCommand::Kernels {
                samples,
                lobes,
                clusters,
                per_texel,
                repeat,
                backends,
            } => {
                let chosen = backends
                    .iter()
                    .map(|&c| kernels(c, Work::Unknown, global))
                    .collect::<Result<Vec<_>>>()?;
                let list: Vec<&dyn Backend> = chosen.iter().map(Kernels::backend).collect();
                let gpu = chosen.iter().find_map(Kernels::gpu);
                commands::kernels(
                    &samples, lobes, clusters, per_texel, repeat, &list, gpu, out,
                )
            }
            BenchCommand::Normals {
                options,
                backends,
                repeat,
                keep,
            } => {
                if backends.is_empty() {
                    anyhow::bail!("--backends needs at least one backend");
                }
                // The fits run on the first choice (with its resampler); the kernel is
                // timed on all.
                let chosen = choose(backends[0], None, synth_work(&options.options()), global)?;
                let others = backends[1..]
                    .iter()
                    .map(|&c| kernels(c, Work::Unknown, global))
                    .collect::<Result<Vec<_>>>()?;
                let mut list = vec![chosen.backend()];
                list.extend(others.iter().map(Kernels::backend));
                commands::normals(
                    &options.options(),
                    chosen.device(),
                    &list,
                    repeat,
                    keep.as_deref(),
                    &bars,
                    out,
                )
            }
            BenchCommand::NormalFloor {
                scan,
                truth,
                backend,
            } => {
                let chosen = choose(backend, None, Work::Unknown, global)?;
                let truth = truth.unwrap_or_else(|| scan.join("ground_truth"));
                crate::lab::bench::normals::floor(&scan, &truth, chosen.device(), &bars, out)
            }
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
                let chosen = choose(choice, None, synth_work(&options.options()), global)?;
                // Silhouettes on the kernels' GPU context, if any: one adapter opened, one
                // warning when there is none.
                let ctx = chosen.kernels.gpu().map(|g| g.ctx.clone());
                let bench = crate::lab::bench::calibration::CalibrateBench {
                    synth: options.options(),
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
                    chosen.device(),
                    ctx.as_deref(),
                    &bars,
                    out,
                )
            }
        }
    }
}

/// 1, 2 or 3.
fn lobe_count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=crate::model::lafortune::MAX_LOBES).contains(&n) => Ok(n),
        Ok(_) => Err("must be 1, 2 or 3".into()),
        Err(e) => Err(e.to_string()),
    }
}

/// A finite value ≥ 0 (noise levels).
fn non_negative(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(_) => Err("must be a finite value of at least 0".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn noise_f32(s: &str) -> Result<f32, String> {
    non_negative(s).map(|v| v as f32)
}
