//! `lumifit compare`: every stage of a fit on two backends (the CPU reference and the
//! GPU), with the largest and mean differences of their answers and the speed ratio.
//!
//! The full fit runs on each backend; the kernels are then timed and compared on the
//! scan's own lumitexels at the CPU fit's basis and assignment, so both backends answer
//! exactly the same questions.

use std::time::Instant;

use crate::backend::ClusterJob;
use crate::backend::Device;
use crate::fit::{fit_scan, FitError, FitOptions, FitOutcome};
use crate::io::scan::Scan;
use crate::math::lm::NormalEquations;

/// One row of the comparison.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StageComparison {
    pub stage: String,
    /// What the differences measure.
    pub measure: &'static str,
    pub max_difference: f64,
    pub mean_difference: f64,
    /// Where the largest difference is (e.g. "cluster 2, channel 1").
    pub worst: String,
    pub reference_seconds: f64,
    pub other_seconds: f64,
}

impl StageComparison {
    /// How many times faster the other backend is.
    pub fn speedup(&self) -> f64 {
        self.reference_seconds / self.other_seconds
    }
}

/// Relative difference of two values against the reference's scale `scale`.
fn relative(a: f64, b: f64, scale: f64) -> f64 {
    if scale > 0.0 {
        (a - b).abs() / scale
    } else {
        (a - b).abs()
    }
}

/// Max and mean of `diffs` with the index of the max.
fn summarise(diffs: &[f64]) -> (f64, f64, usize) {
    let mut worst = 0;
    for (i, d) in diffs.iter().enumerate() {
        if *d > diffs[worst] {
            worst = i;
        }
    }
    let mean = diffs.iter().sum::<f64>() / diffs.len().max(1) as f64;
    (diffs.get(worst).copied().unwrap_or(0.0), mean, worst)
}

fn best_of<T>(repeats: usize, mut call: impl FnMut() -> T) -> (T, f64) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let v = call();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(v);
    }
    (out.expect("ran at least once"), best)
}

/// Frobenius norm of the upper triangle of `jtj` with `jtr`, as the tests measure.
fn frobenius(ne: &NormalEquations, n: usize) -> f64 {
    let mut s = 0.0;
    for i in 0..n {
        s += ne.jtr[i] * ne.jtr[i];
        for j in 0..n {
            s += ne.jtj[i][j] * ne.jtj[i][j];
        }
    }
    s.sqrt()
}

fn frobenius_difference(a: &NormalEquations, b: &NormalEquations, n: usize) -> f64 {
    let mut s = 0.0;
    for i in 0..n {
        s += (a.jtr[i] - b.jtr[i]).powi(2);
        for j in 0..n {
            s += (a.jtj[i][j] - b.jtj[i][j]).powi(2);
        }
    }
    s.sqrt()
}

