//! CPU reference of `shaders/normal_fit.wgsl`: every texel's normal LM (see
//! [`crate::backend::normal_problems`]), written with the kernel's names, in f64.

use std::f64::consts::PI;

use rayon::prelude::*;

use crate::backend::normal_problems::{
    stop_code, NormalFitOptions, NormalProblems, NormalResult, NormalSample,
};
use crate::math::lm::StopReason;
use crate::model::lafortune::{blurred_lobe, ChannelParams, ClusterParams, SampleGeometry};

/// `w.z` of a packed direction from its tangent-plane part: the positive root (see
/// [`NormalSample`]).
#[inline]
pub fn unit_z(x: f64, y: f64) -> f64 {
    (1.0 - x * x - y * y).max(0.0).sqrt()
}

/// One channel's `f_r` and its derivatives with respect to `cos_i` and `cos_o`
/// (`cos_io` fixed): `[f, df/dcos_i, df/dcos_o]`, seen through the sample's footprint
/// `spread` ([`SampleGeometry::spread`]). The lobe base
/// `cxy (cos_io - cos_i cos_o) + cz cos_i cos_o` has `d/dcos_i = (cz - cxy) cos_o`.
#[inline]
pub fn brdf_and_geometry_gradient(
    p: &ChannelParams,
    cos_i: f64,
    cos_o: f64,
    cos_io: f64,
    spread: f64,
) -> [f64; 3] {
    let g = SampleGeometry {
        cos_i,
        cos_o,
        cos_io,
        spread,
    };
    if p.ggx {
        return crate::model::ggx::ggx_geometry_gradient(p.p[0], p.p[1], p.p[2], &g);
    }
    let mut f = p.p[0] / PI;
    let (mut d_cos_i, mut d_cos_o) = (0.0, 0.0);
    for k in 0..p.lobes {
        let (cxy, cz, n) = (p.p[1 + 3 * k], p.p[2 + 3 * k], p.p[3 + 3 * k]);
        let base = cxy * (cos_io - cos_i * cos_o) + cz * cos_i * cos_o;
        if base > 0.0 && spread > 0.0 {
            let b = blurred_lobe(cxy, cz, n, base, &g);
            let d = b.geometry_gradient(&g);
            f += b.value;
            d_cos_i += d[0];
            d_cos_o += d[1];
        } else if base > 0.0 {
            let lobe = (n * base.ln()).exp();
            let dlobe_dbase = n * lobe / base;
            f += lobe;
            d_cos_i += dlobe_dbase * (cz - cxy) * cos_o;
            d_cos_o += dlobe_dbase * (cz - cxy) * cos_i;
        }
    }
    [f, d_cos_i, d_cos_o]
}

/// One channel's `f_r` alone: the value of [`brdf_and_geometry_gradient`], for the
/// coarse search (`brdf_value` in shaders/normal_fit.wgsl).
#[inline]
pub fn brdf_value(p: &ChannelParams, cos_i: f64, cos_o: f64, cos_io: f64, spread: f64) -> f64 {
    let g = SampleGeometry {
        cos_i,
        cos_o,
        cos_io,
        spread,
    };
    if p.ggx {
        return crate::model::ggx::ggx_value(p.p[0], p.p[1], p.p[2], &g);
    }
    let mut f = p.p[0] / PI;
    for k in 0..p.lobes {
        let (cxy, cz, n) = (p.p[1 + 3 * k], p.p[2 + 3 * k], p.p[3 + 3 * k]);
        let base = cxy * (cos_io - cos_i * cos_o) + cz * cos_i * cos_o;
        if base > 0.0 && spread > 0.0 {
            f += blurred_lobe(cxy, cz, n, base, &g).value;
        } else if base > 0.0 {
            f += (n * base.ln()).exp();
        }
    }
    f
}

/// Cost and Gauss–Newton sums of one texel at tilt `x` (lm.rs conventions: no ½,
/// `g = Jᵀ W e + λ x`, `H = Jᵀ W J + λ I`, packed as `[h_aa, h_ab, h_bb]`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TexelSums {
    pub cost: f64,
    pub g: [f64; 2],
    pub h: [f64; 3],
}

