//! Projection: every texel's BRDF as a non-negative combination of the basis BRDFs.
//!
//! Per texel this is the linear least-squares problem `min |A w - b|², w ≥ 0` over the
//! stacked samples of all channels (one column of `A` per basis BRDF, `f_c cos_i`). The
//! backend forms its normal equations (`AᵀA`, `Aᵀb`, `bᵀb`); [`crate::math::linalg::nnls`] solves them
//! exactly with Lawson and Hanson's active-set method: it terminates after finitely
//! many steps at the point satisfying the KKT conditions, each step an exact Cholesky
//! solve on the passive set.
//!
//! A texel's few samples often miss its highlight, and then many blends fit them equally
//! well (a diffuse–metal blend seen only off the metal's highlight says little about how
//! much metal it holds). Two weak priors pick among them: materials blend as area
//! fractions, so the weights should sum to about one, and a tie goes to the texel's
//! nearest cluster (the one-hot weight `e_c`):
//! `min |A w - b|²/m + λ_1 (1ᵀw - 1)² + λ_c |w - e_c|²` with `m` the number of equations,
//! `λ_1 = SUM_TO_ONE · bᵀb/m` and `λ_c = RIDGE · bᵀb/m`. That is still a linear NNLS
//! (its normal equations gain `λ_1 11ᵀ + λ_c I` and `λ_1 1 + λ_c e_c`), solved exactly
//! the same way.

use crate::backend::Backend;
use crate::model::lafortune::ClusterParams;
use crate::model::lumitexels::Lumitexels;

/// The projection of every texel.
#[derive(Clone, Debug)]
pub struct Projection {
    pub k: usize,
    /// Per lumitexel (all of them), `k` weights; zero for texels without samples.
    pub weights: Vec<f32>,
    /// Per lumitexel: the seed's error (mean over samples, summed over channels) of its
    /// projected BRDF; 0 without samples.
    pub error: Vec<f64>,
    /// Texels that had too few samples to project (see [`fill_sparse`]).
    pub fallback: usize,
    /// Which texels those are.
    pub sparse: Vec<u32>,
    /// Texels without samples (all weights zero).
    pub empty: usize,
}

impl Projection {
    pub fn total_error(&self) -> f64 {
        self.error.iter().sum()
    }
    /// Summed error over some lumitexels.
    pub fn error_of(&self, texels: &[u32]) -> f64 {
        texels.iter().map(|&t| self.error[t as usize]).sum()
    }
    pub fn of(&self, texel: usize) -> &[f32] {
        &self.weights[texel * self.k..(texel + 1) * self.k]
    }
}

/// Project all lumitexels onto `basis`. Texels with fewer than `min_samples` samples take
/// weight 1 on their nearest basis BRDF (by the seed's error).
///
/// `sparsity > 0` adds an L1 penalty `sparsity · bᵀb/m` on every weight but the nearest
/// cluster's: a weight the samples support only a little goes to 0. A texel whose samples
/// miss a sharp, bright basis's highlight can otherwise take a little of it for a small
/// misfit of its own material, and shows that highlight from every other view (gold on
/// plastic in the GGX Mitsuba scene; docs/measurements.md). Genuine blends survive only
/// where their samples carry them, so it is a validated choice, not a default.
pub fn project(
    backend: &dyn Backend,
    data: &Lumitexels,
    basis: &[ClusterParams],
    min_samples: usize,
    sparsity: f64,
) -> Projection {
    let k = basis.len();
    let n = data.texel_count();
    let (full, few): (Vec<u32>, Vec<u32>) = (0..n as u32)
        .filter(|&t| data.samples_of(t as usize) > 0)
        .partition(|&t| data.samples_of(t as usize) >= min_samples.max(1));
    let mut weights = vec![0.0f32; n * k];
    let mut error = vec![0.0f64; n];
    let nearest_errors = backend.texel_errors(data, &full, basis);
    let nearest: Vec<u32> = (0..full.len())
        .map(|i| {
            let row = &nearest_errors[i * k..(i + 1) * k];
            (0..k)
                .min_by(|&a, &b| row[a].total_cmp(&row[b]))
                .unwrap_or(0) as u32
        })
        .collect();
    let solved = if sparsity > 0.0 {
        // The backend's normal equations, solved here with the prior.
        let systems = backend.projection(data, &full, basis);
        crate::backend::solve_projection_systems(data, &full, &systems, &nearest, sparsity)
    } else {
        backend.projection_weights(data, &full, basis, &nearest)
    };
    for (i, &t) in full.iter().enumerate() {
        let t = t as usize;
        for a in 0..k {
            weights[t * k + a] = solved.weights[i * k + a] as f32;
        }
        error[t] = solved.squared_residual[i] / data.samples_of(t) as f64;
    }
    if !few.is_empty() {
        // Provisional: the nearest cluster; fill_sparse can do better with neighbours.
        let errs = backend.texel_errors(data, &few, basis);
        for (i, &t) in few.iter().enumerate() {
            let row = &errs[i * k..(i + 1) * k];
            let best = (0..k)
                .min_by(|&a, &b| row[a].total_cmp(&row[b]))
                .unwrap_or(0);
            weights[t as usize * k + best] = 1.0;
            error[t as usize] = row[best];
        }
    }
    Projection {
        k,
        weights,
        error,
        fallback: few.len(),
        empty: n - full.len() - few.len(),
        sparse: few,
    }
}

