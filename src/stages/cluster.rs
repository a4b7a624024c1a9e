//! Fitting basis BRDFs to groups of lumitexels, and finding the groups by the seed's
//! split–recluster–fit.
//!
//! * [`fit_clusters`]: LM (one problem per cluster, channel and start) with every bulk
//!   sum from the backend; with several starts the best per channel is kept.
//! * [`split_recluster_fit`]: start with one cluster of all lumitexels (its fit is the
//!   average BRDF of the surface); repeatedly split the cluster with the largest error
//!   along the principal direction of its parameter covariance, distribute its
//!   lumitexels to the nearer of the two new BRDFs, refit both and repeat until stable;
//!   then reassign and refit globally.
//!
//! The parameter covariance of a fit is that of the per-lumitexel Gauss–Newton offsets
//! `δ_t = -T H⁻¹ g_t` (H the cluster's JᵀJ, g_t one lumitexel's share of Jᵀe, T the
//! number of lumitexels): the spread of the parameters each lumitexel pulls towards.

use crate::backend::{Backend, ClusterJob};
use crate::math::lm::cholesky_solve;
use crate::math::lm::{LmOptions, NormalEquations, Summary};
use crate::model::lafortune::{BasisModel, ChannelParams, ClusterParams, MAX_PARAMS};
use crate::model::lumitexels::Lumitexels;
use crate::model::shared::SharedParams;

/// The GGX model's starts `(f0, α)`: a rough plastic, a glossy metal-like lobe, a sharp
/// plastic (LM moves f0 freely; α's basins are what several starts cover).
const GGX_STARTS: [(f64, f64); 3] = [(0.04, 0.3), (0.3, 0.12), (0.04, 0.05)];

/// Exponent starts per lobe count (lobe k of start s gets `STARTS[lobes-1][s][k]`).
const EXPONENT_STARTS: [[[f64; 3]; 3]; 3] = [
    [[5.0, 0.0, 0.0], [25.0, 0.0, 0.0], [100.0, 0.0, 0.0]],
    [[3.0, 30.0, 0.0], [6.0, 80.0, 0.0], [12.0, 200.0, 0.0]],
    [[2.0, 15.0, 100.0], [4.0, 40.0, 300.0], [8.0, 80.0, 600.0]],
];

/// Result of fitting a set of clusters.
#[derive(Clone, Debug)]
pub struct ClusterFit {
    pub params: Vec<ClusterParams>,
    pub summaries: Vec<[Summary; 3]>,
    /// Per cluster: cost summed over channels (`sum_t mean_s e²`).
    pub costs: Vec<f64>,
    /// Backend passes (bulk evaluations) used.
    pub evaluations: usize,
}

