//! `lumifit bench …`: benchmarks that print their figures (see docs/measurements.md).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::backend::cpu::resample_image::CpuResampler;
use crate::backend::gpu::device::GpuContext;
use crate::backend::Device;
use crate::cli::args::{parse_pair, SynthArgs};
use crate::cli::device::{
    choose, kernels, silhouette_context, BackendChoice, Global, Kernels, VisibilityChoice,
};
use crate::cli::fit::fit_and_write;
use crate::cli::synth::synthesise;
use crate::fit::pipeline::prepare;
use crate::fit::samples::fit_samples;
use crate::io::scan::{Scan, ScanLoadOptions};
use crate::lab::synth::SynthOptions;
use crate::stages::resample::ResampleOptions;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Synthesis and resampling of a synthetic scan: seconds and samples per second.
    Resample {
        #[command(flatten)]
        options: SynthArgs,
        /// Resampling repetitions (the best is reported).
        #[arg(long, default_value_t = 3)]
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
        options: SynthArgs,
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
        options: SynthArgs,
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

impl BenchCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        let quiet = global.quiet;
        match self {
            BenchCommand::Resample {
                options,
                repeat,
                visibility,
            } => bench(&options.options(), repeat, &visibility, global),
            BenchCommand::Fit {
                options,
                backend: choice,
            } => bench_fit(&options.options(), choice, global),
            BenchCommand::FitSamples {
                n,
                lobes,
                noise,
                backend: choice,
            } => bench_fit_samples(n, lobes, noise, choice, global),
            BenchCommand::Kernels {
                samples,
                lobes,
                clusters,
                per_texel,
                repeat,
                backends,
            } => bench_kernels(
                &samples, lobes, clusters, per_texel, repeat, &backends, global,
            ),
            BenchCommand::Normals {
                options,
                backends,
                repeat,
                keep,
            } => bench_normals(
                &options.options(),
                &backends,
                repeat,
                keep.as_deref(),
                global,
            ),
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
                let chosen = choose(choice, None, global)?;
                let ctx = silhouette_context(choice, global)?;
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
                    quiet,
                    &mut std::io::stdout().lock(),
                )
            }
        }
    }
}

fn bench(
    options: &SynthOptions,
    repeat: usize,
    paths: &[VisibilityChoice],
    global: &Global,
) -> Result<()> {
    let quiet = global.quiet;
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
        let p = prepare(&scan, &CpuResampler, &ResampleOptions::default(), quiet)?;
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
    if paths.contains(&VisibilityChoice::Gpu) {
        let ctx = Arc::new(GpuContext::new(global.adapter.as_deref())?);
        println!("gpu: {} ({})", ctx.adapter.name, ctx.adapter.driver);
        let cmp = crate::lab::compare_visibility::compare_visibility(
            &scan,
            &ctx,
            &ResampleOptions::default(),
            &Default::default(),
        )?;
        crate::lab::compare_visibility::print_comparison(&cmp, &mut std::io::stdout().lock())?;
    }
    Ok(())
}

fn bench_fit(options: &SynthOptions, choice: BackendChoice, global: &Global) -> Result<()> {
    let quiet = global.quiet;
    let chosen = choose(choice, None, global)?;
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
    let timed = crate::lab::bench::TimedBackend::new(chosen.backend());
    let device = Device {
        backend: &timed,
        resampler: chosen.resampler(),
    };
    let (_, outcome, _) = fit_and_write(dir.path(), device, &dir.path().join("fit"), quiet)?;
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
    if let Some(gpu) = chosen.kernels.gpu() {
        println!(
            "uploads   {:.1} MiB of samples from the host ({} on the device; --gpu-samples {})",
            gpu.host_sample_bytes() as f64 / (1 << 20) as f64,
            if gpu.samples_on_device {
                "member runs, relit and normal-fit samples made"
            } else {
                "nothing derived"
            },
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

fn bench_fit_samples(
    n: usize,
    lobes: usize,
    noise: f64,
    choice: BackendChoice,
    global: &Global,
) -> Result<()> {
    let kernels = kernels(choice, global)?;
    let backend = kernels.backend();
    let truth = crate::lab::synth::samples::peers_material(lobes);
    let t = Instant::now();
    let rows = crate::lab::synth::samples::synthetic_samples(&truth, n, noise, 1);
    let set = crate::io::samples_csv::SampleSet::from_rows(&rows);
    println!(
        "generated {n} samples ({lobes} lobes, noise {noise}) in {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let fit = fit_samples(backend, &set, lobes, 3, &Default::default());
    let at_truth = crate::fit::samples::cost_of(backend, &set, &truth);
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
    global: &Global,
) -> Result<()> {
    if !(1..=crate::model::lafortune::MAX_LOBES).contains(&lobes) || clusters == 0 || per_texel == 0
    {
        anyhow::bail!("--lobes must be 1-3, --clusters and --per-texel at least 1");
    }
    let backends = choices
        .iter()
        .map(|&c| kernels(c, global))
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
            let figures = crate::lab::bench::kernel_throughput(b.backend(), &data, &params, repeat);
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
                b.backend().name(),
                backends[0].backend().name(),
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
    global: &Global,
) -> Result<()> {
    let quiet = global.quiet;
    if choices.is_empty() {
        anyhow::bail!("--backends needs at least one backend");
    }
    // The fits run on the first choice (with its resampler); the kernel is timed on all.
    let chosen = choose(choices[0], None, global)?;
    let others = choices[1..]
        .iter()
        .map(|&c| kernels(c, global))
        .collect::<Result<Vec<_>>>()?;
    let mut backends = vec![chosen.backend()];
    backends.extend(others.iter().map(Kernels::backend));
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
        chosen.device(),
        &backends,
        repeat,
        quiet,
        &mut std::io::stdout().lock(),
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
