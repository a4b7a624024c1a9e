//! The CPU reference backend: f64 arithmetic over f32 samples, all cores (rayon),
//! deterministic (fixed chunks, summed in order). One file per kernel, named as its
//! `shaders/X.wgsl` and `backend/gpu/X.rs` twins.

use crate::backend::cpu::lm_normal_equations::lm_normal_equations;
use crate::backend::cpu::projection::projection;
use crate::backend::cpu::texel_errors::texel_errors;
use crate::backend::normal_problems::{NormalFitOptions, NormalProblems, NormalResult};
use crate::backend::{Backend, ClusterJob, ProjectionSystems, ProjectionWeights};
use crate::math::lm::NormalEquations;
use crate::model::lafortune::{model_and_gradient, ClusterParams, SampleGeometry, MAX_PARAMS};
use crate::model::lumitexels::Lumitexels;

pub mod depth;
pub mod gather_samples;
pub mod lm_normal_equations;
pub mod normal_fit;
pub mod projection;
pub mod relit;
pub mod resample_image;
pub mod silhouette;
pub mod texel_errors;

/// Texels per parallel work item of `projection`.
pub(crate) const CHUNK: usize = 256;

/// Samples per parallel work item of `lm_normal_equations` and `texel_errors`: items are
/// fixed by the data (so sums are deterministic), and a large lumitexel (a sample set of a
/// million samples is one) is split across items so every core takes part.
pub(crate) const ITEM_SAMPLES: usize = 16384;

#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

#[inline]
pub(crate) fn geometry(data: &Lumitexels, s: usize) -> SampleGeometry {
    SampleGeometry {
        cos_i: data.cos_i[s] as f64,
        cos_o: data.cos_o[s] as f64,
        cos_io: data.cos_io[s] as f64,
        spread: data.spread_of(s) as f64,
    }
}

/// A run of samples of entry `entry` of a texel list.
#[derive(Clone, Debug)]
pub(crate) struct Piece {
    pub(crate) entry: usize,
    pub(crate) samples: std::ops::Range<usize>,
}

/// The samples of `texels` (in order) as work items of about ITEM_SAMPLES samples each.
pub(crate) fn work_items(data: &Lumitexels, texels: &[u32]) -> Vec<Vec<Piece>> {
    let mut items = Vec::new();
    let mut item: Vec<Piece> = Vec::new();
    let mut filled = 0;
    for (entry, &t) in texels.iter().enumerate() {
        let range = data.range(t as usize);
        let mut s = range.start;
        while s < range.end {
            let take = (range.end - s).min(ITEM_SAMPLES - filled);
            item.push(Piece {
                entry,
                samples: s..s + take,
            });
            filled += take;
            s += take;
            if filled == ITEM_SAMPLES {
                items.push(std::mem::take(&mut item));
                filled = 0;
            }
        }
    }
    if !item.is_empty() {
        items.push(item);
    }
    items
}

/// One channel's Gauss–Newton sums at the size of a channel's parameters (the solver's
/// [`NormalEquations`] are sized for joint problems, `math::lm::MAX_PARAMS`): the
/// kernel's per-work-item partials stay small.
#[derive(Clone, Copy)]
pub(crate) struct ChannelSums {
    cost: f64,
    jtj: [[f64; MAX_PARAMS]; MAX_PARAMS],
    jtr: [f64; MAX_PARAMS],
    samples: u64,
}

impl Default for ChannelSums {
    fn default() -> Self {
        ChannelSums {
            cost: 0.0,
            jtj: [[0.0; MAX_PARAMS]; MAX_PARAMS],
            jtr: [0.0; MAX_PARAMS],
            samples: 0,
        }
    }
}

impl ChannelSums {
    pub(crate) fn add(&mut self, other: &ChannelSums) {
        self.cost += other.cost;
        self.samples += other.samples;
        for i in 0..MAX_PARAMS {
            self.jtr[i] += other.jtr[i];
            for j in 0..MAX_PARAMS {
                self.jtj[i][j] += other.jtj[i][j];
            }
        }
    }

    /// The solver's normal equations (upper triangle mirrored).
    pub(crate) fn normal_equations(&self) -> NormalEquations {
        let mut ne = NormalEquations {
            cost: self.cost,
            samples: self.samples,
            ..Default::default()
        };
        for i in 0..MAX_PARAMS {
            ne.jtr[i] = self.jtr[i];
            for j in 0..MAX_PARAMS {
                ne.jtj[i][j] = self.jtj[i][j];
            }
        }
        ne.symmetrise();
        ne
    }
}

/// Accumulate samples of one texel (each of weight `weight`) into `ne`: the channels
/// `wanted` names (the others are left as they are).
pub(crate) fn accumulate_samples(
    data: &Lumitexels,
    samples: std::ops::Range<usize>,
    weight: f64,
    params: &ClusterParams,
    wanted: [bool; 3],
    ne: &mut [ChannelSums; 3],
) {
    let mut grad = [0.0; MAX_PARAMS];
    for s in samples {
        let g = geometry(data, s);
        for c in 0..3 {
            if !wanted[c] {
                continue;
            }
            let p = &params[c];
            let n = p.count();
            let e = model_and_gradient(p, &g, &mut grad) - data.r[s][c] as f64;
            let out = &mut ne[c];
            out.cost += weight * e * e;
            out.samples += 1;
            for i in 0..n {
                let wgi = weight * grad[i];
                out.jtr[i] += wgi * e;
                for j in i..n {
                    out.jtj[i][j] += wgi * grad[j];
                }
            }
        }
    }
}

impl Backend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn lm_normal_equations(
        &self,
        data: &Lumitexels,
        job: &ClusterJob,
    ) -> Vec<[NormalEquations; 3]> {
        lm_normal_equations(data, job)
    }

    fn texel_errors(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        candidates: &[ClusterParams],
    ) -> Vec<f64> {
        texel_errors(data, texels, candidates)
    }

    fn projection(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
    ) -> ProjectionSystems {
        projection(data, texels, basis)
    }

    fn projection_weights(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
        nearest: &[u32],
    ) -> ProjectionWeights {
        projection::projection_weights(data, texels, &projection(data, texels, basis), nearest)
    }

    fn relit(&self, data: &Lumitexels, normals: &[glam::Vec3]) -> Lumitexels {
        relit::relit(data, normals)
    }

    fn normal_fit(
        &self,
        problems: &NormalProblems,
        basis: &[ClusterParams],
        options: &NormalFitOptions,
    ) -> Vec<NormalResult> {
        normal_fit::normal_fit(problems, basis, options)
    }
}

/// The CPU pair of a run: the reference backend and ray-cast resampling.
pub fn device() -> crate::backend::Device<'static> {
    crate::backend::Device {
        backend: &CpuBackend,
        resampler: &resample_image::CpuResampler,
    }
}
