//! The glTF 2.0 metallic-roughness BRDF, exactly as the glTF 2.0 specification's
//! Appendix B writes it, and the [`Brdf`] trait every isotropic BRDF model of lumifit
//! implements, so converters and viewers are written once against an evaluation function.
//!
//! Appendix B (with `α = roughness²`, `H = normalize(L + V)`):
//! - `D = α² χ⁺(N·H) / (π ((N·H)² (α² − 1) + 1)²)`
//! - `V = χ⁺(H·L) / (|N·L| + √(α² + (1 − α²)(N·L)²)) · χ⁺(H·V) / (|N·V| + √(α² + (1 − α²)(N·V)²))`
//! - `specular_brdf = V D`, `diffuse_brdf = baseColor / π`
//! - `metal_brdf = specular_brdf · (baseColor + (1 − baseColor)(1 − |V·H|)⁵)`
//! - `dielectric_brdf = mix(diffuse_brdf, specular_brdf, 0.04 + (1 − 0.04)(1 − |V·H|)⁵)`
//! - `f = mix(dielectric_brdf, metal_brdf, metallic)`
//!
//! `KHR_materials_specular` with a grey specular colour `k` and specular factor `w`
//! (its `fresnel_mix`, where `max_value(fr) = fr` for a grey `fr`) makes the dielectric
//! `(1 − w fr) diffuse_brdf + w fr specular_brdf` with `fr = f0 + (1 − f0)(1 − |V·H|)⁵`
//! and `f0 = min(0.04 k, 1)`: [`MetalRough::dielectric_f0`] is that `f0`,
//! [`MetalRough::specular_weight`] that `w`. Core glTF is `f0 = 0.04`, `w = 1`.

use std::f64::consts::PI;

use crate::model::lafortune::{Lafortune, SampleGeometry};

/// An isotropic BRDF evaluated from a sample's local geometry, per RGB channel.
pub trait Brdf: Sync {
    /// `f_r(w_i, w_o)` per channel (not multiplied by `cos_i`).
    fn eval(&self, g: &SampleGeometry) -> [f64; 3];
}

impl Brdf for Lafortune {
    fn eval(&self, g: &SampleGeometry) -> [f64; 3] {
        Lafortune::eval(self, g)
    }
}

/// The glTF dielectric's normal-incidence Fresnel reflectance (IOR 1.5).
pub const GLTF_DIELECTRIC_F0: f64 = 0.04;

/// One texel of a glTF metallic-roughness material.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetalRough {
    /// Linear base colour (the sRGB texture decoded).
    pub base_color: [f64; 3],
    pub metallic: f64,
    pub roughness: f64,
    /// The dielectric's F0: 0.04 in core glTF, free with `KHR_materials_specular`.
    pub dielectric_f0: f64,
    /// The dielectric's specular weight (`specularFactor`): 1 in core glTF.
    pub specular_weight: f64,
}

/// The half-vector quantities of a sample: `(N·H, |V·H|)`; `None` when `w_i = -w_o`.
#[inline]
pub fn half_vector(g: &SampleGeometry) -> Option<(f64, f64)> {
    let len2 = 2.0 + 2.0 * g.cos_io;
    if len2 <= 1e-12 {
        return None;
    }
    let len = len2.sqrt();
    // H·L = H·V = (1 + cos_io) / |L + V|.
    Some(((g.cos_i + g.cos_o) / len, (1.0 + g.cos_io) / len))
}

/// Appendix B's `specular_brdf = V D` (no Fresnel) for `α = roughness²`, and the
/// Schlick weight `(1 − |V·H|)⁵`. Zero below either horizon.
#[inline]
pub fn ggx_specular(alpha: f64, g: &SampleGeometry) -> (f64, f64) {
    let Some((n_h, v_h)) = half_vector(g) else {
        return (0.0, 0.0);
    };
    let schlick = (1.0 - v_h.abs()).max(0.0).powi(5);
    if n_h <= 0.0 || v_h <= 0.0 || g.cos_i <= 0.0 || g.cos_o <= 0.0 {
        return (0.0, schlick);
    }
    let a2 = alpha * alpha;
    let t = n_h * n_h * (a2 - 1.0) + 1.0;
    let d = a2 / (PI * t * t);
    let vis = |c: f64| 1.0 / (c.abs() + (a2 + (1.0 - a2) * c * c).sqrt());
    (vis(g.cos_i) * vis(g.cos_o) * d, schlick)
}

