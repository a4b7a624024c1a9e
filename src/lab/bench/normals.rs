//! `lumifit bench normals`: the figures of the normal fit on a detailed synthetic scene
//! (`--scene engraved`): angular error of the normals against ground truth before and
//! after, BRDF and held-out re-rendering error with and without normal fitting, GPU
//! against CPU normals, and per-texel fits per second on each backend.

use std::path::Path;
use std::time::Instant;

use glam::Vec3;

use crate::backend::cpu::normal_fit::normal_fit;
use crate::backend::normal_problems::NormalProblems;
use crate::backend::Backend;
use crate::fit::outputs::write_fit;
use crate::fit::pipeline::Prepared;
use crate::fit::render::render_fit;
use crate::fit::{fit_scan, FitOptions, FitOutcome};
use crate::io::scan::{Scan, ScanLoadOptions};
use crate::lab::evaluate::{self, against_ground_truth, image_error, AngleSummary, RelativeRms};
use crate::lab::synth::check::GroundTruth;
use crate::stages::height::integrate_heights;
use crate::stages::normal_fit::{angle_degrees, frame_of, tilted_normal};
use evaluate::summarise_angles;

/// Angles between per-cell normals and the ground truth over the lumitexels with at
/// least `min_samples` samples.
pub fn normal_errors(
    prepared: &Prepared,
    normals: &[[f32; 3]],
    truth: &GroundTruth,
    min_samples: usize,
) -> AngleSummary {
    evaluate::normal_errors(
        normals,
        &truth.normals,
        &well_sampled(prepared, min_samples),
    )
}

/// The atlas cells of the lumitexels with at least `min_samples` samples.
fn well_sampled(prepared: &Prepared, min_samples: usize) -> Vec<usize> {
    (0..prepared.atlas.texels.len())
        .filter(|&t| prepared.lumitexels.samples_of(t) >= min_samples)
        .map(|t| prepared.atlas.cell(&prepared.atlas.texels[t]))
        .collect()
}

/// The first round's problems of a fit made without normal fitting: its weights, tilts
/// from zero (what both backends are timed and compared on).
pub fn first_round_problems(
    prepared: &Prepared,
    outcome: &FitOutcome,
    options: &crate::backend::normal_problems::NormalFitOptions,
) -> NormalProblems {
    let lt = &prepared.lumitexels;
    let atlas = &prepared.atlas;
    let texels: Vec<u32> = (0..lt.texel_count() as u32)
        .filter(|&t| lt.samples_of(t as usize) >= options.min_samples.max(1))
        .collect();
    NormalProblems::build(
        lt,
        &texels,
        |t| frame_of(atlas, t),
        |t| outcome.projection.of(t as usize).to_vec(),
        |_| [0.0, 0.0],
        outcome.params.len(),
        options.prior,
    )
}

/// Held-out re-rendering error of a fit: the relative RMS over all pixels, and where it
/// comes from — the share of its squared error in the brightest 1% of the photographs'
/// object pixels (highlights) and the relative RMS of the other pixels.
#[derive(Clone, Copy, Debug, Default)]
pub struct RerenderError {
    pub overall: f64,
    pub highlight_share: f64,
    pub without_highlights: f64,
}

/// Re-render a written fit for the held-out scan and compare with its photographs.
fn heldout_error(
    fit_dir: &Path,
    held: &Scan,
    out: &Path,
    progress: &dyn crate::progress::Progress,
) -> anyhow::Result<RerenderError> {
    render_fit(fit_dir, held, out, 4, progress)?;
    let mut err = RelativeRms::default();
    // Per object pixel: photograph luminance, squared error, squared photograph value.
    let mut pixels: Vec<(f32, f64, f64)> = Vec::new();
    for (k, entry) in held.images.iter().enumerate() {
        let photo = held.load_photo(k)?;
        let rendered =
            crate::io::exr::read_exr_rgb(&out.join(crate::io::paths::inside_output(&entry.name)))?;
        err.merge(&image_error(&rendered.rgb, &photo.rgb));
        for (a, b) in rendered.rgb.iter().zip(&photo.rgb) {
            let lum = b[0] + b[1] + b[2];
            if lum > 0.0 || a.iter().any(|&v| v > 0.0) {
                let num: f64 = (0..3).map(|c| ((a[c] - b[c]) as f64).powi(2)).sum();
                let den: f64 = (0..3).map(|c| (b[c] as f64).powi(2)).sum();
                pixels.push((lum, num, den));
            }
        }
    }
    pixels.sort_by(|a, b| b.0.total_cmp(&a.0));
    let top = pixels.len().div_ceil(100);
    let (mut rest, mut top_num) = (RelativeRms::default(), 0.0);
    for (i, p) in pixels.iter().enumerate() {
        if i < top {
            top_num += p.1;
        } else {
            rest.num += p.1;
            rest.den += p.2;
        }
    }
    Ok(RerenderError {
        overall: err.value(),
        highlight_share: top_num / err.num.max(f64::MIN_POSITIVE),
        without_highlights: rest.value(),
    })
}

