//! The normal-fit rounds of a fit (Lensch et al. 2003, section 7), written once for every
//! backend: fit the normals, recompute every sample's `cos_i`, `cos_o` against them, refit
//! each basis BRDF on its pure texels (the mesh normals blurred the highlights, so the first
//! basis is too rough), and project again. Texels of a sharp material fit their normal
//! without their highlight samples ([`crate::backend::normal_problems::NormalProblems::drop_highlights`]):
//! against the first basis's too-broad lobe, one highlight sample would set the normal
//! wrong by degrees, and those samples are the ones the basis refit learns the lobe from.
//! After the last round a fitted normal must earn its place: projected on the final
//! basis it has to explain the texel's samples clearly better than the mesh normal
//! ([`crate::backend::normal_problems::NormalFitOptions::min_gain`]), or the texel goes
//! back to the mesh normal. On a smooth surface the tilts otherwise absorb the resampling's
//! own small errors, which the held-out views do not share.

use glam::Vec3;

use crate::backend::normal_problems::{median_square, NormalFitOptions, NormalProblems};
use crate::backend::Backend;
use crate::model::atlas::Atlas;
use crate::model::lafortune::ClusterParams;
use crate::model::lumitexels::Lumitexels;
use crate::stages::normal_fit::{
    angle_degrees, frame_of, tilted_normal, NormalFitReport, RoundReport,
};
use crate::stages::projection::Projection;

/// Result of [`refine`].
#[derive(Clone, Debug)]
pub struct Refinement {
    /// Per lumitexel: unit shading normal (object coordinates).
    pub normals: Vec<Vec3>,
    /// Per lumitexel: tilt (a, b) in its mesh frame.
    pub tilts: Vec<[f32; 2]>,
    /// The lumitexels relit by the fitted normals; None where no round ran (the samples
    /// as given).
    pub lumitexels: Option<Lumitexels>,
    pub params: Vec<ClusterParams>,
    pub projection: Projection,
    pub report: NormalFitReport,
}

/// Refit each basis BRDF, from its current parameters, on the texels of `data` that
/// `projection` gives mostly (at least `purity` of their weight) to it.
pub(crate) fn refit_pure(
    backend: &dyn Backend,
    data: &Lumitexels,
    projection: &Projection,
    params: &mut [ClusterParams],
    min_fit_samples: usize,
    purity: f64,
    cluster: &crate::stages::cluster::ClusterOptions,
) {
    let k = params.len();
    let mut members = vec![Vec::new(); k];
    for t in 0..data.texel_count() as u32 {
        if data.samples_of(t as usize) < min_fit_samples.max(1) {
            continue;
        }
        let w = projection.of(t as usize);
        let sum: f32 = w.iter().sum();
        if let Some(c) = (0..k).find(|&c| sum > 0.0 && w[c] as f64 >= purity * sum as f64) {
            members[c].push(t);
        }
    }
    let occupied: Vec<usize> = (0..k).filter(|&c| !members[c].is_empty()).collect();
    if occupied.is_empty() {
        return;
    }
    let subset: Vec<Vec<u32>> = occupied.iter().map(|&c| members[c].clone()).collect();
    let starts: Vec<Vec<ClusterParams>> = occupied.iter().map(|&c| vec![params[c]]).collect();
    let fit = crate::stages::cluster::fit_clusters(
        backend,
        data,
        &subset,
        &starts,
        &cluster.lm,
        cluster.shared_shape,
    );
    for (j, &c) in occupied.iter().enumerate() {
        params[c] = fit.params[j];
    }
}

