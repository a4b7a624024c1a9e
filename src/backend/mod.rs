//! The bulk questions the fitting stages ask of the lumitexels, answered by a backend.
//!
//! Step control, clustering and projection are written once against [`Backend`], and
//! resampling against [`Resampler`]; this module names no implementation. The CPU
//! backend (`cpu/`) is the reference, and every GPU kernel (`gpu/`, `shaders/`) mirrors
//! the CPU function of the same name: `shaders/X.wgsl`, `cpu/X.rs`, `gpu/X.rs`.

use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::math::lm::NormalEquations;
use crate::model::atlas::Atlas;
use crate::model::camera::{Intrinsics, Pose};
use crate::model::lafortune::ClusterParams;
use crate::model::lumitexels::Lumitexels;
use crate::model::mask::{Coverage, Mask};
use crate::model::visibility::{MeshBvh, RejectionCounts, VisibilityOptions};
use normal_problems::{NormalFitOptions, NormalProblems, NormalResult};

pub mod cpu;
pub mod gpu;
pub mod layout;
pub mod normal_problems;

/// Which lumitexels take part in a fit and which cluster each belongs to.
#[derive(Clone, Copy, Debug)]
pub struct ClusterJob<'a> {
    pub texels: &'a [u32],
    /// Parallel to `texels`: an index into `params`.
    pub cluster: &'a [u32],
    pub params: &'a [ClusterParams],
    /// Parallel to `params`, when given: the channels whose sums are wanted (in the last
    /// passes of a fit most channels have stopped). The others are skipped: their sums
    /// and sample counts are zero. None: every channel.
    pub channels: Option<&'a [[bool; 3]]>,
}

impl ClusterJob<'_> {
    /// The channels of cluster `c` whose sums are wanted ([`ClusterJob::channels`]).
    pub fn wanted(&self, c: usize) -> [bool; 3] {
        self.channels.map_or([true; 3], |w| w[c])
    }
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

/// Strength of the projection's ridge towards the nearest cluster, relative to the
/// texel's mean squared sample (see [`crate::stages::projection`]).
pub const PROJECTION_RIDGE: f64 = 1e-3;

/// Strength of the projection's sum-to-one prior, relative to the texel's mean squared
/// sample.
pub const PROJECTION_SUM_TO_ONE: f64 = 1e-2;

/// One texel's regularised projection NNLS from its normal equations (`m` equations, a
/// tie going to basis BRDF `nearest`): the weights and the data term `|A w - b|²`. The
/// CPU reference of `projection_nnls`.
pub fn solve_projection(system: (&[f64], &[f64], f64), m: f64, nearest: usize) -> (Vec<f64>, f64) {
    solve_projection_sparse(system, m, nearest, 0.0)
}

/// [`solve_projection`] with the sparsity prior of [`crate::stages::projection::project`]:
/// `sparsity · bᵀb/m` times every weight but `nearest`'s added to the objective (on
/// `w ≥ 0` the L1 norm is linear, so it lowers those weights' right-hand sides).
pub fn solve_projection_sparse(
    (gram, atb, btb): (&[f64], &[f64], f64),
    m: f64,
    nearest: usize,
    sparsity: f64,
) -> (Vec<f64>, f64) {
    let k = atb.len();
    let lambda = PROJECTION_RIDGE * btb / m;
    let lambda_sum = PROJECTION_SUM_TO_ONE * btb / m;
    let mut g = gram.to_vec();
    let mut h = atb.to_vec();
    for a in 0..k {
        h[a] = h[a] / m + lambda_sum;
        for b in 0..k {
            g[a * k + b] = g[a * k + b] / m + lambda_sum;
        }
        g[a * k + a] += lambda;
    }
    // The objective is wᵀGw − 2hᵀw: a penalty s·w_c lowers h_c by s/2.
    let penalty = 0.5 * sparsity * btb / m;
    for (a, h) in h.iter_mut().enumerate() {
        if a != nearest {
            *h -= penalty;
        }
    }
    if k > 0 {
        h[nearest] += lambda;
    }
    let w = crate::math::linalg::nnls(&g, &h, k);
    // |Aw - b|² = bᵀb - 2 wᵀAᵀb + wᵀAᵀAw.
    let mut sq = btb;
    for a in 0..k {
        sq -= 2.0 * w[a] * atb[a];
        for b in 0..k {
            sq += w[a] * gram[a * k + b] * w[b];
        }
    }
    (w, sq.max(0.0))
}