/// Fit each cluster (its member texels) from each of its starts; keep, per channel, the
/// start with the lowest final cost. With `shared_shape` every cluster's three channels
/// are one problem with their lobe shapes shared ([`SharedParams`]; starts are mapped
/// into that family first), and the start with the lowest summed cost is kept; each
/// channel's summary is then the joint problem's.
pub fn fit_clusters(
    backend: &dyn Backend,
    data: &Lumitexels,
    members: &[Vec<u32>],
    starts: &[Vec<ClusterParams>],
    options: &LmOptions,
    shared_shape: bool,
) -> ClusterFit {
    let options = &LmOptions {
        cost_precision: options.cost_precision.max(backend.cost_precision()),
        ..*options
    };
    // Virtual clusters: one per (cluster, start).
    let mut owner = Vec::new();
    let mut initial: Vec<ClusterParams> = Vec::new();
    for (c, list) in starts.iter().enumerate() {
        for start in list {
            owner.push(c);
            initial.push(*start);
        }
    }
    let virtual_count = owner.len();
    let mut evaluations = 0;
    // The backend's sums of every virtual cluster's active channels.
    let mut channel_sums = |params: &[ClusterParams], active: &[[bool; 3]]| {
        evaluations += 1;
        let mut job_params = Vec::new();
        let mut job_channels = Vec::new();
        let mut job_of_virtual = vec![usize::MAX; virtual_count];
        let mut texels = Vec::new();
        let mut cluster = Vec::new();
        for v in 0..virtual_count {
            if active[v].contains(&true) {
                job_of_virtual[v] = job_params.len();
                job_channels.push(active[v]);
                let mut cp = params[v];
                for ch in &mut cp {
                    ch.lobes = params[v][0].lobes;
                    ch.ggx = params[v][0].ggx;
                }
                job_params.push(cp);
                let m = &members[owner[v]];
                texels.extend_from_slice(m);
                cluster.extend(std::iter::repeat_n((job_params.len() - 1) as u32, m.len()));
            }
        }
        let sums = if job_params.is_empty() {
            Vec::new()
        } else {
            backend.lm_normal_equations(
                data,
                &ClusterJob {
                    texels: &texels,
                    cluster: &cluster,
                    params: &job_params,
                    channels: Some(&job_channels),
                },
            )
        };
        (0..virtual_count)
            .map(|v| match job_of_virtual[v] {
                usize::MAX => [NormalEquations::default(); 3],
                j => sums[j],
            })
            .collect::<Vec<_>>()
    };
    let clusters = members.len();
    let mut params = vec![
        [ChannelParams {
            ggx: false,
            lobes: 0,
            p: [0.0; MAX_PARAMS]
        }; 3];
        clusters
    ];
    let mut best = vec![[f64::INFINITY; 3]; clusters];
    let mut best_summary: Vec<[Option<Summary>; 3]> = vec![[None; 3]; clusters];
    if shared_shape {
        let shared: Vec<SharedParams> = initial.iter().map(SharedParams::from_channels).collect();
        let (found, summaries) = crate::math::lm::solve(options, &shared, |ps, active| {
            let expanded: Vec<ClusterParams> = ps.iter().map(|p| p.channels()).collect();
            let all_three: Vec<[bool; 3]> = active.iter().map(|&a| [a; 3]).collect();
            let sums = channel_sums(&expanded, &all_three);
            ps.iter().zip(&sums).map(|(p, ne)| p.chain(ne)).collect()
        });
        for v in 0..virtual_count {
            let c = owner[v];
            let s = summaries[v];
            let total: f64 = best[c].iter().sum();
            if s.final_cost < total || best_summary[c][0].is_none() {
                best[c] = [s.final_cost, 0.0, 0.0];
                params[c] = found[v].channels();
                best_summary[c] = [Some(s); 3];
            }
        }
    } else {
        let flat: Vec<ChannelParams> = initial.iter().flatten().copied().collect();
        let (found, summaries) = crate::math::lm::solve(options, &flat, |params, active| {
            let grouped: Vec<ClusterParams> =
                params.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
            let per_channel: Vec<[bool; 3]> =
                active.chunks(3).map(|a| [a[0], a[1], a[2]]).collect();
            channel_sums(&grouped, &per_channel)
                .into_iter()
                .flatten()
                .collect()
        });
        for v in 0..virtual_count {
            let c = owner[v];
            for ch in 0..3 {
                let s = summaries[3 * v + ch];
                if s.final_cost < best[c][ch] || best_summary[c][ch].is_none() {
                    best[c][ch] = s.final_cost;
                    params[c][ch] = found[3 * v + ch];
                    best_summary[c][ch] = Some(s);
                }
            }
        }
    }
    ClusterFit {
        params,
        summaries: best_summary
            .into_iter()
            .map(|s| s.map(|x| x.expect("every cluster has a start")))
            .collect(),
        costs: best.iter().map(|b| b.iter().sum()).collect(),
        evaluations,
    }
}

