//! The isotropic Lafortune BRDF (SPEC section 2), every parameter per RGB channel.
//!
//! `f_r(w_i, w_o) = rho_d / pi + sum_k max(0, Cxy_k (w_i.x w_o.x + w_i.y w_o.y) + Cz_k w_i.z w_o.z)^n_k`
//! in the local shading frame. With a fixed normal a sample needs only
//! `cos_i`, `cos_o` and `cos_io = dot(w_i, w_o)`, since `w_i.x w_o.x + w_i.y w_o.y = cos_io - cos_i cos_o`.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::math::lm::LmParameters;
use crate::model::energy;
use crate::model::ggx;

/// One specular lobe: `max(0, cxy (x·x') + cz (z·z'))^n` per channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lobe {
    pub cxy: [f64; 3],
    pub cz: [f64; 3],
    pub n: [f64; 3],
}

/// A microfacet lobe (the `ggx` basis model, [`crate::model::ggx`]): Schlick F0 and
/// `α = roughness²` per channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GgxLobe {
    pub f0: [f64; 3],
    pub alpha: [f64; 3],
}

/// A basis BRDF as written in `materials.json`: a diffuse term and 1–3 Lafortune lobes
/// (model `lafortune`), or a diffuse term under one GGX lobe (model `ggx`, `lobes`
/// empty): `f_r = (1 − F) rho_d / π + F V D` ([`crate::model::ggx`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lafortune {
    pub rho_d: [f64; 3],
    pub lobes: Vec<Lobe>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ggx: Option<GgxLobe>,
}

pub use crate::model::geometry::SampleGeometry;

/// `max(0, base)^n`, with the clamp: a non-positive base contributes nothing; seen through
/// the sample's footprint ([`SampleGeometry::spread`]) when it has one ([`blurred_lobe`]).
#[inline]
pub fn lobe_value(cxy: f64, cz: f64, n: f64, g: &SampleGeometry) -> f64 {
    let tangential = g.cos_io - g.cos_i * g.cos_o;
    let base = cxy * tangential + cz * g.cos_i * g.cos_o;
    if base <= 0.0 {
        0.0
    } else if g.spread > 0.0 {
        blurred_lobe(cxy, cz, n, base, g).value
    } else {
        base.powf(n)
    }
}

/// A lobe averaged over a footprint's spread of normals, and what its derivatives need.
///
/// The lobe is `b^n = ρ^n cos^n θ'`, where `ρ = √(cxy² sin²θ_i + cz² cos²θ_i)` is the
/// largest base over `w_o` for this `w_i` and `θ'` the angle from the lobe's axis: near
/// its peak a Gaussian of per-axis variance `1/n` in `θ'`. Tilting the normal by `δ`
/// turns a mirror-like axis by `2δ` in the plane of incidence and `2δ cos θ_i` across it
/// (the sharp lobes the blur matters for are mirror-like), so a normal spread of variance
/// `σ²` spreads `θ'` by `s = 2σ² (1 + cos²θ_i)` per axis (the mean of the two). The
/// average is the Gaussian of variance `1/n + s` with the same integral:
/// `k ρ^n (b/ρ)^(n k)`, `k = 1 / (1 + n s)`. With `σ² = 0` it is `b^n`.
#[derive(Clone, Copy, Debug)]
pub struct BlurredLobe {
    /// The lobe `(cxy, cz, n)` and its positive base.
    pub cxy: f64,
    pub cz: f64,
    pub n: f64,
    pub base: f64,
    pub value: f64,
    /// `k`, `s`, `1 − k = n s k` (written so, without cancellation), `ln b`, `ln ρ`, `ρ²`.
    pub k: f64,
    pub s: f64,
    pub one_minus_k: f64,
    pub ln_base: f64,
    pub ln_rho: f64,
    pub rho2: f64,
}

/// [`BlurredLobe`] of a lobe with a positive `base` at geometry `g`: the value is
/// `k exp(n (k ln b + (1 − k) ln ρ))`.
#[inline]
pub fn blurred_lobe(cxy: f64, cz: f64, n: f64, base: f64, g: &SampleGeometry) -> BlurredLobe {
    let c2 = g.cos_i * g.cos_i;
    let s = 2.0 * g.spread * (1.0 + c2);
    let k = 1.0 / (1.0 + n * s);
    let one_minus_k = n * s * k;
    // ρ ≥ b in exact arithmetic; the floor keeps rounding from putting b above ρ.
    let rho2 = (cxy * cxy * (1.0 - c2) + cz * cz * c2).max(base * base);
    let ln_rho = 0.5 * rho2.ln();
    let ln_base = base.ln();
    BlurredLobe {
        cxy,
        cz,
        n,
        base,
        value: k * (n * (k * ln_base + one_minus_k * ln_rho)).exp(),
        k,
        s,
        one_minus_k,
        ln_base,
        ln_rho,
        rho2,
    }
}