/// How much less likely (in nats) than a sparse texel's own nearest cluster every
/// neighbour's blend must be before [`fill_sparse`] waits for other neighbours.
const CONTRADICTED: f64 = 8.0;

/// Texels too sparse to project (1 to `min_samples - 1` samples) take a blend from their
/// neighbours (`neighbours(t)`: its surface neighbours in the atlas window) that are well
/// sampled, or were filled in an earlier pass: the fill grows inwards from the well-sampled
/// texels, so a sparse region (the inside of a torus) takes the blend around it.
///
/// The candidates are each neighbour's blend and their mean; a texel takes their average
/// weighted by how likely its own few samples make each (`exp(-Δ/2σ²)`, `Δ` a candidate's
/// squared residual above the best one's, `σ²` the residual variance per equation of the
/// well-sampled texels, at least 1% of their mean radiance). At a border between two
/// materials one or two samples still tell orange from green, and the likelier blend
/// takes all the weight, where the mean would hand the texel half of each; where the
/// samples cannot tell the candidates apart they share it. An arg-min with a margin
/// flipped such texels between two plastics on a change of 0.3% of the visibility
/// decisions (docs/measurements.md, 2026-12-21); the weighted average moves with the
/// samples continuously. Texels no pass reaches keep their nearest cluster. Errors are
/// those of the chosen weights. Returns how many texels were filled.
pub fn fill_sparse(
    projection: &mut Projection,
    backend: &dyn Backend,
    data: &Lumitexels,
    basis: &[ClusterParams],
    neighbours: impl Fn(u32) -> Vec<u32>,
) -> usize {
    const MAX_PASSES: usize = 64;
    let k = projection.k;
    let mut known: Vec<bool> = (0..data.texel_count())
        .map(|t| data.samples_of(t) > 0)
        .collect();
    for &t in &projection.sparse {
        known[t as usize] = false;
    }
    // The normal equations of every sparse texel's own samples: the squared residual of any
    // candidate blend without another pass over the samples.
    let systems = backend.projection(data, &projection.sparse, basis);
    let slot: std::collections::HashMap<u32, usize> = projection
        .sparse
        .iter()
        .enumerate()
        .map(|(i, &t)| (t, i))
        .collect();
    let squared_residual = |i: usize, w: &[f32]| -> f64 {
        let (gram, atb, btb) = systems.texel(i);
        let mut sq = btb;
        for a in 0..k {
            sq -= 2.0 * w[a] as f64 * atb[a];
            for b in 0..k {
                sq += w[a] as f64 * gram[a * k + b] * w[b] as f64;
            }
        }
        sq.max(0.0)
    };
    let sigma2 = residual_variance(projection, data, &known);
    // Each sparse texel's own nearest cluster (the provisional weights of [`project`]) and
    // the squared residual of its samples under it.
    let own: Vec<(Vec<f32>, f64)> = projection
        .sparse
        .iter()
        .map(|&t| {
            let t = t as usize;
            (
                projection.of(t).to_vec(),
                projection.error[t] * data.samples_of(t) as f64,
            )
        })
        .collect();
    let mut pending: Vec<u32> = projection.sparse.clone();
    let mut filled = 0;
    // Whether texels whose samples contradict every neighbour's blend are filled now
    // (from their own nearest cluster too) rather than waiting for more neighbours.
    let mut last_resort = false;
    for _ in 0..MAX_PASSES {
        let mut this_pass: Vec<(u32, Vec<f32>, f64)> = Vec::new();
        let mut rest = Vec::new();
        let mut waiting = 0;
        for &t in &pending {
            let sources: Vec<u32> = neighbours(t)
                .into_iter()
                .filter(|&u| known[u as usize])
                .collect();
            if sources.is_empty() {
                rest.push(t);
                continue;
            }
            let mut mean = vec![0.0f32; k];
            for &u in &sources {
                for (m, w) in mean.iter_mut().zip(projection.of(u as usize)) {
                    *m += w / sources.len() as f32;
                }
            }
            let i = slot[&t];
            let mut candidates: Vec<Vec<f32>> = vec![mean];
            candidates.extend(sources.iter().map(|&u| projection.of(u as usize).to_vec()));
            let mut residuals: Vec<f64> =
                candidates.iter().map(|w| squared_residual(i, w)).collect();
            let mut least = residuals.iter().copied().fold(f64::INFINITY, f64::min);
            // The samples say "none of these" (every candidate at least e^CONTRADICTED
            // less likely than the texel's own nearest cluster): the material the
            // neighbours known so far have is not this texel's. Wait for the rest of the
            // neighbourhood to be filled; once nothing else moves, take the own nearest
            // cluster among the candidates. (Filled from whichever side happened to be
            // known first, a texel seen green took orange in one fit and green in the
            // other; docs/measurements.md, 2026-12-22.)
            if (least - own[i].1) / (2.0 * sigma2) > CONTRADICTED {
                if !last_resort {
                    rest.push(t);
                    waiting += 1;
                    continue;
                }
                candidates.push(own[i].0.clone());
                residuals.push(own[i].1);
                least = least.min(own[i].1);
            }
            let likelihood: Vec<f64> = residuals
                .iter()
                .map(|sq| (-(sq - least) / (2.0 * sigma2)).exp())
                .collect();
            let total: f64 = likelihood.iter().sum();
            let mut best = vec![0.0f32; k];
            for (w, l) in candidates.iter().zip(&likelihood) {
                for (b, v) in best.iter_mut().zip(w) {
                    *b += (l / total * *v as f64) as f32;
                }
            }
            let best_sq = squared_residual(i, &best);
            this_pass.push((t, best, best_sq));
        }
        if this_pass.is_empty() {
            if waiting > 0 && !last_resort {
                last_resort = true;
                continue;
            }
            break;
        }
        last_resort = false;
        // Commit after the pass, so the result does not depend on the visiting order.
        for (t, w, sq) in &this_pass {
            let t = *t as usize;
            projection.weights[t * k..(t + 1) * k].copy_from_slice(w);
            projection.error[t] = sq / data.samples_of(t) as f64;
            known[t] = true;
        }
        filled += this_pass.len();
        pending = rest;
    }
    filled
}

