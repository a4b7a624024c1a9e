//! Converting a blend of basis BRDFs (the fitted Lafortune texels, or any [`Brdf`]) to
//! the glTF 2.0 metallic-roughness material by least squares over the hemisphere.
//!
//! **Objective.** For a texel with blend `f = Σ_k w_k f_k`, find base colour `c` (per
//! channel, in [0, 1]), `metallic`, `roughness` (and with `KHR_materials_specular` the
//! dielectric F0) minimising
//! `E = Σ_channels ∫∫ (f_glTF(ω_i, ω_o) − f(ω_i, ω_o))² cos θ_i cos θ_o dω_i dω_o`,
//! the squared BRDF difference weighted as radiance under uniform light is. The
//! conversion error is the relative RMS `sqrt(E / Σ_channels ∫∫ f² cos θ_i cos θ_o)`.
//!
//! **Quadrature.** Both models are isotropic, so `ω_o` needs only its elevation: `ω_o`
//! takes `view_strata` cosine-weighted elevations (`sin² θ_o = (j + ½)/strata`) at
//! azimuth 0, and `ω_i` a `light_grid²` stratified grid mapped cosine-weighted onto the
//! hemisphere (Shirley–Chiu concentric map); every pair has the same weight. Defaults
//! 8 × 48² = 18432 pairs.
//!
//! **Solve.** For fixed roughness, metallic `m`, F0 and specular weight `w`, glTF's BRDF
//! is affine in the base colour `c` per channel: with `spec = V D`, `s = (1 − |V·H|)⁵`,
//! and the four functions `P = spec s`, `Q = spec (1 − s)`, `R = (1 − s)/π`, `R₀ = 1/π`,
//! `f_glTF = ((1 − m) w + m) P + (1 − m) w f0 Q + c ((1 − m)(1 − w) R₀ + (1 − m) w (1 − f0) R + m Q)`
//! (core glTF: `f0 = 0.04`, `w = 1`).
//! So the optimal `c` is closed form (clamped to [0, 1]) and `E` is a quadratic form in
//! the sample moments of `P, Q, R` and `f`. Those moments are linear in the blend
//! weights, so they are computed once per basis BRDF and roughness: a texel's fit costs
//! no BRDF evaluation at all. Roughness runs over the 8-bit grid `j / 255` (from
//! `min_roughness`; a sharper lobe than the quadrature resolves would be scored wrong)
//! and metallic (and `w`) over `i / 255`, as the exported textures store them: a coarse
//! grid (every 8th roughness, metallic in quarters; with the extension also F0 on 3 and
//! `w` on 6 values), then three rounds of exhaustive 1-D searches at full resolution
//! around the best point.

use rayon::prelude::*;

use crate::model::lafortune::SampleGeometry;
use crate::model::metal_rough::{ggx_specular, Brdf, MetalRough, GLTF_DIELECTRIC_F0};

#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ConversionOptions {
    /// Cosine-weighted view elevations. Default 8.
    pub view_strata: usize,
    /// Side of the stratified light-direction grid. Default 48.
    pub light_grid: usize,
    /// Smallest roughness tried. Default 0.1 (α = 0.01).
    pub min_roughness: f64,
    /// Fit the dielectric F0 and specular weight too (`KHR_materials_specular`, grey
    /// specular colour).
    pub specular: bool,
}

impl Default for ConversionOptions {
    fn default() -> Self {
        ConversionOptions {
            view_strata: 8,
            light_grid: 48,
            min_roughness: 0.1,
            specular: false,
        }
    }
}

/// The cosine-weighted direction pairs of the quadrature (module docs).
pub fn hemisphere_samples(view_strata: usize, light_grid: usize) -> Vec<SampleGeometry> {
    let mut out = Vec::with_capacity(view_strata * light_grid * light_grid);
    for j in 0..view_strata {
        let sin2 = (j as f64 + 0.5) / view_strata as f64;
        let wo = [sin2.sqrt(), 0.0, (1.0 - sin2).sqrt()];
        for a in 0..light_grid {
            for b in 0..light_grid {
                let u = 2.0 * (a as f64 + 0.5) / light_grid as f64 - 1.0;
                let v = 2.0 * (b as f64 + 0.5) / light_grid as f64 - 1.0;
                let (x, y) = concentric_disk(u, v);
                let z = (1.0 - x * x - y * y).max(0.0).sqrt();
                out.push(SampleGeometry::from_local([x, y, z], wo));
            }
        }
    }
    out
}