/// Starting values for a cluster: the diffuse albedo of a diffuse-only linear fit (one
/// backend pass), and lobes aimed at the mirror direction (`cxy = -1, cz = 1`, peak 1)
/// with the exponents of [`EXPONENT_STARTS`], or for the GGX model the `(f0, α)` of
/// [`GGX_STARTS`]. `count` starts (1–3).
pub fn initial_guesses(
    backend: &dyn Backend,
    data: &Lumitexels,
    members: &[Vec<u32>],
    model: BasisModel,
    lobes: usize,
    count: usize,
) -> Vec<Vec<ClusterParams>> {
    let zero = [ChannelParams {
        ggx: false,
        lobes: 0,
        p: [0.0; MAX_PARAMS],
    }; 3];
    let mut texels = Vec::new();
    let mut cluster = Vec::new();
    for (c, m) in members.iter().enumerate() {
        texels.extend_from_slice(m);
        cluster.extend(std::iter::repeat_n(c as u32, m.len()));
    }
    let params = vec![zero; members.len()];
    let sums = backend.lm_normal_equations(
        data,
        &ClusterJob {
            texels: &texels,
            cluster: &cluster,
            params: &params,
            channels: None,
        },
    );
    sums.iter()
        .map(|ne| {
            // One Gauss–Newton step from rho = 0 solves the linear diffuse-only problem.
            let rho: [f64; 3] = [0, 1, 2].map(|c| {
                let h = ne[c].jtj[0][0];
                if h > 0.0 {
                    (-ne[c].jtr[0] / h).max(0.0)
                } else {
                    0.0
                }
            });
            (0..count.clamp(1, 3))
                .map(|s| {
                    [0, 1, 2].map(|c| {
                        if model == BasisModel::Ggx {
                            let (f0, alpha) = GGX_STARTS[s];
                            return ChannelParams::ggx(0.8 * rho[c], f0, alpha);
                        }
                        let mut p = [0.0; MAX_PARAMS];
                        p[0] = if lobes > 0 { 0.8 * rho[c] } else { rho[c] };
                        for k in 0..lobes {
                            p[1 + 3 * k] = -1.0;
                            p[2 + 3 * k] = 1.0;
                            p[3 + 3 * k] = EXPONENT_STARTS[lobes - 1][s][k];
                        }
                        ChannelParams::lafortune(lobes, p)
                    })
                })
                .collect()
        })
        .collect()
}

/// Options of split–recluster–fit.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ClusterOptions {
    /// The basis BRDFs' form. Default Lafortune.
    pub model: BasisModel,
    /// Lafortune lobes per basis BRDF (1–3; the GGX model has one lobe). Default 1.
    pub lobes: usize,
    /// Fixed number of clusters, or None to choose it (see `min_split_gain`).
    pub clusters: Option<usize>,
    /// Most clusters when choosing. Default 8.
    pub max_clusters: usize,
    /// When choosing: keep a split only if it lowers the total *projected* error (every
    /// lumitexel a non-negative blend of all clusters) by at least this fraction of the
    /// single-cluster error. Blends of existing clusters then do not earn a cluster of
    /// their own. Default 0.01.
    pub min_split_gain: f64,
    /// When choosing: keep a split only if every cluster then holds at least this many
    /// lumitexels. A basis BRDF fitted to a handful of texels describes their noise and
    /// misregistration, not a material (a sparse scan gave a cluster of one texel).
    /// Default 16.
    pub min_cluster_texels: usize,
    /// After the count is chosen, refit each cluster on the lumitexels whose projection
    /// gives it at least this share of the weight (blend texels bias the fit). Default 0.95.
    pub purity: f64,
    /// Exponent starts for the first fit (1–3). Default 3.
    pub starts: usize,
    /// Each basis BRDF's lobe shapes (Lafortune: each lobe's exponent and `cxy : cz`;
    /// GGX: α) shared across the colour channels, only magnitudes and diffuse parts per
    /// channel ([`SharedParams`]). Default false (`fit --shared-shape`; a validation
    /// candidate).
    pub shared_shape: bool,
    /// Reassign–refit rounds after a split and globally. Default 8.
    pub max_rounds: usize,
    /// A round is stable when fewer than this share of lumitexels change cluster.
    /// Default 0.002.
    pub stable_share: f64,
    pub lm: LmOptions,
}