/// Run the benchmark on `scan_dir` (with `ground_truth/`) and the held-out `held_dir`,
/// fitting on `device` and timing the kernel on every backend of `backends`. Prints its
/// figures.
#[allow(clippy::too_many_arguments)]
pub fn run(
    scan_dir: &Path,
    held_dir: &Path,
    work: &Path,
    device: crate::backend::Device<'_>,
    backends: &[&dyn Backend],
    repeat: usize,
    progress: &dyn crate::progress::Progress,
    out: &mut dyn std::io::Write,
) -> anyhow::Result<()> {
    let scan = Scan::load(scan_dir, ScanLoadOptions::default())?;
    let held = Scan::load(held_dir, ScanLoadOptions::default())?;
    let truth = GroundTruth::load(&scan_dir.join("ground_truth"))?;
    let mut outcomes = Vec::new();
    // Without normal fitting; with it on the mesh only; with it and the relief passes
    // (the default count, at least one).
    let defaults = FitOptions::default();
    let configurations = [
        ("without normal fitting", false, 0),
        ("normals, mesh only", true, 0),
        ("with normal fitting", true, defaults.relief.passes.max(1)),
    ];
    for (label, normal_fit_on, passes) in configurations {
        let options = FitOptions {
            normal_fit: normal_fit_on,
            relief: crate::fit::ReliefOptions {
                passes,
                ..defaults.relief
            },
            ..FitOptions::default()
        };
        let t = Instant::now();
        let (mut outcome, prepared) = fit_scan(&scan, device, &options, 0.0, progress)?;
        let tag = label.replace([' ', ','], "_");
        let dir = work.join(format!("fit_{tag}"));
        write_fit(&dir, &scan, &prepared, &mut outcome, &options, progress)?;
        let rerender = heldout_error(&dir, &held, &work.join(format!("heldout_{tag}")), progress)?;
        writeln!(
            out,
            "fit {:<22} on {}: {} clusters, {:.1} s (normal fit {:.1} s)",
            label,
            device.backend.name(),
            outcome.materials.len(),
            t.elapsed().as_secs_f64(),
            outcome.report.seconds.normal_fit
        )?;
        if let Some(r) = &outcome.report.normal_fit {
            for (i, round) in r.rounds.iter().enumerate() {
                writeln!(
                    out,
                    "  round {}: {} texels, cost {:.4e} -> {:.4e}, projected error {:.4e}, mean tilt {:.2} deg, {:.2} s",
                    i + 1,
                    round.texels_fitted,
                    round.cost_before,
                    round.cost_after,
                    round.projected_error,
                    round.mean_tilt_degrees,
                    round.seconds
                )?;
            }
            writeln!(
                out,
                "  {} texels with samples kept the mesh normal (fewer than {} samples); {} fitted texels went back to it after the last round (gain below min_gain)",
                r.texels_too_few_samples, options.normals.min_samples, r.texels_back_to_mesh_normal
            )?;
        }
        for (i, h) in outcome.report.relief.iter().enumerate() {
            writeln!(
                out,
                "  relief pass {}: heights rms {:.5}, max {:.5} ({} equations, {} CG iterations), {} samples, {:.1} s",
                i + 1,
                h.rms,
                h.max_abs,
                h.equations,
                h.iterations,
                prepared.lumitexels.sample_count(),
                h.seconds
            )?;
        }
        outcomes.push((outcome, prepared, rerender));
    }
    if outcomes.len() == 3 {
        // Today's fit on the mesh, for the relief passes to be judged against.
        let (mesh_only, _, render) = &outcomes[1];
        let normals = normal_errors(&outcomes[0].1, &mesh_only.maps.normals, &truth, 8);
        let e = against_ground_truth(mesh_only, &outcomes[0].1, &truth);
        writeln!(
            out,
            "normal fitting on the mesh only (no relief pass): normals mean {:.3} deg (median {:.3}, p90 {:.3}); BRDF error {:.3}%; held-out {:.3}%",
            normals.mean,
            normals.median,
            normals.p90,
            100.0 * e.overall,
            100.0 * render.overall
        )?;
        outcomes.remove(1);
    }
    let (plain, plain_prep, plain_render) = &outcomes[0];
    let (fitted, fitted_prep, fitted_render) = &outcomes[1];
    let mesh_normals: Vec<[f32; 3]> = plain.maps.normals.clone();
    let before = normal_errors(plain_prep, &mesh_normals, &truth, 8);
    // Over the same texels (the relief pass resamples, which moves sample counts).
    let after = normal_errors(plain_prep, &fitted.maps.normals, &truth, 8);
    writeln!(
        out,
        "normals vs ground truth over {} texels with >= 8 samples: mesh normals mean {:.3} deg (median {:.3}, p90 {:.3}); fitted mean {:.3} deg (median {:.3}, p90 {:.3})",
        before.count, before.mean, before.median, before.p90, after.mean, after.median, after.p90
    )?;
    if let (Some(truth_h), Some(fit_h)) = (&truth.heights, &fitted.maps.displacement) {
        let h = evaluate::height_errors(fit_h, truth_h, &well_sampled(plain_prep, 8));
        writeln!(
            out,
            "heights vs ground truth over {} texels with >= 8 samples: rms error {:.5} of rms height {:.5} ({:.1}%)",
            h.count,
            h.rms_error,
            h.rms_truth,
            100.0 * h.relative
        )?;
    }
    let e_plain = against_ground_truth(plain, plain_prep, &truth);
    let e_fitted = against_ground_truth(fitted, fitted_prep, &truth);
    writeln!(
        out,
        "per-texel BRDF error: without normal fitting {:.3}%, with {:.3}%",
        100.0 * e_plain.overall,
        100.0 * e_fitted.overall
    )?;
    writeln!(
        out,
        "held-out re-rendering error ({} images): without normal fitting {:.3}%, with {:.3}%",
        held.images.len(),
        100.0 * plain_render.overall,
        100.0 * fitted_render.overall
    )?;
    // The floor at this atlas resolution: the ground truth's own materials, weights
    // and normals (per texel, interpolated as a fit's are) rendered the same way; the
    // photographs' detail finer than a texel is not in it.
    let floor = heldout_error(
        &scan_dir.join("ground_truth"),
        &held,
        &work.join("heldout_render_truth"),
        progress,
    )?;
    writeln!(
        out,
        "  the ground truth rendered from its atlas (materials, weights, normals.exr): {:.3}% (brightest 1%: {:.1}% of its squared error; the other pixels {:.3}%)",
        100.0 * floor.overall,
        100.0 * floor.highlight_share,
        100.0 * floor.without_highlights
    )?;
    writeln!(
        out,
        "  brightest 1% of object pixels: {:.1}% / {:.1}% of the squared error; the other pixels: {:.3}% / {:.3}%",
        100.0 * plain_render.highlight_share,
        100.0 * fitted_render.highlight_share,
        100.0 * plain_render.without_highlights,
        100.0 * fitted_render.without_highlights
    )?;
    writeln!(
        out,
        "BRDF error per ground-truth region (without / with): {}",
        e_plain
            .per_region
            .iter()
            .zip(&e_fitted.per_region)
            .map(|(a, b)| format!("{:.2}% / {:.2}%", 100.0 * a, 100.0 * b))
            .collect::<Vec<_>>()
            .join(", ")
    )?;

    // The kernel on every backend, on the same first-round problems.
    let options = crate::backend::normal_problems::NormalFitOptions::default();
    let problems = first_round_problems(plain_prep, plain, &options);
    let samples = problems.samples.len();
    writeln!(
        out,
        "normal_fit kernel: {} texels, {} samples ({:.1} per texel), {} basis BRDFs, up to {} iterations",
        problems.len(),
        samples,
        samples as f64 / problems.len().max(1) as f64,
        problems.k,
        options.lm.max_iterations
    )?;
    let reference = normal_fit(&problems, &plain.params, &options);
    let normal_of = |i: usize, r: &crate::backend::normal_problems::NormalResult| {
        tilted_normal(frame_of(&plain_prep.atlas, problems.texels[i]), [r.a, r.b])
    };
    let mut rates = Vec::new();
    for b in backends {
        let mut best = f64::INFINITY;
        let mut got = Vec::new();
        for _ in 0..repeat.max(1) {
            let t = Instant::now();
            got = b.normal_fit(&problems, &plain.params, &options);
            best = best.min(t.elapsed().as_secs_f64());
        }
        let diffs: Vec<f64> = got
            .iter()
            .zip(&reference)
            .enumerate()
            .map(|(i, (g, r))| angle_degrees(normal_of(i, g), normal_of(i, r)))
            .collect();
        let max = diffs.iter().copied().fold(0.0, f64::max);
        let d = summarise_angles(diffs);
        let iterations: u64 = got.iter().map(|r| r.iterations as u64).sum();
        let rate = problems.len() as f64 / best;
        writeln!(
            out,
            "  {:<40} {:>8.3} s  {:>10.0} fits/s  ({:.1} iterations per fit)  vs CPU reference: mean {:.4} deg, max {:.4} deg",
            b.name(),
            best,
            rate,
            iterations as f64 / problems.len().max(1) as f64,
            d.mean,
            max
        )?;
        rates.push((b.name(), rate));
    }
    for (name, rate) in rates.iter().skip(1) {
        writeln!(out, "  {name} vs {}: {:.2}x", rates[0].0, rate / rates[0].1)?;
    }
    Ok(())
}

