//! CPU reference of `shaders/gather_samples.wgsl`: an LM member upload built from the
//! lumitexels on the host.

use bytemuck::Zeroable;

use crate::backend::layout::{gpu_sample, GpuSample};
use crate::model::lumitexels::Lumitexels;

/// The CPU reference of `gather_samples` (shaders/gather_samples.wgsl): a member
/// upload's samples, each lumitexel's `count` samples from `source` placed at `destination`
/// with weight `1 / count` (copies are whole lumitexels), zero samples between.
pub fn gather_samples(
    data: &Lumitexels,
    copies: &[(usize, usize, usize)],
    total: usize,
) -> Vec<GpuSample> {
    let mut gathered = vec![GpuSample::zeroed(); total];
    for &(destination, source, count) in copies {
        let weight = 1.0 / count as f32;
        for offset in 0..count {
            gathered[destination + offset] = gpu_sample(data, source + offset, weight);
        }
    }
    gathered
}