impl Default for ClusterOptions {
    fn default() -> Self {
        ClusterOptions {
            model: BasisModel::Lafortune,
            lobes: 1,
            clusters: None,
            max_clusters: 8,
            min_split_gain: 0.01,
            min_cluster_texels: 16,
            purity: 0.95,
            starts: 3,
            shared_shape: false,
            max_rounds: 8,
            stable_share: 0.002,
            lm: LmOptions::default(),
        }
    }
}

/// The errors after each cluster count tried.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct CountTried {
    pub clusters: usize,
    /// `sum_t error_t` with every lumitexel on its own cluster's BRDF.
    pub total_error: f64,
    /// `sum_t error_t` after projecting every lumitexel onto all clusters (the criterion).
    pub projected_error: f64,
    pub kept: bool,
}

/// The result of clustering.
#[derive(Clone, Debug)]
pub struct Clustering {
    pub params: Vec<ClusterParams>,
    /// Per texel of `texels`: its cluster.
    pub assignment: Vec<u32>,
    /// The lumitexels clustered (those with enough samples).
    pub texels: Vec<u32>,
    /// Per cluster: `sum_t error_t` and texel count.
    pub errors: Vec<f64>,
    pub sizes: Vec<usize>,
    pub tried: Vec<CountTried>,
    pub summaries: Vec<[Summary; 3]>,
    /// Backend evaluations (normal equations passes) and reassignment passes.
    pub evaluations: usize,
    pub reassignments: usize,
    /// Clusters emptied by reassignment and re-seeded (see [`split_recluster_fit`]).
    pub reseeded: usize,
}

fn members_of(texels: &[u32], assignment: &[u32], k: usize) -> Vec<Vec<u32>> {
    let mut m = vec![Vec::new(); k];
    for (&t, &c) in texels.iter().zip(assignment) {
        m[c as usize].push(t);
    }
    m
}

/// Assign each texel to the candidate with the smallest error; returns the new
/// assignment and each texel's error under it.
fn reassign(
    backend: &dyn Backend,
    data: &Lumitexels,
    texels: &[u32],
    candidates: &[ClusterParams],
) -> (Vec<u32>, Vec<f64>) {
    let k = candidates.len();
    let errors = backend.texel_errors(data, texels, candidates);
    errors
        .chunks(k)
        .map(|row| {
            let (best, e) = row
                .iter()
                .enumerate()
                .fold(
                    (0, f64::INFINITY),
                    |acc, (i, &e)| if e < acc.1 { (i, e) } else { acc },
                );
            (best as u32, e)
        })
        .unzip()
}

/// Re-seed empty clusters: an empty cluster takes the worst-fitting 2% of the lumitexels
/// of the cluster with the largest error. Returns how many were re-seeded.
fn reseed_empty(assignment: &mut [u32], texel_error: &[f64], k: usize) -> usize {
    let mut reseeded = 0;
    loop {
        let mut sizes = vec![0usize; k];
        let mut errors = vec![0.0f64; k];
        for (&c, &e) in assignment.iter().zip(texel_error) {
            sizes[c as usize] += 1;
            errors[c as usize] += e;
        }
        let Some(empty) = sizes.iter().position(|&s| s == 0) else {
            return reseeded;
        };
        let donor = (0..k)
            .max_by(|&a, &b| errors[a].total_cmp(&errors[b]))
            .expect("k > 0");
        if sizes[donor] < 2 {
            return reseeded;
        }
        let mut worst: Vec<usize> = (0..assignment.len())
            .filter(|&i| assignment[i] as usize == donor)
            .collect();
        worst.sort_by(|&a, &b| texel_error[b].total_cmp(&texel_error[a]));
        let take = (worst.len() / 50).clamp(1, worst.len() - 1);
        for &i in &worst[..take] {
            assignment[i] = empty as u32;
        }
        reseeded += 1;
    }
}