impl BlurredLobe {
    /// The gradient by `(cxy, cz, n)` (of the lobe, not times `cos_i`) at `g`, the geometry
    /// it was made at.
    #[inline]
    pub fn gradient(&self, g: &SampleGeometry) -> [f64; 3] {
        let (b, cxy, cz, n, base) = (self, self.cxy, self.cz, self.n, self.base);
        let tangential = g.cos_io - g.cos_i * g.cos_o;
        let normal = g.cos_i * g.cos_o;
        let c2 = g.cos_i * g.cos_i;
        // d ln ρ / dcxy and / dcz (when ρ was floored at b these are the floor's, which only
        // rounding reaches).
        let dlr_x = cxy * (1.0 - c2) / b.rho2;
        let dlr_z = cz * c2 / b.rho2;
        [
            b.value * n * (b.one_minus_k * dlr_x + b.k * tangential / base),
            b.value * n * (b.one_minus_k * dlr_z + b.k * normal / base),
            // d k / d n = −s k², and 1 − k² = (1 − k)(1 + k).
            b.value * (-b.s * b.k + b.k * b.k * b.ln_base + b.one_minus_k * (1.0 + b.k) * b.ln_rho),
        ]
    }

    /// The derivatives by `cos_i` and `cos_o` with `cos_io` fixed, at `g`.
    #[inline]
    pub fn geometry_gradient(&self, g: &SampleGeometry) -> [f64; 2] {
        let (b, cxy, cz, n, base) = (self, self.cxy, self.cz, self.n, self.base);
        let db_dci = (cz - cxy) * g.cos_o;
        let db_dco = (cz - cxy) * g.cos_i;
        let dlr_dci = (cz * cz - cxy * cxy) * g.cos_i / b.rho2;
        let dk_dci = -n * b.k * b.k * 4.0 * g.spread * g.cos_i;
        let dln_dci = dk_dci / b.k
            + n * b.one_minus_k * dlr_dci
            + n * dk_dci * (b.ln_base - b.ln_rho)
            + n * b.k * db_dci / base;
        [b.value * dln_dci, b.value * n * b.k * db_dco / base]
    }
}

impl Lafortune {
    /// `f_r` of one channel.
    pub fn eval_channel(&self, channel: usize, g: &SampleGeometry) -> f64 {
        if let Some(lobe) = &self.ggx {
            let (f0, alpha) = (lobe.f0[channel], lobe.alpha[channel]);
            return ggx::ggx_value(self.rho_d[channel], f0, alpha, g);
        }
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
            ggx: None,
        }
    }

    /// All parameters finite.
    pub fn is_finite(&self) -> bool {
        self.rho_d.iter().all(|v| v.is_finite())
            && self
                .ggx
                .iter()
                .all(|l| l.f0.iter().chain(l.alpha.iter()).all(|v| v.is_finite()))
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

/// `materials.json`'s model name of a basis: `ggx` when its BRDFs carry GGX lobes, else
/// `lafortune`.
pub fn model_name(clusters: &[Lafortune]) -> &'static str {
    if clusters.iter().any(|c| c.ggx.is_some()) {
        BasisModel::Ggx.name()
    } else {
        BasisModel::Lafortune.name()
    }
}

impl MaterialsFile {
    pub fn new(clusters: Vec<Lafortune>) -> Self {
        MaterialsFile {
            model: model_name(&clusters).to_string(),
            clusters,
        }
    }

    /// The model key and the clusters agree: `lafortune` clusters have no `ggx` lobe,
    /// `ggx` clusters one and no Lafortune lobes; and there is at least one cluster.
    pub fn check_model(&self) -> Result<(), String> {
        let ggx = match self.model.as_str() {
            "lafortune" => false,
            "ggx" => true,
            other => {
                return Err(format!(
                    "model {other:?} is neither \"lafortune\" nor \"ggx\""
                ))
            }
        };
        if self.clusters.is_empty() {
            return Err("has no clusters".into());
        }
        for (k, c) in self.clusters.iter().enumerate() {
            if c.ggx.is_some() != ggx || (ggx && !c.lobes.is_empty()) {
                return Err(format!(
                    "cluster {k} does not have the form of model {:?}",
                    self.model
                ));
            }
        }
        Ok(())
    }
}

