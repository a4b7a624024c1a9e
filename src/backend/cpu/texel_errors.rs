//! CPU reference of `shaders/texel_errors.wgsl`: every texel's error against every
//! candidate BRDF.

use rayon::prelude::*;

use crate::backend::cpu::{geometry, work_items};
use crate::model::lafortune::{model, ClusterParams};
use crate::model::lumitexels::Lumitexels;

/// CPU reference of the `texel_errors` kernel.
pub fn texel_errors(data: &Lumitexels, texels: &[u32], candidates: &[ClusterParams]) -> Vec<f64> {
    let k = candidates.len();
    let mut out = vec![0.0; texels.len() * k];
    if k == 0 {
        return out;
    }
    // Per item, per piece: the channel-summed squared errors against every candidate.
    let items = work_items(data, texels);
    let partials: Vec<Vec<f64>> = items
        .par_iter()
        .map(|item| {
            let mut sums = vec![0.0; item.len() * k];
            for (piece, row) in item.iter().zip(sums.chunks_mut(k)) {
                for (slot, cand) in row.iter_mut().zip(candidates) {
                    let mut sum = 0.0;
                    for s in piece.samples.clone() {
                        let g = geometry(data, s);
                        for c in 0..3 {
                            let e = model(&cand[c], &g) - data.r[s][c] as f64;
                            sum += e * e;
                        }
                    }
                    *slot = sum;
                }
            }
            sums
        })
        .collect();
    for (item, sums) in items.iter().zip(&partials) {
        for (piece, row) in item.iter().zip(sums.chunks(k)) {
            for (o, v) in out[piece.entry * k..(piece.entry + 1) * k]
                .iter_mut()
                .zip(row)
            {
                *o += v;
            }
        }
    }
    crate::backend::divide_by_sample_counts(&mut out, data, texels, k);
    out
}