/// A sample's directions (mesh frame) and cosines under normal `normalize(a, b, 1)`.
pub(crate) struct TiltedSample {
    pub(crate) len: f64,
    pub(crate) n: [f64; 3],
    pub(crate) wi: [f64; 3],
    pub(crate) wo: [f64; 3],
    pub(crate) cos_i: f64,
    pub(crate) cos_o: f64,
    pub(crate) cos_io: f64,
}

pub(crate) fn tilted_sample(x: [f64; 2], s: &NormalSample) -> TiltedSample {
    let len = (x[0] * x[0] + x[1] * x[1] + 1.0).sqrt();
    let n = [x[0] / len, x[1] / len, 1.0 / len];
    let wi = [
        s.wi_x as f64,
        s.wi_y as f64,
        unit_z(s.wi_x as f64, s.wi_y as f64),
    ];
    let wo = [
        s.wo_x as f64,
        s.wo_y as f64,
        unit_z(s.wo_x as f64, s.wo_y as f64),
    ];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    TiltedSample {
        len,
        n,
        wi,
        wo,
        cos_i: dot(n, wi),
        cos_o: dot(n, wo),
        cos_io: dot(wi, wo),
    }
}

/// The model of one sample and channel under normal `normalize(a, b, 1)`, and its
/// gradient with respect to (a, b): `f cos_i` with the blend of `basis` by `weights`.
pub fn normal_model(
    x: [f64; 2],
    s: &NormalSample,
    weights: &[f32],
    basis: &[ClusterParams],
) -> ([f64; 3], [[f64; 2]; 3]) {
    let TiltedSample {
        len,
        n,
        wi,
        wo,
        cos_i,
        cos_o,
        cos_io,
    } = tilted_sample(x, s);
    let spread = s.spread as f64;
    if cos_i <= 0.0 || cos_o <= 0.0 {
        return ([0.0; 3], [[0.0; 2]; 3]);
    }
    // d n / d a = (e_x - n n_x) / len, so d cos / d a = (w.x - cos n.x) / len.
    let dci = [(wi[0] - cos_i * n[0]) / len, (wi[1] - cos_i * n[1]) / len];
    let dco = [(wo[0] - cos_o * n[0]) / len, (wo[1] - cos_o * n[1]) / len];
    let mut value = [0.0; 3];
    let mut grad = [[0.0; 2]; 3];
    for c in 0..3 {
        let (mut f, mut df_dci, mut df_dco) = (0.0, 0.0, 0.0);
        for (m, basis_m) in basis.iter().enumerate() {
            let w = weights[m] as f64;
            if w != 0.0 {
                let v = brdf_and_geometry_gradient(&basis_m[c], cos_i, cos_o, cos_io, spread);
                f += w * v[0];
                df_dci += w * v[1];
                df_dco += w * v[2];
            }
        }
        // d(f cos_i) = (f + cos_i df/dcos_i) dcos_i + cos_i df/dcos_o dcos_o.
        let dm_dci = f + cos_i * df_dci;
        let dm_dco = cos_i * df_dco;
        value[c] = f * cos_i;
        grad[c] = [
            dm_dci * dci[0] + dm_dco * dco[0],
            dm_dci * dci[1] + dm_dco * dco[1],
        ];
    }
    (value, grad)
}

/// Sums of texel `i` of `problems` at tilt `x`.
pub fn texel_sums(
    x: [f64; 2],
    problems: &NormalProblems,
    i: usize,
    basis: &[ClusterParams],
) -> TexelSums {
    let texel = &problems.entries[i];
    let weights = &problems.weights[i * problems.k..(i + 1) * problems.k];
    let w = 1.0 / (texel.count.max(1) as f64);
    let lambda = texel.prior as f64;
    let mut out = TexelSums {
        cost: lambda * (x[0] * x[0] + x[1] * x[1]),
        g: [lambda * x[0], lambda * x[1]],
        h: [lambda, 0.0, lambda],
    };
    let samples = &problems.samples[texel.start as usize..(texel.start + texel.count) as usize];
    for s in samples {
        let (value, grad) = normal_model(x, s, weights, basis);
        let r = [s.r as f64, s.g as f64, s.b as f64];
        for c in 0..3 {
            let e = value[c] - r[c];
            let j = grad[c];
            out.cost += w * e * e;
            out.g[0] += w * j[0] * e;
            out.g[1] += w * j[1] * e;
            out.h[0] += w * j[0] * j[0];
            out.h[1] += w * j[0] * j[1];
            out.h[2] += w * j[1] * j[1];
        }
    }
    out
}

