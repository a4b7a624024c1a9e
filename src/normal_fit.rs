//! Per-texel normal refinement: the fine geometric detail a scanned mesh lacks, fitted
//! from the photographs (Lensch et al. 2003, section 7).
//!
//! Every texel keeps its projected BRDF `f = sum_c w_c f_c` fixed and Levenberg–Marquardt
//! fits its shading normal over two degrees of freedom: the normal is
//! `normalize(a T + b B + N)` in the texel's mesh frame (tangent, bitangent, mesh normal),
//! a rotation of the mesh normal in the tangent plane by `atan |(a, b)|`. The cost is the
//! seed's error of the texel (mean over its samples of the channel-summed squared error of
//! `f cos_i` under the new normal) plus a prior `λ (a² + b²)` that holds the normal near
//! the mesh normal where the samples cannot place it (no highlight, few lights):
//! `λ = prior · median_s |r_s|²`, so it is weak against any sample that sees a highlight
//! or a shading gradient, and decides only ties. Texels with fewer than `min_samples` samples
//! keep the mesh normal (counted). Tilts are kept within `max_tilt_degrees`.
//!
//! One texel is one small problem (Gpufit's layout: one fit per GPU thread);
//! [`normal_fit`] is the CPU reference of `shaders/normal_fit.wgsl`, written with the same
//! names, and both run the step control of [`crate::lm`] (trust-region LM, the same
//! options, stop reasons and non-finite guard) inside the texel's loop.
//!
//! A sample the new normal turns away from the light or the camera (`cos_i ≤ 0` or
//! `cos_o ≤ 0`) predicts zero radiance, as the renderer does.
//!
//! [`refine`] alternates normal fitting with the rest of the fit for `rounds` rounds:
//! fit the normals, recompute every sample's `cos_i`, `cos_o` against them, refit each
//! basis BRDF on its pure texels (the mesh normals blurred the highlights, so the first
//! basis is too rough), and project again. Texels of a sharp material fit their normal
//! without their highlight samples ([`NormalProblems::drop_highlights`]): against the
//! first basis's too-broad lobe, one highlight sample would set the normal wrong by
//! degrees, and those samples are the ones the basis refit learns the lobe from.
//! After the last round a fitted normal must earn its place: projected on the final
//! basis it has to explain the texel's samples clearly better than the mesh normal
//! ([`NormalFitOptions::min_gain`]), or the texel goes back to the mesh normal. On a
//! smooth surface the tilts otherwise absorb the resampling's own small errors, which
//! the held-out views do not share.

use bytemuck::{Pod, Zeroable};
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use std::f64::consts::PI;

use crate::atlas::Atlas;
use crate::backend::{Backend, ClusterParams};
use crate::lafortune::ChannelParams;
use crate::lm::{LmOptions, StopReason};
use crate::projection::Projection;
use crate::resample::Lumitexels;

/// Stop reasons by the code the kernel writes (`STOP_*` in shaders/normal_fit.wgsl).
pub const STOP_REASONS: [StopReason; 8] = [
    StopReason::GradientBelowTolerance,
    StopReason::StepBelowParameterTolerance,
    StopReason::CostChangeBelowFunctionTolerance,
    StopReason::CostZero,
    StopReason::PredictedDecreaseBelowCostPrecision,
    StopReason::TrustRegionBelowMinimum,
    StopReason::MaxIterationsReached,
    StopReason::NoData,
];

fn stop_code(reason: StopReason) -> u32 {
    STOP_REASONS
        .iter()
        .position(|&r| r == reason)
        .expect("listed") as u32
}

#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct NormalFitOptions {
    /// Normal fit → basis refit → projection rounds. Default 3.
    pub rounds: usize,
    /// Texels with fewer samples keep the mesh normal. Default 6.
    pub min_samples: usize,
    /// Strength of the pull towards the mesh normal, relative to the texel's median
    /// squared sample. Default 1e-3.
    pub prior: f64,
    /// Largest tilt from the mesh normal. Default 60°.
    pub max_tilt_degrees: f64,
    /// Refit each basis BRDF on its pure texels after fitting the normals. Default true.
    pub refit_basis: bool,
    /// Before LM, the cost is evaluated on rings of 8 tilts around the start,
    /// `search_step_degrees` apart, and LM starts from the lowest: a narrow highlight
    /// the start's normal misses leaves LM in a local minimum. Defaults 2 rings, 8°.
    pub search_rings: usize,
    pub search_step_degrees: f64,
    /// In the first `highlight_rounds` rounds, a texel's normal is fitted without its
    /// samples brighter than `highlight_ratio` times its median sample (see
    /// [`NormalProblems::drop_highlights`]; ratio 0: every sample). Defaults 1 round,
    /// ratio 3. Later rounds fit every sample against the refitted basis: on the smooth
    /// scene, leaving the bright samples out in every round let some texels' normals
    /// drift round after round (BRDF error 0.8% → 9%; with one round 1.2%), while on
    /// the engraved scene it did best (atlas 128: 54% → 22%; with one round 45%).
    pub highlight_rounds: usize,
    pub highlight_ratio: f64,
    /// Only texels mostly of basis BRDFs with a lobe at least this sharp are trimmed so.
    /// Default 30.
    pub sharp_exponent: f64,
    /// After the rounds, cluster again on the relit samples and fit one more round with
    /// the new basis. Default false: in trials on the engraved scene (atlas 128) it made
    /// the sharp material's lobe broader (n ≈ 60 → 37–43) and the BRDF error higher
    /// (e.g. 23% → 65%): the normals of the texels that saw a highlight are still a few
    /// degrees off, and those texels are the ones a new clustering learns the lobe from.
    pub recluster: bool,
    /// After the last round, each fitted texel is projected on the final basis twice, with
    /// its fitted normal and with the mesh normal, and keeps the fitted normal only if that
    /// lowers its projected error (plus the prior) by more than `min_gain` times its median
    /// squared sample; otherwise it goes back to the mesh normal. Tilts that only absorb
    /// the resampling's own small errors (the smooth demo scene has no true tilt) are
    /// undone so: there the fitted normals' held-out re-rendering error was 1.02% against
    /// 0.77% with the mesh normals, and with this check 0.79%, while on the engraved
    /// scene 9% of texels go back and the mean normal error stays at 1.35° (without the
    /// check 1.33°). Checking after every round instead, or refitting the basis after
    /// the check, moved the engraved scene's blend cluster and its BRDF error from 34% to
    /// 180–370%. None: no check. Default 3e-4.
    pub min_gain: Option<f64>,
    /// The per-texel LM. Defaults: 20 iterations, function tolerance 1e-7, parameter
    /// tolerance 1e-6 (tilts of 6e-5°), cost precision 1e-6 (the f32 kernel's sums over
    /// a texel's samples), otherwise [`LmOptions::default`].
    pub lm: LmOptions,
}