/// Run the comparison; `reference` is the CPU pair, and each fit resamples on its own
/// resampler.
pub fn compare(
    scan: &Scan,
    reference: Device<'_>,
    other: Device<'_>,
    options: &FitOptions,
    repeats: usize,
    progress: &dyn crate::progress::Progress,
) -> Result<Vec<StageComparison>, FitError> {
    let (fit_ref, prepared) = fit_scan(scan, reference, options, 0.0, progress)?;
    let (fit_other, _) = fit_scan(scan, other, options, 0.0, progress)?;
    let (reference, other) = (reference.backend, other.backend);
    let data = &prepared.lumitexels;
    let mut rows = Vec::new();

    // The kernels, at the reference fit's basis and assignment.
    let texels = &fit_ref.clustering.texels;
    let params = &fit_ref.params;
    let job = ClusterJob {
        texels,
        cluster: &fit_ref.clustering.assignment,
        params,
        channels: None,
    };
    let (ne_ref, t_ref) = best_of(repeats, || reference.lm_normal_equations(data, &job));
    let (ne_other, t_other) = best_of(repeats, || other.lm_normal_equations(data, &job));
    let n = params.first().map_or(1, |p| p[0].count());
    let mut diffs = Vec::new();
    let mut cost_diffs = Vec::new();
    for (a, b) in ne_ref.iter().zip(&ne_other) {
        for c in 0..3 {
            diffs.push(frobenius_difference(&a[c], &b[c], n) / frobenius(&a[c], n).max(1e-300));
            cost_diffs.push(relative(a[c].cost, b[c].cost, a[c].cost.abs()));
        }
    }
    let (max, mean, worst) = summarise(&diffs);
    rows.push(StageComparison {
        stage: "lm_normal_equations".into(),
        measure: "JᵀJ and Jᵀr, relative Frobenius",
        max_difference: max,
        mean_difference: mean,
        worst: format!("cluster {}, channel {}", worst / 3, worst % 3),
        reference_seconds: t_ref,
        other_seconds: t_other,
    });
    let (max, mean, worst) = summarise(&cost_diffs);
    rows.push(StageComparison {
        stage: "lm_normal_equations".into(),
        measure: "cost, relative",
        max_difference: max,
        mean_difference: mean,
        worst: format!("cluster {}, channel {}", worst / 3, worst % 3),
        reference_seconds: t_ref,
        other_seconds: t_other,
    });

    let (err_ref, t_ref) = best_of(repeats, || reference.texel_errors(data, texels, params));
    let (err_other, t_other) = best_of(repeats, || other.texel_errors(data, texels, params));
    let k = params.len();
    // Against the texel's largest candidate error: what a reassignment compares.
    let diffs: Vec<f64> = err_ref
        .chunks(k.max(1))
        .zip(err_other.chunks(k.max(1)))
        .flat_map(|(a, b)| {
            let scale = a.iter().copied().fold(0.0, f64::max);
            a.iter().zip(b).map(move |(x, y)| relative(*x, *y, scale))
        })
        .collect();
    let (max, mean, worst) = summarise(&diffs);
    rows.push(StageComparison {
        stage: "texel_errors".into(),
        measure: "per texel, relative to its largest",
        max_difference: max,
        mean_difference: mean,
        worst: format!(
            "texel {}, candidate {}",
            texels.get(worst / k.max(1)).copied().unwrap_or(0),
            worst % k.max(1)
        ),
        reference_seconds: t_ref,
        other_seconds: t_other,
    });

    let (sys_ref, t_ref) = best_of(repeats, || reference.projection(data, texels, params));
    let (sys_other, t_other) = best_of(repeats, || other.projection(data, texels, params));
    let diffs: Vec<f64> = (0..texels.len())
        .map(|i| {
            let (ga, aa, ba) = sys_ref.texel(i);
            let (gb, ab, bb) = sys_other.texel(i);
            let scale = ba.abs().max(1e-300);
            let mut d = relative(ba, bb, scale);
            for (x, y) in ga.iter().zip(gb).chain(aa.iter().zip(ab)) {
                d = d.max(relative(*x, *y, scale));
            }
            d
        })
        .collect();
    let (max, mean, worst) = summarise(&diffs);
    rows.push(StageComparison {
        stage: "projection".into(),
        measure: "AᵀA, Aᵀb, bᵀb relative to bᵀb",
        max_difference: max,
        mean_difference: mean,
        worst: format!("texel {}", texels.get(worst).copied().unwrap_or(0)),
        reference_seconds: t_ref,
        other_seconds: t_other,
    });

    // The whole projection (normal equations and the NNLS), ties to the nearest basis
    // BRDF by the reference's texel errors.
    let errors = reference.texel_errors(data, texels, params);
    let nearest: Vec<u32> = (0..texels.len())
        .map(|i| {
            let row = &errors[i * k..(i + 1) * k];
            (0..k)
                .min_by(|&a, &b| row[a].total_cmp(&row[b]))
                .unwrap_or(0) as u32
        })
        .collect();
    let (w_ref, t_ref) = best_of(repeats, || {
        reference.projection_weights(data, texels, params, &nearest)
    });
    let (w_other, t_other) = best_of(repeats, || {
        other.projection_weights(data, texels, params, &nearest)
    });
    let diffs: Vec<f64> = (0..texels.len())
        .map(|i| {
            let a = &w_ref.weights[i * k..(i + 1) * k];
            let b = &w_other.weights[i * k..(i + 1) * k];
            let total = a.iter().sum::<f64>().max(1e-12);
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs() / total)
                .fold(0.0, f64::max)
        })
        .collect();
    let (max, mean, worst) = summarise(&diffs);
    rows.push(StageComparison {
        stage: "projection weights".into(),
        measure: "per texel, relative to its weight sum",
        max_difference: max,
        mean_difference: mean,
        worst: format!("texel {}", texels.get(worst).copied().unwrap_or(0)),
        reference_seconds: t_ref,
        other_seconds: t_other,
    });

    // The normal fit's first round: the reference fit's weights, tilts from zero.
    let normal_options = options.normals;
    let problems =
        crate::lab::bench::normals::first_round_problems(&prepared, &fit_ref, &normal_options);
    let (n_ref, t_ref) = best_of(repeats, || {
        reference.normal_fit(&problems, params, &normal_options)
    });
    let (n_other, t_other) = best_of(repeats, || {
        other.normal_fit(&problems, params, &normal_options)
    });
    let normal = |i: usize, r: &crate::backend::normal_problems::NormalResult| {
        crate::stages::normal_fit::tilted_normal(
            crate::stages::normal_fit::frame_of(&prepared.atlas, problems.texels[i]),
            [r.a, r.b],
        )
    };
    let diffs: Vec<f64> = n_ref
        .iter()
        .zip(&n_other)
        .enumerate()
        .map(|(i, (a, b))| crate::stages::normal_fit::angle_degrees(normal(i, a), normal(i, b)))
        .collect();
    let (max, mean, worst) = summarise(&diffs);
    rows.push(StageComparison {
        stage: "normal_fit".into(),
        measure: "fitted normal, degrees",
        max_difference: max,
        mean_difference: mean,
        worst: format!("texel {}", problems.texels.get(worst).copied().unwrap_or(0)),
        reference_seconds: t_ref,
        other_seconds: t_other,
    });

    rows.extend(fit_rows(&fit_ref, &fit_other, &prepared));
    Ok(rows)
}

