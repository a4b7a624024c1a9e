//! Host side of `shaders/projection.wgsl`: the normal equations (`projection`,
//! `projection_wide`), or the whole regularised NNLS on the device (`projection_nnls`,
//! up to [`NNLS_BASIS`] basis BRDFs).

use crate::backend::gpu::dispatch::params_words;
use crate::backend::gpu::resident::DeviceSamples;
use crate::backend::gpu::GpuBackend;
use crate::backend::layout::LOOP_LIMIT;
use crate::backend::{Backend, ProjectionSystems, ProjectionWeights};
use crate::model::lafortune::ClusterParams;
use crate::model::lumitexels::Lumitexels;

/// Most basis BRDFs the vector projection kernel holds (VECTOR_BASIS in projection.wgsl).
pub(crate) const VECTOR_BASIS: usize = 8;

/// Most basis BRDFs the projection kernels hold (MAX_BASIS in projection.wgsl).
pub const MAX_BASIS: usize = 16;

/// Most basis BRDFs `projection_nnls` solves (more go the normal-equation way).
pub(crate) const NNLS_BASIS: usize = 4;

pub(crate) fn projection(
    gpu: &GpuBackend,
    data: &Lumitexels,
    texels: &[u32],
    basis: &[ClusterParams],
) -> ProjectionSystems {
    let k = basis.len();
    if k > MAX_BASIS {
        // The kernel holds at most MAX_BASIS columns; more go to the CPU reference.
        return crate::backend::cpu::projection::projection(data, texels, basis);
    }
    let stride = k * k + k + 1;
    let mut sys = ProjectionSystems {
        k,
        gram: vec![0.0; texels.len() * k * k],
        atb: vec![0.0; texels.len() * k],
        btb: vec![0.0; texels.len()],
    };
    if k == 0 || texels.is_empty() {
        return sys;
    }
    let lobes = basis[0][0].variant();
    let guard = gpu.ensure_uploaded(data);
    let up: &DeviceSamples = &guard;
    let params = gpu.storage("params", bytemuck::cast_slice(&params_words(basis)));
    // Loop iterations per sample in the kernel: pieces stay under LOOP_LIMIT.
    let (kernel, per_sample) = if k <= VECTOR_BASIS {
        (&gpu.kernels(lobes).projection, 1)
    } else {
        (
            &gpu.kernels(lobes).projection_wide,
            1 + 3 * (1 + 2 * k + k * (k + 1) / 2),
        )
    };
    let max_piece = (LOOP_LIMIT / 2 / per_sample).max(1);
    let per_chunk = GpuBackend::pieces(up, data, texels, max_piece);
    // A lumitexel's pieces add up (the sums are over its samples).
    gpu.run_pieces(
        kernel,
        up,
        &per_chunk,
        lobes,
        k,
        &params,
        1,
        stride,
        None,
        |j, v| {
            for m in 0..k * k {
                sys.gram[j * k * k + m] += v[m] as f64;
            }
            for m in 0..k {
                sys.atb[j * k + m] += v[k * k + m] as f64;
            }
            sys.btb[j] += v[k * k + k] as f64;
        },
    );
    sys
}

pub(crate) fn projection_weights(
    gpu: &GpuBackend,
    data: &Lumitexels,
    texels: &[u32],
    basis: &[ClusterParams],
    nearest: &[u32],
) -> ProjectionWeights {
    let k = basis.len();
    if !gpu.solve_projection_on_gpu || k == 0 || k > NNLS_BASIS || texels.is_empty() {
        return crate::backend::cpu::projection::projection_weights(
            data,
            texels,
            &gpu.projection(data, texels, basis),
            nearest,
        );
    }
    let lobes = basis[0][0].variant();
    let guard = gpu.ensure_uploaded(data);
    let up: &DeviceSamples = &guard;
    let params = gpu.storage("params", bytemuck::cast_slice(&params_words(basis)));
    // A texel is solved whole: one piece, under the loop limit with the 15 supports.
    let max_piece = LOOP_LIMIT / 2 - 16;
    let mut per_chunk = GpuBackend::pieces(up, data, texels, max_piece);
    let mut pieces_of = vec![0u32; texels.len()];
    for piece in per_chunk.iter().flatten() {
        pieces_of[piece.0] += 1;
    }
    for pieces in &mut per_chunk {
        pieces.retain(|p| pieces_of[p.0] == 1);
    }
    let mut out = ProjectionWeights {
        k,
        weights: vec![0.0; texels.len() * k],
        squared_residual: vec![0.0; texels.len()],
    };
    gpu.run_pieces(
        &gpu.kernels(lobes).projection_nnls,
        up,
        &per_chunk,
        lobes,
        k,
        &params,
        1,
        k + 1,
        Some(nearest),
        |j, v| {
            for a in 0..k {
                out.weights[j * k + a] = v[a] as f64;
            }
            out.squared_residual[j] = v[k] as f64;
        },
    );
    drop(guard);
    // Texels of more than one piece (longer than a piece, or across chunks): their
    // normal equations add up over the pieces, and the CPU solves them.
    let split: Vec<usize> = (0..texels.len()).filter(|&j| pieces_of[j] > 1).collect();
    if !split.is_empty() {
        let list: Vec<u32> = split.iter().map(|&j| texels[j]).collect();
        let ties: Vec<u32> = split.iter().map(|&j| nearest[j]).collect();
        let solved = crate::backend::cpu::projection::projection_weights(
            data,
            &list,
            &gpu.projection(data, &list, basis),
            &ties,
        );
        for (i, &j) in split.iter().enumerate() {
            out.weights[j * k..(j + 1) * k].copy_from_slice(&solved.weights[i * k..(i + 1) * k]);
            out.squared_residual[j] = solved.squared_residual[i];
        }
    }
    out
}