impl Default for NormalFitOptions {
    fn default() -> Self {
        NormalFitOptions {
            rounds: 3,
            min_samples: 6,
            prior: 1e-3,
            max_tilt_degrees: 60.0,
            refit_basis: true,
            search_rings: 2,
            search_step_degrees: 8.0,
            highlight_rounds: 1,
            highlight_ratio: 3.0,
            sharp_exponent: 30.0,
            recluster: false,
            min_gain: Some(3e-4),
            lm: LmOptions {
                max_iterations: 20,
                function_tolerance: 1e-7,
                parameter_tolerance: 1e-6,
                cost_precision: 1e-6,
                ..LmOptions::default()
            },
        }
    }
}

/// One sample as the normal fit reads it (`NormalSample` in shaders/normal_fit.wgsl; two
/// `rgba32float` texels): `w_i` and `w_o` in the texel's mesh frame (T, B, N) and the
/// value. Nine numbers fit in eight because `w_o.z = cos_o` on the mesh normal is
/// positive (visibility accepts only `cos_o > min_cos_view`), so it follows from
/// `w_o.x`, `w_o.y`; the same 32 bytes as the other kernels' samples.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct NormalSample {
    pub wi_x: f32,
    pub wi_y: f32,
    pub wi_z: f32,
    pub wo_x: f32,
    pub wo_y: f32,
    pub r: f32,
    pub g: f32,
    pub b: f32,
}

/// One texel's problem (`NormalTexel` in shaders/normal_fit.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct NormalTexel {
    /// Its samples: `samples[start..start + count]`.
    pub start: u32,
    pub count: u32,
    /// Starting tilt (a, b).
    pub start_a: f32,
    pub start_b: f32,
    /// λ of the prior.
    pub prior: f32,
    pub pad: [u32; 3],
}

/// One texel's answer (`NormalResult` in shaders/normal_fit.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct NormalResult {
    pub a: f32,
    pub b: f32,
    pub initial_cost: f32,
    pub final_cost: f32,
    pub iterations: u32,
    pub accepted_steps: u32,
    /// Index into [`STOP_REASONS`].
    pub stop: u32,
    pub non_finite_steps: u32,
}

impl NormalResult {
    pub fn stop_reason(&self) -> StopReason {
        STOP_REASONS[self.stop as usize]
    }
}

/// The normal-fit problems of a set of texels, packed as the kernel reads them.
#[derive(Clone, Debug, Default)]
pub struct NormalProblems {
    /// Basis BRDFs per texel weight.
    pub k: usize,
    /// The lumitexel of each problem.
    pub texels: Vec<u32>,
    pub entries: Vec<NormalTexel>,
    /// `entries × k` blend weights.
    pub weights: Vec<f32>,
    pub samples: Vec<NormalSample>,
    /// Where the samples came from, for a GPU backend that holds the data set: its
    /// identity, and per problem the runs of its samples in it and the frame (T, B, N;
    /// xyz of each). The GPU then makes the samples on the device instead of uploading
    /// them.
    pub source: Option<ProblemSource>,
}

/// See [`NormalProblems::source`].
#[derive(Clone, Debug, Default)]
pub struct ProblemSource {
    pub data: crate::resample::DataIdentity,
    /// Problem `i`'s samples are the runs `runs[run_offsets[i]..run_offsets[i + 1]]`,
    /// each (first sample in the data set, count), in order: one run per lumitexel, more
    /// where [`NormalProblems::drop_highlights`] left samples out.
    pub run_offsets: Vec<u32>,
    pub runs: Vec<[u32; 2]>,
    pub frames: Vec<[[f32; 4]; 3]>,
}

