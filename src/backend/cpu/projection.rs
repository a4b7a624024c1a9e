//! CPU reference of `shaders/projection.wgsl`: per texel, the normal equations of its
//! projection onto the basis (`projection`), and their regularised NNLS solve
//! (`projection_weights`, the reference of `projection_nnls`).
//!
//! A texel's few samples often miss its highlight, and then many blends fit them equally
//! well (a diffuse–metal blend seen only off the metal's highlight says little about how
//! much metal it holds). Two weak priors pick among them: materials blend as area
//! fractions, so the weights should sum to about one, and a tie goes to the texel's
//! nearest cluster (the one-hot weight `e_c`):
//! `min |A w - b|²/m + λ_1 (1ᵀw - 1)² + λ_c |w - e_c|²` with `m` the number of equations,
//! `λ_1 = SUM_TO_ONE · bᵀb/m` and `λ_c = RIDGE · bᵀb/m`. That is still a linear NNLS
//! (its normal equations gain `λ_1 11ᵀ + λ_c I` and `λ_1 1 + λ_c e_c`), solved exactly by
//! [`crate::math::linalg::nnls`] in [`crate::backend::solve_projection`] (constants
//! [`crate::backend::PROJECTION_RIDGE`], [`crate::backend::PROJECTION_SUM_TO_ONE`]).

use rayon::prelude::*;

use crate::backend::cpu::{geometry, CHUNK};
use crate::backend::{ProjectionSystems, ProjectionWeights};
use crate::model::lafortune::{model, ClusterParams};
use crate::model::lumitexels::Lumitexels;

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

/// Solve every texel's regularised NNLS from its normal equations (`nearest[i]`: the
/// basis BRDF a tie goes to): the CPU reference of [`crate::backend::Backend::projection_weights`].
pub fn projection_weights(
    data: &Lumitexels,
    texels: &[u32],
    systems: &ProjectionSystems,
    nearest: &[u32],
) -> ProjectionWeights {
    crate::backend::solve_projection_systems(data, texels, systems, nearest, 0.0)
}
