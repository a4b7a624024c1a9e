//! `lumifit fit-samples`: one BRDF fitted to measured samples of a homogeneous material
//! (SPEC section 4), e.g. from a gonioreflectometer.
//!
//! The samples become a single lumitexel and go through the same backend and LM code
//! as a cluster of a scan; the cost is then the mean over samples of the channel-summed
//! squared error, as the peers report it.

use crate::backend::Backend;
use crate::io::samples_csv::SampleSet;
use crate::math::lm::{LmOptions, Summary};
use crate::model::lafortune::{BasisModel, ClusterParams, Lafortune};
use crate::model::lumitexels::Lumitexels;
use crate::stages::cluster::{fit_clusters, initial_guesses};

/// The result of fitting one BRDF to samples.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SamplesFit {
    pub material: Lafortune,
    /// Mean over samples of the channel-summed squared error.
    pub cost: f64,
    /// The final LM run, on all samples.
    pub lm: [Summary; 3],
    /// Samples on which the exponent starts competed (all of them for small sets).
    pub start_samples: usize,
    /// Backend passes: over the start subsample, then over all samples.
    pub start_evaluations: usize,
    pub evaluations: usize,
    pub seconds: f64,
}

/// Above this many samples the exponent starts compete on an evenly strided subsample of
/// START_SUBSAMPLE samples, and only the best start (per channel) is refined on all of
/// them: the starts only pick the basin, and a million noisy samples do not move it, but
/// they cost every start's LM iterations a full pass each. 32768 keeps about 200 samples
/// in an n = 80 lobe of random directions; on peers.sh's two-lobe millions (two seeds)
/// it ends at the same cost to 12 digits as 65536 did, with the start phase half as long.
pub const START_SUBSAMPLE: usize = 32768;

/// Every `n / count`-th sample of a one-lumitexel set, as a one-lumitexel set.
pub(crate) fn strided_subsample(data: &Lumitexels, count: usize) -> Lumitexels {
    let n = data.sample_count();
    let stride = (n / count.max(1)).max(1);
    let pick: Vec<usize> = (0..n).step_by(stride).collect();
    Lumitexels {
        offsets: vec![0, pick.len() as u32],
        image: pick.iter().map(|&s| data.image[s]).collect(),
        w_i: pick.iter().map(|&s| data.w_i[s]).collect(),
        w_o: pick.iter().map(|&s| data.w_o[s]).collect(),
        cos_i: pick.iter().map(|&s| data.cos_i[s]).collect(),
        cos_o: pick.iter().map(|&s| data.cos_o[s]).collect(),
        cos_io: pick.iter().map(|&s| data.cos_io[s]).collect(),
        r: pick.iter().map(|&s| data.r[s]).collect(),
        spread: if data.spread.is_empty() {
            Default::default()
        } else {
            pick.iter().map(|&s| data.spread[s]).collect()
        },
        device: Default::default(),
    }
}

/// Fit one Lafortune BRDF with `lobes` lobes from `starts` exponent starts.
pub fn fit_samples(
    backend: &dyn Backend,
    set: &SampleSet,
    lobes: usize,
    starts: usize,
    options: &LmOptions,
) -> SamplesFit {
    fit_samples_model(backend, set, BasisModel::Lafortune, lobes, starts, options)
}

/// Fit one BRDF of `model` (with `lobes` Lafortune lobes) from `starts` starts.
pub fn fit_samples_model(
    backend: &dyn Backend,
    set: &SampleSet,
    model: BasisModel,
    lobes: usize,
    starts: usize,
    options: &LmOptions,
) -> SamplesFit {
    let t = std::time::Instant::now();
    let members = vec![vec![0u32]];
    let lobes = lobes.clamp(1, crate::model::lafortune::MAX_LOBES);
    let data = &set.lumitexels;
    let n = data.sample_count();
    let (guesses, start_samples, start_evaluations) = if starts > 1 && n > 2 * START_SUBSAMPLE {
        let sub = strided_subsample(data, START_SUBSAMPLE);
        let guesses = initial_guesses(backend, &sub, &members, model, lobes, starts);
        let fit = fit_clusters(backend, &sub, &members, &guesses, options, false);
        (
            vec![vec![fit.params[0]]],
            sub.sample_count(),
            fit.evaluations + 1,
        )
    } else {
        (
            initial_guesses(backend, data, &members, model, lobes, starts),
            n,
            0,
        )
    };
    let fit = fit_clusters(backend, data, &members, &guesses, options, false);
    SamplesFit {
        material: Lafortune::from_channels(&fit.params[0]),
        cost: fit.costs[0],
        lm: fit.summaries[0],
        start_samples,
        start_evaluations,
        evaluations: fit.evaluations + usize::from(start_evaluations == 0),
        seconds: t.elapsed().as_secs_f64(),
    }
}

/// The cost (mean channel-summed squared error) of a material on a sample set.
pub fn cost_of(backend: &dyn Backend, set: &SampleSet, material: &Lafortune) -> f64 {
    let params: ClusterParams = [
        material.channel(0),
        material.channel(1),
        material.channel(2),
    ];
    backend.texel_errors(&set.lumitexels, &[0], &[params])[0]
}