/// The model of one sample under normal `normalize(a, b, 1)` without its gradient: the
/// value of [`normal_model`].
pub fn normal_value(
    x: [f64; 2],
    s: &NormalSample,
    weights: &[f32],
    basis: &[ClusterParams],
) -> [f64; 3] {
    let TiltedSample {
        cos_i,
        cos_o,
        cos_io,
        ..
    } = tilted_sample(x, s);
    let spread = s.spread as f64;
    if cos_i <= 0.0 || cos_o <= 0.0 {
        return [0.0; 3];
    }
    let mut value = [0.0; 3];
    for (c, v) in value.iter_mut().enumerate() {
        let mut f = 0.0;
        for (m, basis_m) in basis.iter().enumerate() {
            let w = weights[m] as f64;
            if w != 0.0 {
                f += w * brdf_value(&basis_m[c], cos_i, cos_o, cos_io, spread);
            }
        }
        *v = f * cos_i;
    }
    value
}

/// The cost of [`texel_sums`] alone, for the coarse search: the derivatives are needed
/// only at its best tilt.
pub fn texel_cost(
    x: [f64; 2],
    problems: &NormalProblems,
    i: usize,
    basis: &[ClusterParams],
) -> f64 {
    let texel = &problems.entries[i];
    let weights = &problems.weights[i * problems.k..(i + 1) * problems.k];
    let w = 1.0 / (texel.count.max(1) as f64);
    let lambda = texel.prior as f64;
    let mut cost = lambda * (x[0] * x[0] + x[1] * x[1]);
    let samples = &problems.samples[texel.start as usize..(texel.start + texel.count) as usize];
    for s in samples {
        let value = normal_value(x, s, weights, basis);
        let r = [s.r as f64, s.g as f64, s.b as f64];
        for c in 0..3 {
            let e = value[c] - r[c];
            cost += w * e * e;
        }
    }
    cost
}

/// Project a tilt onto the disc `|x| ≤ max_tilt` (tan of the largest angle).
#[inline]
pub(crate) fn clamp_tilt(x: [f64; 2], max_tilt: f64) -> [f64; 2] {
    let len = (x[0] * x[0] + x[1] * x[1]).sqrt();
    if len > max_tilt {
        [x[0] * max_tilt / len, x[1] * max_tilt / len]
    } else {
        x
    }
}

