//! The CPU reference backend: f64 arithmetic over f32 samples, all cores (rayon),
//! deterministic (fixed chunks, summed in order).

use rayon::prelude::*;

use super::{Backend, ClusterJob, ClusterParams, NormalEquations, ProjectionSystems};
use crate::lafortune::{model, model_and_gradient, SampleGeometry, MAX_PARAMS};
use crate::resample::Lumitexels;

/// Texels per parallel work item of `projection`.
const CHUNK: usize = 256;
/// Samples per parallel work item of `lm_normal_equations` and `texel_errors`: items are
/// fixed by the data (so sums are deterministic), and a large lumitexel (a sample set of a
/// million samples is one) is split across items so every core takes part.
const ITEM_SAMPLES: usize = 16384;

#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

#[inline]
fn geometry(data: &Lumitexels, s: usize) -> SampleGeometry {
    SampleGeometry {
        cos_i: data.cos_i[s] as f64,
        cos_o: data.cos_o[s] as f64,
        cos_io: data.cos_io[s] as f64,
    }
}

/// A run of samples of entry `entry` of a texel list.
#[derive(Clone, Debug)]
struct Piece {
    entry: usize,
    samples: std::ops::Range<usize>,
}

/// The samples of `texels` (in order) as work items of about ITEM_SAMPLES samples each.
fn work_items(data: &Lumitexels, texels: &[u32]) -> Vec<Vec<Piece>> {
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

/// Accumulate samples of one texel (each of weight `weight`) into `ne` (three channels).
fn accumulate_samples(
    data: &Lumitexels,
    samples: std::ops::Range<usize>,
    weight: f64,
    params: &ClusterParams,
    ne: &mut [NormalEquations; 3],
) {
    let mut grad = [0.0; MAX_PARAMS];
    for s in samples {
        let g = geometry(data, s);
        for c in 0..3 {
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

/// CPU reference of the `lm_normal_equations` kernel.
pub fn lm_normal_equations(data: &Lumitexels, job: &ClusterJob) -> Vec<[NormalEquations; 3]> {
    let clusters = job.params.len();
    let partials: Vec<Vec<[NormalEquations; 3]>> = work_items(data, job.texels)
        .par_iter()
        .map(|item| {
            let mut local = vec![[NormalEquations::default(); 3]; clusters];
            for piece in item {
                let t = job.texels[piece.entry] as usize;
                let c = job.cluster[piece.entry] as usize;
                let weight = 1.0 / data.samples_of(t) as f64;
                accumulate_samples(
                    data,
                    piece.samples.clone(),
                    weight,
                    &job.params[c],
                    &mut local[c],
                );
            }
            local
        })
        .collect();
    let mut total = vec![[NormalEquations::default(); 3]; clusters];
    for part in &partials {
        for (sum, p) in total.iter_mut().zip(part) {
            for c in 0..3 {
                sum[c].add(&p[c]);
            }
        }
    }
    for t in &mut total {
        for ne in t.iter_mut() {
            ne.symmetrise();
        }
    }
    total
}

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
    super::divide_by_sample_counts(&mut out, data, texels, k);
    out
}

/// CPU reference of the `projection` kernel.
pub fn projection(data: &Lumitexels, texels: &[u32], basis: &[ClusterParams]) -> ProjectionSystems {
    let k = basis.len();
    let mut sys = ProjectionSystems {
        k,
        gram: vec![0.0; texels.len() * k * k],
        atb: vec![0.0; texels.len() * k],
        btb: vec![0.0; texels.len()],
    };
    sys.gram
        .par_chunks_mut(k * k * CHUNK)
        .zip(sys.atb.par_chunks_mut(k * CHUNK))
        .zip(sys.btb.par_chunks_mut(CHUNK))
        .zip(texels.par_chunks(CHUNK))
        .for_each(|(((gram, atb), btb), texels)| {
            let mut column = vec![0.0; k];
            for (i, &t) in texels.iter().enumerate() {
                let (g_out, a_out) = (
                    &mut gram[i * k * k..(i + 1) * k * k],
                    &mut atb[i * k..(i + 1) * k],
                );
                for s in data.range(t as usize) {
                    let g = geometry(data, s);
                    for c in 0..3 {
                        let b = data.r[s][c] as f64;
                        for (m, basis_m) in basis.iter().enumerate() {
                            column[m] = model(&basis_m[c], &g);
                        }
                        for m in 0..k {
                            a_out[m] += column[m] * b;
                            for n in m..k {
                                g_out[m * k + n] += column[m] * column[n];
                            }
                        }
                        btb[i] += b * b;
                    }
                }
                for m in 0..k {
                    for n in 0..m {
                        g_out[m * k + n] = g_out[n * k + m];
                    }
                }
            }
        });
    sys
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
}
