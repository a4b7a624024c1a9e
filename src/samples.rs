//! `lumifit fit-samples`: one BRDF fitted to measured samples of a homogeneous material
//! (SPEC section 4), e.g. from a gonioreflectometer.
//!
//! The samples become a single lumitexel and go through the same backend and LM code
//! as a cluster of a scan; the cost is then the mean over samples of the channel-summed
//! squared error, as the peers report it.
//!
//! Rows with a non-finite value or a direction at or below the horizon are skipped and
//! counted (a measurement glitch should not cost the whole file); a header other than
//! the SPEC's columns, or a row with the wrong number of fields, is an error naming the
//! file and line.

use rand::{Rng, SeedableRng};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use crate::backend::{Backend, ClusterParams};
use crate::cluster::{fit_clusters, initial_guesses};
use crate::lafortune::{model, Lafortune, SampleGeometry};
use crate::lm::{LmOptions, Summary};
use crate::resample::Lumitexels;

pub const CSV_HEADER: &str = "wi_x,wi_y,wi_z,wo_x,wo_y,wo_z,r,g,b";

#[derive(Debug, thiserror::Error)]
pub enum SamplesError {
    #[error("{path}: cannot read: {source}", path = .path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: header is \"{found}\", expected \"{CSV_HEADER}\"", path = .path.display())]
    Header { path: PathBuf, found: String },
    #[error("{path}:{line}: {problem}", path = .path.display())]
    Line {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    #[error("{path}: no usable sample ({skipped_non_finite} rows with NaN/inf, {skipped_below_horizon} below the horizon)", path = .path.display())]
    Empty {
        path: PathBuf,
        skipped_non_finite: usize,
        skipped_below_horizon: usize,
    },
}

/// Samples read from a CSV, as one lumitexel.
#[derive(Clone, Debug)]
pub struct SampleSet {
    pub lumitexels: Lumitexels,
    pub rows: usize,
    pub skipped_non_finite: usize,
    pub skipped_below_horizon: usize,
    /// Directions that were not unit length (off by more than 1e-3) and were normalised.
    pub renormalised: usize,
}

impl SampleSet {
    /// Build from (w_i, w_o, rgb) rows in the local frame; rows already validated.
    pub fn from_rows(rows: &[([f64; 3], [f64; 3], [f64; 3])]) -> SampleSet {
        let mut lt = Lumitexels {
            offsets: vec![0, rows.len() as u32],
            ..Default::default()
        };
        for row in rows {
            push_row(&mut lt, row);
        }
        SampleSet {
            lumitexels: lt,
            rows: rows.len(),
            skipped_non_finite: 0,
            skipped_below_horizon: 0,
            renormalised: 0,
        }
    }
}

/// Append one (w_i, w_o, rgb) row in the local frame as a sample of image 0.
fn push_row(lt: &mut Lumitexels, (wi, wo, rgb): &([f64; 3], [f64; 3], [f64; 3])) {
    let g = SampleGeometry::from_local(*wi, *wo);
    lt.image.push(0);
    lt.w_i.push(wi.map(|v| v as f32));
    lt.w_o.push(wo.map(|v| v as f32));
    lt.cos_i.push(g.cos_i as f32);
    lt.cos_o.push(g.cos_o as f32);
    lt.cos_io.push(g.cos_io as f32);
    lt.r.push(rgb.map(|v| v as f32));
}

/// Read a samples CSV (SPEC section 4).
pub fn read_samples_csv(path: &Path) -> Result<SampleSet, SamplesError> {
    let io = |source| SamplesError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut lines = std::io::BufReader::new(file).lines();
    let header = lines.next().transpose().map_err(io)?.unwrap_or_default();
    let normalised: String = header
        .split(',')
        .map(str::trim)
        .collect::<Vec<_>>()
        .join(",");
    if normalised != CSV_HEADER {
        return Err(SamplesError::Header {
            path: path.to_path_buf(),
            found: header,
        });
    }
    let mut rows = Vec::new();
    let (mut non_finite, mut below, mut renormalised) = (0, 0, 0);
    for (i, line) in lines.enumerate() {
        let line = line.map_err(io)?;
        let number = i + 2;
        if line.trim().is_empty() {
            continue;
        }
        let mut v = [0.0f64; 9];
        let mut count = 0;
        for (k, field) in line.split(',').enumerate() {
            if k < 9 {
                v[k] = field.trim().parse().map_err(|_| SamplesError::Line {
                    path: path.to_path_buf(),
                    line: number,
                    problem: format!("field {} (\"{}\") is not a number", k + 1, field.trim()),
                })?;
            }
            count += 1;
        }
        if count != 9 {
            return Err(SamplesError::Line {
                path: path.to_path_buf(),
                line: number,
                problem: format!("{count} fields, expected 9 ({CSV_HEADER})"),
            });
        }
        if !v.iter().all(|x| x.is_finite()) {
            non_finite += 1;
            continue;
        }
        let mut unit = |d: [f64; 3]| {
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if (len - 1.0).abs() > 1e-3 {
                renormalised += 1;
            }
            d.map(|x| x / len)
        };
        let (wi, wo) = (unit([v[0], v[1], v[2]]), unit([v[3], v[4], v[5]]));
        if !(wi[2] > 0.0 && wo[2] > 0.0) {
            below += 1;
            continue;
        }
        rows.push((wi, wo, [v[6], v[7], v[8]]));
    }
    if rows.is_empty() {
        return Err(SamplesError::Empty {
            path: path.to_path_buf(),
            skipped_non_finite: non_finite,
            skipped_below_horizon: below,
        });
    }
    let mut set = SampleSet::from_rows(&rows);
    set.skipped_non_finite = non_finite;
    set.skipped_below_horizon = below;
    set.renormalised = renormalised;
    Ok(set)
}

/// Write a samples CSV (atomically).
pub fn write_samples_csv(
    path: &Path,
    rows: &[([f64; 3], [f64; 3], [f64; 3])],
) -> Result<(), crate::export::ExportError> {
    let mut out = Vec::with_capacity(rows.len() * 100);
    writeln!(out, "{CSV_HEADER}").expect("in memory");
    for (wi, wo, rgb) in rows {
        writeln!(
            out,
            "{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9e},{:.9e},{:.9e}",
            wi[0], wi[1], wi[2], wo[0], wo[1], wo[2], rgb[0], rgb[1], rgb[2]
        )
        .expect("in memory");
    }
    crate::export::write_atomic(path, &out)
}

/// Samples of a known material, drawn like the peers' generator: both directions with
/// `z` uniform in [0.05, 1], a third of the outgoing ones near the mirror direction;
/// multiplicative Gaussian noise of relative `noise`.
pub fn synthetic_samples(
    material: &Lafortune,
    n: usize,
    noise: f64,
    seed: u64,
) -> Vec<([f64; 3], [f64; 3], [f64; 3])> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let normal = rand_distr::Normal::new(0.0, 1.0).expect("unit normal");
    let hemi = |rng: &mut rand_pcg::Pcg64Mcg| {
        let z: f64 = rng.random_range(0.05..1.0);
        let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let s = (1.0 - z * z).sqrt();
        [s * phi.cos(), s * phi.sin(), z]
    };
    (0..n)
        .map(|i| {
            let wi = hemi(&mut rng);
            let mut wo = hemi(&mut rng);
            if i < n / 3 {
                let m = [
                    -wi[0] + 0.08 * rng.sample::<f64, _>(normal),
                    -wi[1] + 0.08 * rng.sample::<f64, _>(normal),
                    (wi[2] + 0.08 * rng.sample::<f64, _>(normal)).abs() + 0.05,
                ];
                let len = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
                wo = m.map(|x| x / len);
            }
            let g = SampleGeometry::from_local(wi, wo);
            let rgb = [0, 1, 2].map(|c| {
                let v = model(&material.channel(c), &g);
                if noise > 0.0 {
                    v * (1.0 + noise * rng.sample::<f64, _>(normal))
                } else {
                    v
                }
            });
            (wi, wo, rgb)
        })
        .collect()
}