/// The principal direction of the per-lumitexel parameter offsets (see module docs) and
/// its standard deviation; None when the covariance vanishes.
fn principal_direction(
    backend: &dyn Backend,
    data: &Lumitexels,
    texels: &[u32],
    params: &ClusterParams,
) -> Option<([[f64; MAX_PARAMS]; 3], f64)> {
    let n = params[0].count();
    const BATCH: usize = 4096;
    let all = backend.lm_normal_equations(
        data,
        &ClusterJob {
            texels,
            cluster: &vec![0; texels.len()],
            params: std::slice::from_ref(params),
            channels: None,
        },
    )[0];
    let t_count = texels.len() as f64;
    let dim = 3 * n;
    let mut cov = vec![0.0f64; dim * dim];
    for chunk in texels.chunks(BATCH) {
        let own: Vec<u32> = (0..chunk.len() as u32).collect();
        let per_texel = vec![*params; chunk.len()];
        let sums = backend.lm_normal_equations(
            data,
            &ClusterJob {
                texels: chunk,
                cluster: &own,
                params: &per_texel,
                channels: None,
            },
        );
        for ne in &sums {
            let mut delta = vec![0.0; dim];
            for c in 0..3 {
                let mut h = all[c].jtj;
                for i in 0..n {
                    h[i][i] += 1e-9 * h[i][i].max(1e-30);
                }
                let rhs: Vec<f64> = (0..n).map(|i| -t_count * ne[c].jtr[i]).collect();
                if let Some(d) = cholesky_solve(&h, &rhs, n) {
                    delta[c * n..(c + 1) * n].copy_from_slice(&d[..n]);
                }
            }
            for i in 0..dim {
                for j in 0..dim {
                    cov[i * dim + j] += delta[i] * delta[j] / t_count;
                }
            }
        }
    }
    // Power iteration from the diagonal's largest axis (deterministic).
    let mut v = vec![0.0; dim];
    let start = (0..dim).max_by(|&a, &b| cov[a * dim + a].total_cmp(&cov[b * dim + b]))?;
    v[start] = 1.0;
    let mut lambda = 0.0;
    for _ in 0..200 {
        let w: Vec<f64> = (0..dim)
            .map(|i| (0..dim).map(|j| cov[i * dim + j] * v[j]).sum())
            .collect();
        let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm.is_nan() || norm <= 0.0 || !norm.is_finite() {
            return None;
        }
        lambda = norm;
        v = w.into_iter().map(|x| x / norm).collect();
    }
    let mut dir = [[0.0; MAX_PARAMS]; 3];
    for c in 0..3 {
        dir[c][..n].copy_from_slice(&v[c * n..(c + 1) * n]);
    }
    Some((dir, lambda.sqrt()))
}

fn offset(params: &ClusterParams, dir: &[[f64; MAX_PARAMS]; 3], scale: f64) -> ClusterParams {
    let mut out = *params;
    for c in 0..3 {
        for i in 0..params[c].count() {
            out[c].p[i] += scale * dir[c][i];
        }
        out[c].clamp();
    }
    out
}