/// Shirley–Chiu: the square [-1, 1]² onto the unit disk, preserving area.
fn concentric_disk(u: f64, v: f64) -> (f64, f64) {
    use std::f64::consts::FRAC_PI_4;
    if u == 0.0 && v == 0.0 {
        return (0.0, 0.0);
    }
    let (r, phi) = if u.abs() > v.abs() {
        (u, FRAC_PI_4 * (v / u))
    } else {
        (v, 2.0 * FRAC_PI_4 - FRAC_PI_4 * (u / v))
    };
    (r * phi.cos(), r * phi.sin())
}

/// One texel's conversion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Conversion {
    pub material: MetalRough,
    /// Relative RMS over the hemisphere (module docs); 0 for a zero BRDF.
    pub rel_error: f64,
}

/// The moments of a basis, precomputed for every roughness of the grid.
pub struct Converter {
    options: ConversionOptions,
    k: usize,
    /// Roughness index of the grid's first entry (`roughness = (j0 + j) / 255`).
    j0: usize,
    /// Per roughness: the Gram matrix of `[P, Q, R, R₀]`.
    gram: Vec<[[f64; 4]; 4]>,
    /// Per roughness, basis and channel: `[Pf, Qf, Rf, R₀f]`.
    cross: Vec<[f64; 4]>,
    /// Per basis pair and channel: `Σ f_k f_l`.
    basis_gram: Vec<f64>,
}

/// A texel's moments at one roughness, per channel.
#[derive(Clone, Copy)]
struct Moments {
    g: [[f64; 4]; 4],
    /// `[Pf, Qf, Rf, R₀f]` per channel.
    xf: [[f64; 4]; 3],
    ff: [f64; 3],
}

/// The dielectric's free parameters: `(F0, specular weight)`.
type Dielectric = (f64, f64);
const CORE: Dielectric = (GLTF_DIELECTRIC_F0, 1.0);

const ROUGHNESS_STEPS: usize = 255;

impl Converter {
    /// Precompute the moments of `basis` (each a [`Brdf`]) for every roughness.
    pub fn new(basis: &[&dyn Brdf], options: ConversionOptions) -> Converter {
        let samples = hemisphere_samples(options.view_strata, options.light_grid);
        let k = basis.len();
        let values: Vec<Vec<[f64; 3]>> = basis
            .par_iter()
            .map(|b| samples.iter().map(|g| b.eval(g)).collect())
            .collect();
        let mut basis_gram = vec![0.0; k * k * 3];
        for a in 0..k {
            for b in 0..k {
                for c in 0..3 {
                    basis_gram[(a * k + b) * 3 + c] = values[a]
                        .iter()
                        .zip(&values[b])
                        .map(|(x, y)| x[c] * y[c])
                        .sum();
                }
            }
        }
        let j0 = ((options.min_roughness * ROUGHNESS_STEPS as f64).ceil() as usize)
            .clamp(1, ROUGHNESS_STEPS);
        type Gram = [[f64; 4]; 4];
        let per_roughness: Vec<(Gram, Vec<[f64; 4]>)> = (j0..=ROUGHNESS_STEPS)
            .into_par_iter()
            .map(|j| {
                let r = j as f64 / ROUGHNESS_STEPS as f64;
                let mut g = [[0.0; 4]; 4];
                let mut cross = vec![[0.0; 4]; k * 3];
                for (i, geom) in samples.iter().enumerate() {
                    let (spec, s) = ggx_specular(r * r, geom);
                    let x = [
                        spec * s,
                        spec * (1.0 - s),
                        (1.0 - s) / std::f64::consts::PI,
                        1.0 / std::f64::consts::PI,
                    ];
                    for (row, xa) in g.iter_mut().zip(x) {
                        for (v, xb) in row.iter_mut().zip(x) {
                            *v += xa * xb;
                        }
                    }
                    for (b, v) in values.iter().enumerate() {
                        for c in 0..3 {
                            let f = v[i][c];
                            for (e, xa) in cross[b * 3 + c].iter_mut().zip(x) {
                                *e += xa * f;
                            }
                        }
                    }
                }
                (g, cross)
            })
            .collect();
        let gram = per_roughness.iter().map(|(g, _)| *g).collect();
        let cross = per_roughness.into_iter().flat_map(|(_, c)| c).collect();
        Converter {
            options,
            k,
            j0,
            gram,
            cross,
            basis_gram,
        }
    }

