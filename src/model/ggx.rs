//! The microfacet basis model: one GGX lobe with Schlick Fresnel over a diffuse term, per
//! RGB channel, in the form glTF 2.0 writes its dielectric (Appendix B, with
//! `KHR_materials_specular`'s free F0):
//!
//! `f_r = (1 − F) rho_d / π + F · V · D`, `F = f0 + (1 − f0)(1 − |V·H|)⁵`,
//! `D = α² / (π ((N·H)² (α² − 1) + 1)²)`,
//! `V = 1 / ((N·L + √(α² + (1 − α²)(N·L)²)) (N·V + √(α² + (1 − α²)(N·V)²)))`.
//!
//! A metal is `rho_d = 0`, `f0 = ` its colour; a plastic `f0 ≈ 0.04`. Real materials are
//! closer to this than to Lafortune lobes (the Fresnel rise at grazing angles and GGX's long
//! tails), so it is a second basis model beside Lafortune (`fit --model`), chosen by
//! validation like the lobe count. The fit sees one channel as `[rho_d, f0, α]`
//! ([`crate::model::lafortune::ChannelParams`] with `ggx` set).
//!
//! Energy: `V D` is the separable Smith–GGX single scattering, whose albedo is at most 1,
//! and `F ≤ 1`, so the lobe alone conserves energy; with the diffuse term the albedo is
//! linear in `rho_d`, `a(θ) = rho_d A(θ) + S(θ)`, and [`max_rho_d`] is the exact bound.

use std::f64::consts::PI;
use std::sync::OnceLock;

use crate::model::geometry::SampleGeometry;

/// The range of `α = roughness²` the fit keeps: below 0.02 the lobe is a mirror no
/// photograph resolves (about a Lafortune exponent of 5000); 1 is glTF's roughest.
pub const ALPHA_RANGE: (f64, f64) = (0.02, 1.0);

/// The half-vector quantities `(N·H, V·H)`, with `V·H = √((1 + cos_io)/2)`; `N·H` is
/// clamped to `[0, 1]` and the pair is `(0, 0)` when `w_i = −w_o`.
#[inline]
fn half_vector(g: &SampleGeometry) -> (f64, f64, f64) {
    let v_h2 = 0.5 * (1.0 + g.cos_io);
    if v_h2 <= 1e-12 {
        return (0.0, 0.0, 0.0);
    }
    let v_h = v_h2.sqrt();
    // |L + V| = 2 V·H.
    let inv_len = 0.5 / v_h;
    (
        ((g.cos_i + g.cos_o) * inv_len).clamp(0.0, 1.0),
        v_h,
        inv_len,
    )
}

/// The terms of one sample: `F`, its Schlick weight `s`, `D`, `V` and what their
/// derivatives need.
struct Terms {
    f: f64,
    s: f64,
    d: f64,
    vis: f64,
    /// `t = (N·H)² (α² − 1) + 1`, `N·H`, `1/|L + V|`.
    t: f64,
    n_h: f64,
    inv_len: f64,
    /// `√(α² + (1 − α²) c²)` for `c = cos_i`, `cos_o`.
    root_i: f64,
    root_o: f64,
}

/// The roughness a sample sees through its footprint ([`SampleGeometry::spread`]): a
/// normal spread of per-axis variance `σ²` widens the distribution of half vectors about
/// the normal, of per-axis slope variance `α²/2`, to `α²/2 + σ²` (Toksvig's rule), so
/// `α_seen = √(α² + 2σ²)`; `α` itself when the sample has no footprint.
#[inline]
pub fn seen_alpha(alpha: f64, g: &SampleGeometry) -> f64 {
    if g.spread > 0.0 {
        (alpha * alpha + 2.0 * g.spread).sqrt()
    } else {
        alpha
    }
}

#[inline]
fn terms(f0: f64, alpha: f64, g: &SampleGeometry) -> Option<Terms> {
    if g.cos_i <= 0.0 || g.cos_o <= 0.0 {
        return None;
    }
    let alpha = seen_alpha(alpha, g);
    let (n_h, v_h, inv_len) = half_vector(g);
    let s = (1.0 - v_h).max(0.0).powi(5);
    let a2 = alpha * alpha;
    let t = n_h * n_h * (a2 - 1.0) + 1.0;
    let d = a2 / (PI * t * t);
    let root_i = (a2 + (1.0 - a2) * g.cos_i * g.cos_i).sqrt();
    let root_o = (a2 + (1.0 - a2) * g.cos_o * g.cos_o).sqrt();
    let vis = 1.0 / ((g.cos_i + root_i) * (g.cos_o + root_o));
    Some(Terms {
        f: f0 + (1.0 - f0) * s,
        s,
        d,
        vis,
        t,
        n_h,
        inv_len,
        root_i,
        root_o,
    })
}