/// Split–recluster–fit over the lumitexels with at least `min_samples` samples.
pub fn split_recluster_fit(
    backend: &dyn Backend,
    data: &Lumitexels,
    min_samples: usize,
    options: &ClusterOptions,
    mut progress: impl FnMut(&str),
) -> Clustering {
    let texels: Vec<u32> = (0..data.texel_count() as u32)
        .filter(|&t| data.samples_of(t as usize) >= min_samples.max(1))
        .collect();
    let lobes = options.lobes.clamp(1, crate::model::lafortune::MAX_LOBES);
    let target = options.clusters.map(|k| k.max(1));
    let max_k = target.unwrap_or(options.max_clusters.max(1));
    let mut evaluations = 0;
    let mut reassignments = 0;
    let mut reseeded = 0;

    progress("fitting the average BRDF");
    let all = vec![texels.clone()];
    let starts = initial_guesses(backend, data, &all, options.model, lobes, options.starts);
    evaluations += 1;
    let first = fit_clusters(
        backend,
        data,
        &all,
        &starts,
        &options.lm,
        options.shared_shape,
    );
    evaluations += first.evaluations;
    let mut params = first.params.clone();
    let mut summaries = first.summaries.clone();
    let mut assignment = vec![0u32; texels.len()];
    let (_, mut texel_error) = reassign(backend, data, &texels, &params);
    reassignments += 1;
    let total = |e: &[f64]| e.iter().sum::<f64>();
    let projected = |params: &[ClusterParams]| {
        crate::stages::projection::project(backend, data, params, min_samples, 0.0)
            .error_of(&texels)
    };
    let single_projected = projected(&params);
    let mut last_projected = single_projected;
    let mut tried = vec![CountTried {
        clusters: 1,
        total_error: total(&texel_error),
        projected_error: single_projected,
        kept: true,
    }];

    while params.len() < max_k {
        let k = params.len();
        progress(&format!("splitting into {} clusters", k + 1));
        // The cluster with the largest error.
        let mut cluster_error = vec![0.0; k];
        for (&c, &e) in assignment.iter().zip(&texel_error) {
            cluster_error[c as usize] += e;
        }
        let worst = (0..k)
            .max_by(|&a, &b| cluster_error[a].total_cmp(&cluster_error[b]))
            .expect("k >= 1");
        let idx: Vec<usize> = (0..texels.len())
            .filter(|&i| assignment[i] as usize == worst)
            .collect();
        if idx.len() < 2 {
            break;
        }
        let sub: Vec<u32> = idx.iter().map(|&i| texels[i]).collect();
        let Some((dir, sd)) = principal_direction(backend, data, &sub, &params[worst]) else {
            break;
        };
        evaluations += 1 + sub.len().div_ceil(4096);
        let mut pair = [
            offset(&params[worst], &dir, sd),
            offset(&params[worst], &dir, -sd),
        ];
        let mut side = vec![0u32; sub.len()];
        let mut pair_summaries = [summaries[worst]; 2];
        for round in 0..options.max_rounds {
            let (new_side, err) = reassign(backend, data, &sub, &pair);
            reassignments += 1;
            let mut new_side = new_side;
            reseeded += reseed_empty(&mut new_side, &err, 2);
            let changed = new_side.iter().zip(&side).filter(|(a, b)| a != b).count();
            side = new_side;
            let m = members_of(&sub, &side, 2);
            if m.iter().any(Vec::is_empty) {
                break;
            }
            // The first refit also tries the generic starts: a perturbed start can sit in
            // another basin of a channel's exponent.
            let starts: Vec<Vec<ClusterParams>> = if round == 0 {
                let generic =
                    initial_guesses(backend, data, &m, options.model, lobes, options.starts);
                evaluations += 1;
                pair.iter()
                    .zip(generic)
                    .map(|(p, g)| std::iter::once(*p).chain(g).collect())
                    .collect()
            } else {
                vec![vec![pair[0]], vec![pair[1]]]
            };
            let fit = fit_clusters(
                backend,
                data,
                &m,
                &starts,
                &options.lm,
                options.shared_shape,
            );
            evaluations += fit.evaluations;
            pair = [fit.params[0], fit.params[1]];
            pair_summaries = [fit.summaries[0], fit.summaries[1]];
            if round > 0 && (changed as f64) < options.stable_share * sub.len() as f64 {
                break;
            }
        }
        // Tentatively accept: the worst cluster becomes pair[0], pair[1] is appended.
        let mut new_params = params.clone();
        new_params[worst] = pair[0];
        new_params.push(pair[1]);
        let mut new_summaries = summaries.clone();
        new_summaries[worst] = pair_summaries[0];
        new_summaries.push(pair_summaries[1]);
        let mut new_assignment = assignment.clone();
        for (j, &i) in idx.iter().enumerate() {
            new_assignment[i] = if side[j] == 0 { worst as u32 } else { k as u32 };
        }
        progress(&format!("refining {} clusters", k + 1));
        let (a, p, s, _, ev, re, rs) = refine_globally(
            backend,
            data,
            &texels,
            new_assignment,
            new_params,
            new_summaries,
            options,
        );
        evaluations += ev;
        reassignments += re;
        reseeded += rs;
        progress(&format!("refitting {} clusters on pure lumitexels", k + 1));
        let (p, s, now_projected, pe) =
            purify(backend, data, &texels, &a, p, s, min_samples, options);
        evaluations += pe;
        let (a, e) = reassign(backend, data, &texels, &p);
        reassignments += 1;
        let gain = (last_projected - now_projected) / single_projected.max(f64::MIN_POSITIVE);
        let mut sizes = vec![0usize; p.len()];
        for &c in &a {
            sizes[c as usize] += 1;
        }
        let supported = sizes.iter().all(|&n| n >= options.min_cluster_texels);
        let keep = target.is_some() || (gain >= options.min_split_gain && supported);
        tried.push(CountTried {
            clusters: p.len(),
            total_error: total(&e),
            projected_error: now_projected,
            kept: keep,
        });
        if !keep {
            break;
        }
        last_projected = now_projected;
        assignment = a;
        params = p;
        summaries = s;
        texel_error = e;
    }
    let k = params.len();
    let mut errors = vec![0.0; k];
    let mut sizes = vec![0; k];
    for (&c, &e) in assignment.iter().zip(&texel_error) {
        errors[c as usize] += e;
        sizes[c as usize] += 1;
    }
    Clustering {
        params,
        assignment,
        texels,
        errors,
        sizes,
        tried,
        summaries,
        evaluations,
        reassignments,
        reseeded,
    }
}