/// The result of fitting one BRDF to samples.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SamplesFit {
    pub material: Lafortune,
    /// Mean over samples of the channel-summed squared error.
    pub cost: f64,
    /// The final LM run, on all samples.
    pub lm: [Summary; 3],
    /// Samples on which the exponent starts competed (all of them for small sets).
    pub start_samples: usize,
    /// Backend passes: over the start subsample, then over all samples.
    pub start_evaluations: usize,
    pub evaluations: usize,
    pub seconds: f64,
}

/// Above this many samples the exponent starts compete on an evenly strided subsample of
/// START_SUBSAMPLE samples, and only the best start (per channel) is refined on all of
/// them: the starts only pick the basin, and a million noisy samples do not move it, but
/// they cost every start's LM iterations a full pass each.
pub const START_SUBSAMPLE: usize = 65536;

/// Every `n / count`-th sample of a one-lumitexel set, as a one-lumitexel set.
fn strided_subsample(data: &Lumitexels, count: usize) -> Lumitexels {
    let n = data.sample_count();
    let stride = (n / count.max(1)).max(1);
    let pick: Vec<usize> = (0..n).step_by(stride).collect();
    Lumitexels {
        offsets: vec![0, pick.len() as u32],
        image: pick.iter().map(|&s| data.image[s]).collect(),
        w_i: pick.iter().map(|&s| data.w_i[s]).collect(),
        w_o: pick.iter().map(|&s| data.w_o[s]).collect(),
        cos_i: pick.iter().map(|&s| data.cos_i[s]).collect(),
        cos_o: pick.iter().map(|&s| data.cos_o[s]).collect(),
        cos_io: pick.iter().map(|&s| data.cos_io[s]).collect(),
        r: pick.iter().map(|&s| data.r[s]).collect(),
    }
}