/// The residual variance per equation (sample and channel) of the texels projected on
/// their own samples, at least (1% of their mean radiance)²: the scale on which
/// [`fill_sparse`] tells candidate blends apart.
fn residual_variance(projection: &Projection, data: &Lumitexels, own: &[bool]) -> f64 {
    let (mut residual, mut radiance, mut equations) = (0.0f64, 0.0f64, 0.0f64);
    for t in (0..data.texel_count()).filter(|&t| own[t]) {
        let n = data.samples_of(t);
        residual += projection.error[t] * n as f64;
        for s in data.range(t) {
            radiance += data.r[s].iter().map(|&v| (v as f64).powi(2)).sum::<f64>();
        }
        equations += 3.0 * n as f64;
    }
    if equations == 0.0 {
        return f64::MIN_POSITIVE;
    }
    (residual / equations)
        .max(1e-4 * radiance / equations)
        .max(f64::MIN_POSITIVE)
}

#[cfg(test)]
mod tests {

    /// Diffuse samples seen from above, lit at 45° (`r = rho_d / π · cos_i`): one texel
    /// per entry of `colours`, one sample per colour.
    fn diffuse_texels(colours: &[Vec<[f32; 3]>]) -> crate::model::lumitexels::Lumitexels {
        let cos_i = 0.70710677f32;
        let mut lt = crate::model::lumitexels::Lumitexels {
            offsets: vec![0],
            ..Default::default()
        };
        for texel in colours {
            for rho in texel {
                lt.image.push(0);
                lt.w_i.push([0.70710677, 0.0, 0.70710677]);
                lt.w_o.push([0.0, 0.0, 1.0]);
                lt.cos_i.push(cos_i);
                lt.cos_o.push(1.0);
                lt.cos_io.push(cos_i);
                lt.r.push(rho.map(|v| v / std::f32::consts::PI * cos_i));
            }
            lt.offsets.push(lt.image.len() as u32);
        }
        lt
    }

