//! A basis BRDF whose lobe shapes are shared across the colour channels.
//!
//! Fitted per channel, a basis BRDF has its own exponent and lobe direction in red, green
//! and blue. Most materials have one shape and a colour: a plastic's highlight is as sharp
//! in every channel, and the glTF model has one roughness. [`SharedParams`] is that
//! family as one LM problem over all three channels:
//!
//! * GGX: `[rho_d r, g, b, f0 r, g, b, α]` (7 parameters, against 9 per channel);
//! * Lafortune with `L` lobes: `[rho_d r, g, b]`, then per lobe
//!   `[r, n, cz_r, cz_g, cz_b]` with each channel's `cxy = r · cz` (3 + 5L, against
//!   3 + 9L): the lobe's direction (`cxy : cz`) and exponent are shared, its magnitude is
//!   per channel.
//!
//! A problem's normal equations come from the per-channel ones by the chain rule
//! (`JᵀJ = Σ_c G_cᵀ (J_cᵀJ_c) G_c`, `G_c = ∂p_c/∂θ`), so every backend kernel serves both.
//! A shared BRDF is admissible when each of its channels is.

use crate::math::lm::{LmParameters, NormalEquations, MAX_PARAMS};
use crate::model::ggx;
use crate::model::lafortune::{
    ChannelParams, ClusterParams, EXPONENT_RANGE, MAX_PARAMS as CHANNEL,
};

/// The three channels of one basis BRDF with shared lobe shapes (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SharedParams {
    pub ggx: bool,
    /// Lafortune lobes (0 for GGX).
    pub lobes: usize,
    pub p: [f64; MAX_PARAMS],
}

impl SharedParams {
    /// The nearest shared BRDF to per-channel parameters: each lobe's exponent is the
    /// channels' mean and its direction the `cz`-weighted mean `cxy / cz`; GGX's α the
    /// channels' mean. Magnitudes and diffuse parts stay per channel.
    pub fn from_channels(c: &ClusterParams) -> SharedParams {
        let mut p = [0.0; MAX_PARAMS];
        for ch in 0..3 {
            p[ch] = c[ch].p[0];
        }
        if c[0].ggx {
            for ch in 0..3 {
                p[3 + ch] = c[ch].p[1];
            }
            p[6] = (c[0].p[2] + c[1].p[2] + c[2].p[2]) / 3.0;
            let mut s = SharedParams {
                ggx: true,
                lobes: 0,
                p,
            };
            s.clamp();
            return s;
        }
        let lobes = c[0].lobes;
        for k in 0..lobes {
            let o = 3 + 5 * k;
            let cz_sum: f64 = (0..3).map(|ch| c[ch].p[2 + 3 * k]).sum();
            let cxy_sum: f64 = (0..3).map(|ch| c[ch].p[1 + 3 * k]).sum();
            p[o] = if cz_sum > 0.0 { cxy_sum / cz_sum } else { -1.0 };
            p[o + 1] = (0..3).map(|ch| c[ch].p[3 + 3 * k]).sum::<f64>() / 3.0;
            for ch in 0..3 {
                p[o + 2 + ch] = c[ch].p[2 + 3 * k];
            }
        }
        let mut s = SharedParams {
            ggx: false,
            lobes,
            p,
        };
        s.clamp();
        s
    }

    /// The per-channel parameters this stands for.
    pub fn channels(&self) -> ClusterParams {
        [0, 1, 2].map(|ch| {
            if self.ggx {
                return ChannelParams::ggx(self.p[ch], self.p[3 + ch], self.p[6]);
            }
            let mut q = [0.0; CHANNEL];
            q[0] = self.p[ch];
            for k in 0..self.lobes {
                let o = 3 + 5 * k;
                let cz = self.p[o + 2 + ch];
                q[1 + 3 * k] = self.p[o] * cz;
                q[2 + 3 * k] = cz;
                q[3 + 3 * k] = self.p[o + 1];
            }
            ChannelParams::lafortune(self.lobes, q)
        })
    }