/// The form of a fit's basis BRDFs (`fit --model`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BasisModel {
    /// Diffuse plus 1–3 Lafortune lobes (SPEC section 2).
    #[default]
    Lafortune,
    /// Diffuse under one GGX lobe with Schlick Fresnel ([`crate::model::ggx`]).
    Ggx,
}

impl BasisModel {
    pub fn name(self) -> &'static str {
        match self {
            BasisModel::Lafortune => "lafortune",
            BasisModel::Ggx => "ggx",
        }
    }
}

// ---------------------------------------------------------------------------------------
// Parameters as the fit sees them: every parameter is per channel and the error sums over
// channels, so a K-lobe fit is three independent problems of 1 + 3K parameters each.

/// Most lobes a fit may use.
pub const MAX_LOBES: usize = 3;

/// Most parameters of one channel: rho_d, then (cxy, cz, n) per lobe.
pub const MAX_PARAMS: usize = 1 + 3 * MAX_LOBES;
const _: () = assert!(MAX_PARAMS <= crate::math::lm::MAX_PARAMS);

/// The exponent is kept in this range during the fit: below 1 a lobe is no longer a
/// lobe, above 10000 it is a mirror the photographs cannot resolve.
pub const EXPONENT_RANGE: (f64, f64) = (1.0, 10000.0);

/// The largest value a lobe may reach anywhere on the hemisphere. Photographs sample a
/// few direction pairs: without this, LM could grow a lobe whose peak sits where no
/// sample looks (a fit with `cz = 2.6`, `n = 8759` peaked above f64's range and made the
/// BRDF error infinite). A mirror-like lobe of unit albedo (n = 10⁴) peaks near
/// 1.6·10³, so 10⁶ bounds only what no material does.
pub const MAX_LOBE_PEAK: f64 = 1e6;

/// One channel's parameters: `[rho_d, cxy_1, cz_1, n_1, cxy_2, ...]`, or with `ggx`
/// (then `lobes` is 0) `[rho_d, f0, α]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChannelParams {
    pub lobes: usize,
    pub p: [f64; MAX_PARAMS],
    pub ggx: bool,
}

impl ChannelParams {
    /// A Lafortune channel.
    pub fn lafortune(lobes: usize, p: [f64; MAX_PARAMS]) -> Self {
        ChannelParams {
            lobes,
            p,
            ggx: false,
        }
    }

    /// A GGX channel `[rho_d, f0, α]`.
    pub fn ggx(rho_d: f64, f0: f64, alpha: f64) -> Self {
        let mut p = [0.0; MAX_PARAMS];
        p[..3].copy_from_slice(&[rho_d, f0, alpha]);
        ChannelParams {
            lobes: 0,
            p,
            ggx: true,
        }
    }

    pub fn count(&self) -> usize {
        if self.ggx {
            3
        } else {
            1 + 3 * self.lobes
        }
    }

    /// The shader variant that evaluates this channel: the lobe count, or
    /// `MAX_LOBES + 1` for the GGX model.
    pub fn variant(&self) -> usize {
        if self.ggx {
            MAX_LOBES + 1
        } else {
            self.lobes
        }
    }