    /// Lambertian basis BRDFs of these albedos.
    fn lambertian_basis(albedos: &[[f32; 3]]) -> Vec<crate::model::lafortune::ClusterParams> {
        albedos
            .iter()
            .map(|rho| {
                let l = crate::model::lafortune::Lafortune::lambertian(rho.map(|v| v as f64));
                [l.channel(0), l.channel(1), l.channel(2)]
            })
            .collect()
    }
    use crate::math::linalg::nnls;

    fn normal_equations(a: &[Vec<f64>], b: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let k = a[0].len();
        let mut g = vec![0.0; k * k];
        let mut h = vec![0.0; k];
        for (row, &bi) in a.iter().zip(b) {
            for i in 0..k {
                h[i] += row[i] * bi;
                for j in 0..k {
                    g[i * k + j] += row[i] * row[j];
                }
            }
        }
        (g, h)
    }

    #[test]
    fn nnls_recovers_an_exact_non_negative_combination() {
        let a: Vec<Vec<f64>> = (0..20)
            .map(|i| {
                let x = i as f64 / 19.0;
                vec![1.0, x, x * x, (3.0 * x).sin()]
            })
            .collect();
        let truth = [0.5, 0.0, 2.0, 0.25];
        let b: Vec<f64> = a
            .iter()
            .map(|r| r.iter().zip(&truth).map(|(p, q)| p * q).sum())
            .collect();
        let (g, h) = normal_equations(&a, &b);
        let w = nnls(&g, &h, 4);
        for i in 0..4 {
            assert!((w[i] - truth[i]).abs() < 1e-9, "{w:?}");
        }
    }

    #[test]
    fn nnls_satisfies_kkt_when_the_unconstrained_optimum_is_negative() {
        let a: Vec<Vec<f64>> = (0..30)
            .map(|i| {
                let x = i as f64 / 29.0;
                vec![1.0, x, 1.0 - x]
            })
            .collect();
        // b = 1 - 3x: wants a negative weight on x.
        let b: Vec<f64> = (0..30).map(|i| 1.0 - 3.0 * i as f64 / 29.0).collect();
        let (g, h) = normal_equations(&a, &b);
        let w = nnls(&g, &h, 3);
        assert!(w.iter().all(|&x| x >= 0.0));
        // KKT: gradient h - Gw is zero on positive weights and non-positive on zero ones.
        for i in 0..3 {
            let grad: f64 = h[i] - (0..3).map(|j| g[i * 3 + j] * w[j]).sum::<f64>();
            if w[i] > 0.0 {
                assert!(grad.abs() < 1e-9, "{w:?} {grad}");
            } else {
                assert!(grad <= 1e-9, "{w:?} {grad}");
            }
        }
    }

    #[test]
    fn nnls_survives_duplicate_columns() {
        let a: Vec<Vec<f64>> = (0..10).map(|i| vec![1.0, 1.0, i as f64]).collect();
        let b: Vec<f64> = (0..10).map(|i| 2.0 + i as f64).collect();
        let (g, h) = normal_equations(&a, &b);
        let w = nnls(&g, &h, 3);
        assert!(
            (w[0] + w[1] - 2.0).abs() < 1e-9 && (w[2] - 1.0).abs() < 1e-9,
            "{w:?}"
        );
    }