    /// `G_c = ∂p_c/∂θ`: channel `ch`'s parameters by these, row-major
    /// (`[channel parameter][shared parameter]`).
    fn channel_jacobian(&self, ch: usize) -> [[f64; MAX_PARAMS]; CHANNEL] {
        let mut g = [[0.0; MAX_PARAMS]; CHANNEL];
        g[0][ch] = 1.0;
        if self.ggx {
            g[1][3 + ch] = 1.0;
            g[2][6] = 1.0;
            return g;
        }
        for k in 0..self.lobes {
            let o = 3 + 5 * k;
            let (r, cz) = (self.p[o], self.p[o + 2 + ch]);
            g[1 + 3 * k][o] = cz;
            g[1 + 3 * k][o + 2 + ch] = r;
            g[2 + 3 * k][o + 2 + ch] = 1.0;
            g[3 + 3 * k][o + 1] = 1.0;
        }
        g
    }

    /// The normal equations of this problem from those of its three channels (evaluated
    /// at [`SharedParams::channels`]).
    pub fn chain(&self, per_channel: &[NormalEquations; 3]) -> NormalEquations {
        let n = self.count();
        let mut out = NormalEquations::default();
        for (ch, ne) in per_channel.iter().enumerate() {
            let m = if self.ggx { 3 } else { 1 + 3 * self.lobes };
            let g = self.channel_jacobian(ch);
            out.cost += ne.cost;
            out.samples += ne.samples;
            for a in 0..n {
                for i in 0..m {
                    out.jtr[a] += g[i][a] * ne.jtr[i];
                }
            }
            // (J G)ᵀ(J G) = Gᵀ H G; H is small (at most 10x10).
            let mut hg = [[0.0; MAX_PARAMS]; CHANNEL];
            for i in 0..m {
                for b in 0..n {
                    hg[i][b] = (0..m).map(|j| ne.jtj[i][j] * g[j][b]).sum();
                }
            }
            for a in 0..n {
                for b in 0..n {
                    out.jtj[a][b] += (0..m).map(|i| g[i][a] * hg[i][b]).sum::<f64>();
                }
            }
        }
        out
    }
}

