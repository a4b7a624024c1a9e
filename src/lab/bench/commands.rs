//! The `bench` commands' runs: each makes what it measures (a synthetic scan, generated
//! samples), measures it on the backends it is given, and writes its figures to `out`.
//! The command line chooses the backends and hands in standard output.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};

use crate::backend::cpu::resample_image::CpuResampler;
use crate::backend::gpu::device::GpuContext;
use crate::backend::gpu::GpuBackend;
use crate::backend::{Backend, Device};
use crate::fit::outputs::write_fit;
use crate::fit::pipeline::prepare;
use crate::fit::{fit_scan, FitOptions};
use crate::io::scan::{Scan, ScanLoadOptions};
use crate::lab::synth::{synthesise, SynthOptions};
use crate::progress::Progress;
use crate::stages::resample::ResampleOptions;

/// `bench resample`: synthesis and CPU resampling of a synthetic scan, seconds and samples
/// per second; with `gpu`, both visibility paths compared on the same scan.
pub fn resample(
    options: &SynthOptions,
    repeat: usize,
    gpu: Option<&Arc<GpuContext>>,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<()> {
    let dir = tempfile::tempdir().context("creating a temporary folder")?;
    let t = Instant::now();
    let s = synthesise(options, dir.path(), progress)?;
    let synth_seconds = t.elapsed().as_secs_f64();
    writeln!(
        out,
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
    )?;
    let t = Instant::now();
    let scan = Scan::load(dir.path(), ScanLoadOptions::default())?;
    writeln!(
        out,
        "load      {:.3} s (scan.json, mesh, image headers)",
        t.elapsed().as_secs_f64()
    )?;
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let p = prepare(&scan, &CpuResampler, &ResampleOptions::default(), progress)?;
        best = best.min(p.stats.seconds);
        last = Some(p);
    }
    let p = last.expect("at least one repetition");
    writeln!(
        out,
        "atlas     {} texels in {:.3} s; BVH {} triangles in {:.3} s",
        p.atlas.texels.len(),
        p.atlas_seconds,
        scan.mesh.triangles.len(),
        p.bvh_seconds
    )?;
    writeln!(
        out,
        "resample  {} pairs -> {} samples in {:.3} s (best of {}): {:.2} M samples/s, {:.2} M pairs/s, {} threads",
        p.stats.pairs,
        p.stats.samples,
        best,
        repeat.max(1),
        p.stats.samples as f64 / best / 1e6,
        p.stats.pairs as f64 / best / 1e6,
        rayon::current_num_threads()
    )?;
    if let Some(ctx) = gpu {
        writeln!(out, "gpu: {} ({})", ctx.adapter.name, ctx.adapter.driver)?;
        let cmp = crate::lab::compare_visibility::compare_visibility(
            &scan,
            ctx,
            &ResampleOptions::default(),
            &Default::default(),
        )?;
        crate::lab::compare_visibility::print_comparison(&cmp, out)?;
    }
    Ok(())
}