    /// Lower and upper bound of parameter `i` (box constraints, as in Gpufit). `cz ≥ 0`:
    /// every lobe form of Lafortune et al. (1997) — forward, off-specular, retro-reflective,
    /// non-Lambertian diffuse — has a non-negative `Cz`; a negative one points the lobe
    /// below the horizon, where it can only grow at grazing angles no photograph sees.
    pub fn bounds(&self, i: usize) -> (f64, f64) {
        if self.ggx {
            // f0 ≤ 1: a Fresnel reflectance; rho_d's upper limit is the energy constraint.
            return match i {
                0 => (0.0, f64::INFINITY),
                1 => (0.0, 1.0),
                _ => ggx::ALPHA_RANGE,
            };
        }
        match i {
            0 => (0.0, f64::INFINITY),
            i if i % 3 == 0 => EXPONENT_RANGE,
            i if i % 3 == 2 => (0.0, f64::INFINITY),
            _ => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }

    /// Project onto the box.
    pub fn clamp(&mut self) {
        for i in 0..self.count() {
            let (lo, hi) = self.bounds(i);
            self.p[i] = self.p[i].clamp(lo, hi);
        }
    }

    pub fn is_finite(&self) -> bool {
        self.p[..self.count()].iter().all(|v| v.is_finite())
    }

    /// Whether every lobe's peak stays within [`MAX_LOBE_PEAK`]. A lobe's base
    /// `cxy (u_x v_x + u_y v_y) + cz u_z v_z` is at most `max(|cxy|, |cz|)` over the
    /// hemisphere (reached at a mirror pair), so its peak is at most that to the `n`.
    pub fn peak_is_bounded(&self) -> bool {
        (0..self.lobes).all(|k| {
            let (cxy, cz, n) = (self.p[1 + 3 * k], self.p[2 + 3 * k], self.p[3 + 3 * k]);
            n * cxy.abs().max(cz.abs()).ln() <= MAX_LOBE_PEAK.ln()
        })
    }

    /// The lobes as `(cxy, cz, n)`.
    fn lobe_triples(&self) -> ([(f64, f64, f64); MAX_LOBES], usize) {
        let mut out = [(0.0, 0.0, 0.0); MAX_LOBES];
        for (k, slot) in out.iter_mut().enumerate().take(self.lobes) {
            *slot = (self.p[1 + 3 * k], self.p[2 + 3 * k], self.p[3 + 3 * k]);
        }
        (out, self.lobes)
    }

    /// The largest directional albedo of this channel over all incident directions.
    pub fn max_albedo(&self) -> f64 {
        if self.ggx {
            return ggx::ggx_max_albedo(self.p[0], self.p[1], self.p[2]);
        }
        let (lobes, k) = self.lobe_triples();
        energy::max_channel_albedo(self.p[0], &lobes[..k]).0
    }

    /// Physically plausible: in the box, peak bounded, and energy-conserving (directional
    /// albedo at most [`energy::MAX_ALBEDO`] for every incident direction).
    pub fn is_admissible(&self) -> bool {
        self.in_box() && self.peak_is_bounded() && self.conserves_energy()
    }

    /// Directional albedo at most [`energy::MAX_ALBEDO`] for every incident direction.
    pub fn conserves_energy(&self) -> bool {
        if self.ggx {
            return self.p[0] <= ggx::max_rho_d(self.p[1], self.p[2], energy::MAX_ALBEDO);
        }
        let (lobes, k) = self.lobe_triples();
        energy::conserves_energy(self.p[0], &lobes[..k])
    }

    /// Bring the channel inside the admissible set: the exact scaling of
    /// [`energy::conserve_energy`] (the lobes' shapes and exponents kept). Returns whether
    /// the channel conserves energy now.
    pub fn make_admissible(&mut self) -> bool {
        if self.ggx {
            // The albedo is linear in rho_d and the lobe alone conserves energy.
            let limit = ggx::max_rho_d(self.p[1], self.p[2], energy::ALBEDO_TARGET);
            if self.p[0] > limit {
                self.p[0] = limit;
            }
            return self.p.iter().all(|v| v.is_finite());
        }
        let (mut lobes, k) = self.lobe_triples();
        let mut rho_d = self.p[0];
        let mut conserved = energy::conserve_energy(&mut rho_d, &mut lobes[..k]);
        if conserved.is_none() {
            // A lobe whose albedo overflows f64 (cz 1.8 at n 1973 did, on a relief scan)
            // leaves the energy map nothing finite to scale by: such lobes first come down
            // to MAX_LOBE_PEAK (just inside, so rounding cannot leave them outside), their
            // shape and exponent kept, and the map runs again.
            (lobes, _) = self.lobe_triples();
            rho_d = self.p[0];
            for (cxy, cz, n) in lobes[..k].iter_mut() {
                let c = cxy.abs().max(cz.abs());
                if *n > 0.0 && c > 0.0 && *n * c.ln() > MAX_LOBE_PEAK.ln() {
                    let s = ((MAX_LOBE_PEAK.ln() - 1e-9) / *n).exp() / c;
                    *cxy *= s;
                    *cz *= s;
                }
            }
            conserved = energy::conserve_energy(&mut rho_d, &mut lobes[..k]);
        }
        match conserved {
            Some(_) => {
                self.p[0] = rho_d;
                for (i, &(cxy, cz, _)) in lobes[..k].iter().enumerate() {
                    self.p[1 + 3 * i] = cxy;
                    self.p[2 + 3 * i] = cz;
                }
                true
            }
            None => false,
        }
    }

    fn in_box(&self) -> bool {
        (0..self.count()).all(|i| {
            let (lo, hi) = self.bounds(i);
            self.p[i] >= lo && self.p[i] <= hi
        })
    }
}

impl Lafortune {
    /// Whether this BRDF is one a fit can produce, so rendering it gives non-negative
    /// radiance: every number finite, `rho_d >= 0`, exponents within
    /// [`EXPONENT_RANGE`]. (A lobe may still overflow at some angle; the renderer's
    /// output is checked too: EXR writes refuse non-finite values.)
    pub fn check_physical(&self) -> Result<(), String> {
        if !self.is_finite() {
            return Err("has a non-finite parameter".into());
        }
        if let Some(v) = self.rho_d.iter().find(|v| **v < 0.0) {
            return Err(format!("has a negative rho_d ({v})"));
        }
        if let Some(lobe) = &self.ggx {
            if !self.lobes.is_empty() {
                return Err("has both Lafortune lobes and a GGX lobe".into());
            }
            if let Some(f0) = lobe.f0.iter().find(|v| !(0.0..=1.0).contains(*v)) {
                return Err(format!("has a GGX f0 = {f0:?} outside [0, 1]"));
            }
            let (lo, hi) = ggx::ALPHA_RANGE;
            if let Some(a) = lobe.alpha.iter().find(|a| !(lo..=hi).contains(*a)) {
                return Err(format!("has a GGX alpha = {a:?} outside [{lo}, {hi}]"));
            }
        }
        let (lo, hi) = EXPONENT_RANGE;
        for lobe in &self.lobes {
            if let Some(n) = lobe.n.iter().find(|n| !(lo..=hi).contains(*n)) {
                return Err(format!(
                    "has a lobe exponent n = {n:?} outside [{lo}, {hi}]"
                ));
            }
        }
        Ok(())
    }

