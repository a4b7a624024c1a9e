//! The isotropic Lafortune BRDF (SPEC section 2), every parameter per RGB channel.
//!
//! `f_r(w_i, w_o) = rho_d / pi + sum_k max(0, Cxy_k (w_i.x w_o.x + w_i.y w_o.y) + Cz_k w_i.z w_o.z)^n_k`
//! in the local shading frame. With a fixed normal a sample needs only
//! `cos_i`, `cos_o` and `cos_io = dot(w_i, w_o)`, since `w_i.x w_o.x + w_i.y w_o.y = cos_io - cos_i cos_o`.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// One specular lobe: `max(0, cxy (x·x') + cz (z·z'))^n` per channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lobe {
    pub cxy: [f64; 3],
    pub cz: [f64; 3],
    pub n: [f64; 3],
}

/// A Lafortune BRDF with a diffuse term and 1–3 lobes, as written in `materials.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lafortune {
    pub rho_d: [f64; 3],
    pub lobes: Vec<Lobe>,
}

/// The geometry of one sample in the local frame: all an isotropic BRDF needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleGeometry {
    pub cos_i: f64,
    pub cos_o: f64,
    /// `dot(w_i, w_o)`.
    pub cos_io: f64,
}

impl SampleGeometry {
    /// From unit directions in any frame where `normal` is the unit shading normal.
    pub fn from_directions(normal: [f64; 3], w_i: [f64; 3], w_o: [f64; 3]) -> Self {
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        SampleGeometry {
            cos_i: dot(normal, w_i),
            cos_o: dot(normal, w_o),
            cos_io: dot(w_i, w_o),
        }
    }

    /// From unit directions in the local frame (z = normal), as in the samples CSV.
    pub fn from_local(w_i: [f64; 3], w_o: [f64; 3]) -> Self {
        Self::from_directions([0.0, 0.0, 1.0], w_i, w_o)
    }
}

/// `max(0, base)^n`, with the clamp: a non-positive base contributes nothing.
#[inline]
pub fn lobe_value(cxy: f64, cz: f64, n: f64, g: &SampleGeometry) -> f64 {
    let tangential = g.cos_io - g.cos_i * g.cos_o;
    let base = cxy * tangential + cz * g.cos_i * g.cos_o;
    if base <= 0.0 {
        0.0
    } else {
        base.powf(n)
    }
}

impl Lafortune {
    /// `f_r` of one channel.
    pub fn eval_channel(&self, channel: usize, g: &SampleGeometry) -> f64 {
        let mut f = self.rho_d[channel] / PI;
        for lobe in &self.lobes {
            f += lobe_value(lobe.cxy[channel], lobe.cz[channel], lobe.n[channel], g);
        }
        f
    }

    /// `f_r` of all three channels.
    pub fn eval(&self, g: &SampleGeometry) -> [f64; 3] {
        [0, 1, 2].map(|c| self.eval_channel(c, g))
    }

    /// A Lambertian material (no lobes).
    pub fn lambertian(rho_d: [f64; 3]) -> Self {
        Lafortune {
            rho_d,
            lobes: Vec::new(),
        }
    }

    /// All parameters finite.
    pub fn is_finite(&self) -> bool {
        self.rho_d.iter().all(|v| v.is_finite())
            && self.lobes.iter().all(|l| {
                l.cxy
                    .iter()
                    .chain(l.cz.iter())
                    .chain(l.n.iter())
                    .all(|v| v.is_finite())
            })
    }
}

/// Blend of basis BRDFs `f = sum_c w_c f_c` (SPEC section 3), per channel.
pub fn eval_blend(materials: &[Lafortune], weights: &[f32], g: &SampleGeometry) -> [f64; 3] {
    let mut f = [0.0; 3];
    for (material, &w) in materials.iter().zip(weights) {
        if w != 0.0 {
            let fc = material.eval(g);
            for c in 0..3 {
                f[c] += w as f64 * fc[c];
            }
        }
    }
    f
}

/// `materials.json` (SPEC section 3).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MaterialsFile {
    pub model: String,
    pub clusters: Vec<Lafortune>,
}

impl MaterialsFile {
    pub fn new(clusters: Vec<Lafortune>) -> Self {
        MaterialsFile {
            model: "lafortune".to_string(),
            clusters,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamp_zeroes_negative_base_and_mirror_peak_is_c_pow_n() {
        let m = Lafortune {
            rho_d: [0.0; 3],
            lobes: vec![Lobe {
                cxy: [-1.1; 3],
                cz: [1.1; 3],
                n: [10.0; 3],
            }],
        };
        // Mirror configuration: w_o = reflect(w_i), the base is C (sin^2 + cos^2) = C.
        let (s, c) = (0.6f64, 0.8f64);
        let g = SampleGeometry::from_local([s, 0.0, c], [-s, 0.0, c]);
        assert!((m.eval_channel(0, &g) - 1.1f64.powf(10.0)).abs() < 1e-9);
        // Retro configuration: w_o = w_i, base = -1.1 s^2 + 1.1 c^2 > 0 here; flip to make it negative.
        let g = SampleGeometry::from_local([c, 0.0, s], [c, 0.0, s]);
        assert_eq!(m.eval_channel(0, &g), 0.0);
    }

    #[test]
    fn diffuse_term_is_albedo_over_pi() {
        let m = Lafortune::lambertian([0.5, 0.25, 1.0]);
        let g = SampleGeometry::from_local([0.0, 0.0, 1.0], [0.6, 0.0, 0.8]);
        let f = m.eval(&g);
        assert!((f[0] - 0.5 / PI).abs() < 1e-15 && (f[2] - 1.0 / PI).abs() < 1e-15);
    }
}
