//! The CPU reference backend: f64 arithmetic over f32 samples, all cores (rayon),
//! deterministic (fixed chunks, summed in order).

use rayon::prelude::*;

use super::{Backend, ClusterJob, ClusterParams, NormalEquations, ProjectionSystems};
use crate::lafortune::{model, model_and_gradient, SampleGeometry, MAX_PARAMS};
use crate::resample::Lumitexels;

/// Texels per parallel work item.
const CHUNK: usize = 256;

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

/// Accumulate one texel's samples into `ne` (three channels) at `params`.
fn accumulate_texel(
    data: &Lumitexels,
    texel: usize,
    params: &ClusterParams,
    ne: &mut [NormalEquations; 3],
) {
    let range = data.range(texel);
    if range.is_empty() {
        return;
    }
    let weight = 1.0 / range.len() as f64;
    let mut grad = [0.0; MAX_PARAMS];
    for s in range {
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
    let partials: Vec<Vec<[NormalEquations; 3]>> = job
        .texels
        .par_chunks(CHUNK)
        .zip(job.cluster.par_chunks(CHUNK))
        .map(|(texels, owner)| {
            let mut local = vec![[NormalEquations::default(); 3]; clusters];
            for (&t, &c) in texels.iter().zip(owner) {
                accumulate_texel(
                    data,
                    t as usize,
                    &job.params[c as usize],
                    &mut local[c as usize],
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
    out.par_chunks_mut(k.max(1) * CHUNK)
        .zip(texels.par_chunks(CHUNK))
        .for_each(|(rows, texels)| {
            for (row, &t) in rows.chunks_mut(k.max(1)).zip(texels) {
                let range = data.range(t as usize);
                if range.is_empty() {
                    continue;
                }
                let inv = 1.0 / range.len() as f64;
                for (slot, cand) in row.iter_mut().zip(candidates) {
                    let mut sum = 0.0;
                    for s in range.clone() {
                        let g = geometry(data, s);
                        for c in 0..3 {
                            let e = model(&cand[c], &g) - data.r[s][c] as f64;
                            sum += e * e;
                        }
                    }
                    *slot = sum * inv;
                }
            }
        });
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