/// `f_r` of one channel.
#[inline]
pub fn ggx_value(rho_d: f64, f0: f64, alpha: f64, g: &SampleGeometry) -> f64 {
    match terms(f0, alpha, g) {
        Some(t) => (1.0 - t.f) * rho_d / PI + t.f * t.vis * t.d,
        None => 0.0,
    }
}

/// `f_r cos_i` of one channel and its gradient by `(rho_d, f0, α)`.
#[inline]
pub fn ggx_model_and_gradient(
    rho_d: f64,
    f0: f64,
    alpha: f64,
    g: &SampleGeometry,
    grad: &mut [f64; 3],
) -> f64 {
    let Some(t) = terms(f0, alpha, g) else {
        *grad = [0.0; 3];
        return 0.0;
    };
    // The derivatives are by the roughness seen; d α_seen / d α = α / α_seen.
    let seen = seen_alpha(alpha, g);
    let chain = alpha / seen;
    let alpha = seen;
    let a2 = alpha * alpha;
    let spec = t.vis * t.d;
    // d/d(α²) of D and of V.
    let dd = (t.t - 2.0 * a2 * t.n_h * t.n_h) / (PI * t.t * t.t * t.t);
    let dvis = -t.vis
        * ((1.0 - g.cos_i * g.cos_i) / (2.0 * t.root_i * (g.cos_i + t.root_i))
            + (1.0 - g.cos_o * g.cos_o) / (2.0 * t.root_o * (g.cos_o + t.root_o)));
    let c = g.cos_i;
    grad[0] = c * (1.0 - t.f) / PI;
    grad[1] = c * (1.0 - t.s) * (spec - rho_d / PI);
    grad[2] = c * t.f * 2.0 * alpha * (dd * t.vis + t.d * dvis) * chain;
    c * ((1.0 - t.f) * rho_d / PI + t.f * spec)
}

/// `[f_r, ∂f_r/∂cos_i, ∂f_r/∂cos_o]` of one channel with `cos_io` fixed (the normal fit's
/// derivatives: tilting the normal moves `cos_i` and `cos_o`, not `cos_io`).
#[inline]
pub fn ggx_geometry_gradient(rho_d: f64, f0: f64, alpha: f64, g: &SampleGeometry) -> [f64; 3] {
    let Some(t) = terms(f0, alpha, g) else {
        return [0.0; 3];
    };
    let alpha = seen_alpha(alpha, g);
    let a2 = alpha * alpha;
    let f = (1.0 - t.f) * rho_d / PI + t.f * t.vis * t.d;
    // N·H = (cos_i + cos_o)/|L + V| moves with either cosine; F does not (V·H is fixed).
    // A clamped N·H (at 1) has no derivative.
    let dd_dnh = if t.n_h < 1.0 {
        -4.0 * a2 * t.n_h * (a2 - 1.0) / (PI * t.t * t.t * t.t) * t.inv_len
    } else {
        0.0
    };
    let dvis = |c: f64, root: f64| -t.vis * (1.0 + (1.0 - a2) * c / root) / (c + root);
    [
        f,
        t.f * (dd_dnh * t.vis + t.d * dvis(g.cos_i, t.root_i)),
        t.f * (dd_dnh * t.vis + t.d * dvis(g.cos_o, t.root_o)),
    ]
}

// ---------------------------------------------------------------------------------------
// Directional albedo `a(θ_i) = ∫ f_r cos θ_o dω_o = rho_d A(θ_i) + S(θ_i)`.

/// Gauss–Legendre points per dimension of the albedo quadratures.
const NODES: usize = 48;
/// Azimuth steps (the integrands are periodic: the midpoint rule is spectrally accurate).
const AZIMUTHS: usize = 48;
/// Incidence angles of the search for the largest albedo (uniform in θ).
const INCIDENCES: usize = 16;

/// Nodes and weights on [0, 1].
fn gauss_legendre() -> &'static [(f64, f64); NODES] {
    static TABLE: OnceLock<[(f64, f64); NODES]> = OnceLock::new();
    TABLE.get_or_init(|| {
        let nodes = crate::math::quadrature::gauss_legendre_unit(NODES);
        std::array::from_fn(|i| nodes[i])
    })
}