impl MetalRough {
    /// The core glTF material (dielectric F0 0.04).
    pub fn core(base_color: [f64; 3], metallic: f64, roughness: f64) -> MetalRough {
        MetalRough {
            base_color,
            metallic,
            roughness,
            dielectric_f0: GLTF_DIELECTRIC_F0,
            specular_weight: 1.0,
        }
    }
}

impl Brdf for MetalRough {
    fn eval(&self, g: &SampleGeometry) -> [f64; 3] {
        let alpha = self.roughness * self.roughness;
        let (spec, s) = ggx_specular(alpha, g);
        let fr = self.dielectric_f0 + (1.0 - self.dielectric_f0) * s;
        let (m, w) = (self.metallic, self.specular_weight);
        self.base_color.map(|c| {
            let dielectric = (1.0 - w * fr) * c / PI + w * fr * spec;
            let metal = spec * (c + (1.0 - c) * s);
            (1.0 - m) * dielectric + m * metal
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry(theta_i: f64, theta_o: f64, phi: f64) -> SampleGeometry {
        SampleGeometry::from_angles(theta_i, theta_o, phi)
    }

    /// The GGX D integrates to 1 over the projected half-vector hemisphere:
    /// `∫ D(h) (n·h) dω_h = 1`, checked numerically (catches a wrong D).
    #[test]
    fn ggx_distribution_is_normalised() {
        for alpha in [0.2f64, 0.5, 0.9] {
            let a2 = alpha * alpha;
            let n = 4000;
            let mut sum = 0.0;
            for i in 0..n {
                let theta = (i as f64 + 0.5) / n as f64 * PI / 2.0;
                let c = theta.cos();
                let t = c * c * (a2 - 1.0) + 1.0;
                let d = a2 / (PI * t * t);
                sum += d * c * theta.sin() * (PI / 2.0 / n as f64) * 2.0 * PI;
            }
            assert!((sum - 1.0).abs() < 1e-3, "alpha {alpha}: {sum}");
        }
    }

    /// A dielectric with roughness 1 and black base colour reflects at most a few
    /// percent; a white metal with roughness 1 conserves energy within the multiple
    /// scattering GGX loses (albedo between 0.7 and 1).
    #[test]
    fn albedo_is_plausible() {
        let albedo = |m: &MetalRough, theta_o: f64| {
            let n = 200;
            let mut sum = 0.0;
            for i in 0..n {
                for j in 0..2 * n {
                    let ti = (i as f64 + 0.5) / n as f64 * PI / 2.0;
                    let phi = (j as f64 + 0.5) / (2 * n) as f64 * 2.0 * PI;
                    let g = geometry(ti, theta_o, phi);
                    let dw = ti.sin() * (PI / 2.0 / n as f64) * (PI / n as f64);
                    sum += m.eval(&g)[0] * g.cos_i * dw;
                }
            }
            sum
        };
        let metal = MetalRough::core([1.0; 3], 1.0, 0.5);
        let a = albedo(&metal, 0.3);
        assert!(a > 0.8 && a <= 1.0, "white metal albedo {a}");
        let black = MetalRough::core([0.0; 3], 0.0, 0.5);
        let a = albedo(&black, 0.3);
        assert!(a > 0.02 && a < 0.08, "black dielectric albedo {a}");
        let white = MetalRough::core([1.0; 3], 0.0, 1.0);
        let a = albedo(&white, 0.3);
        assert!(a > 0.9 && a <= 1.02, "white dielectric albedo {a}");
    }

    /// The GGX basis model (`model/ggx.rs`) is glTF's dielectric with a grey KHR_materials_specular F0: the same
    /// numbers as the independent transcription in `metal_rough`.
    #[test]
    fn the_value_is_gltf_dielectric() {
        for &(theta_i, theta_o, phi) in &[(0.3, 0.5, 3.0), (1.2, 0.2, 0.4), (0.1, 1.4, 2.0)] {
            let g = geometry(theta_i, theta_o, phi);
            for &(rho, f0, alpha) in &[(0.5, 0.04, 0.3f64), (0.0, 0.9, 0.1), (0.2, 0.5, 0.8)] {
                let m = MetalRough {
                    base_color: [rho; 3],
                    metallic: 0.0,
                    roughness: alpha.sqrt(),
                    dielectric_f0: f0,
                    specular_weight: 1.0,
                };
                let want = m.eval(&g)[0];
                let got = crate::model::ggx::ggx_value(rho, f0, alpha, &g);
                assert!(
                    (got - want).abs() <= 1e-12 * want.abs().max(1.0),
                    "{got} {want}"
                );
            }
        }
    }
}