    /// The sparsity prior removes a small weight that a misfit asks of a bright basis, and
    /// keeps a blend the samples carry.
    #[test]
    fn sparsity_drops_weakly_supported_weights_and_keeps_supported_blends() {
        // Basis columns at 8 samples of one channel: a diffuse material (0.2 everywhere)
        // and a sharp, bright one seen at one sample only (value 1 there).
        let m = 8.0;
        let diffuse = [0.2; 8];
        let mut sharp = [0.0; 8];
        sharp[3] = 1.0;
        let gram_of = |b: &[f64; 8]| {
            let g = |x: &[f64; 8], y: &[f64; 8]| x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
            (
                vec![
                    g(&diffuse, &diffuse),
                    g(&diffuse, &sharp),
                    g(&sharp, &diffuse),
                    g(&sharp, &sharp),
                ],
                vec![g(&diffuse, b), g(&sharp, b)],
                g(b, b),
            )
        };
        // A diffuse texel whose sample 3 is 5% high (the material's own misfit there).
        let mut misfit = diffuse;
        misfit[3] *= 1.05;
        let (g, h, btb) = gram_of(&misfit);
        let (w0, _) = crate::backend::solve_projection_sparse((&g, &h, btb), m, 0, 0.0);
        let (w1, _) = crate::backend::solve_projection_sparse((&g, &h, btb), m, 0, 0.1);
        assert!(
            w0[1] > 1e-3,
            "without the prior the sharp basis takes {}",
            w0[1]
        );
        assert_eq!(w1[1], 0.0, "with it: {w1:?}");
        // A genuine half-and-half blend keeps both weights within 5%.
        let blend: [f64; 8] = std::array::from_fn(|i| 0.5 * diffuse[i] + 0.5 * sharp[i]);
        let (g, h, btb) = gram_of(&blend);
        let (w, _) = crate::backend::solve_projection_sparse((&g, &h, btb), m, 0, 0.1);
        assert!(
            (w[0] - 0.5).abs() < 0.05 && (w[1] - 0.5).abs() < 0.05,
            "{w:?}"
        );
    }

    #[test]
    fn a_sparse_texel_takes_the_neighbour_blend_its_samples_support() {
        use crate::backend::cpu::CpuBackend;
        let orange = [0.6f32, 0.3, 0.08];
        let green = [0.08f32, 0.35, 0.1];
        // Texel 0: orange, 6 samples; texels 1 and 2: green, 6 each; texel 3: one orange
        // sample, its neighbours 0, 1, 2 (two green, one orange).
        let lt = diffuse_texels(&[
            [orange; 6].to_vec(),
            [green; 6].to_vec(),
            [green; 6].to_vec(),
            vec![orange],
        ]);
        let basis = lambertian_basis(&[orange, green]);
        let mut projection = super::project(&CpuBackend, &lt, &basis, 3, 0.0);
        assert_eq!(projection.sparse, vec![3]);
        let filled = super::fill_sparse(&mut projection, &CpuBackend, &lt, &basis, |t| {
            if t == 3 {
                vec![0, 1, 2]
            } else {
                vec![]
            }
        });
        assert_eq!(filled, 1);
        // The mean of the neighbours would be 1/3 orange, 2/3 green.
        let w = projection.of(3);
        assert!((w[0] - 1.0).abs() < 0.02 && w[1].abs() < 0.02, "{w:?}");
        assert!(projection.error[3] < 1e-6, "{}", projection.error[3]);
    }