impl LmParameters for SharedParams {
    fn count(&self) -> usize {
        if self.ggx {
            7
        } else {
            3 + 5 * self.lobes
        }
    }
    fn values(&self) -> &[f64] {
        &self.p
    }
    fn values_mut(&mut self) -> &mut [f64] {
        &mut self.p
    }
    fn bounds(&self, i: usize) -> (f64, f64) {
        if i < 3 {
            return (0.0, f64::INFINITY);
        }
        if self.ggx {
            return if i < 6 { (0.0, 1.0) } else { ggx::ALPHA_RANGE };
        }
        match (i - 3) % 5 {
            0 => (f64::NEG_INFINITY, f64::INFINITY),
            1 => EXPONENT_RANGE,
            _ => (0.0, f64::INFINITY),
        }
    }
    fn is_admissible(&self) -> bool {
        (0..self.count()).all(|i| {
            let (lo, hi) = self.bounds(i);
            (lo..=hi).contains(&self.p[i])
        }) && self.channels().iter().all(|c| c.is_admissible())
    }
    /// Each channel scaled into the set as [`ChannelParams::make_admissible`] does: that
    /// scaling keeps a lobe's `cxy : cz` and exponent, so the result is still shared.
    fn make_admissible(&mut self) {
        let mut channels = self.channels();
        for c in &mut channels {
            c.make_admissible();
        }
        for ch in 0..3 {
            self.p[ch] = channels[ch].p[0];
            if self.ggx {
                continue;
            }
            for k in 0..self.lobes {
                self.p[3 + 5 * k + 2 + ch] = channels[ch].p[2 + 3 * k];
            }
        }
    }
    fn is_admissible_relaxed(&self) -> bool {
        self.channels().iter().all(|c| c.peak_is_bounded())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::lm::LmParameters;
    use crate::model::geometry::random_geometry_with_spread;
    use crate::model::lafortune::{model_and_gradient, SampleGeometry};
    use rand::{Rng, SeedableRng};

    /// Per-channel normal equations of `(geometry, targets)` at `c`.
    fn per_channel(c: &ClusterParams, data: &[(SampleGeometry, [f64; 3])]) -> [NormalEquations; 3] {
        let mut out = [NormalEquations::default(); 3];
        let mut grad = [0.0; CHANNEL];
        for (g, r) in data {
            for ch in 0..3 {
                let e = model_and_gradient(&c[ch], g, &mut grad) - r[ch];
                let ne = &mut out[ch];
                ne.cost += e * e;
                ne.samples += 1;
                for i in 0..c[ch].count() {
                    ne.jtr[i] += grad[i] * e;
                    for j in 0..c[ch].count() {
                        ne.jtj[i][j] += grad[i] * grad[j];
                    }
                }
            }
        }
        out
    }

    fn data(seed: u64) -> Vec<(SampleGeometry, [f64; 3])> {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        (0..200)
            .map(|_| {
                let g = random_geometry_with_spread(&mut rng);
                (g, [rng.random::<f64>(), rng.random(), rng.random()])
            })
            .collect()
    }

    #[test]
    fn chained_gradients_match_finite_differences_of_the_joint_cost() {
        let samples = data(7);
        let lafortune = SharedParams {
            ggx: false,
            lobes: 2,
            p: {
                let mut p = [0.0; MAX_PARAMS];
                p[..13].copy_from_slice(&[
                    0.3, 0.2, 0.1, -0.9, 12.0, 0.8, 0.9, 1.0, 0.2, 3.0, 0.5, 0.4, 0.3,
                ]);
                p
            },
        };
        let mut ggx_p = [0.0; MAX_PARAMS];
        ggx_p[..7].copy_from_slice(&[0.3, 0.2, 0.1, 0.05, 0.06, 0.9, 0.2]);
        let ggx = SharedParams {
            ggx: true,
            lobes: 0,
            p: ggx_p,
        };
        for s in [lafortune, ggx] {
            let ne = s.chain(&per_channel(&s.channels(), &samples));
            for a in 0..s.count() {
                let h = 1e-6 * s.p[a].abs().max(1e-3);
                let cost = |d: f64| {
                    let mut q = s;
                    q.p[a] += d;
                    per_channel(&q.channels(), &samples)
                        .iter()
                        .map(|n| n.cost)
                        .sum::<f64>()
                };
                // cost = Σ e², so its derivative is 2 Jᵀe.
                let fd = (cost(h) - cost(-h)) / (2.0 * h);
                let an = 2.0 * ne.jtr[a];
                assert!(
                    (fd - an).abs() <= 1e-5 * an.abs().max(1.0),
                    "ggx {} parameter {a}: finite differences {fd}, chained {an}",
                    s.ggx
                );
            }
        }
    }

    #[test]
    fn per_channel_parameters_of_a_shared_shape_come_back_unchanged() {
        let mut p = [0.0; MAX_PARAMS];
        p[..8].copy_from_slice(&[0.3, 0.2, 0.1, -0.95, 40.0, 0.9, 0.8, 0.7]);
        let s = SharedParams {
            ggx: false,
            lobes: 1,
            p,
        };
        let back = SharedParams::from_channels(&s.channels());
        for i in 0..s.count() {
            assert!(
                (back.p[i] - s.p[i]).abs() < 1e-12,
                "{i}: {:?} {:?}",
                back.p,
                s.p
            );
        }
        let mut ch = s.channels();
        for c in &mut ch {
            // A channel beyond the energy limit, scaled back with its shape kept.
            c.p[2] *= 1.5;
            c.p[1] *= 1.5;
        }
        let mut over = SharedParams::from_channels(&ch);
        over.p[0] = 0.9;
        over.make_admissible();
        assert!(over.is_admissible(), "{:?}", over.channels());
        assert!((over.p[3] + 0.95).abs() < 1e-12 && over.p[4] == 40.0);
    }
}