/// `(A, S)` at incidence `cos_i`: the diffuse term's albedo per unit `rho_d`,
/// `∫ (1 − F) cos θ_o / π dω_o`, and the lobe's, `∫ F V D cos θ_o dω_o`.
///
/// The lobe's integral is taken over half vectors distributed as `D (N·H)` (GGX's
/// inverse CDF `tan² θ_h = α² u / (1 − u)`), where it is smooth for every `α`:
/// `S = ∫ F V cos θ_o 4 (V·H) / (N·H) du dφ / (2π)`. The diffuse integral is over
/// `cos² θ_o` (uniform in the projected solid angle).
pub fn ggx_albedo_terms(f0: f64, alpha: f64, cos_i: f64) -> (f64, f64) {
    let cos_i = cos_i.clamp(1e-4, 1.0);
    let sin_i = (1.0 - cos_i * cos_i).sqrt();
    let w_i = [sin_i, 0.0, cos_i];
    let a2 = alpha * alpha;
    let (mut diffuse, mut lobe) = (0.0, 0.0);
    for &(x, wx) in gauss_legendre() {
        for k in 0..AZIMUTHS {
            let phi = 2.0 * PI * (k as f64 + 0.5) / AZIMUTHS as f64;
            let (sp, cp) = phi.sin_cos();
            let w_phi = 1.0 / AZIMUTHS as f64;
            // Diffuse: cos² θ_o = x, ∫ cos θ_o dω_o / π = ∫ dx dφ / (2π).
            let cos_o = x.sqrt();
            let sin_o = (1.0 - x).sqrt();
            let w_o = [sin_o * cp, sin_o * sp, cos_o];
            let g = SampleGeometry::from_local(w_i, w_o);
            let s = (1.0 - (0.5 * (1.0 + g.cos_io)).max(0.0).sqrt()).powi(5);
            diffuse += wx * w_phi * (1.0 - (f0 + (1.0 - f0) * s));
            // Lobe: half vector from u = x.
            let tan2 = a2 * x / (1.0 - x).max(1e-300);
            let cos_h = 1.0 / (1.0 + tan2).sqrt();
            let sin_h = (1.0 - cos_h * cos_h).max(0.0).sqrt();
            let h = [sin_h * cp, sin_h * sp, cos_h];
            let v_h = w_i[0] * h[0] + w_i[2] * h[2];
            if v_h <= 0.0 {
                continue;
            }
            let w_o = [
                2.0 * v_h * h[0] - w_i[0],
                2.0 * v_h * h[1] - w_i[1],
                2.0 * v_h * h[2] - w_i[2],
            ];
            if w_o[2] <= 0.0 {
                continue;
            }
            let root = |c: f64| (a2 + (1.0 - a2) * c * c).sqrt();
            let vis = 1.0 / ((cos_i + root(cos_i)) * (w_o[2] + root(w_o[2])));
            let f = f0 + (1.0 - f0) * (1.0 - v_h).powi(5);
            lobe += wx * w_phi * f * vis * w_o[2] * 4.0 * v_h / cos_h;
        }
    }
    (diffuse, lobe)
}

/// The largest `rho_d` for which the channel's albedo stays at most `limit` at every
/// incidence (`a = rho_d A + S` is linear in `rho_d`), or 0 when the lobe alone reaches it.
pub fn max_rho_d(f0: f64, alpha: f64, limit: f64) -> f64 {
    (0..=INCIDENCES)
        .filter_map(|i| {
            let theta = 0.5 * PI * i as f64 / INCIDENCES as f64;
            let (a, s) = ggx_albedo_terms(f0, alpha, theta.cos());
            // Where F = 1 (f0 = 1) the diffuse term has no albedo: rho_d is free there.
            (a > 1e-9).then(|| ((limit - s) / a).max(0.0))
        })
        .fold(f64::INFINITY, f64::min)
}

