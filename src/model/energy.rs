//! Energy conservation of the Lafortune model: the directional albedo
//! `a(w_i) = ∫ f_r(w_i, w_o) cos θ_o dω_o` of every channel, its maximum over incident
//! directions, and the map that brings a channel back under a limit.
//!
//! A lobe `max(0, cxy (u_x v_x + u_y v_y) + cz u_z v_z)^n` is `max(0, w·v)^n` with
//! `w = (cxy u_x, cxy u_y, cz u_z)`. With `t = ŵ·v` and `α` the angle of `w` from the
//! normal, the ring of outgoing directions at `t` contributes `∫ max(0, v_z) dφ = g(t)`,
//! `v_z = t cos α + √(1−t²) sin α cos φ`, so
//! `a_lobe = |w|^n ∫₀¹ tⁿ g(t) dt`. The substitution `q = t^(n+1)` turns the peaked
//! `tⁿ` into `dq / (n+1)`; `g` has one kink (where the ring touches the horizon), and the
//! integral is split there, so Gauss–Legendre on each piece is accurate to 1e-4 or better for
//! every exponent the fit allows (tested against direct quadrature below).
//!
//! Scaling a lobe's `(cxy, cz)` by `s` scales its albedo by `sⁿ`: scaling every lobe by
//! `t^(1/n)` and `rho_d` by `t` scales the channel's albedo by `t` at every incident
//! direction, an exact map onto the constraint's boundary ([`conserve_energy`]).

use std::f64::consts::PI;
use std::sync::OnceLock;

/// Gauss–Legendre points per piece of the split integral.
const NODES: usize = 16;

/// Below this exponent the integral is taken in `t`, above it in `q = t^(n+1)`.
const LOW_EXPONENT: f64 = 30.0;

/// Nodes and weights on [0, 1].
fn gauss_legendre() -> &'static [(f64, f64); NODES] {
    static TABLE: OnceLock<[(f64, f64); NODES]> = OnceLock::new();
    TABLE.get_or_init(|| {
        let nodes = crate::math::quadrature::gauss_legendre_unit(NODES);
        std::array::from_fn(|i| nodes[i])
    })
}

/// `∫ max(0, t cos α + √(1−t²) sin α cos φ) dφ` over the full circle, `sin α ≥ 0`.
#[inline]
fn ring(t: f64, cos_a: f64, sin_a: f64) -> f64 {
    let a = t * cos_a;
    let b = (1.0 - t * t).max(0.0).sqrt() * sin_a;
    if a >= b {
        2.0 * PI * a
    } else if a <= -b {
        0.0
    } else {
        let psi = (-a / b).clamp(-1.0, 1.0).acos();
        2.0 * (a * psi + b * psi.sin())
    }
}

/// Directional albedo of one lobe at incidence `cos_i` (`0 ≤ cos_i ≤ 1`).
pub fn lobe_albedo(cxy: f64, cz: f64, n: f64, cos_i: f64) -> f64 {
    let cos_i = cos_i.clamp(0.0, 1.0);
    let sin_i = (1.0 - cos_i * cos_i).sqrt();
    let (wx, wz) = (cxy * sin_i, cz * cos_i);
    let m = wx.hypot(wz);
    if m <= 0.0 || !m.is_finite() || !n.is_finite() {
        return if m <= 0.0 { 0.0 } else { f64::INFINITY };
    }
    let (cos_a, sin_a) = (wz / m, wx.abs() / m);
    // The kink: the ring touches the horizon where t cos α = ±√(1−t²) sin α, t = sin α
    // (it lies in t ∈ [0, 1] whatever the sign of cos α).
    let n1 = n + 1.0;
    let t_kink = sin_a;
    let mut integral = 0.0;
    if n < LOW_EXPONENT {
        // tⁿ g(t) is smooth on each piece: integrate in t.
        for (lo, hi) in [(0.0, t_kink), (t_kink, 1.0)] {
            let width = hi - lo;
            for &(x, w) in gauss_legendre().iter().filter(|_| width > 0.0) {
                let t = lo + width * x;
                integral += w * width * t.powf(n) * ring(t, cos_a, sin_a);
            }
        }
        integral *= n1;
    } else {
        // A peaked tⁿ: integrate in q = t^(n+1), where it is flat.
        let q_kink = t_kink.powf(n1);
        for (lo, hi) in [(0.0, q_kink), (q_kink, 1.0)] {
            let width = hi - lo;
            for &(x, w) in gauss_legendre().iter().filter(|_| width > 0.0) {
                let q = lo + width * x;
                integral += w * width * ring(q.powf(1.0 / n1), cos_a, sin_a);
            }
        }
    }
    (n * m.ln()).exp() * integral / n1
}

/// Directional albedo of one channel `(rho_d, [(cxy, cz, n)])` at incidence `cos_i`.
pub fn channel_albedo(rho_d: f64, lobes: &[(f64, f64, f64)], cos_i: f64) -> f64 {
    rho_d
        + lobes
            .iter()
            .map(|&(cxy, cz, n)| lobe_albedo(cxy, cz, n, cos_i))
            .sum::<f64>()
}