/// Fit one BRDF with `lobes` lobes from `starts` exponent starts.
pub fn fit_samples(
    backend: &dyn Backend,
    set: &SampleSet,
    lobes: usize,
    starts: usize,
    options: &LmOptions,
) -> SamplesFit {
    let t = std::time::Instant::now();
    let members = vec![vec![0u32]];
    let lobes = lobes.clamp(1, crate::lafortune::MAX_LOBES);
    let data = &set.lumitexels;
    let n = data.sample_count();
    let (guesses, start_samples, start_evaluations) = if starts > 1 && n > 2 * START_SUBSAMPLE {
        let sub = strided_subsample(data, START_SUBSAMPLE);
        let guesses = initial_guesses(backend, &sub, &members, lobes, starts);
        let fit = fit_clusters(backend, &sub, &members, &guesses, options);
        (
            vec![vec![fit.params[0]]],
            sub.sample_count(),
            fit.evaluations + 1,
        )
    } else {
        (
            initial_guesses(backend, data, &members, lobes, starts),
            n,
            0,
        )
    };
    let fit = fit_clusters(backend, data, &members, &guesses, options);
    SamplesFit {
        material: Lafortune::from_channels(&fit.params[0]),
        cost: fit.costs[0],
        lm: fit.summaries[0],
        start_samples,
        start_evaluations,
        evaluations: fit.evaluations + usize::from(start_evaluations == 0),
        seconds: t.elapsed().as_secs_f64(),
    }
}

/// The cost (mean channel-summed squared error) of a material on a sample set.
pub fn cost_of(backend: &dyn Backend, set: &SampleSet, material: &Lafortune) -> f64 {
    let params: ClusterParams = [
        material.channel(0),
        material.channel(1),
        material.channel(2),
    ];
    backend.texel_errors(&set.lumitexels, &[0], &[params])[0]
}

/// Lumitexels for benchmarks and scale tests: `texels` texels of `per_texel` samples each,
/// drawn like [`synthetic_samples`] from `materials` (texel `t` shows material
/// `t % materials.len()`).
pub fn synthetic_lumitexels(
    materials: &[Lafortune],
    texels: usize,
    per_texel: usize,
    noise: f64,
    seed: u64,
) -> Lumitexels {
    let mut lt = Lumitexels {
        offsets: Vec::with_capacity(texels + 1),
        ..Default::default()
    };
    let n = texels * per_texel;
    lt.image.reserve(n);
    lt.w_i.reserve(n);
    lt.w_o.reserve(n);
    lt.cos_i.reserve(n);
    lt.cos_o.reserve(n);
    lt.cos_io.reserve(n);
    lt.r.reserve(n);
    lt.offsets.push(0);
    // One draw per material, reused with a per-texel rotation of the sample order, keeps
    // generation fast at 1e7 samples while texels still differ.
    let pools: Vec<_> = materials
        .iter()
        .enumerate()
        .map(|(m, mat)| synthetic_samples(mat, per_texel.max(1) * 64, noise, seed + m as u64))
        .collect();
    for t in 0..texels {
        let pool = &pools[t % pools.len()];
        let shift = (t / pools.len()) * 7919;
        for k in 0..per_texel {
            push_row(&mut lt, &pool[(shift + k) % pool.len()]);
        }
        lt.offsets.push(lt.cos_i.len() as u32);
    }
    lt
}

/// The peers' materials (shared/peers/gen_samples.py): one lobe, or two for `lobes >= 2`
/// (a third lobe, when asked for, is a weak broad one).
pub fn peers_material(lobes: usize) -> Lafortune {
    let json = match lobes {
        0 | 1 => {
            r#"{"rho_d": [0.55, 0.30, 0.18], "lobes": [{"cxy": [-1.04, -1.05, -1.06], "cz": [1.03, 1.04, 1.05], "n": [35.0, 42.0, 50.0]}]}"#
        }
        2 => {
            r#"{"rho_d": [0.20, 0.28, 0.45], "lobes": [{"cxy": [-1.02, -1.01, -1.03], "cz": [0.95, 0.97, 0.96], "n": [80.0, 90.0, 70.0]}, {"cxy": [-0.45, -0.40, -0.48], "cz": [0.20, 0.25, 0.30], "n": [3.0, 2.6, 3.7]}]}"#
        }
        _ => {
            r#"{"rho_d": [0.20, 0.28, 0.45], "lobes": [{"cxy": [-1.02, -1.01, -1.03], "cz": [0.95, 0.97, 0.96], "n": [80.0, 90.0, 70.0]}, {"cxy": [-0.45, -0.40, -0.48], "cz": [0.20, 0.25, 0.30], "n": [3.0, 2.6, 3.7]}, {"cxy": [0.2, 0.2, 0.2], "cz": [0.3, 0.3, 0.3], "n": [1.5, 1.5, 1.5]}]}"#
        }
    };
    serde_json::from_str(json).expect("valid material")
}

/// `count` distinct materials of `lobes` lobes: the peers' one with scaled albedo and
/// exponents.
pub fn peers_variants(lobes: usize, count: usize) -> Vec<Lafortune> {
    (0..count)
        .map(|m| {
            let mut mat = peers_material(lobes);
            let f = 1.0 + 0.25 * m as f64;
            mat.rho_d = mat.rho_d.map(|v| v / f);
            for lobe in &mut mat.lobes {
                lobe.n = lobe.n.map(|v| v * f);
            }
            mat
        })
        .collect()
}