/// `bench fit`: a full fit of a synthetic scan on `device`: seconds per stage and per
/// backend method; with the GPU backend `gpu`, its host uploads and member runs.
pub fn fit(
    options: &SynthOptions,
    device: Device<'_>,
    gpu: Option<&GpuBackend>,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<()> {
    let dir = tempfile::tempdir().context("creating a temporary folder")?;
    let s = synthesise(options, dir.path(), progress)?;
    writeln!(
        out,
        "synth     {} scene, {} images of {}x{}, atlas {}: {:.2} s",
        options.scene.name(),
        s.images,
        options.width,
        options.height,
        options.atlas,
        s.total_seconds
    )?;
    let timed = crate::lab::bench::TimedBackend::new(device.backend);
    let timed_device = Device {
        backend: &timed,
        resampler: device.resampler,
    };
    let (_, outcome, _) = fit_and_write(
        dir.path(),
        timed_device,
        &dir.path().join("fit"),
        progress,
        out,
    )?;
    for (method, t) in timed.times() {
        let unit = if method == "normal_fit" {
            "texel fits"
        } else {
            "sample evaluations"
        };
        writeln!(
            out,
            "backend   {method:<20} {:>5} calls {:>8.2} s  {:>9.3} M {unit}/s",
            t.calls,
            t.seconds,
            t.evaluations as f64 / t.seconds.max(1e-9) / 1e6
        )?;
    }
    writeln!(
        out,
        "lm        {} normal-equation passes, {} reassignment passes, {} lumitexels, {} samples",
        outcome.report.lm_evaluations,
        outcome.report.reassignment_passes,
        outcome.report.counts.texels_fitted,
        outcome.report.counts.samples
    )?;
    if let Some(gpu) = gpu {
        writeln!(
            out,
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
        )?;
        let (seconds, samples) = gpu.member_uploads();
        writeln!(
            out,
            "members   {:.2} M samples of LM member runs made in {seconds:.2} s ({:.1} M/s, on the {})",
            samples as f64 / 1e6,
            samples as f64 / seconds.max(1e-9) / 1e6,
            if gpu.samples_on_device { "device" } else { "host, uploaded" },
        )?;
    }
    writeln!(
        out,
        "peak RSS  {:.0} MiB",
        crate::lab::compare_visibility::peak_memory_mib()
    )?;
    Ok(())
}

/// `bench fit-samples`: `fit-samples` on generated samples of the peers' material.
pub fn fit_samples(
    n: usize,
    lobes: usize,
    noise: f64,
    backend: &dyn Backend,
    out: &mut dyn Write,
) -> Result<()> {
    let truth = crate::lab::synth::samples::peers_material(lobes);
    let t = Instant::now();
    let rows = crate::lab::synth::samples::synthetic_samples(&truth, n, noise, 1);
    let set = crate::io::samples_csv::SampleSet::from_rows(&rows);
    writeln!(
        out,
        "generated {n} samples ({lobes} lobes, noise {noise}) in {:.2} s",
        t.elapsed().as_secs_f64()
    )?;
    let fit = crate::fit::samples::fit_samples(backend, &set, lobes, 3, &Default::default());
    let at_truth = crate::fit::samples::cost_of(backend, &set, &truth);
    writeln!(
        out,
        "fit-samples on {}: {:.3} s, cost {:.6e} (at the true parameters {:.6e})",
        backend.name(),
        fit.seconds,
        fit.cost,
        at_truth,
    )?;
    writeln!(
        out,
        "          3 starts on {} samples: {} passes; best start on all {n}: {} passes, iterations {:?}",
        fit.start_samples,
        fit.start_evaluations,
        fit.evaluations,
        fit.lm.map(|s| s.iterations)
    )?;
    Ok(())
}

/// `bench kernels`: samples per second of each kernel on each of `backends`; with the GPU
/// backend `gpu`, its LM member runs made on the device against the host.
#[allow(clippy::too_many_arguments)]
pub fn kernels(
    samples: &[usize],
    lobes: usize,
    clusters: usize,
    per_texel: usize,
    repeat: usize,
    backends: &[&dyn Backend],
    gpu: Option<&GpuBackend>,
    out: &mut dyn Write,
) -> Result<()> {
    if !(1..=crate::model::lafortune::MAX_LOBES).contains(&lobes) || clusters == 0 || per_texel == 0
    {
        anyhow::bail!("--lobes must be 1-3, --clusters and --per-texel at least 1");
    }
    let materials = crate::lab::synth::samples::peers_variants(lobes, clusters);
    let params = crate::lab::bench::perturbed(&materials);
    writeln!(
        out,
        "kernels: {lobes} lobes, {clusters} clusters/candidates, {per_texel} samples per lumitexel"
    )?;
    for &n in samples {
        let t = Instant::now();
        let data = crate::lab::synth::samples::synthetic_lumitexels(
            &materials,
            n.div_ceil(per_texel),
            per_texel,
            0.02,
            7,
        );
        writeln!(
            out,
            "{:>10} samples ({} lumitexels, generated in {:.1} s)",
            data.sample_count(),
            data.texel_count(),
            t.elapsed().as_secs_f64()
        )?;
        let mut rates: Vec<[f64; 3]> = Vec::new();
        for b in backends {
            let figures = crate::lab::bench::kernel_throughput(*b, &data, &params, repeat);
            for f in &figures {
                writeln!(
                    out,
                    "  {:<20} {:<40} {:>8.4} s  {:>8.2} M samples/s  (first call {:.3} s)",
                    f.kernel,
                    f.backend,
                    f.seconds,
                    f.samples_per_second / 1e6,
                    f.first_call_seconds
                )?;
            }
            rates.push(figures.each_ref().map(|f| f.samples_per_second));
        }
        // The same samples seen through a pixel footprint (a spread of 1e-4 rad², about a
        // 0.6° normal spread): the blurred lobes' cost against point samples.
        let mut blurred = data.clone();
        blurred.spread = vec![1e-4; blurred.sample_count()].into();
        for (i, b) in backends.iter().enumerate() {
            let figures = crate::lab::bench::kernel_throughput(*b, &blurred, &params, repeat);
            let line: Vec<String> = figures
                .iter()
                .zip(rates[i])
                .map(|(f, point)| {
                    format!(
                        "{} {:.2} M samples/s ({:.2}x)",
                        f.kernel,
                        f.samples_per_second / 1e6,
                        f.samples_per_second / point
                    )
                })
                .collect();
            writeln!(
                out,
                "  with a footprint on {}: {} (x: of the point samples' rate)",
                b.name(),
                line.join(", ")
            )?;
        }
        // LM member runs of `clusters` scattered lists (as after a split), made on the
        // device from the samples there or on the host and uploaded.
        if let Some(gpu) = gpu {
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
            writeln!(
                out,
                "  {:<20} device {device:.4} s ({:.2} M samples/s), host + upload {host:.4} s ({:.2} M samples/s): {:.2}x",
                "member runs",
                n / device / 1e6,
                n / host / 1e6,
                host / device
            )?;
        }
        for (i, b) in backends.iter().enumerate().skip(1) {
            writeln!(
                out,
                "  {} vs {}: lm_normal_equations {:.2}x, texel_errors {:.2}x, projection {:.2}x",
                b.name(),
                backends[0].name(),
                rates[i][0] / rates[0][0],
                rates[i][1] / rates[0][1],
                rates[i][2] / rates[0][2]
            )?;
        }
    }
    writeln!(
        out,
        "peak RSS  {:.0} MiB",
        crate::lab::compare_visibility::peak_memory_mib()
    )?;
    Ok(())
}

/// `bench normals`: the normal fit on a detailed synthetic scene, fitted on `device`, the
/// kernel timed on every backend of `backends` (see [`crate::lab::bench::normals::run`]).
#[allow(clippy::too_many_arguments)]
pub fn normals(
    options: &SynthOptions,
    device: Device<'_>,
    backends: &[&dyn Backend],
    repeat: usize,
    keep: Option<&Path>,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<()> {
    let temp = tempfile::tempdir().context("creating a temporary folder")?;
    let work = keep.unwrap_or(temp.path());
    let s = synthesise(options, &work.join("scan"), progress)?;
    let held_out = options.held_out();
    synthesise(&held_out, &work.join("heldout"), progress)?;
    writeln!(
        out,
        "synth     {} scene, {} images of {}x{}, atlas {} (+ {} held-out views): {:.1} s",
        options.scene.name(),
        s.images,
        options.width,
        options.height,
        options.atlas,
        held_out.views,
        s.total_seconds
    )?;
    crate::lab::bench::normals::run(
        &work.join("scan"),
        &work.join("heldout"),
        work,
        device,
        backends,
        repeat,
        progress,
        out,
    )?;
    writeln!(
        out,
        "peak RSS  {:.0} MiB",
        crate::lab::compare_visibility::peak_memory_mib()
    )?;
    Ok(())
}

/// Load a scan, fit it with the default options, write the fit, and write its summary to
/// `report`.
pub fn fit_and_write(
    scan_dir: &Path,
    device: Device<'_>,
    out: &Path,
    progress: &dyn Progress,
    report: &mut dyn std::io::Write,
) -> anyhow::Result<(Scan, crate::fit::FitOutcome, crate::fit::pipeline::Prepared)> {
    let t = Instant::now();
    let scan = Scan::load(scan_dir, ScanLoadOptions::default())
        .map_err(|e| anyhow::anyhow!(e).context("loading the scan"))?;
    let options = FitOptions::default();
    let (mut outcome, prepared) =
        fit_scan(&scan, device, &options, t.elapsed().as_secs_f64(), progress)?;
    write_fit(out, &scan, &prepared, &mut outcome, &options, progress)?;
    write!(report, "{}", outcome.summary())?;
    Ok((scan, outcome, prepared))
}