/// The per-texel normal fit's own floor on a synthetic scan with a Lafortune ground truth:
/// the normals fitted against the truth's basis BRDFs (projected as a fit projects, never
/// refitted), first on the base mesh as a fit resamples it, then, where the truth has
/// `height.exr`, with the photographs resampled on the true heights (no parallax left, and
/// visibility sees the relief). What stays is what no better basis or height estimate
/// removes: the samples per texel, their noise, and relief finer than the photographs'
/// pixels and the atlas's texels.
#[derive(Clone, Debug)]
pub struct NormalFloor {
    /// The mesh normals against the truth.
    pub mesh: AngleSummary,
    pub fits: Vec<FloorFit>,
    /// Where the truth has heights: the heights [`integrate_heights`] makes of the true
    /// normals against the true heights (the integration's own floor, with normals as good
    /// as they get).
    pub heights_of_true_normals: Option<evaluate::HeightErrors>,
}

/// One of [`NormalFloor`]'s fits.
#[derive(Clone, Debug)]
pub struct FloorFit {
    pub label: &'static str,
    pub all: AngleSummary,
    /// Per true material: its pure texels (at least 95% of the weight).
    pub per_material: Vec<AngleSummary>,
    /// Where the truth has heights: those [`integrate_heights`] makes of these normals,
    /// against the truth's.
    pub heights: Option<evaluate::HeightErrors>,
    pub seconds: f64,
}