/// Incidence angles of the coarse search (uniform in θ from 0 to 90°).
const SEARCH_STEPS: usize = 12;

/// An upper bound of a channel's directional albedo at every incidence, cheap enough to
/// spare the search for most channels: the ring integral is at most `2π`, so a lobe's
/// albedo is at most `2π |w|ⁿ / (n + 1)` with `|w| ≤ max(|cxy|, |cz|)`.
pub fn channel_albedo_bound(rho_d: f64, lobes: &[(f64, f64, f64)]) -> f64 {
    rho_d
        + lobes
            .iter()
            .map(|&(cxy, cz, n)| 2.0 * PI * (n * cxy.abs().max(cz.abs()).ln()).exp() / (n + 1.0))
            .sum::<f64>()
}

/// Whether a channel's directional albedo stays at most [`MAX_ALBEDO`] everywhere: the
/// bound first, the search only where the bound does not decide.
pub fn conserves_energy(rho_d: f64, lobes: &[(f64, f64, f64)]) -> bool {
    if channel_albedo_bound(rho_d, lobes) <= MAX_ALBEDO {
        return true;
    }
    // One incidence beyond the limit decides: no need for the maximum.
    let step = 0.5 * PI / SEARCH_STEPS as f64;
    if (0..=SEARCH_STEPS).any(|i| {
        let a = channel_albedo(rho_d, lobes, (i as f64 * step).cos());
        a.is_nan() || a > MAX_ALBEDO
    }) {
        return false;
    }
    max_channel_albedo(rho_d, lobes).0 <= MAX_ALBEDO
}

/// The largest directional albedo of one channel over all incident directions, and the
/// `cos θ_i` where it is reached: a grid in θ refined by golden-section search.
pub fn max_channel_albedo(rho_d: f64, lobes: &[(f64, f64, f64)]) -> (f64, f64) {
    if lobes.is_empty() {
        return (rho_d, 1.0);
    }
    let at = |theta: f64| channel_albedo(rho_d, lobes, theta.cos());
    let step = 0.5 * PI / SEARCH_STEPS as f64;
    let (mut best_theta, mut best) = (0.0, f64::NEG_INFINITY);
    for i in 0..=SEARCH_STEPS {
        let theta = i as f64 * step;
        let a = at(theta);
        if a.is_nan() || a > best {
            // NaN is taken too, so a broken channel is not hidden.
            best = a;
            best_theta = theta;
            if a.is_nan() {
                return (f64::NAN, theta.cos());
            }
        }
    }
    // Golden section on the neighbouring interval.
    let (mut lo, mut hi) = (
        (best_theta - step).max(0.0),
        (best_theta + step).min(0.5 * PI),
    );
    let r = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (hi - r * (hi - lo), lo + r * (hi - lo));
    let (mut f1, mut f2) = (at(x1), at(x2));
    for _ in 0..14 {
        if f1 > f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - r * (hi - lo);
            f1 = at(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + r * (hi - lo);
            f2 = at(x2);
        }
    }
    for (theta, a) in [(x1, f1), (x2, f2)] {
        if a > best {
            best = a;
            best_theta = theta;
        }
    }
    (best, best_theta.cos())
}

/// The most directional albedo a basis BRDF channel may have: energy conservation.
pub const MAX_ALBEDO: f64 = 1.0;

/// Where [`conserve_energy`] puts a channel that exceeds [`MAX_ALBEDO`]: just inside, so
/// the search's and the quadrature's small errors cannot carry it outside.
pub const ALBEDO_TARGET: f64 = 0.998;