    pub fn options(&self) -> &ConversionOptions {
        &self.options
    }

    fn roughness_count(&self) -> usize {
        self.gram.len()
    }

    fn roughness_of(&self, j: usize) -> f64 {
        (self.j0 + j) as f64 / ROUGHNESS_STEPS as f64
    }

    /// `Σ f²` per channel of a blend.
    fn ff(&self, weights: &[f32]) -> [f64; 3] {
        let k = self.k;
        let mut ff = [0.0; 3];
        for a in 0..k {
            for b in 0..k {
                let w = weights[a] as f64 * weights[b] as f64;
                if w != 0.0 {
                    for (c, v) in ff.iter_mut().enumerate() {
                        *v += w * self.basis_gram[(a * k + b) * 3 + c];
                    }
                }
            }
        }
        ff
    }

    fn moments(&self, j: usize, weights: &[f32], ff: [f64; 3]) -> Moments {
        let mut m = Moments {
            g: self.gram[j],
            xf: [[0.0; 4]; 3],
            ff,
        };
        for (b, &w) in weights.iter().enumerate().take(self.k) {
            if w == 0.0 {
                continue;
            }
            for c in 0..3 {
                let e = self.cross[(j * self.k + b) * 3 + c];
                for (acc, v) in m.xf[c].iter_mut().zip(e) {
                    *acc += w as f64 * v;
                }
            }
        }
        m
    }

    /// `E` of one channel for metallic `m`, dielectric `d` and base colour `c` (None:
    /// optimal).
    fn channel(mo: &Moments, ch: usize, m: f64, d: Dielectric, c: Option<f64>) -> (f64, f64) {
        let (f0, w) = d;
        // f_glTF = Σ a_x x + c Σ b_x x over x = [P, Q, R, R₀].
        let a = [(1.0 - m) * w + m, (1.0 - m) * w * f0, 0.0, 0.0];
        let b = [0.0, m, (1.0 - m) * w * (1.0 - f0), (1.0 - m) * (1.0 - w)];
        let g = &mo.g;
        let quad = |u: &[f64; 4], v: &[f64; 4]| {
            let mut s = 0.0;
            for (ui, row) in u.iter().zip(g) {
                if *ui != 0.0 {
                    s += ui * row.iter().zip(v).map(|(gij, vj)| gij * vj).sum::<f64>();
                }
            }
            s
        };
        let lin = |u: &[f64; 4]| u.iter().zip(&mo.xf[ch]).map(|(a, b)| a * b).sum::<f64>();
        let (sa2, sb2, sba) = (quad(&a, &a), quad(&b, &b), quad(&b, &a));
        let (saf, sbf) = (lin(&a), lin(&b));
        let c = c.unwrap_or_else(|| {
            if sb2 > 0.0 {
                ((sbf - sba) / sb2).clamp(0.0, 1.0)
            } else {
                0.0
            }
        });
        let e = sa2 - 2.0 * saf + mo.ff[ch] + 2.0 * c * (sba - sbf) + c * c * sb2;
        (e.max(0.0), c)
    }

    fn total(mo: &Moments, m: f64, d: Dielectric) -> (f64, [f64; 3]) {
        let mut e = 0.0;
        let mut colour = [0.0; 3];
        for (ch, out) in colour.iter_mut().enumerate() {
            let (ec, c) = Self::channel(mo, ch, m, d, None);
            e += ec;
            *out = c;
        }
        (e, colour)
    }