/// Every texel's [`solve_projection_sparse`] from its normal equations (the texels of
/// `systems`, in order).
pub fn solve_projection_systems(
    data: &Lumitexels,
    texels: &[u32],
    systems: &ProjectionSystems,
    nearest: &[u32],
    sparsity: f64,
) -> ProjectionWeights {
    use rayon::prelude::*;
    let k = systems.k;
    let solved: Vec<(Vec<f64>, f64)> = (0..texels.len())
        .into_par_iter()
        .map(|i| {
            let m = 3.0 * data.samples_of(texels[i] as usize) as f64;
            let tie = if k > 0 { nearest[i] as usize } else { 0 };
            solve_projection_sparse(systems.texel(i), m, tie, sparsity)
        })
        .collect();
    ProjectionWeights {
        k,
        weights: solved.iter().flat_map(|s| s.0.iter().copied()).collect(),
        squared_residual: solved.iter().map(|s| s.1).collect(),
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

    /// Relative precision of the costs it returns (see
    /// [`crate::math::lm::LmOptions::cost_precision`]).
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
    /// [`crate::stages::projection`], a tie going to basis BRDF `nearest[i]`) and its
    /// squared residual.
    fn projection_weights(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
        nearest: &[u32],
    ) -> ProjectionWeights;

    /// `data` with the cosines taken against per-texel shading normals. A backend that
    /// keeps a device copy relights it there too, so later calls on the result upload
    /// nothing.
    fn relit(&self, data: &Lumitexels, normals: &[glam::Vec3]) -> Lumitexels;

    /// Drop what the backend keeps to speed up repeated LM sums over the same member
    /// lists (the GPU's member runs, a copy of the clustered samples). Only speed
    /// depends on it: the next sums upload what they need again. The normal rounds call
    /// it first: their LM runs on relit copies, so the clustering's runs are not read
    /// again, and they were held through the normal-fit problems (32 of the 223 bytes a
    /// sample the GPU fit of the big scan peaked at). Default: nothing kept.
    fn release_lm_cache(&self) {}

    /// Per-texel normal refinement (one small LM per texel; see
    /// [`crate::backend::normal_problems`]).
    fn normal_fit(
        &self,
        problems: &NormalProblems,
        basis: &[ClusterParams],
        options: &NormalFitOptions,
    ) -> Vec<NormalResult>;
}

/// What resampling made: the lumitexels (with their device copy attached when they were
/// made on a device), what it saw, and the shadow-map side of a depth-map path.
pub struct Resampled {
    pub lumitexels: Lumitexels,
    pub stats: ResampleStats,
    pub shadow_map_size: Option<u32>,
}

/// Photographs → lumitexels (SPEC section 1): for every (texel, image) pair that the
/// visibility rules accept, the radiance read bilinearly at the projected point, as a
/// BRDF sample. The CPU reference ray-casts visibility; a GPU resampler decides it with
/// depth and shadow maps and leaves the samples on its device.
pub trait Resampler {
    /// Short description for reports and progress ("cpu ray casting", "gpu (adapter)").
    fn name(&self) -> String;

    /// The path, as `report.json` and `inspect` name it.
    fn path(&self) -> crate::model::visibility::VisibilityPath;

    /// Progress steps of one resampling of `images` photographs (`on_step` is called that
    /// often).
    fn steps(&self, images: usize) -> u64;

    fn resample(
        &self,
        scan: &Scan,
        atlas: &Atlas,
        bvh: &MeshBvh,
        visibility: &VisibilityOptions,
        on_step: &mut dyn FnMut(),
    ) -> Result<Resampled, ScanError>;
}

/// Where a run computes: the backend of the fitting kernels and the resampler, chosen once
/// (by the command line, from `--backend`, `--adapter` and `--visibility`).
#[derive(Clone, Copy)]
pub struct Device<'a> {
    pub backend: &'a dyn Backend,
    pub resampler: &'a dyn Resampler,
}

/// What resampling saw, for `inspect` and `report.json`.
#[derive(Clone, Debug, Default)]
pub struct ResampleStats {
    pub texels: usize,
    pub samples: usize,
    /// (texel, image) pairs tested.
    pub pairs: u64,
    pub rejected: RejectionCounts,
    /// Per image: pixels excluded for bad values, and by the mask.
    pub bad_pixels: Vec<usize>,
    pub masked_pixels: Vec<usize>,
    /// Per image: samples accepted.
    pub samples_per_image: Vec<usize>,
    /// Per image: the largest usable pixel value per channel (a clipped photograph's
    /// saturation level; the fit's photograph check reads it).
    pub photo_max: Vec<[f32; 3]>,
    pub seconds: f64,
}

/// Renders the silhouettes of one mesh: the CPU reference or the GPU render pass.
pub trait SilhouetteRenderer {
    fn name(&self) -> String;
    fn silhouette(&self, k: &Intrinsics, pose: &Pose) -> Mask;

    /// The anti-aliased silhouette: the binary silhouette at `supersample` times the
    /// resolution, box-filtered (`supersample`² stratified samples a pixel). Both
    /// renderers share this, so GPU and CPU coverage differ exactly where their binary
    /// silhouettes do.
    fn coverage(&self, k: &Intrinsics, pose: &Pose, supersample: u32) -> Coverage {
        let fine = self.silhouette(&k.supersampled(supersample.max(1)), pose);
        Coverage::box_filtered(&Coverage::from_mask(&fine), supersample.max(1) as usize)
    }
}