/// [`NormalFloor`] of the scan in `scan_dir` against `truth_dir`, over the texels with at
/// least 8 samples on the base mesh (the same texels for every fit).
pub fn normal_floor(
    scan_dir: &Path,
    truth_dir: &Path,
    device: crate::backend::Device<'_>,
    progress: &dyn crate::progress::Progress,
) -> anyhow::Result<NormalFloor> {
    use crate::fit::normal_rounds::refine;
    use crate::fit::pipeline::{prepare, prepare_relief};
    use crate::fit::project_and_fill;
    let scan = Scan::load(scan_dir, ScanLoadOptions::default())?;
    let truth = GroundTruth::load(truth_dir)?;
    let options = FitOptions::default();
    let base = prepare(&scan, device.resampler, &options.resample, progress)?;
    anyhow::ensure!(
        (truth.width, truth.height) == (base.atlas.width as usize, base.atlas.height as usize),
        "{}: the truth is {}x{} but the scan's atlas is {}x{}",
        truth_dir.display(),
        truth.width,
        truth.height,
        base.atlas.width,
        base.atlas.height
    );
    let basis: Vec<_> = truth
        .materials
        .iter()
        .map(|m| [0, 1, 2].map(|c| m.channel(c)))
        .collect();
    let cells = well_sampled(&base, 8);
    let pure_cells: Vec<Vec<usize>> = (0..truth.materials.len())
        .map(|m| {
            cells
                .iter()
                .copied()
                .filter(|&c| {
                    let total: f32 = truth.weights.iter().map(|w| w[c]).sum();
                    total > 0.0 && truth.weights[m][c] >= 0.95 * total
                })
                .collect()
        })
        .collect();
    let relief = match &truth.heights {
        Some(h) => {
            let per_texel: Vec<f32> = base
                .atlas
                .texels
                .iter()
                .map(|t| h[base.atlas.cell(t)])
                .collect();
            Some(prepare_relief(
                &scan,
                &base,
                &per_texel,
                device.resampler,
                &options.resample,
                progress,
            )?)
        }
        None => None,
    };
    let mut preparations = vec![("base mesh", &base)];
    if let Some(r) = &relief {
        preparations.push(("resampled on the true heights", r));
    }
    let mut mesh = vec![[0.0f32; 3]; truth.width * truth.height];
    for t in &base.atlas.texels {
        mesh[base.atlas.cell(t)] = t.normal.to_array();
    }
    let normal_options = crate::backend::normal_problems::NormalFitOptions {
        refit_basis: false,
        ..options.normals
    };
    let heights_of = |normals: &[Vec3]| {
        truth.heights.as_ref().map(|truth_h| {
            let (h, _) = integrate_heights(&base.atlas, normals, &options.relief.heights);
            let mut cells_h = vec![0.0f32; truth.width * truth.height];
            for (texel, h) in base.atlas.texels.iter().zip(&h) {
                cells_h[base.atlas.cell(texel)] = *h;
            }
            evaluate::height_errors(&cells_h, truth_h, &cells)
        })
    };
    let true_normals: Vec<Vec3> = base
        .atlas
        .texels
        .iter()
        .map(|t| {
            let c = base.atlas.cell(t);
            Vec3::new(
                truth.normals[0][c],
                truth.normals[1][c],
                truth.normals[2][c],
            )
            .normalize_or_zero()
        })
        .collect();
    let heights_of_true_normals = heights_of(&true_normals);
    let mut fits = Vec::new();
    for (label, prepared) in preparations {
        let t = Instant::now();
        let (lt, atlas) = (&prepared.lumitexels, &prepared.atlas);
        let project = |data: &crate::model::lumitexels::Lumitexels, b: &[_]| {
            project_and_fill(
                device.backend,
                atlas,
                data,
                b,
                options.min_projection_samples,
                options.projection_sparsity,
            )
        };
        let refined = refine(
            device.backend,
            atlas,
            lt,
            &basis,
            &project(lt, &basis),
            vec![[0.0; 2]; lt.texel_count()],
            options.min_fit_samples,
            options.cluster.purity,
            &options.cluster,
            &normal_options,
            project,
            |_| {},
        );
        let mut normals = vec![[0.0f32; 3]; truth.width * truth.height];
        for (texel, n) in atlas.texels.iter().zip(&refined.normals) {
            normals[atlas.cell(texel)] = n.to_array();
        }
        fits.push(FloorFit {
            label,
            all: evaluate::normal_errors(&normals, &truth.normals, &cells),
            per_material: pure_cells
                .iter()
                .map(|c| evaluate::normal_errors(&normals, &truth.normals, c))
                .collect(),
            heights: heights_of(&refined.normals),
            seconds: t.elapsed().as_secs_f64(),
        });
    }
    Ok(NormalFloor {
        mesh: evaluate::normal_errors(&mesh, &truth.normals, &cells),
        fits,
        heights_of_true_normals,
    })
}