    /// The least-squares glTF material of one blend (module docs).
    pub fn fit(&self, weights: &[f32]) -> Conversion {
        let ff = self.ff(weights);
        let norm: f64 = ff.iter().sum();
        if norm <= 0.0 {
            return Conversion {
                material: MetalRough::core([0.0; 3], 0.0, 1.0),
                rel_error: 0.0,
            };
        }
        let moments: Vec<Moments> = (0..self.roughness_count())
            .map(|j| self.moments(j, weights, ff))
            .collect();
        let coarse: Vec<Dielectric> = if self.options.specular {
            let f0s = [GLTF_DIELECTRIC_F0, 0.2, 1.0];
            let ws = [0.05, 0.1, 0.2, 0.35, 0.6, 1.0];
            f0s.iter()
                .flat_map(|&f| ws.iter().map(move |&w| (f, w)))
                .collect()
        } else {
            vec![CORE]
        };
        let unit = |i: usize| i as f64 / ROUGHNESS_STEPS as f64;
        // (E, roughness index, metallic index of 255, dielectric)
        let mut best = (f64::INFINITY, 0usize, 0usize, CORE);
        let nr = self.roughness_count();
        for j in (0..nr).step_by(8).chain(std::iter::once(nr - 1)) {
            for mi in (0..=ROUGHNESS_STEPS).step_by(64).chain([ROUGHNESS_STEPS]) {
                for &d in &coarse {
                    let (e, _) = Self::total(&moments[j], unit(mi), d);
                    if e < best.0 {
                        best = (e, j, mi, d);
                    }
                }
            }
        }
        for _ in 0..3 {
            let (_, j, mi, d) = best;
            for jj in j.saturating_sub(8)..(j + 9).min(nr) {
                let (e, _) = Self::total(&moments[jj], unit(mi), d);
                if e < best.0 {
                    best = (e, jj, mi, d);
                }
            }
            let j = best.1;
            for mm in mi.saturating_sub(40)..=(mi + 40).min(ROUGHNESS_STEPS) {
                let (e, _) = Self::total(&moments[j], unit(mm), d);
                if e < best.0 {
                    best = (e, j, mm, d);
                }
            }
            if self.options.specular {
                let (_, j, mi, (f0, w)) = best;
                for step in -12i32..=12 {
                    let f = (f0 + step as f64 * 0.005).clamp(0.0, 1.0);
                    let (e, _) = Self::total(&moments[j], unit(mi), (f, w));
                    if e < best.0 {
                        best = (e, j, mi, (f, w));
                    }
                }
                let (_, j, mi, (f0, w)) = best;
                let wi = (w * ROUGHNESS_STEPS as f64).round() as usize;
                for ww in wi.saturating_sub(24)..=(wi + 24).min(ROUGHNESS_STEPS) {
                    let (e, _) = Self::total(&moments[j], unit(mi), (f0, unit(ww)));
                    if e < best.0 {
                        best = (e, j, mi, (f0, unit(ww)));
                    }
                }
            }
        }
        let (e, j, mi, d) = best;
        let (_, colour) = Self::total(&moments[j], unit(mi), d);
        Conversion {
            material: MetalRough {
                base_color: colour,
                metallic: unit(mi),
                roughness: self.roughness_of(j),
                dielectric_f0: d.0,
                specular_weight: d.1,
            },
            rel_error: (e / norm).sqrt(),
        }
    }

    /// The relative RMS error of a given material against a blend, as the quadrature
    /// measures it. The roughness is taken at the nearest grid value (the exported
    /// textures hold `j / 255`, and the grid starts at `min_roughness`).
    pub fn error_of(&self, weights: &[f32], material: &MetalRough) -> f64 {
        let ff = self.ff(weights);
        let norm: f64 = ff.iter().sum();
        if norm <= 0.0 {
            return 0.0;
        }
        let j = ((material.roughness * ROUGHNESS_STEPS as f64).round() as usize)
            .clamp(self.j0, ROUGHNESS_STEPS)
            - self.j0;
        let mo = self.moments(j, weights, ff);
        let e: f64 = (0..3)
            .map(|ch| {
                Self::channel(
                    &mo,
                    ch,
                    material.metallic,
                    (material.dielectric_f0, material.specular_weight),
                    Some(material.base_color[ch]),
                )
                .0
            })
            .sum();
        (e / norm).sqrt()
    }
}