/// LM of one texel: the step control of [`crate::math::lm`] for two parameters. Each iteration
/// proposes one step; a step the damped system cannot give (not positive definite, not
/// finite) counts as a rejection, as in lm.rs.
pub fn normal_fit_texel(
    problems: &NormalProblems,
    i: usize,
    basis: &[ClusterParams],
    options: &NormalFitOptions,
) -> NormalResult {
    let o = &options.lm;
    let max_tilt = options.max_tilt_degrees.to_radians().tan();
    let texel = &problems.entries[i];
    let mut x = clamp_tilt([texel.start_a as f64, texel.start_b as f64], max_tilt);
    let mut current = texel_sums(x, problems, i, basis);
    let initial_cost = current.cost;
    // Coarse search: rings of 8 tilts around the start (odd rings turned by half a step),
    // on costs alone; the sums of the best are made once after it.
    let start = x;
    let mut best = current.cost;
    for ring in 1..=options.search_rings {
        let radius = (ring as f64 * options.search_step_degrees)
            .to_radians()
            .tan();
        for d in 0..8 {
            let angle = PI / 4.0 * (d as f64 + 0.5 * (ring % 2) as f64);
            let cand = clamp_tilt(
                [
                    start[0] + radius * angle.cos(),
                    start[1] + radius * angle.sin(),
                ],
                max_tilt,
            );
            let cost = texel_cost(cand, problems, i, basis);
            if cost < best {
                x = cand;
                best = cost;
            }
        }
    }
    if best < current.cost {
        current = texel_sums(x, problems, i, basis);
    }
    let mut result = NormalResult {
        a: x[0] as f32,
        b: x[1] as f32,
        initial_cost: initial_cost as f32,
        final_cost: current.cost as f32,
        iterations: 0,
        accepted_steps: 0,
        stop: stop_code(StopReason::MaxIterationsReached),
        non_finite_steps: 0,
    };
    if texel.count == 0 {
        result.stop = stop_code(StopReason::NoData);
        return result;
    }
    if current.cost == 0.0 {
        result.stop = stop_code(StopReason::CostZero);
        return result;
    }
    let mut radius = o.initial_trust_region_radius;
    let mut decrease_factor = 2.0;
    for _ in 0..o.max_iterations {
        let g = current.g;
        let h = current.h;
        // The gradient of the cost is 2 g; on the tilt bound descent outward is blocked.
        let mut pg = g;
        let len = (x[0] * x[0] + x[1] * x[1]).sqrt();
        if len >= max_tilt * (1.0 - 1e-6) {
            let outward = (g[0] * x[0] + g[1] * x[1]) / len;
            if outward < 0.0 {
                pg = [g[0] - outward * x[0] / len, g[1] - outward * x[1] / len];
            }
        }
        if 2.0 * pg[0].abs().max(pg[1].abs()) <= o.gradient_tolerance {
            result.stop = stop_code(StopReason::GradientBelowTolerance);
            break;
        }
        let d0 = h[0].clamp(o.min_diagonal, o.max_diagonal);
        let d1 = h[2].clamp(o.min_diagonal, o.max_diagonal);
        let a00 = h[0] + d0 / radius;
        let a11 = h[2] + d1 / radius;
        let a01 = h[1];
        let det = a00 * a11 - a01 * a01;
        let step = [
            -(a11 * g[0] - a01 * g[1]) / det,
            -(a00 * g[1] - a01 * g[0]) / det,
        ];
        let cand = clamp_tilt([x[0] + step[0], x[1] + step[1]], max_tilt);
        let ok = det > 0.0 && cand[0].is_finite() && cand[1].is_finite();
        result.iterations += 1;
        if !ok {
            result.non_finite_steps += 1;
            radius /= decrease_factor;
            decrease_factor *= 2.0;
            if radius < o.min_trust_region_radius {
                result.stop = stop_code(StopReason::TrustRegionBelowMinimum);
                break;
            }
            continue;
        }
        let delta = [cand[0] - x[0], cand[1] - x[1]];
        let step_norm = (delta[0] * delta[0] + delta[1] * delta[1]).sqrt();
        if step_norm <= o.parameter_tolerance * (len + o.parameter_tolerance) {
            result.stop = stop_code(StopReason::StepBelowParameterTolerance);
            break;
        }
        // Predicted decrease of the quadratic model: -(2 δᵀg + δᵀHδ).
        let lin = delta[0] * g[0] + delta[1] * g[1];
        let quad = delta[0] * (h[0] * delta[0] + h[1] * delta[1])
            + delta[1] * (h[1] * delta[0] + h[2] * delta[1]);
        let predicted = -(2.0 * lin + quad);
        if predicted <= o.cost_precision * current.cost {
            result.stop = stop_code(StopReason::PredictedDecreaseBelowCostPrecision);
            break;
        }
        let next = texel_sums(cand, problems, i, basis);
        let actual = current.cost - next.cost;
        let rho = actual / predicted;
        if next.cost.is_finite() && actual > 0.0 && rho > o.min_relative_decrease {
            let old = current.cost;
            x = cand;
            current = next;
            result.accepted_steps += 1;
            let factor = (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
            radius = (radius / factor).min(o.max_trust_region_radius);
            decrease_factor = 2.0;
            if actual < o.function_tolerance * old {
                result.stop = stop_code(StopReason::CostChangeBelowFunctionTolerance);
                break;
            }
        } else {
            if !next.cost.is_finite() {
                result.non_finite_steps += 1;
            }
            radius /= decrease_factor;
            decrease_factor *= 2.0;
            if radius < o.min_trust_region_radius {
                result.stop = stop_code(StopReason::TrustRegionBelowMinimum);
                break;
            }
        }
    }
    result.a = x[0] as f32;
    result.b = x[1] as f32;
    result.final_cost = current.cost as f32;
    result
}

/// CPU reference of the `normal_fit` kernel: every texel's LM, in f64, all cores.
pub fn normal_fit(
    problems: &NormalProblems,
    basis: &[ClusterParams],
    options: &NormalFitOptions,
) -> Vec<NormalResult> {
    (0..problems.len())
        .into_par_iter()
        .map(|i| normal_fit_texel(problems, i, basis, options))
        .collect()
}