    /// Channel `c` as fit parameters.
    pub fn channel(&self, c: usize) -> ChannelParams {
        if let Some(lobe) = &self.ggx {
            return ChannelParams::ggx(self.rho_d[c], lobe.f0[c], lobe.alpha[c]);
        }
        let mut p = [0.0; MAX_PARAMS];
        p[0] = self.rho_d[c];
        for (k, lobe) in self.lobes.iter().enumerate().take(MAX_LOBES) {
            p[1 + 3 * k] = lobe.cxy[c];
            p[2 + 3 * k] = lobe.cz[c];
            p[3 + 3 * k] = lobe.n[c];
        }
        ChannelParams::lafortune(self.lobes.len().min(MAX_LOBES), p)
    }

    /// Per channel, the largest directional albedo over all incident directions.
    pub fn max_albedo(&self) -> [f64; 3] {
        [0, 1, 2].map(|c| self.channel(c).max_albedo())
    }

    /// Every channel physically plausible ([`ChannelParams::is_admissible`]).
    pub fn is_admissible(&self) -> bool {
        self.lobes.len() <= MAX_LOBES
            && (self.ggx.is_none() || self.lobes.is_empty())
            && (0..3).all(|c| self.channel(c).is_admissible())
    }

    /// Assemble from three channels of the same model and lobe count.
    pub fn from_channels(ch: &[ChannelParams; 3]) -> Lafortune {
        if ch[0].ggx {
            return Lafortune {
                rho_d: [ch[0].p[0], ch[1].p[0], ch[2].p[0]],
                lobes: Vec::new(),
                ggx: Some(GgxLobe {
                    f0: [0, 1, 2].map(|c| ch[c].p[1]),
                    alpha: [0, 1, 2].map(|c| ch[c].p[2]),
                }),
            };
        }
        let lobes = ch[0].lobes;
        Lafortune {
            rho_d: [ch[0].p[0], ch[1].p[0], ch[2].p[0]],
            lobes: (0..lobes)
                .map(|k| Lobe {
                    cxy: [0, 1, 2].map(|c| ch[c].p[1 + 3 * k]),
                    cz: [0, 1, 2].map(|c| ch[c].p[2 + 3 * k]),
                    n: [0, 1, 2].map(|c| ch[c].p[3 + 3 * k]),
                })
                .collect(),
            ggx: None,
        }
    }
}

/// The model of one sample and channel, `f_r cos_i`, and its gradient with respect to
/// the channel's parameters (written into `grad[..params.count()]`).
///
/// Where a lobe's base `b = cxy (cos_io - cos_i cos_o) + cz cos_i cos_o` is not positive
/// the lobe is clamped to zero and so is its gradient (the subgradient of `max(0, b)^n`).
#[inline]
pub fn model_and_gradient(
    params: &ChannelParams,
    g: &SampleGeometry,
    grad: &mut [f64; MAX_PARAMS],
) -> f64 {
    if params.ggx {
        let mut three = [0.0; 3];
        let p = &params.p;
        let f = ggx::ggx_model_and_gradient(p[0], p[1], p[2], g, &mut three);
        grad[..3].copy_from_slice(&three);
        return f;
    }
    let tangential = g.cos_io - g.cos_i * g.cos_o;
    let normal = g.cos_i * g.cos_o;
    let p = &params.p;
    let mut f = p[0] / PI;
    grad[0] = g.cos_i / PI;
    for k in 0..params.lobes {
        let (cxy, cz, n) = (p[1 + 3 * k], p[2 + 3 * k], p[3 + 3 * k]);
        let base = cxy * tangential + cz * normal;
        if base > 0.0 && g.spread > 0.0 {
            let b = blurred_lobe(cxy, cz, n, base, g);
            let d = b.gradient(g);
            f += b.value;
            grad[1 + 3 * k] = g.cos_i * d[0];
            grad[2 + 3 * k] = g.cos_i * d[1];
            grad[3 + 3 * k] = g.cos_i * d[2];
        } else if base > 0.0 {
            // One logarithm serves the value b^n = exp(n ln b) and its n-derivative.
            let ln_base = base.ln();
            let lobe = (n * ln_base).exp();
            // d/dC: n b^(n-1) * db/dC, with b^(n-1) = lobe / b.
            let dlobe_dbase = n * lobe / base;
            f += lobe;
            grad[1 + 3 * k] = g.cos_i * dlobe_dbase * tangential;
            grad[2 + 3 * k] = g.cos_i * dlobe_dbase * normal;
            grad[3 + 3 * k] = g.cos_i * lobe * ln_base;
        } else {
            grad[1 + 3 * k] = 0.0;
            grad[2 + 3 * k] = 0.0;
            grad[3 + 3 * k] = 0.0;
        }
    }
    f * g.cos_i
}

/// `f_r cos_i` of one channel (no gradient).
#[inline]
pub fn model(params: &ChannelParams, g: &SampleGeometry) -> f64 {
    if params.ggx {
        let p = &params.p;
        return g.cos_i * ggx::ggx_value(p[0], p[1], p[2], g);
    }
    let tangential = g.cos_io - g.cos_i * g.cos_o;
    let normal = g.cos_i * g.cos_o;
    let p = &params.p;
    let mut f = p[0] / PI;
    for k in 0..params.lobes {
        let base = p[1 + 3 * k] * tangential + p[2 + 3 * k] * normal;
        if base > 0.0 && g.spread > 0.0 {
            f += blurred_lobe(p[1 + 3 * k], p[2 + 3 * k], p[3 + 3 * k], base, g).value;
        } else if base > 0.0 {
            f += base.powf(p[3 + 3 * k]);
        }
    }
    f * g.cos_i
}

/// A cluster's BRDF as the fit sees it: three channels of parameters.
pub type ClusterParams = [ChannelParams; 3];

impl LmParameters for ChannelParams {
    fn count(&self) -> usize {
        ChannelParams::count(self)
    }
    fn values(&self) -> &[f64] {
        &self.p
    }
    fn values_mut(&mut self) -> &mut [f64] {
        &mut self.p
    }
    fn bounds(&self, i: usize) -> (f64, f64) {
        ChannelParams::bounds(self, i)
    }
    fn is_admissible(&self) -> bool {
        ChannelParams::is_admissible(self)
    }
    fn make_admissible(&mut self) {
        ChannelParams::make_admissible(self);
    }
    fn is_admissible_relaxed(&self) -> bool {
        self.peak_is_bounded()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::geometry::random_geometry_with_spread;

    #[test]
    fn clamp_zeroes_negative_base_and_mirror_peak_is_c_pow_n() {
        let m = Lafortune {
            rho_d: [0.0; 3],
            lobes: vec![Lobe {
                cxy: [-1.1; 3],
                cz: [1.1; 3],
                n: [10.0; 3],
            }],
            ggx: None,
        };
        // Mirror configuration: w_o = reflect(w_i), the base is C (sin^2 + cos^2) = C.
        let (s, c) = (0.6f64, 0.8f64);
        let g = SampleGeometry::from_local([s, 0.0, c], [-s, 0.0, c]);
        assert!((m.eval_channel(0, &g) - 1.1f64.powf(10.0)).abs() < 1e-9);
        // Retro configuration: w_o = w_i, base = -1.1 s^2 + 1.1 c^2 > 0 here; flip to make it negative.
        let g = SampleGeometry::from_local([c, 0.0, s], [c, 0.0, s]);
        assert_eq!(m.eval_channel(0, &g), 0.0);
    }

    fn random_params(rng: &mut impl rand::Rng, lobes: usize) -> ChannelParams {
        let mut p = [0.0; MAX_PARAMS];
        p[0] = rng.random_range(0.0..1.0);
        for k in 0..lobes {
            let c: f64 = rng.random_range(0.7..1.3);
            p[1 + 3 * k] = -c * rng.random_range(0.8..1.2);
            p[2 + 3 * k] = c * rng.random_range(0.8..1.2);
            p[3 + 3 * k] = rng.random_range(1.5..80.0);
        }
        ChannelParams::lafortune(lobes, p)
    }

    /// The blurred lobe against the lobe averaged over Gaussian tilts of the normal
    /// (variance σ² per axis, a 41² grid over ±4σ): a sharp mirror-like lobe at its peak
    /// and off it, in and across the plane of incidence. The blur must take away most of
    /// the unblurred lobe's error there.
    #[test]
    fn blurred_lobe_is_the_lobe_averaged_over_the_footprint() {
        let (cxy, cz, n) = (-1.02, 1.0, 90.0);
        let sigma2: f64 = 0.0004;
        let sigma = sigma2.sqrt();
        let mut worst = 0.0f64;
        for theta_i in [0.2f64, 0.6, 1.0] {
            let wi = [theta_i.sin(), 0.0, theta_i.cos()];
            let peak_g = SampleGeometry::from_angles(theta_i, theta_i, PI);
            let peak = lobe_value(cxy, cz, n, &peak_g);
            for (d_theta, d_phi) in [
                (0.0, 0.0),
                (0.04, 0.0),
                (0.0, 0.06),
                (0.1, 0.0),
                (-0.07, 0.05),
            ] {
                let (t, p) = (theta_i + d_theta, PI + d_phi);
                let wo = [t.sin() * p.cos(), t.sin() * p.sin(), t.cos()];
                let g = SampleGeometry::from_local(wi, wo);
                let (mut sum, mut weight) = (0.0, 0.0);
                for i in -20..=20 {
                    for j in -20..=20 {
                        let (a, b) = (i as f64 * 0.2 * sigma, j as f64 * 0.2 * sigma);
                        let w = (-(a * a + b * b) / (2.0 * sigma2)).exp();
                        let l = (a * a + b * b + 1.0).sqrt();
                        let tilted =
                            SampleGeometry::from_directions([a / l, b / l, 1.0 / l], wi, wo);
                        sum += w * lobe_value(cxy, cz, n, &tilted);
                        weight += w;
                    }
                }
                let average = sum / weight;
                let blurred = lobe_value(cxy, cz, n, &g.with_spread(sigma2));
                let sharp = lobe_value(cxy, cz, n, &g);
                let error = (blurred - average).abs() / peak;
                worst = worst.max(error);
                // Everywhere within 2.5% of the peak (the isotropic mean of the in-plane
                // and across-plane spreads is least exact off the peak in the plane at
                // oblique incidence); at the peak a tenth of the unblurred lobe's error.
                let at_peak = d_theta == 0.0 && d_phi == 0.0;
                assert!(
                    error <= 0.025
                        && (!at_peak || (blurred - average).abs() <= 0.1 * (sharp - average).abs()),
                    "θ_i {theta_i} offset ({d_theta}, {d_phi}): blurred {blurred} average {average} sharp {sharp} (peak {peak})"
                );
            }
        }
        eprintln!("worst blurred-lobe error {:.2}% of the peak", 100.0 * worst);
    }

    /// The analytic gradient against central differences, relative 1e-5, for 1–3 lobes.
    #[test]
    fn jacobian_matches_finite_differences() {
        use rand::SeedableRng;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let mut checked = [0usize; 4];
        for lobes in 1..=MAX_LOBES {
            for _ in 0..300 {
                let params = random_params(&mut rng, lobes);
                let g = random_geometry_with_spread(&mut rng);
                let mut grad = [0.0; MAX_PARAMS];
                let f = model_and_gradient(&params, &g, &mut grad);
                assert!((f - model(&params, &g)).abs() <= 1e-14 * f.abs().max(1.0));
                for i in 0..params.count() {
                    let h = 1e-6 * params.p[i].abs().max(1e-3);
                    let (mut up, mut down) = (params, params);
                    up.p[i] += h;
                    down.p[i] -= h;
                    let (fu, fd) = (model(&up, &g), model(&down, &g));
                    // Skip points where the step crosses the clamp's kink.
                    let base = |q: &ChannelParams| {
                        let k = (i - 1) / 3;
                        q.p[1 + 3 * k] * (g.cos_io - g.cos_i * g.cos_o)
                            + q.p[2 + 3 * k] * g.cos_i * g.cos_o
                    };
                    if i > 0 && (base(&up) > 0.0) != (base(&down) > 0.0) {
                        continue;
                    }
                    let numeric = (fu - fd) / (2.0 * h);
                    let scale = numeric.abs().max(grad[i].abs());
                    // Central differences cannot resolve less than the rounding of f over h.
                    let floor = 4.0 * f64::EPSILON * f.abs().max(1e-300) / h;
                    if scale < 1e3 * floor {
                        continue;
                    }
                    assert!(
                        (numeric - grad[i]).abs() <= 1e-5 * scale + floor,
                        "lobes {lobes} param {i}: analytic {} numeric {numeric} at {params:?} {g:?}",
                        grad[i]
                    );
                    if grad[i] != 0.0 {
                        checked[lobes] += 1;
                    }
                }
            }
        }
        assert!(
            checked[1] > 500 && checked[2] > 800 && checked[3] > 1000,
            "{checked:?}"
        );
    }

    #[test]
    fn channels_round_trip() {
        let m = crate::lab::synth::scenes::basis_materials()[2].clone();
        let ch = [m.channel(0), m.channel(1), m.channel(2)];
        assert_eq!(Lafortune::from_channels(&ch), m);
    }

    /// `materials.json` round-trips in both models, and a model key that does not match
    /// its clusters is refused with the cluster named.
    #[test]
    fn materials_files_of_both_models_round_trip_and_mismatches_are_named() {
        let ggx = Lafortune {
            rho_d: [0.1, 0.2, 0.3],
            lobes: vec![],
            ggx: Some(GgxLobe {
                f0: [0.04; 3],
                alpha: [0.2; 3],
            }),
        };
        let laf = crate::lab::synth::scenes::basis_materials()[1].clone();
        for clusters in [vec![ggx.clone()], vec![laf.clone()]] {
            let file = MaterialsFile::new(clusters.clone());
            assert_eq!(file.model, model_name(&clusters));
            let text = serde_json::to_string(&file).unwrap();
            let back: MaterialsFile = serde_json::from_str(&text).unwrap();
            assert_eq!(back.clusters, clusters);
            back.check_model().unwrap();
        }
        assert!(serde_json::to_string(&laf).unwrap().find("ggx").is_none());
        let mixed = MaterialsFile {
            model: "ggx".into(),
            clusters: vec![ggx, laf],
        };
        let e = mixed.check_model().unwrap_err();
        assert!(e.contains("cluster 1"), "{e}");
        let other = MaterialsFile {
            model: "phong".into(),
            clusters: mixed.clusters.clone(),
        };
        assert!(other.check_model().unwrap_err().contains("phong"));
    }

    #[test]
    fn diffuse_term_is_albedo_over_pi() {
        let m = Lafortune::lambertian([0.5, 0.25, 1.0]);
        let g = SampleGeometry::from_local([0.0, 0.0, 1.0], [0.6, 0.0, 0.8]);
        let f = m.eval(&g);
        assert!((f[0] - 0.5 / PI).abs() < 1e-15 && (f[2] - 1.0 / PI).abs() < 1e-15);
    }

    /// A channel one clustering of a Mitsuba relief scan ended with: its lobe's peak
    /// (1.7955^1973) and albedo overflow f64. It used to stay outside the admissible set
    /// (the energy map had no finite albedo to scale), and the fit refused to write.
    #[test]
    fn a_lobe_whose_albedo_overflows_is_brought_inside_keeping_its_shape() {
        let mut p = [0.0; MAX_PARAMS];
        p[..4].copy_from_slice(&[0.1703, -0.061, 1.7955, 1972.806]);
        let mut ch = ChannelParams::lafortune(1, p);
        assert!(!ch.is_admissible());
        assert!(!ch.max_albedo().is_finite());
        assert!(ch.make_admissible());
        assert!(ch.is_admissible(), "{ch:?}");
        let a = ch.max_albedo();
        assert!(a.is_finite() && a <= energy::MAX_ALBEDO, "{a}");
        // Shape and exponent kept: cxy : cz and n as they were.
        assert!(
            (ch.p[1] / ch.p[2] - (-0.061 / 1.7955)).abs() < 1e-12,
            "{ch:?}"
        );
        assert_eq!(ch.p[3], 1972.806);
        // An admissible channel is left exactly as it is.
        let mut fine = ChannelParams::lafortune(1, {
            let mut q = [0.0; MAX_PARAMS];
            q[..4].copy_from_slice(&[0.3, -0.5, 0.5, 10.0]);
            q
        });
        let before = fine;
        assert!(fine.make_admissible());
        assert_eq!(fine, before);
    }
}