/// The same error by direct evaluation over the quadrature's samples (for tests and
/// for models the moments do not cover).
pub fn direct_error(
    basis: &[&dyn Brdf],
    weights: &[f32],
    material: &dyn Brdf,
    options: &ConversionOptions,
) -> f64 {
    let (mut e, mut norm) = (0.0, 0.0);
    for g in hemisphere_samples(options.view_strata, options.light_grid) {
        let mut f = [0.0; 3];
        for (b, &w) in basis.iter().zip(weights) {
            let v = b.eval(&g);
            for c in 0..3 {
                f[c] += w as f64 * v[c];
            }
        }
        let m = material.eval(&g);
        for c in 0..3 {
            e += (m[c] - f[c]).powi(2);
            norm += f[c] * f[c];
        }
    }
    if norm > 0.0 {
        (e / norm).sqrt()
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::lafortune::{Lafortune, Lobe};

    fn shiny() -> Lafortune {
        Lafortune {
            ggx: None,
            rho_d: [0.10, 0.18, 0.45],
            lobes: vec![Lobe {
                cxy: [-1.02; 3],
                cz: [1.02; 3],
                n: [60.0; 3],
            }],
        }
    }

    /// The moments give exactly the error a direct sum over the samples gives.
    #[test]
    fn moments_match_direct_evaluation() {
        let a = shiny();
        let b = Lafortune::lambertian([0.5, 0.4, 0.3]);
        let basis: [&dyn Brdf; 2] = [&a, &b];
        let options = ConversionOptions {
            light_grid: 24,
            specular: true,
            ..Default::default()
        };
        let conv = Converter::new(&basis, options);
        let weights = [0.6f32, 0.3];
        let fit = conv.fit(&weights);
        let direct = direct_error(&basis, &weights, &fit.material, &options);
        assert!(
            (fit.rel_error - direct).abs() < 1e-9 * direct.max(1.0),
            "moments {} direct {}",
            fit.rel_error,
            direct
        );
        let other = MetalRough {
            base_color: [0.3, 0.2, 0.9],
            metallic: 0.4,
            roughness: 100.0 / 255.0,
            dielectric_f0: 0.2,
            specular_weight: 0.6,
        };
        let e = conv.error_of(&weights, &other);
        let d = direct_error(&basis, &weights, &other, &options);
        assert!((e - d).abs() < 1e-9, "{e} vs {d}");
    }

    /// A glTF material converted to glTF comes back: parameters and zero error.
    #[test]
    fn recovers_a_gltf_material() {
        for truth in [
            MetalRough::core([0.8, 0.5, 0.2], 0.0, 120.0 / 255.0),
            MetalRough::core([0.95, 0.7, 0.3], 1.0, 80.0 / 255.0),
            MetalRough::core([0.4, 0.4, 0.6], 128.0 / 255.0, 200.0 / 255.0),
        ] {
            let basis: [&dyn Brdf; 1] = [&truth];
            let conv = Converter::new(
                &basis,
                ConversionOptions {
                    light_grid: 24,
                    ..Default::default()
                },
            );
            let fit = conv.fit(&[1.0]);
            assert!(fit.rel_error < 1e-6, "{truth:?}: error {}", fit.rel_error);
            assert!((fit.material.roughness - truth.roughness).abs() < 1e-9);
            assert!((fit.material.metallic - truth.metallic).abs() < 1e-9);
            for c in 0..3 {
                assert!((fit.material.base_color[c] - truth.base_color[c]).abs() < 1e-6);
            }
        }
    }

    /// A shiny plastic's specular is far above 4%: a free dielectric F0 and weight
    /// (KHR_materials_specular) must fit it better than core glTF (70.8% → 60.3%, more
    /// than a tenth lower).
    #[test]
    fn specular_extension_lowers_the_error_of_a_plastic() {
        let a = shiny();
        let basis: [&dyn Brdf; 1] = [&a];
        let core = Converter::new(&basis, ConversionOptions::default()).fit(&[1.0]);
        let spec = Converter::new(
            &basis,
            ConversionOptions {
                specular: true,
                ..Default::default()
            },
        )
        .fit(&[1.0]);
        assert!(
            spec.rel_error < 0.9 * core.rel_error,
            "core {} specular {}",
            core.rel_error,
            spec.rel_error
        );
        assert!(
            spec.material.dielectric_f0 * spec.material.specular_weight > 0.06,
            "{:?}",
            spec.material
        );
    }
}