/// Alternate normal fitting, basis refit and projection (see the module documentation).
/// `project(data, params)` is the fit's projection (with its sparse-texel fill).
#[allow(clippy::too_many_arguments)]
pub fn refine(
    backend: &dyn Backend,
    atlas: &Atlas,
    data: &Lumitexels,
    params: &[ClusterParams],
    projection: &Projection,
    start_tilts: Vec<[f32; 2]>,
    min_fit_samples: usize,
    purity: f64,
    cluster: &crate::stages::cluster::ClusterOptions,
    options: &NormalFitOptions,
    project: impl Fn(&Lumitexels, &[ClusterParams]) -> Projection,
    mut progress: impl FnMut(&str),
) -> Refinement {
    let start = std::time::Instant::now();
    // The clustering's LM member runs are of `data`; every LM sum from here on is of a
    // relit copy.
    backend.release_lm_cache();
    let n = data.texel_count();
    let k = params.len();
    let mut tilts = start_tilts;
    tilts.resize(n, [0.0; 2]);
    let mut normals: Vec<Vec3> = (0..n)
        .map(|t| tilted_normal(frame_of(atlas, t as u32), tilts[t]))
        .collect();
    let mut params = params.to_vec();
    let mut projection = projection.clone();
    // The last relit copy; at most one is held at a time, and none while the problems
    // are (each is about the samples' size: a big scan's 30M samples, 1.7 GB).
    let mut lumitexels: Option<Lumitexels> = None;
    let texels: Vec<u32> = (0..n as u32)
        .filter(|&t| data.samples_of(t as usize) >= options.min_samples.max(1))
        .collect();
    let mut report = NormalFitReport {
        texels_too_few_samples: (0..n)
            .filter(|&t| {
                let s = data.samples_of(t);
                s > 0 && s < options.min_samples.max(1)
            })
            .count(),
        ..Default::default()
    };
    for round in 0..options.rounds {
        let t0 = std::time::Instant::now();
        progress(&format!("normal fit round {}", round + 1));
        let mut r = RoundReport::default();
        // The last round's copy is read no more: freed before the problems are built.
        drop(lumitexels.take());
        let mut problems = NormalProblems::build(
            data,
            &texels,
            |t| frame_of(atlas, t),
            |t| projection.of(t as usize).to_vec(),
            |t| tilts[t as usize],
            k,
            options.prior,
        );
        if options.highlight_ratio > 0.0 && round < options.highlight_rounds {
            r.highlight_samples_left_out = problems.drop_highlights(
                options.highlight_ratio,
                options.min_samples,
                &params,
                options.sharp_exponent,
            );
        }
        let results = backend.normal_fit(&problems, &params, options);
        r.texels_fitted = problems.len();
        let mut tilt_sum = 0.0;
        for (&t, res) in problems.texels.iter().zip(&results) {
            let t = t as usize;
            tilts[t] = [res.a, res.b];
            normals[t] = tilted_normal(frame_of(atlas, t as u32), tilts[t]);
            r.cost_before += res.initial_cost as f64;
            r.cost_after += res.final_cost as f64;
            r.iterations += res.iterations as u64;
            *r.stops
                .entry(format!("{:?}", res.stop_reason()))
                .or_default() += 1;
            tilt_sum += angle_degrees(normals[t], atlas.texels[t].normal);
        }
        r.mean_tilt_degrees = tilt_sum / problems.len().max(1) as f64;
        drop(problems);
        let relit = backend.relit(data, &normals);
        if options.refit_basis && k > 0 {
            progress(&format!(
                "normal fit round {}: refitting the basis",
                round + 1
            ));
            refit_pure(
                backend,
                &relit,
                &projection,
                &mut params,
                min_fit_samples,
                purity,
                cluster,
            );
        }
        progress(&format!("normal fit round {}: projecting", round + 1));
        projection = project(&relit, &params);
        lumitexels = Some(relit);
        // A diagnostic: written to report.json, which holds only finite numbers.
        r.projected_error = projection.error.iter().filter(|e| e.is_finite()).sum();
        r.texels_non_finite_error = projection.error.iter().filter(|e| !e.is_finite()).count();
        r.seconds = t0.elapsed().as_secs_f64();
        report.rounds.push(r);
    }
    if let (Some(min_gain), true) = (options.min_gain, options.rounds > 0 && k > 0) {
        progress("normal fit: checking the fitted normals against the mesh normals");
        let at_mesh = project(data, &params);
        let mut back = 0;
        for &t in &texels {
            let t = t as usize;
            let [a, b] = tilts[t].map(|v| v as f64);
            if a == 0.0 && b == 0.0 {
                continue;
            }
            let median_sq = median_square(data, t);
            let fitted = projection.error[t] + options.prior * median_sq * (a * a + b * b);
            if at_mesh.error[t] <= fitted + min_gain * median_sq {
                tilts[t] = [0.0; 2];
                normals[t] = atlas.texels[t].normal;
                projection.error[t] = at_mesh.error[t];
                let k = projection.k;
                projection.weights[t * k..(t + 1) * k].copy_from_slice(at_mesh.of(t));
                back += 1;
            }
        }
        if back > 0 {
            drop(lumitexels.take());
            lumitexels = Some(backend.relit(data, &normals));
        }
        report.texels_back_to_mesh_normal = back;
    }
    report.seconds = start.elapsed().as_secs_f64();
    Refinement {
        normals,
        tilts,
        lumitexels,
        params,
        projection,
        report,
    }
}