/// The largest directional albedo of one channel over the search's incidences.
pub fn ggx_max_albedo(rho_d: f64, f0: f64, alpha: f64) -> f64 {
    (0..=INCIDENCES)
        .map(|i| {
            let theta = 0.5 * PI * i as f64 / INCIDENCES as f64;
            let (a, s) = ggx_albedo_terms(f0, alpha, theta.cos());
            rho_d * a + s
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::geometry::random_geometry_with_spread;

    fn geometry(theta_i: f64, theta_o: f64, phi: f64) -> SampleGeometry {
        SampleGeometry::from_angles(theta_i, theta_o, phi)
    }

    /// Both gradients against central differences.
    #[test]
    fn gradients_match_finite_differences() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let mut checked = 0;
        for _ in 0..2000 {
            let g = random_geometry_with_spread(&mut rng);
            let p: [f64; 3] = [
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
                rng.random_range(0.03..1.0),
            ];
            let mut grad = [0.0; 3];
            let f = ggx_model_and_gradient(p[0], p[1], p[2], &g, &mut grad);
            let model = |q: [f64; 3]| g.cos_i * ggx_value(q[0], q[1], q[2], &g);
            assert!((f - model(p)).abs() <= 1e-13 * f.abs().max(1.0));
            for i in 0..3 {
                let h = 1e-6 * p[i].abs().max(1e-3);
                let (mut up, mut down) = (p, p);
                up[i] += h;
                down[i] -= h;
                let numeric = (model(up) - model(down)) / (2.0 * h);
                let scale = numeric.abs().max(grad[i].abs()).max(1e-9);
                assert!(
                    (numeric - grad[i]).abs() <= 1e-5 * scale,
                    "param {i}: analytic {} numeric {numeric} at {p:?} {g:?}",
                    grad[i]
                );
                checked += 1;
            }
            // Geometry: cos_i and cos_o moved with cos_io fixed (N·H below 1 only).
            let geo = ggx_geometry_gradient(p[0], p[1], p[2], &g);
            assert!((geo[0] - ggx_value(p[0], p[1], p[2], &g)).abs() <= 1e-13 * geo[0].max(1.0));
            for (k, pick) in [(1usize, 0usize), (2, 1)] {
                let h = 1e-7;
                let moved = |d: f64| {
                    let mut q = g;
                    if pick == 0 {
                        q.cos_i += d;
                    } else {
                        q.cos_o += d;
                    }
                    q
                };
                let (up, down) = (moved(h), moved(-h));
                let n_h = |q: &SampleGeometry| half_vector(q).0;
                if n_h(&up) >= 1.0 || n_h(&down) >= 1.0 || down.cos_i <= 0.0 || down.cos_o <= 0.0 {
                    continue;
                }
                let numeric = (ggx_value(p[0], p[1], p[2], &up)
                    - ggx_value(p[0], p[1], p[2], &down))
                    / (2.0 * h);
                let scale = numeric.abs().max(geo[k].abs()).max(1e-6);
                assert!(
                    (numeric - geo[k]).abs() <= 1e-4 * scale,
                    "geometry {k}: analytic {} numeric {numeric} at {p:?} {g:?}",
                    geo[k]
                );
            }
        }
        assert!(checked == 6000);
    }

    /// The albedo quadrature against brute-force integration over the hemisphere.
    #[test]
    fn albedo_matches_direct_quadrature() {
        for &(rho, f0, alpha, theta) in &[
            (0.5, 0.04, 0.3, 0.4),
            (0.0, 0.9, 0.08, 1.2),
            (0.8, 0.04, 0.6, 1.5),
            (0.3, 0.5, 0.15, 0.0),
        ] {
            let (a, s) = ggx_albedo_terms(f0, alpha, f64::cos(theta));
            let want = rho * a + s;
            // Midpoint rule in (θ_o, φ), fine enough for α ≥ 0.08.
            let (nt, np) = (2000, 1000);
            let mut direct = 0.0;
            for i in 0..nt {
                let theta_o = 0.5 * PI * (i as f64 + 0.5) / nt as f64;
                let weight = theta_o.cos() * theta_o.sin();
                for k in 0..np {
                    let phi = 2.0 * PI * (k as f64 + 0.5) / np as f64;
                    let g = geometry(theta, theta_o, phi);
                    direct += ggx_value(rho, f0, alpha, &g) * weight;
                }
            }
            direct *= 0.5 * PI * 2.0 * PI / (nt * np) as f64;
            assert!(
                (want - direct).abs() <= 2e-3 * direct.max(0.05),
                "rho {rho} f0 {f0} alpha {alpha} theta {theta}: {want} vs {direct}"
            );
        }
    }

    /// The lobe alone conserves energy (Smith single scattering, F ≤ 1), and `max_rho_d`
    /// is the boundary: its channel's largest albedo is the limit.
    #[test]
    fn max_rho_d_is_the_energy_boundary() {
        for &(f0, alpha) in &[(0.04, 0.25), (0.04, 0.07), (1.0, 0.12), (0.5, 0.9)] {
            assert!(ggx_max_albedo(0.0, f0, alpha) <= 1.0 + 1e-3, "{f0} {alpha}");
            let rho = max_rho_d(f0, alpha, 0.99);
            if f0 == 1.0 {
                assert!(rho.is_infinite());
                continue;
            }
            let max = ggx_max_albedo(rho, f0, alpha);
            assert!(
                (max - 0.99).abs() < 1e-9 || rho == 0.0,
                "{f0} {alpha}: {rho} {max}"
            );
        }
    }
}