/// The per-texel BRDF error of `fit_other` judged against `fit_ref` as the reference,
/// over the texels with samples.
pub fn fit_difference(
    fit_ref: &FitOutcome,
    fit_other: &FitOutcome,
    prepared: &crate::fit::pipeline::Prepared,
) -> crate::lab::evaluate::Evaluation {
    let cells: Vec<usize> = (0..prepared.atlas.texels.len())
        .filter(|&t| prepared.lumitexels.samples_of(t) > 0)
        .map(|t| prepared.atlas.cell(&prepared.atlas.texels[t]))
        .collect();
    let k = fit_ref.maps.clusters;
    let ref_weights: Vec<Vec<f32>> = (0..k)
        .map(|c| {
            (0..fit_ref.maps.weights.len() / k.max(1))
                .map(|i| fit_ref.maps.weights[i * k + c])
                .collect()
        })
        .collect();
    crate::lab::evaluate::evaluate(
        &fit_other.materials,
        &fit_other.maps.weights,
        &fit_ref.materials,
        &ref_weights,
        &cells,
    )
}

/// The two full fits against each other: clustering (per-texel BRDF of the fits) and
/// projection, with their stage times.
fn fit_rows(
    fit_ref: &FitOutcome,
    fit_other: &FitOutcome,
    prepared: &crate::fit::pipeline::Prepared,
) -> Vec<StageComparison> {
    let e = fit_difference(fit_ref, fit_other, prepared);
    let (sr, so) = (&fit_ref.report.seconds, &fit_other.report.seconds);
    vec![
        StageComparison {
            stage: "fit: clustering".into(),
            measure: "basis BRDF error (max, mean over bases)",
            max_difference: e.per_basis.iter().flatten().copied().fold(0.0, f64::max),
            mean_difference: {
                let v: Vec<f64> = e.per_basis.iter().flatten().copied().collect();
                v.iter().sum::<f64>() / v.len().max(1) as f64
            },
            worst: format!(
                "{} vs {} clusters, assignment {:.2}% equal",
                fit_other.materials.len(),
                fit_ref.materials.len(),
                100.0 * e.assignment_accuracy
            ),
            reference_seconds: sr.clustering,
            other_seconds: so.clustering,
        },
        StageComparison {
            stage: "fit: projection".into(),
            measure: "per-texel BRDF error (overall)",
            max_difference: e.overall,
            mean_difference: e.overall,
            worst: String::new(),
            reference_seconds: sr.projection,
            other_seconds: so.projection,
        },
    ]
}
