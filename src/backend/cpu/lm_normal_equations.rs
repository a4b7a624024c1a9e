//! CPU reference of `shaders/lm_normal_equations.wgsl`: the Gauss–Newton sums of every
//! cluster and channel of an LM job.

use rayon::prelude::*;

use crate::backend::cpu::{accumulate_samples, work_items, ChannelSums};
use crate::backend::ClusterJob;
use crate::math::lm::NormalEquations;
use crate::model::lumitexels::Lumitexels;

/// CPU reference of the `lm_normal_equations` kernel.
pub fn lm_normal_equations(data: &Lumitexels, job: &ClusterJob) -> Vec<[NormalEquations; 3]> {
    let clusters = job.params.len();
    let partials: Vec<Vec<[ChannelSums; 3]>> = work_items(data, job.texels)
        .par_iter()
        .map(|item| {
            let mut local = vec![[ChannelSums::default(); 3]; clusters];
            for piece in item {
                let t = job.texels[piece.entry] as usize;
                let c = job.cluster[piece.entry] as usize;
                let weight = 1.0 / data.samples_of(t) as f64;
                accumulate_samples(
                    data,
                    piece.samples.clone(),
                    weight,
                    &job.params[c],
                    job.wanted(c),
                    &mut local[c],
                );
            }
            local
        })
        .collect();
    let mut total = vec![[ChannelSums::default(); 3]; clusters];
    for part in &partials {
        for (sum, p) in total.iter_mut().zip(part) {
            for c in 0..3 {
                sum[c].add(&p[c]);
            }
        }
    }
    total
        .iter()
        .map(|t| t.map(|c| c.normal_equations()))
        .collect()
}
