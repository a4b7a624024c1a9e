//! The bulk questions the fitting stages ask of the lumitexels, answered by a backend.
//!
//! Step control, clustering and projection are written once against [`Backend`]; the CPU
//! backend ([`cpu::CpuBackend`]) is the reference, and every GPU kernel mirrors the CPU
//! function of the same name.

pub mod cpu;

use crate::lafortune::{ChannelParams, MAX_PARAMS};
use crate::resample::Lumitexels;

/// A cluster's BRDF as the fit sees it: three channels of parameters.
pub type ClusterParams = [ChannelParams; 3];

/// Gauss–Newton sums of one channel of one cluster, with the per-lumitexel mean
/// weighting of the seed: every sample of texel `t` has weight `1 / n_t`, so
/// `cost = sum_t mean_s e_s²`, `jtj = sum w J_sᵀ J_s`, `jtr = sum w J_sᵀ e_s`
/// with `e_s = f_r cos_i - r`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalEquations {
    pub cost: f64,
    /// Symmetric, the first `count × count` block is used.
    pub jtj: [[f64; MAX_PARAMS]; MAX_PARAMS],
    pub jtr: [f64; MAX_PARAMS],
    /// Samples that entered the sums.
    pub samples: u64,
}

impl Default for NormalEquations {
    fn default() -> Self {
        NormalEquations {
            cost: 0.0,
            jtj: [[0.0; MAX_PARAMS]; MAX_PARAMS],
            jtr: [0.0; MAX_PARAMS],
            samples: 0,
        }
    }
}

impl NormalEquations {
    /// Fill the lower triangle of `jtj` from the upper one (kernels sum only i ≤ j).
    pub fn symmetrise(&mut self) {
        for i in 0..MAX_PARAMS {
            for j in 0..i {
                self.jtj[i][j] = self.jtj[j][i];
            }
        }
    }

    pub fn add(&mut self, other: &NormalEquations) {
        self.cost += other.cost;
        self.samples += other.samples;
        for i in 0..MAX_PARAMS {
            self.jtr[i] += other.jtr[i];
            for j in 0..MAX_PARAMS {
                self.jtj[i][j] += other.jtj[i][j];
            }
        }
    }
}

/// Which lumitexels take part in a fit and which cluster each belongs to.
#[derive(Clone, Copy, Debug)]
pub struct ClusterJob<'a> {
    pub texels: &'a [u32],
    /// Parallel to `texels`: an index into `params`.
    pub cluster: &'a [u32],
    pub params: &'a [ClusterParams],
}

/// Per texel, the normal equations of the non-negative projection onto `k` basis BRDFs:
/// with `A` the stacked `f_c cos_i` of all samples and channels (one column per basis
/// BRDF) and `b` the stacked samples, `gram = AᵀA` (k×k), `atb = Aᵀb`, `btb = bᵀb`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ProjectionSystems {
    pub k: usize,
    pub gram: Vec<f64>,
    pub atb: Vec<f64>,
    pub btb: Vec<f64>,
}

impl ProjectionSystems {
    pub fn texel(&self, i: usize) -> (&[f64], &[f64], f64) {
        let k = self.k;
        (
            &self.gram[i * k * k..(i + 1) * k * k],
            &self.atb[i * k..(i + 1) * k],
            self.btb[i],
        )
    }
}

/// Per texel, the projection's weights (`k` each, row-major) and squared residual
/// `|A w - b|²` summed over its samples and channels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ProjectionWeights {
    pub k: usize,
    pub weights: Vec<f64>,
    pub squared_residual: Vec<f64>,
}

/// Turn per-texel sums of squared errors (`texels.len() × k`, row-major) into the
/// per-texel means `texel_errors` returns; texels without samples stay 0.
pub fn divide_by_sample_counts(out: &mut [f64], data: &Lumitexels, texels: &[u32], k: usize) {
    for (row, &t) in out.chunks_mut(k.max(1)).zip(texels) {
        let n = data.samples_of(t as usize);
        if n > 0 {
            for v in row {
                *v /= n as f64;
            }
        }
    }
}

/// Answers the bulk questions. Implementations must give the same answers within f32
/// tolerances; the CPU backend is the reference.
pub trait Backend: Sync {
    /// Short description for reports ("cpu (2 threads)", the adapter's name, ...).
    fn name(&self) -> String;

    /// The GPU adapter's name, driver and limits, for `report.json`; None on the CPU.
    fn adapter(&self) -> Option<serde_json::Value> {
        None
    }

    /// The GPU backend behind this one, for stages that run on its device (visibility).
    fn gpu(&self) -> Option<&crate::gpu::GpuBackend> {
        None
    }

    /// Relative precision of the costs it returns (see [`crate::lm::LmOptions::cost_precision`]).
    fn cost_precision(&self) -> f64 {
        0.0
    }

    /// For every cluster of the job, the normal equations of each channel.
    fn lm_normal_equations(&self, data: &Lumitexels, job: &ClusterJob)
        -> Vec<[NormalEquations; 3]>;

    /// The seed's error of every texel against every candidate BRDF: the mean over the
    /// texel's samples of the channel-summed squared error, row-major
    /// (`texels.len() × candidates.len()`). Texels without samples get 0.
    fn texel_errors(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        candidates: &[ClusterParams],
    ) -> Vec<f64>;

    /// Per texel, the projection's normal equations onto `basis`.
    fn projection(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
    ) -> ProjectionSystems;

    /// Per texel, the weights of its projection onto `basis` (the regularised NNLS of
    /// [`crate::projection`], a tie going to basis BRDF `nearest[i]`) and its squared
    /// residual. By default the normal equations of [`Backend::projection`], solved on
    /// the CPU ([`crate::projection::projection_weights`], the reference).
    fn projection_weights(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
        nearest: &[u32],
    ) -> ProjectionWeights {
        crate::projection::projection_weights(
            data,
            texels,
            &self.projection(data, texels, basis),
            nearest,
        )
    }

    /// `data` with the cosines taken against per-texel shading normals
    /// ([`crate::normal_fit::relit`], the CPU reference). The GPU backend also relights
    /// its copy on the device, so later calls on the result upload nothing.
    fn relit(&self, data: &Lumitexels, normals: &[glam::Vec3]) -> Lumitexels {
        crate::normal_fit::relit(data, normals)
    }

    /// Per-texel normal refinement ([`crate::normal_fit`]); the CPU reference by default.
    fn normal_fit(
        &self,
        problems: &crate::normal_fit::NormalProblems,
        basis: &[ClusterParams],
        options: &crate::normal_fit::NormalFitOptions,
    ) -> Vec<crate::normal_fit::NormalResult> {
        crate::normal_fit::normal_fit(problems, basis, options)
    }
}
