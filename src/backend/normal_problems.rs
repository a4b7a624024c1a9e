//! The per-texel normal fit's problems, options and answers: what the `normal_fit` kernel
//! reads and writes (`shaders/normal_fit.wgsl`, CPU reference `backend/cpu/normal_fit.rs`).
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
//! One texel is one small problem (Gpufit's layout: one fit per GPU thread); both the CPU
//! reference and the kernel run the step control of [`crate::math::lm`] (trust-region LM,
//! the same options, stop reasons and non-finite guard) inside the texel's loop.
//!
//! A sample the new normal turns away from the light or the camera (`cos_i ≤ 0` or
//! `cos_o ≤ 0`) predicts zero radiance, as the renderer does.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;

use crate::math::lm::{LmOptions, StopReason};
use crate::model::lafortune::ClusterParams;
use crate::model::lumitexels::Lumitexels;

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

pub(crate) fn stop_code(reason: StopReason) -> u32 {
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
/// `rgba32float` texels): the tangent-plane parts of `w_i` and `w_o` in the texel's mesh
/// frame (T, B, N), the value and the footprint's normal spread
/// ([`crate::model::lumitexels::Lumitexels::spread`]). Ten numbers fit in eight because
/// `w_i.z = cos_i` and `w_o.z = cos_o` on the mesh normal are positive (visibility accepts
/// only `cos_i > min_cos_light > 0` and `cos_o > min_cos_view > 0`), so they follow from
/// the tangent-plane parts; the same 32 bytes as the other kernels' samples.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct NormalSample {
    pub wi_x: f32,
    pub wi_y: f32,
    pub wo_x: f32,
    pub wo_y: f32,
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub spread: f32,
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
    /// The data set's device copies (shared handles; see
    /// [`crate::model::lumitexels::DeviceCopies::share`]).
    pub device: Vec<crate::model::lumitexels::DeviceCopy>,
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
            device: data.device.share(),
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
                    wo_x: wo[0],
                    wo_y: wo[1],
                    r: r[0],
                    g: r[1],
                    b: r[2],
                    spread: data.spread_of(s),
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
        // The kept samples are moved down in place (a copy of them all held a big scan's
        // problems twice, 30M samples: 1 GB more): the next kept sample's place never
        // passes the sample being read, as each texel's samples follow the last one's.
        let mut next = 0usize;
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
            let (start, count) = (e.start as usize, e.count as usize);
            assert!(
                next <= start,
                "the problems' samples are in texel order, each texel's after the last's"
            );
            let own = &self.samples[start..start + count];
            let value = |s: &NormalSample| (s.r.abs() + s.g.abs() + s.b.abs()) as f64 / 3.0;
            let mut v: Vec<f64> = own.iter().map(value).collect();
            v.sort_by(f64::total_cmp);
            let limit = ratio * v.get(v.len() / 2).copied().unwrap_or(0.0);
            let kept = own.iter().filter(|s| value(s) <= limit).count();
            let first = next;
            if trim && kept >= keep.max(1) && kept < count {
                for j in 0..count {
                    let s = self.samples[start + j];
                    if value(&s) <= limit {
                        self.samples[next] = s;
                        next += 1;
                        push_source(j);
                    }
                }
                dropped += count - kept;
            } else {
                self.samples.copy_within(start..start + count, next);
                next += count;
                for j in 0..count {
                    push_source(j);
                }
            }
            run_offsets.push(runs.len() as u32);
            e.start = first as u32;
            e.count = (next - first) as u32;
        }
        self.samples.truncate(next);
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