/// Alternate projection and refitting each cluster on the lumitexels whose projected
/// weight is at least `purity` of their total (blend lumitexels bias a cluster towards
/// its neighbours), until the pure sets hold still. Returns the parameters, summaries,
/// the projected error and the backend evaluations used.
#[allow(clippy::too_many_arguments)]
fn purify(
    backend: &dyn Backend,
    data: &Lumitexels,
    texels: &[u32],
    assignment: &[u32],
    mut params: Vec<ClusterParams>,
    mut summaries: Vec<[Summary; 3]>,
    min_samples: usize,
    options: &ClusterOptions,
) -> (Vec<ClusterParams>, Vec<[Summary; 3]>, f64, usize) {
    const ROUNDS: usize = 5;
    let k = params.len();
    let mut evaluations = 0;
    let mut pr = crate::stages::projection::project(backend, data, &params, min_samples, 0.0);
    if k < 2 || options.purity >= 1.0 {
        return (params, summaries, pr.error_of(texels), evaluations);
    }
    let assigned = members_of(texels, assignment, k);
    let mut previous: Vec<Vec<u32>> = Vec::new();
    for _ in 0..ROUNDS {
        let mut pure = vec![Vec::new(); k];
        for &t in texels {
            let w = pr.of(t as usize);
            let sum: f32 = w.iter().sum();
            if sum > 0.0 {
                for c in 0..k {
                    if w[c] as f64 >= options.purity * sum as f64 {
                        pure[c].push(t);
                    }
                }
            }
        }
        // Too few pure lumitexels: keep the assigned ones.
        let members: Vec<Vec<u32>> = pure
            .into_iter()
            .zip(&assigned)
            .map(|(p, a)| {
                if p.len() >= 20.min(a.len()).max(1) {
                    p
                } else {
                    a.clone()
                }
            })
            .collect();
        // A fixed point: stop once the pure sets hold still.
        let changed: usize = members
            .iter()
            .zip(previous.iter().chain(std::iter::repeat(&Vec::new())))
            .map(|(a, b)| a.len().abs_diff(b.len()))
            .sum();
        if !previous.is_empty() && (changed as f64) < options.stable_share * texels.len() as f64 {
            break;
        }
        let starts: Vec<Vec<ClusterParams>> = params.iter().map(|p| vec![*p]).collect();
        let fit = fit_clusters(
            backend,
            data,
            &members,
            &starts,
            &options.lm,
            options.shared_shape,
        );
        evaluations += fit.evaluations;
        params = fit.params;
        summaries = fit.summaries;
        pr = crate::stages::projection::project(backend, data, &params, min_samples, 0.0);
        previous = members;
    }
    (params, summaries, pr.error_of(texels), evaluations)
}

