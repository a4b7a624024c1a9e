//! Benchmark figures that `lumifit bench` prints: kernel throughput of a backend on
//! synthetic lumitexels. Timings are measured here and printed; tests never time.

use std::time::Instant;

use crate::backend::{Backend, ClusterJob, ClusterParams};
use crate::lafortune::{ChannelParams, Lafortune};
use crate::resample::Lumitexels;

/// Throughput of one kernel on one data set.
#[derive(Clone, Debug, serde::Serialize)]
pub struct KernelFigures {
    pub kernel: &'static str,
    pub backend: String,
    pub samples: usize,
    pub clusters: usize,
    /// The first call, which on the GPU includes uploading the lumitexels.
    pub first_call_seconds: f64,
    /// Best of the repeated calls after the first.
    pub seconds: f64,
    /// Samples per second (every sample with all three channels, against every
    /// candidate for `texel_errors`).
    pub samples_per_second: f64,
}

/// The parameters of `materials`, slightly off so the residuals are not zero.
pub fn perturbed(materials: &[Lafortune]) -> Vec<ClusterParams> {
    materials
        .iter()
        .map(|m| {
            [0, 1, 2].map(|c| {
                let mut ch: ChannelParams = m.channel(c);
                let count = ch.count();
                for v in ch.p.iter_mut().take(count) {
                    *v *= 1.03;
                }
                ch
            })
        })
        .collect()
}

fn time_calls(repeats: usize, mut call: impl FnMut()) -> (f64, f64) {
    let t = Instant::now();
    call();
    let first = t.elapsed().as_secs_f64();
    let mut best = f64::INFINITY;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        call();
        best = best.min(t.elapsed().as_secs_f64());
    }
    (first, best)
}

/// Time `lm_normal_equations` (all texels, texel `t` in cluster `t % k`) and
/// `texel_errors` (all texels against all `k` candidates) on `data`.
pub fn kernel_throughput(
    backend: &dyn Backend,
    data: &Lumitexels,
    params: &[ClusterParams],
    repeats: usize,
) -> [KernelFigures; 2] {
    let texels: Vec<u32> = (0..data.texel_count() as u32).collect();
    let k = params.len();
    let cluster: Vec<u32> = texels.iter().map(|t| t % k as u32).collect();
    let job = ClusterJob {
        texels: &texels,
        cluster: &cluster,
        params,
    };
    let samples = data.sample_count();
    let (first, best) = time_calls(repeats, || {
        std::hint::black_box(backend.lm_normal_equations(data, &job));
    });
    let lm = KernelFigures {
        kernel: "lm_normal_equations",
        backend: backend.name(),
        samples,
        clusters: k,
        first_call_seconds: first,
        seconds: best,
        samples_per_second: samples as f64 / best,
    };
    let (first, best) = time_calls(repeats, || {
        std::hint::black_box(backend.texel_errors(data, &texels, params));
    });
    let errors = KernelFigures {
        kernel: "texel_errors",
        backend: backend.name(),
        samples,
        clusters: k,
        first_call_seconds: first,
        seconds: best,
        samples_per_second: (samples * k) as f64 / best,
    };
    [lm, errors]
}