fn height_line(h: &evaluate::HeightErrors) -> String {
    format!(
        "rms error {:.5} of rms height {:.5} ({:.1}%; {:.1}% without the mean offset {:.5}) over {} texels",
        h.rms_error,
        h.rms_truth,
        100.0 * h.relative,
        100.0 * h.relative_without_offset,
        h.offset,
        h.count
    )
}

/// Print [`normal_floor`].
pub fn floor(
    scan_dir: &Path,
    truth_dir: &Path,
    device: crate::backend::Device<'_>,
    progress: &dyn crate::progress::Progress,
    out: &mut dyn std::io::Write,
) -> anyhow::Result<()> {
    let f = normal_floor(scan_dir, truth_dir, device, progress)?;
    writeln!(
        out,
        "normal floor on {}: {} texels with >= 8 samples; mesh normals mean {:.3} deg (median {:.3}, p90 {:.3})",
        scan_dir.display(),
        f.mesh.count,
        f.mesh.mean,
        f.mesh.median,
        f.mesh.p90
    )?;
    for fit in &f.fits {
        let per: Vec<String> = fit
            .per_material
            .iter()
            .enumerate()
            .map(|(m, s)| format!("material {m} {:.3} deg ({} texels)", s.mean, s.count))
            .collect();
        writeln!(
            out,
            "  true basis, {}: fitted normals mean {:.3} deg (median {:.3}, p90 {:.3}); pure texels: {}; {:.1} s",
            fit.label,
            fit.all.mean,
            fit.all.median,
            fit.all.p90,
            per.join(", "),
            fit.seconds
        )?;
        if let Some(h) = &fit.heights {
            writeln!(
                out,
                "    its normals integrated to heights: {}",
                height_line(h)
            )?;
        }
    }
    if let Some(h) = &f.heights_of_true_normals {
        writeln!(
            out,
            "  the true normals integrated to heights: {}",
            height_line(h)
        )?;
    }
    Ok(())
}