type Refined = (
    Vec<u32>,
    Vec<ClusterParams>,
    Vec<[Summary; 3]>,
    Vec<f64>,
    usize,
    usize,
    usize,
);

/// Reassign every lumitexel to its nearest cluster and refit all, until stable.
fn refine_globally(
    backend: &dyn Backend,
    data: &Lumitexels,
    texels: &[u32],
    mut assignment: Vec<u32>,
    mut params: Vec<ClusterParams>,
    mut summaries: Vec<[Summary; 3]>,
    options: &ClusterOptions,
) -> Refined {
    let k = params.len();
    let (mut evaluations, mut reassignments, mut reseeded) = (0, 0, 0);
    let mut texel_error;
    let mut round = 0;
    loop {
        let (new_assignment, err) = reassign(backend, data, texels, &params);
        reassignments += 1;
        let mut new_assignment = new_assignment;
        reseeded += reseed_empty(&mut new_assignment, &err, k);
        let changed = new_assignment
            .iter()
            .zip(&assignment)
            .filter(|(a, b)| a != b)
            .count();
        assignment = new_assignment;
        texel_error = err;
        round += 1;
        if (round > 1 && (changed as f64) < options.stable_share * texels.len() as f64)
            || round > options.max_rounds
        {
            break;
        }
        let m = members_of(texels, &assignment, k);
        let starts: Vec<Vec<ClusterParams>> = params.iter().map(|p| vec![*p]).collect();
        let fit = fit_clusters(
            backend,
            data,
            &m,
            &starts,
            &options.lm,
            options.shared_shape,
        );
        evaluations += fit.evaluations;
        params = fit.params;
        summaries = fit.summaries;
    }
    (
        assignment,
        params,
        summaries,
        texel_error,
        evaluations,
        reassignments,
        reseeded,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_emptied_cluster_is_reseeded_with_the_worst_texels_of_the_largest_error() {
        // Cluster 1 lost every texel; cluster 0 holds the largest error.
        let mut assignment = vec![0u32; 200];
        assignment[150..].fill(2);
        let errors: Vec<f64> = (0..200)
            .map(|i| if i < 150 { i as f64 } else { 0.5 })
            .collect();
        assert_eq!(reseed_empty(&mut assignment, &errors, 3), 1);
        let moved: Vec<usize> = (0..200).filter(|&i| assignment[i] == 1).collect();
        // 2% of cluster 0's 150 texels, its worst: 149, 148, 147.
        assert_eq!(moved, vec![147, 148, 149]);
        assert!(assignment.iter().filter(|&&c| c == 0).count() == 147);
        // Nothing to do when no cluster is empty.
        assert_eq!(reseed_empty(&mut assignment, &errors, 3), 0);
    }
}