impl NormalProblems {
    /// Problems for `texels` of `data` with the given frames, weights and starting tilts.
    /// `frame(t)` is the texel's (tangent, bitangent, mesh normal).
    pub fn build(
        data: &Lumitexels,
        texels: &[u32],
        frame: impl Fn(u32) -> [Vec3; 3],
        weights: impl Fn(u32) -> Vec<f32>,
        start: impl Fn(u32) -> [f32; 2],
        k: usize,
        prior: f64,
    ) -> NormalProblems {
        let mut p = NormalProblems {
            k,
            ..Default::default()
        };
        let mut source = ProblemSource {
            data: data.identity(),
            run_offsets: vec![0],
            ..Default::default()
        };
        for &t in texels {
            let [tangent, bitangent, normal] = frame(t);
            source
                .runs
                .push([data.offsets[t as usize], data.samples_of(t as usize) as u32]);
            source.run_offsets.push(source.runs.len() as u32);
            source
                .frames
                .push([tangent, bitangent, normal].map(|v| v.extend(0.0).to_array()));
            let local = |w: [f32; 3]| {
                let w = Vec3::from_array(w);
                [w.dot(tangent), w.dot(bitangent), w.dot(normal)]
            };
            let range = data.range(t as usize);
            let first = p.samples.len() as u32;
            for s in range.clone() {
                let wi = local(data.w_i[s]);
                let wo = local(data.w_o[s]);
                let r = data.r[s];
                p.samples.push(NormalSample {
                    wi_x: wi[0],
                    wi_y: wi[1],
                    wi_z: wi[2],
                    wo_x: wo[0],
                    wo_y: wo[1],
                    r: r[0],
                    g: r[1],
                    b: r[2],
                });
            }
            let median_sq = median_square(data, t as usize);
            let [a, b] = start(t);
            p.entries.push(NormalTexel {
                start: first,
                count: range.len() as u32,
                start_a: a,
                start_b: b,
                prior: (prior * median_sq) as f32,
                pad: [0; 3],
            });
            let w = weights(t);
            debug_assert_eq!(w.len(), k);
            p.weights.extend_from_slice(&w);
            p.texels.push(t);
        }
        p.source = Some(source);
        p
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Leave out every sample brighter than `ratio` times the texel's median sample
    /// (channel means), where at least `keep` samples remain. While the basis is still
    /// the mesh normals' (its sharp lobes too broad and too low), a highlight sample
    /// decides a texel's normal by itself — its flank is far steeper than any diffuse
    /// shading — and a wrong lobe puts the normal where that lobe fits the sample. The
    /// rest of the samples (the shading under several lights) place it without the lobe.
    ///
    /// Only texels whose blend is mostly (by weight) of basis BRDFs with a lobe of
    /// exponent at least `sharp_exponent` are trimmed: a broad lobe (a rough metal) is
    /// most of its texels' signal, and a normal error moves it little.
    pub fn drop_highlights(
        &mut self,
        ratio: f64,
        keep: usize,
        basis: &[ClusterParams],
        sharp_exponent: f64,
    ) -> usize {
        let sharp: Vec<bool> = basis
            .iter()
            .map(|b| {
                (0..b[0].lobes)
                    .any(|l| b.iter().map(|c| c.p[3 + 3 * l]).sum::<f64>() / 3.0 >= sharp_exponent)
            })
            .collect();
        let k = self.k;
        let mut samples = Vec::with_capacity(self.samples.len());
        let mut dropped = 0;
        // The kept samples' runs in the data set, as the GPU makes them there.
        let mut runs: Vec<[u32; 2]> = Vec::new();
        let mut run_offsets = vec![0u32];
        let mut source = self.source.take();
        for (i, e) in self.entries.iter_mut().enumerate() {
            let source_of = |j: usize| -> Option<u32> {
                let src = source.as_ref()?;
                let (from, to) = (src.run_offsets[i] as usize, src.run_offsets[i + 1] as usize);
                let mut j = j as u32;
                for run in &src.runs[from..to] {
                    if j < run[1] {
                        return Some(run[0] + j);
                    }
                    j -= run[1];
                }
                None
            };
            // This problem's runs start at `first_run`; a kept sample right after the
            // last one extends its run.
            let first_run = runs.len();
            let mut push_source = |j: usize| {
                if let Some(at) = source_of(j) {
                    let extends = runs.len() > first_run && {
                        let last = runs[runs.len() - 1];
                        last[0] + last[1] == at
                    };
                    if extends {
                        let n = runs.len();
                        runs[n - 1][1] += 1;
                    } else {
                        runs.push([at, 1]);
                    }
                }
            };
            let w = &self.weights[i * k..(i + 1) * k];
            let total: f32 = w.iter().sum();
            let sharp_share: f32 = (0..k).filter(|&m| sharp[m]).map(|m| w[m]).sum();
            let trim = total > 0.0 && sharp_share >= 0.5 * total;
            let own = &self.samples[e.start as usize..(e.start + e.count) as usize];
            let value = |s: &NormalSample| (s.r.abs() + s.g.abs() + s.b.abs()) as f64 / 3.0;
            let mut v: Vec<f64> = own.iter().map(value).collect();
            v.sort_by(f64::total_cmp);
            let limit = ratio * v.get(v.len() / 2).copied().unwrap_or(0.0);
            let stays = |s: &&NormalSample| value(s) <= limit;
            let kept = own.iter().filter(stays).count();
            let first = samples.len() as u32;
            if trim && kept >= keep.max(1) && kept < own.len() {
                for (j, s) in own.iter().enumerate() {
                    if stays(&s) {
                        samples.push(*s);
                        push_source(j);
                    }
                }
                dropped += own.len() - kept;
            } else {
                samples.extend_from_slice(own);
                for j in 0..own.len() {
                    push_source(j);
                }
            }
            run_offsets.push(runs.len() as u32);
            e.start = first;
            e.count = samples.len() as u32 - first;
        }
        self.samples = samples;
        if let Some(src) = &mut source {
            src.runs = runs;
            src.run_offsets = run_offsets;
        }
        self.source = source;
        dropped
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// `w_o.z` from the packed sample: the positive root (see [`NormalSample`]).
#[inline]
pub fn wo_z(wo_x: f64, wo_y: f64) -> f64 {
    (1.0 - wo_x * wo_x - wo_y * wo_y).max(0.0).sqrt()
}

/// One channel's `f_r` and its derivatives with respect to `cos_i` and `cos_o`
/// (`cos_io` fixed): `[f, df/dcos_i, df/dcos_o]`. The lobe base
/// `cxy (cos_io - cos_i cos_o) + cz cos_i cos_o` has `d/dcos_i = (cz - cxy) cos_o`.
#[inline]
pub fn brdf_and_geometry_gradient(
    p: &ChannelParams,
    cos_i: f64,
    cos_o: f64,
    cos_io: f64,
) -> [f64; 3] {
    let mut f = p.p[0] / PI;
    let (mut d_cos_i, mut d_cos_o) = (0.0, 0.0);
    for k in 0..p.lobes {
        let (cxy, cz, n) = (p.p[1 + 3 * k], p.p[2 + 3 * k], p.p[3 + 3 * k]);
        let base = cxy * (cos_io - cos_i * cos_o) + cz * cos_i * cos_o;
        if base > 0.0 {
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
pub fn brdf_value(p: &ChannelParams, cos_i: f64, cos_o: f64, cos_io: f64) -> f64 {
    let mut f = p.p[0] / PI;
    for k in 0..p.lobes {
        let (cxy, cz, n) = (p.p[1 + 3 * k], p.p[2 + 3 * k], p.p[3 + 3 * k]);
        let base = cxy * (cos_io - cos_i * cos_o) + cz * cos_i * cos_o;
        if base > 0.0 {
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
struct TiltedSample {
    len: f64,
    n: [f64; 3],
    wi: [f64; 3],
    wo: [f64; 3],
    cos_i: f64,
    cos_o: f64,
    cos_io: f64,
}

fn tilted_sample(x: [f64; 2], s: &NormalSample) -> TiltedSample {
    let len = (x[0] * x[0] + x[1] * x[1] + 1.0).sqrt();
    let n = [x[0] / len, x[1] / len, 1.0 / len];
    let wi = [s.wi_x as f64, s.wi_y as f64, s.wi_z as f64];
    let wo = [
        s.wo_x as f64,
        s.wo_y as f64,
        wo_z(s.wo_x as f64, s.wo_y as f64),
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
                let v = brdf_and_geometry_gradient(&basis_m[c], cos_i, cos_o, cos_io);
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
    if cos_i <= 0.0 || cos_o <= 0.0 {
        return [0.0; 3];
    }
    let mut value = [0.0; 3];
    for (c, v) in value.iter_mut().enumerate() {
        let mut f = 0.0;
        for (m, basis_m) in basis.iter().enumerate() {
            let w = weights[m] as f64;
            if w != 0.0 {
                f += w * brdf_value(&basis_m[c], cos_i, cos_o, cos_io);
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
fn clamp_tilt(x: [f64; 2], max_tilt: f64) -> [f64; 2] {
    let len = (x[0] * x[0] + x[1] * x[1]).sqrt();
    if len > max_tilt {
        [x[0] * max_tilt / len, x[1] * max_tilt / len]
    } else {
        x
    }
}

/// LM of one texel: the step control of [`crate::lm`] for two parameters. Each iteration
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

/// The unit normal of tilt (a, b) in the frame (T, B, N).
pub fn tilted_normal(frame: [Vec3; 3], x: [f32; 2]) -> Vec3 {
    (frame[0] * x[0] + frame[1] * x[1] + frame[2]).normalize()
}

/// Angle between two unit vectors in degrees (robust near 0).
pub fn angle_degrees(a: Vec3, b: Vec3) -> f64 {
    let (a, b) = (a.as_dvec3(), b.as_dvec3());
    a.cross(b).length().atan2(a.dot(b)).to_degrees()
}

/// The lumitexels with `cos_i`, `cos_o` taken against per-texel shading normals
/// (`cos_io` does not depend on the normal). A sample the normal turns away from the
/// light or the camera gets `cos_i = 0`: every model then predicts zero radiance for it,
/// as the renderer does.
pub fn relit(data: &Lumitexels, normals: &[Vec3]) -> Lumitexels {
    let mut out = data.clone();
    for t in 0..data.texel_count() {
        let n = normals[t];
        for s in data.range(t) {
            let ci = n.dot(Vec3::from_array(data.w_i[s]));
            let co = n.dot(Vec3::from_array(data.w_o[s]));
            let turned_away = ci <= 0.0 || co <= 0.0;
            out.cos_i[s] = if turned_away { 0.0 } else { ci };
            out.cos_o[s] = co.max(0.0);
        }
    }
    out
}

/// What one round did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RoundReport {
    pub texels_fitted: usize,
    /// Highlight samples left out of the normal fit (see
    /// [`NormalProblems::drop_highlights`]).
    pub highlight_samples_left_out: usize,
    /// Summed texel cost (data term and prior) before and after the normal fit.
    pub cost_before: f64,
    pub cost_after: f64,
    /// Summed projected error of all lumitexels after the round's projection.
    pub projected_error: f64,
    /// Mean tilt of the fitted normals from the mesh normals, degrees.
    pub mean_tilt_degrees: f64,
    pub iterations: u64,
    /// Texels per stop reason.
    pub stops: std::collections::BTreeMap<String, usize>,
    pub seconds: f64,
}

/// Result of [`refine`].
#[derive(Clone, Debug)]
pub struct Refinement {
    /// Per lumitexel: unit shading normal (object coordinates).
    pub normals: Vec<Vec3>,
    /// Per lumitexel: tilt (a, b) in its mesh frame.
    pub tilts: Vec<[f32; 2]>,
    /// The lumitexels relit by the fitted normals.
    pub lumitexels: Lumitexels,
    pub params: Vec<ClusterParams>,
    pub projection: Projection,
    pub report: NormalFitReport,
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct NormalFitReport {
    pub rounds: Vec<RoundReport>,
    /// Texels that kept the mesh normal: fewer than `min_samples` samples.
    pub texels_too_few_samples: usize,
    /// Fitted texels that went back to the mesh normal after the last round (see
    /// [`NormalFitOptions::min_gain`]).
    pub texels_back_to_mesh_normal: usize,
    pub seconds: f64,
}

/// The median over texel `t`'s samples of the channel-summed squared value (0 without
/// samples): the scale of the prior and of [`NormalFitOptions::min_gain`]. The median,
/// not the mean: one highlight sample would otherwise make the prior strong against the
/// rest of the texel's samples.
pub fn median_square(data: &Lumitexels, t: usize) -> f64 {
    let mut squares: Vec<f64> = data.r[data.range(t)]
        .iter()
        .map(|r| r.iter().map(|v| (*v as f64).powi(2)).sum())
        .collect();
    squares.sort_by(f64::total_cmp);
    squares.get(squares.len() / 2).copied().unwrap_or(0.0)
}

/// The texel frames of an atlas, as the normal fit takes them.
pub fn frame_of(atlas: &Atlas, t: u32) -> [Vec3; 3] {
    let texel = &atlas.texels[t as usize];
    [texel.tangent, texel.bitangent, texel.normal]
}

/// Refit each basis BRDF, from its current parameters, on the texels of `data` that
/// `projection` gives mostly (at least `purity` of their weight) to it.
fn refit_pure(
    backend: &dyn Backend,
    data: &Lumitexels,
    projection: &Projection,
    params: &mut [ClusterParams],
    min_fit_samples: usize,
    purity: f64,
    cluster_lm: &LmOptions,
) {
    let k = params.len();
    let mut members = vec![Vec::new(); k];
    for t in 0..data.texel_count() as u32 {
        if data.samples_of(t as usize) < min_fit_samples.max(1) {
            continue;
        }
        let w = projection.of(t as usize);
        let sum: f32 = w.iter().sum();
        if let Some(c) = (0..k).find(|&c| sum > 0.0 && w[c] as f64 >= purity * sum as f64) {
            members[c].push(t);
        }
    }
    let occupied: Vec<usize> = (0..k).filter(|&c| !members[c].is_empty()).collect();
    if occupied.is_empty() {
        return;
    }
    let subset: Vec<Vec<u32>> = occupied.iter().map(|&c| members[c].clone()).collect();
    let starts: Vec<Vec<ClusterParams>> = occupied.iter().map(|&c| vec![params[c]]).collect();
    let fit = crate::cluster::fit_clusters(backend, data, &subset, &starts, cluster_lm);
    for (j, &c) in occupied.iter().enumerate() {
        params[c] = fit.params[j];
    }
}

/// Alternate normal fitting, basis refit and projection (see the module documentation).
/// `project(data, params)` is the fit's projection (with its sparse-texel fill).
#[allow(clippy::too_many_arguments)]
pub fn refine(
    backend: &dyn Backend,
    atlas: &Atlas,
    data: &Lumitexels,
    params: &[ClusterParams],
    projection: &Projection,
    start_tilts: Vec<[f32; 2]>,
    min_fit_samples: usize,
    purity: f64,
    cluster_lm: &LmOptions,
    options: &NormalFitOptions,
    project: impl Fn(&Lumitexels, &[ClusterParams]) -> Projection,
    mut progress: impl FnMut(&str),
) -> Refinement {
    let start = std::time::Instant::now();
    let n = data.texel_count();
    let k = params.len();
    let mut tilts = start_tilts;
    tilts.resize(n, [0.0; 2]);
    let mut normals: Vec<Vec3> = (0..n)
        .map(|t| tilted_normal(frame_of(atlas, t as u32), tilts[t]))
        .collect();
    let mut params = params.to_vec();
    let mut projection = projection.clone();
    let mut lumitexels = data.clone();
    let texels: Vec<u32> = (0..n as u32)
        .filter(|&t| data.samples_of(t as usize) >= options.min_samples.max(1))
        .collect();
    let mut report = NormalFitReport {
        texels_too_few_samples: (0..n)
            .filter(|&t| {
                let s = data.samples_of(t);
                s > 0 && s < options.min_samples.max(1)
            })
            .count(),
        ..Default::default()
    };
    for round in 0..options.rounds {
        let t0 = std::time::Instant::now();
        progress(&format!("normal fit round {}", round + 1));
        let mut r = RoundReport::default();
        let mut problems = NormalProblems::build(
            data,
            &texels,
            |t| frame_of(atlas, t),
            |t| projection.of(t as usize).to_vec(),
            |t| tilts[t as usize],
            k,
            options.prior,
        );
        if options.highlight_ratio > 0.0 && round < options.highlight_rounds {
            r.highlight_samples_left_out = problems.drop_highlights(
                options.highlight_ratio,
                options.min_samples,
                &params,
                options.sharp_exponent,
            );
        }
        let results = backend.normal_fit(&problems, &params, options);
        r.texels_fitted = problems.len();
        let mut tilt_sum = 0.0;
        for (&t, res) in problems.texels.iter().zip(&results) {
            let t = t as usize;
            tilts[t] = [res.a, res.b];
            normals[t] = tilted_normal(frame_of(atlas, t as u32), tilts[t]);
            r.cost_before += res.initial_cost as f64;
            r.cost_after += res.final_cost as f64;
            r.iterations += res.iterations as u64;
            *r.stops
                .entry(format!("{:?}", res.stop_reason()))
                .or_default() += 1;
            tilt_sum += angle_degrees(normals[t], atlas.texels[t].normal);
        }
        r.mean_tilt_degrees = tilt_sum / problems.len().max(1) as f64;
        lumitexels = backend.relit(data, &normals);
        if options.refit_basis && k > 0 {
            progress(&format!(
                "normal fit round {}: refitting the basis",
                round + 1
            ));
            refit_pure(
                backend,
                &lumitexels,
                &projection,
                &mut params,
                min_fit_samples,
                purity,
                cluster_lm,
            );
        }
        progress(&format!("normal fit round {}: projecting", round + 1));
        projection = project(&lumitexels, &params);
        r.projected_error = projection.total_error();
        r.seconds = t0.elapsed().as_secs_f64();
        report.rounds.push(r);
    }
    if let (Some(min_gain), true) = (options.min_gain, options.rounds > 0 && k > 0) {
        progress("normal fit: checking the fitted normals against the mesh normals");
        let at_mesh = project(data, &params);
        let mut back = 0;
        for &t in &texels {
            let t = t as usize;
            let [a, b] = tilts[t].map(|v| v as f64);
            if a == 0.0 && b == 0.0 {
                continue;
            }
            let median_sq = median_square(data, t);
            let fitted = projection.error[t] + options.prior * median_sq * (a * a + b * b);
            if at_mesh.error[t] <= fitted + min_gain * median_sq {
                tilts[t] = [0.0; 2];
                normals[t] = atlas.texels[t].normal;
                projection.error[t] = at_mesh.error[t];
                let k = projection.k;
                projection.weights[t * k..(t + 1) * k].copy_from_slice(at_mesh.of(t));
                back += 1;
            }
        }
        if back > 0 {
            lumitexels = backend.relit(data, &normals);
        }
        report.texels_back_to_mesh_normal = back;
    }
    report.seconds = start.elapsed().as_secs_f64();
    Refinement {
        normals,
        tilts,
        lumitexels,
        params,
        projection,
        report,
    }
}

/// Encode a unit normal for a tangent-space normal map in the OpenGL convention (+Y up,
/// as glTF and Blender read it): `(n·T, n·B, n·N) * 0.5 + 0.5` with `T` along +u and `B`
/// along +v of the texture, `N` the mesh normal. `flip` is true where the atlas's
/// bitangent `N × T` points along -v (a mirrored chart).
pub fn tangent_space_rgb(n: Vec3, frame: [Vec3; 3], flip: bool) -> [u8; 3] {
    let b = if flip { -frame[1] } else { frame[1] };
    let v = DVec3::new(
        n.dot(frame[0]) as f64,
        n.dot(b) as f64,
        n.dot(frame[2]) as f64,
    );
    [v.x, v.y, v.z].map(|c| ((c * 0.5 + 0.5).clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Whether the atlas's bitangent `N × T` at a texel points along -v of its triangle
/// (a mirrored chart), so the OpenGL normal map must flip its green channel there.
pub fn bitangent_flipped(mesh: &crate::mesh::Mesh, triangle: u32, bitangent: Vec3) -> bool {
    let tri = mesh.triangles[triangle as usize];
    let [p0, p1, p2] = tri.map(|i| mesh.positions[i as usize]);
    let [t0, t1, t2] = tri.map(|i| mesh.uvs[i as usize]);
    let (e1, e2) = (p1 - p0, p2 - p0);
    let (d1, d2) = (t1 - t0, t2 - t0);
    let det = d1.x * d2.y - d2.x * d1.y;
    // dP/dv of the triangle.
    let dpdv = (e2 * d1.x - e1 * d2.x) / det;
    det != 0.0 && dpdv.dot(bitangent) < 0.0
}

/// The tangent-space normal map (OpenGL convention, see [`tangent_space_rgb`]) of
/// per-cell object-space normals; cells without surface get the flat (128, 128, 255).
pub fn normal_map(
    mesh: &crate::mesh::Mesh,
    atlas: &Atlas,
    normals: &[[f32; 3]],
) -> crate::export::RgbImage {
    let mut img =
        crate::export::RgbImage::new(atlas.width as usize, atlas.height as usize, [128, 128, 255]);
    for (t, texel) in atlas.texels.iter().enumerate() {
        let cell = atlas.cell(texel);
        let n = Vec3::from_array(normals[cell]);
        if n == Vec3::ZERO {
            continue;
        }
        let flip = bitangent_flipped(mesh, texel.triangle, texel.bitangent);
        img.pixels[cell] = tangent_space_rgb(n, frame_of(atlas, t as u32), flip);
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lafortune::Lafortune;
    use rand::{Rng, SeedableRng};

    fn basis() -> Vec<ClusterParams> {
        crate::synth::scenes::basis_materials()
            .iter()
            .map(|m: &Lafortune| [m.channel(0), m.channel(1), m.channel(2)])
            .collect()
    }

    fn unit(rng: &mut impl Rng, min_z: f64) -> [f64; 3] {
        loop {
            let v = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(0.0..1.0f64),
            ];
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if l > 0.2 && l <= 1.0 && v[2] / l > min_z {
                break v.map(|x| x / l);
            }
        }
    }

    fn sample(wi: [f64; 3], wo: [f64; 3], r: [f64; 3]) -> NormalSample {
        NormalSample {
            wi_x: wi[0] as f32,
            wi_y: wi[1] as f32,
            wi_z: wi[2] as f32,
            wo_x: wo[0] as f32,
            wo_y: wo[1] as f32,
            r: r[0] as f32,
            g: r[1] as f32,
            b: r[2] as f32,
        }
    }

    /// The analytic (a, b) gradient against central differences.
    #[test]
    fn normal_jacobian_matches_finite_differences() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let basis = basis();
        let mut checked = 0;
        for _ in 0..400 {
            let s = sample(unit(&mut rng, 0.15), unit(&mut rng, 0.15), [0.0; 3]);
            let weights: Vec<f32> = (0..3).map(|_| rng.random_range(0.0..1.0)).collect();
            let x = [rng.random_range(-0.4..0.4), rng.random_range(-0.4..0.4)];
            let (v, grad) = normal_model(x, &s, &weights, &basis);
            for p in 0..2 {
                let h = 1e-6;
                let (mut up, mut down) = (x, x);
                up[p] += h;
                down[p] -= h;
                let (vu, _) = normal_model(up, &s, &weights, &basis);
                let (vd, _) = normal_model(down, &s, &weights, &basis);
                // Skip where the step crosses the horizon clamp or a lobe's kink.
                if vu.contains(&0.0) || vd.contains(&0.0) || v.contains(&0.0) {
                    continue;
                }
                for c in 0..3 {
                    let numeric = (vu[c] - vd[c]) / (2.0 * h);
                    let scale = numeric.abs().max(grad[c][p].abs()).max(1e-6);
                    assert!(
                        (numeric - grad[c][p]).abs() <= 1e-5 * scale,
                        "channel {c} parameter {p}: analytic {} numeric {numeric} at {x:?} {s:?}",
                        grad[c][p]
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 1500, "{checked}");
    }

    /// Samples of a blend under a tilted normal; the fit from the mesh normal finds it.
    fn tilted_problem(truth: [f64; 2], count: usize, seed: u64) -> NormalProblems {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let basis = basis();
        let weights = vec![0.2f32, 0.8, 0.0];
        let mut samples = Vec::new();
        while samples.len() < count {
            let wi = unit(&mut rng, 0.15);
            // Views near the mirror direction of the true normal, so highlights show.
            let len = (truth[0] * truth[0] + truth[1] * truth[1] + 1.0).sqrt();
            let n = [truth[0] / len, truth[1] / len, 1.0 / len];
            let d = wi[0] * n[0] + wi[1] * n[1] + wi[2] * n[2];
            let m = [0, 1, 2].map(|c| 2.0 * d * n[c] - wi[c]);
            let j = unit(&mut rng, 0.0);
            let wo = [0, 1, 2].map(|c| m[c] + 0.3 * j[c]);
            let l = (wo[0] * wo[0] + wo[1] * wo[1] + wo[2] * wo[2]).sqrt();
            let wo = wo.map(|v| v / l);
            if wo[2] < 0.15 {
                continue;
            }
            let probe = sample(wi, wo, [0.0; 3]);
            let (v, _) = normal_model(truth, &probe, &weights, &basis);
            samples.push(sample(wi, wo, v));
        }
        NormalProblems {
            k: 3,
            texels: vec![0],
            entries: vec![NormalTexel {
                start: 0,
                count: count as u32,
                start_a: 0.0,
                start_b: 0.0,
                prior: 0.0,
                pad: [0; 3],
            }],
            weights,
            samples,
            source: None,
        }
    }

    /// The search's cost is the cost of the full sums, to the last bit (the same f64
    /// operations in the same order), on- and off-highlight tilts alike.
    #[test]
    fn texel_cost_is_the_cost_of_texel_sums() {
        let problems = tilted_problem([0.1, -0.05], 30, 5);
        let b = basis();
        for x in [[0.0, 0.0], [0.1, -0.05], [0.3, 0.2], [-0.4, 0.1]] {
            let sums = texel_sums(x, &problems, 0, &b);
            assert_eq!(texel_cost(x, &problems, 0, &b), sums.cost, "at {x:?}");
        }
    }

    #[test]
    fn recovers_a_tilted_normal_and_says_why_it_stopped() {
        let truth = [0.21, -0.13];
        let problems = tilted_problem(truth, 24, 5);
        let r = normal_fit(&problems, &basis(), &NormalFitOptions::default())[0];
        assert!(
            (r.a as f64 - truth[0]).abs() < 1e-4 && (r.b as f64 - truth[1]).abs() < 1e-4,
            "{r:?}"
        );
        assert!(r.final_cost < 1e-6 * r.initial_cost, "{r:?}");
        assert_ne!(r.stop_reason(), StopReason::MaxIterationsReached, "{r:?}");
        assert!(r.accepted_steps >= 2);
    }

    #[test]
    fn the_prior_holds_an_undetermined_normal_and_the_tilt_stays_bounded() {
        // No samples worth fitting: all values zero under a black BRDF; the prior keeps
        // the start (here off the mesh normal) moving back to it.
        let mut problems = tilted_problem([0.0, 0.0], 8, 6);
        for s in &mut problems.samples {
            s.r = 0.0;
            s.g = 0.0;
            s.b = 0.0;
        }
        problems.weights = vec![0.0; 3];
        problems.entries[0].start_a = 0.3;
        problems.entries[0].prior = 1e-3;
        let r = normal_fit(&problems, &basis(), &NormalFitOptions::default())[0];
        assert!(r.a.abs() < 1e-3 && r.b.abs() < 1e-3, "{r:?}");
        // A truth beyond the tilt bound ends on the bound.
        let problems = tilted_problem([1.2, 0.0], 24, 7);
        let options = NormalFitOptions {
            max_tilt_degrees: 30.0,
            ..Default::default()
        };
        let r = normal_fit(&problems, &basis(), &options)[0];
        let tilt = (r.a as f64).hypot(r.b as f64);
        assert!(tilt <= 30f64.to_radians().tan() + 1e-6, "{r:?}");
        assert!(tilt > 0.5, "{r:?}");
        // No samples: NoData, unchanged.
        let mut empty = tilted_problem([0.0, 0.0], 1, 8);
        empty.entries[0].count = 0;
        let r = normal_fit(&empty, &basis(), &NormalFitOptions::default())[0];
        assert_eq!(r.stop_reason(), StopReason::NoData);
    }

    #[test]
    fn highlights_are_left_out_only_where_the_blend_is_sharp() {
        // Two texels with the same samples (eight dim, one bright): one of the shiny
        // plastic (n = 60), one of the rough metal (n = 18).
        let values = [0.05, 0.06, 0.04, 0.05, 0.07, 0.05, 0.06, 0.05, 0.5];
        let mut samples = Vec::new();
        for _ in 0..2 {
            for v in values {
                samples.push(sample([0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [v; 3]));
            }
        }
        let entry = |start: u32| NormalTexel {
            start,
            count: 9,
            start_a: 0.0,
            start_b: 0.0,
            prior: 0.0,
            pad: [0; 3],
        };
        let problems = NormalProblems {
            k: 3,
            texels: vec![0, 1],
            entries: vec![entry(0), entry(9)],
            weights: vec![0.1, 0.9, 0.0, 0.1, 0.0, 0.9],
            samples,
            // Where the samples sit in a data set, as the GPU reads them.
            source: Some(ProblemSource {
                data: (0, 0, 0, 0),
                run_offsets: vec![0, 1, 2],
                runs: vec![[100, 9], [500, 9]],
                frames: vec![[[0.0; 4]; 3]; 2],
            }),
        };
        let mut trimmed = problems.clone();
        assert_eq!(trimmed.drop_highlights(3.0, 6, &basis(), 30.0), 1);
        assert_eq!(trimmed.entries[0].count, 8);
        assert!(trimmed.samples[..8].iter().all(|s| s.r < 0.1));
        assert_eq!((trimmed.entries[1].start, trimmed.entries[1].count), (8, 9));
        assert_eq!(&trimmed.samples[8..], &problems.samples[9..]);
        // The runs follow: texel 0's skip the left-out sample, texel 1's are whole.
        let src = trimmed.source.as_ref().unwrap();
        let dropped_at = (0..9)
            .find(|&j| problems.samples[j].r >= 0.1)
            .expect("one bright sample") as u32;
        let mut want = Vec::new();
        if dropped_at > 0 {
            want.push([100, dropped_at]);
        }
        if dropped_at < 8 {
            want.push([101 + dropped_at, 8 - dropped_at]);
        }
        let texel0 = &src.runs[..src.run_offsets[1] as usize];
        assert_eq!(texel0, &want[..]);
        assert_eq!(
            &src.runs[src.run_offsets[1] as usize..src.run_offsets[2] as usize],
            &[[500, 9]]
        );
        // Too few would remain: the texel keeps every sample.
        let mut kept = problems.clone();
        assert_eq!(kept.drop_highlights(3.0, 9, &basis(), 30.0), 0);
        assert_eq!(kept.samples, problems.samples);
    }

    #[test]
    fn relit_samples_follow_the_new_normal_and_turned_away_ones_go_dark() {
        let lt = Lumitexels {
            offsets: vec![0, 2],
            image: vec![0, 0],
            w_i: vec![[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]],
            w_o: vec![[0.0, 0.6, 0.8], [-0.6, 0.0, 0.8]],
            cos_i: vec![1.0, 0.8],
            cos_o: vec![0.8, 0.8],
            cos_io: vec![0.8, 0.28],
            r: vec![[0.1; 3]; 2],
        };
        let n = Vec3::new(-0.8, 0.0, 0.6);
        let out = relit(&lt, &[n]);
        assert!((out.cos_i[0] - 0.6).abs() < 1e-6);
        assert_eq!(out.cos_i[1], 0.0, "w_i is below the tilted horizon");
        assert_eq!(out.cos_io, lt.cos_io);
    }

    #[test]
    fn tangent_space_encoding_is_opengl() {
        let frame = [Vec3::X, Vec3::Y, Vec3::Z];
        assert_eq!(tangent_space_rgb(Vec3::Z, frame, false), [128, 128, 255]);
        // Tilted towards +v: green above half (OpenGL, +Y up).
        let n = Vec3::new(0.0, 0.5, 1.0).normalize();
        assert!(tangent_space_rgb(n, frame, false)[1] > 128);
        assert!(tangent_space_rgb(n, frame, true)[1] < 128);
    }
}