/// Scale a channel so that its largest directional albedo is at most [`ALBEDO_TARGET`]
/// (a no-op when it already conserves energy). `rho_d` scales by `t`, every lobe's
/// `(cxy, cz)` by `t^(1/n)`: every term's albedo, at every incidence, scales by `t`.
/// Returns the factor `t` (1 when nothing changed), or None when the channel cannot be
/// brought inside (a non-finite albedo).
pub fn conserve_energy(rho_d: &mut f64, lobes: &mut [(f64, f64, f64)]) -> Option<f64> {
    if conserves_energy(*rho_d, lobes) {
        return Some(1.0);
    }
    let (max, _) = max_channel_albedo(*rho_d, lobes);
    if !max.is_finite() {
        return None;
    }
    let mut t = ALBEDO_TARGET / max;
    let mut total = 1.0;
    for _ in 0..4 {
        *rho_d *= t;
        for (cxy, cz, n) in lobes.iter_mut() {
            let s = t.powf(1.0 / *n);
            *cxy *= s;
            *cz *= s;
        }
        total *= t;
        let (now, _) = max_channel_albedo(*rho_d, lobes);
        if now <= MAX_ALBEDO {
            return Some(total);
        }
        t = ALBEDO_TARGET / now;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute-force albedo: a fine midpoint rule over the hemisphere in (θ_o, φ_o).
    fn brute(cxy: f64, cz: f64, n: f64, cos_i: f64) -> f64 {
        let sin_i = (1.0 - cos_i * cos_i).sqrt();
        let (nt, np) = (1000, 1000);
        let mut sum = 0.0;
        for a in 0..nt {
            let th = (a as f64 + 0.5) / nt as f64 * 0.5 * PI;
            let (st, ct) = th.sin_cos();
            for b in 0..np {
                let ph = (b as f64 + 0.5) / np as f64 * 2.0 * PI;
                let (sp, cp) = ph.sin_cos();
                let base = cxy * (sin_i * st * cp) + cz * cos_i * ct;
                let _ = sp;
                if base > 0.0 {
                    sum += base.powf(n) * ct * st;
                }
            }
        }
        sum * (0.5 * PI / nt as f64) * (2.0 * PI / np as f64)
    }

    #[test]
    fn lobe_albedo_matches_brute_force_quadrature() {
        for &(cxy, cz, n) in &[
            (-1.0, 1.0, 1.0),
            (-1.02, 1.02, 60.0),
            (-1.04, 1.0, 18.0),
            (-0.58, 0.6, 4.0),
            (0.8, 1.0, 5.0),
            (-1.3, 0.4, 10.0),
            (-118.7, 0.0, 1.0),
            (0.0, 1.0, 3.0),
        ] {
            for &cos_i in &[1.0, 0.8, 0.5, 0.2, 0.05] {
                let exact = lobe_albedo(cxy, cz, n, cos_i);
                let check = brute(cxy, cz, n, cos_i);
                let err = (exact - check).abs() / check.abs().max(1e-12);
                assert!(
                    err < 2e-3,
                    "lobe ({cxy}, {cz}, {n}) at cos_i {cos_i}: {exact} vs {check} ({err:.1e})"
                );
            }
        }
    }

    #[test]
    fn a_normal_cosine_lobe_has_its_closed_form() {
        // cxy = 0, cz = 1, cos_i = 1: ∫ cos^n θ cos θ dω = 2π / (n + 2).
        for n in [1.0, 4.0, 30.0, 31.0, 60.0, 500.0, 10000.0] {
            let a = lobe_albedo(0.0, 1.0, n, 1.0);
            let exact = 2.0 * PI / (n + 2.0);
            assert!((a - exact).abs() < 1e-4 * exact, "n {n}: {a} vs {exact}");
        }
        // A Phong mirror lobe at normal incidence is the same integral.
        let a = lobe_albedo(-1.0, 1.0, 60.0, 1.0);
        assert!((a - 2.0 * PI / 62.0).abs() < 1e-4 * a);
    }

    #[test]
    fn the_bound_bounds() {
        for &(rho, cxy, cz, n) in &[
            (0.1, -1.0, 1.0, 5.0),
            (0.0, -1.04, 1.0, 18.0),
            (0.3, 0.8, 1.0, 3.0),
            (0.0, -1.3, 0.4, 60.0),
        ] {
            let lobes = [(cxy, cz, n)];
            let (max, _) = max_channel_albedo(rho, &lobes);
            assert!(channel_albedo_bound(rho, &lobes) >= max, "{cxy} {cz} {n}");
            assert_eq!(conserves_energy(rho, &lobes), max <= MAX_ALBEDO);
        }
    }

    #[test]
    fn the_projection_lands_on_the_limit_and_keeps_the_shape() {
        // The lobes: a sparse-scan lobe of reachable peak ~1e37 and an n = 1 lobe
        // with huge coefficients that a peak bound did not catch.
        for &(rho, cxy, cz, n) in &[
            (0.3, -1.906, 4.266, 131.0),
            (0.1, -118.7, 332.0, 1.0),
            (0.9, -1.04, 1.0, 18.0),
        ] {
            let mut rho_d = rho;
            let mut lobes = [(cxy, cz, n)];
            let (before, _) = max_channel_albedo(rho_d, &lobes);
            assert!(before > MAX_ALBEDO, "{before}");
            let t = conserve_energy(&mut rho_d, &mut lobes).expect("finite");
            let (after, _) = max_channel_albedo(rho_d, &lobes);
            assert!(
                after <= MAX_ALBEDO && after > 0.99 * ALBEDO_TARGET,
                "{after}"
            );
            assert!((rho_d / rho - t).abs() < 1e-12);
            assert!((lobes[0].0 / lobes[0].1 - cxy / cz).abs() < 1e-12);
        }
        // The synthetic scenes' materials already conserve energy: untouched.
        let mut rho_d = 0.06;
        let mut lobes = [(-1.04, 1.0, 18.0)];
        assert_eq!(conserve_energy(&mut rho_d, &mut lobes), Some(1.0));
        assert_eq!(lobes[0], (-1.04, 1.0, 18.0));
    }
}