    #[test]
    fn a_sparse_texel_whose_samples_cannot_tell_two_blends_apart_moves_with_them_continuously() {
        use crate::backend::cpu::CpuBackend;
        use crate::model::lafortune::{ChannelParams, ClusterParams, MAX_PARAMS};
        use crate::model::lumitexels::Lumitexels;
        // Two materials with the same diffuse part; B adds a glossy lobe, which seen from
        // straight above adds 1–3% to the diffuse part: one sample there hardly tells
        // them apart.
        let rho = [0.5f64, 0.3, 0.1];
        let plain: ClusterParams = rho.map(|r| {
            ChannelParams::lafortune(0, {
                let mut p = [0.0; MAX_PARAMS];
                p[0] = r;
                p
            })
        });
        let glossy: ClusterParams = rho.map(|r| {
            let mut p = [0.0; MAX_PARAMS];
            p[0] = r;
            p[1] = -1.0;
            p[2] = 1.0;
            p[3] = 20.0;
            ChannelParams::lafortune(1, p)
        });
        let basis = [plain, glossy];
        let cos_i = 0.70710677f32;
        let diffuse = rho.map(|r| (r / std::f64::consts::PI) as f32 * cos_i);
        let fill = |scale: f32| -> Vec<f32> {
            // Texel 0: 6 samples of A; texel 1: 6 of B (its highlight in one of them);
            // texel 2: one sample off the highlight, scaled.
            let mut lt = Lumitexels {
                offsets: vec![0],
                ..Default::default()
            };
            let push = |lt: &mut Lumitexels, w_o: [f32; 3], r: [f32; 3]| {
                lt.image.push(0);
                lt.w_i.push([0.70710677, 0.0, 0.70710677]);
                lt.w_o.push(w_o);
                lt.cos_i.push(cos_i);
                lt.cos_o.push(w_o[2]);
                lt.cos_io.push(0.70710677 * (w_o[0] + w_o[2]));
                lt.r.push(r);
            };
            for _ in 0..6 {
                push(&mut lt, [0.0, 0.0, 1.0], diffuse);
            }
            lt.offsets.push(lt.image.len() as u32);
            let peak = crate::model::lafortune::Lafortune::from_channels(&glossy).eval(
                &crate::model::geometry::SampleGeometry::from_directions(
                    [0.0, 0.0, 1.0],
                    [0.70710677, 0.0, 0.70710677],
                    [-0.70710677, 0.0, 0.70710677],
                ),
            );
            push(
                &mut lt,
                [-0.70710677, 0.0, 0.70710677],
                peak.map(|v| (v * 0.70710677) as f32),
            );
            for _ in 0..5 {
                push(&mut lt, [0.0, 0.0, 1.0], diffuse);
            }
            lt.offsets.push(lt.image.len() as u32);
            push(&mut lt, [0.0, 0.0, 1.0], diffuse.map(|v| v * scale));
            lt.offsets.push(lt.image.len() as u32);
            let mut projection = super::project(&CpuBackend, &lt, &basis, 3, 0.0);
            assert_eq!(projection.sparse, vec![2]);
            super::fill_sparse(&mut projection, &CpuBackend, &lt, &basis, |t| {
                if t == 2 {
                    vec![0, 1]
                } else {
                    vec![]
                }
            });
            projection.of(2).to_vec()
        };
        // Sweep the sparse sample across both materials' predictions: the weights move
        // with it a little at a time, never from one blend to another at a threshold
        // (an arg-min with a margin jumps by at least 0.5 somewhere on this sweep).
        let sweep: Vec<Vec<f32>> = (0..=30).map(|i| fill(0.98 + 0.002 * i as f32)).collect();
        let first = &sweep[0];
        let last = &sweep[30];
        assert!(
            first[0] > last[0] + 0.2,
            "no move towards B: {first:?} -> {last:?}"
        );
        for pair in sweep.windows(2) {
            let step = (pair[0][0] - pair[1][0])
                .abs()
                .max((pair[0][1] - pair[1][1]).abs());
            assert!(
                step < 0.1,
                "a jump of {step}: {:?} -> {:?}",
                pair[0],
                pair[1]
            );
        }
    }

    #[test]
    fn a_sparse_texel_waits_for_the_neighbour_whose_material_its_samples_show() {
        use crate::backend::cpu::CpuBackend;
        let orange = [0.6f32, 0.3, 0.08];
        let green = [0.08f32, 0.35, 0.1];
        // Texel 0 orange and 1 green, well sampled; 2 and 3 one green sample each.
        // Texel 2 touches 0 and 3, texel 3 touches 1 and 2: in the first pass only
        // orange is known next to texel 2.
        let lt = diffuse_texels(&[
            [orange; 6].to_vec(),
            [green; 6].to_vec(),
            vec![green],
            vec![green],
        ]);
        let basis = lambertian_basis(&[orange, green]);
        let mut projection = super::project(&CpuBackend, &lt, &basis, 3, 0.0);
        assert_eq!(projection.sparse, vec![2, 3]);
        super::fill_sparse(&mut projection, &CpuBackend, &lt, &basis, |t| match t {
            2 => vec![0, 3],
            3 => vec![1, 2],
            _ => vec![],
        });
        let w = projection.of(2);
        assert!(w[0].abs() < 0.02 && (w[1] - 1.0).abs() < 0.02, "{w:?}");
    }
}
