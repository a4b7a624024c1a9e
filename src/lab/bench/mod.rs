//! Benchmark figures that `lumifit bench` prints: kernel throughput of a backend on
//! synthetic lumitexels. Timings are measured here and printed; tests never time.

pub mod calibration;
pub mod commands;
pub mod inputs;
pub mod normals;
pub mod truth;

use std::time::Instant;

use crate::backend::{Backend, ClusterJob};
use crate::model::lafortune::{ChannelParams, ClusterParams, Lafortune};
use crate::model::lumitexels::Lumitexels;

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
    /// candidate for `texel_errors` and every basis BRDF for `projection`).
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

/// The first call's time, and the best of the calls after it: at least `repeats` and
/// for at least a second, so short calls are timed warm (lavapipe's first few
/// dispatches of a process run at half speed).
fn time_calls(repeats: usize, call: &mut dyn FnMut()) -> (f64, f64) {
    let t = Instant::now();
    call();
    let first = t.elapsed().as_secs_f64();
    let mut best = f64::INFINITY;
    let started = Instant::now();
    let mut done = 0;
    while done < repeats.max(1) || started.elapsed().as_secs_f64() < 1.0 {
        let t = Instant::now();
        call();
        best = best.min(t.elapsed().as_secs_f64());
        done += 1;
    }
    (first, best)
}

/// Time `lm_normal_equations` (all texels, texel `t` in cluster `t % k`),
/// `texel_errors` (all texels against all `k` candidates) and `projection` (all texels
/// onto the `k` BRDFs) on `data`.
pub fn kernel_throughput(
    backend: &dyn Backend,
    data: &Lumitexels,
    params: &[ClusterParams],
    repeats: usize,
) -> [KernelFigures; 3] {
    let texels: Vec<u32> = (0..data.texel_count() as u32).collect();
    let k = params.len();
    let cluster: Vec<u32> = texels.iter().map(|t| t % k as u32).collect();
    let job = ClusterJob {
        texels: &texels,
        cluster: &cluster,
        params,
        channels: None,
    };
    let samples = data.sample_count();
    // `per_sample`: how many BRDFs each sample is evaluated against.
    let figures = |kernel: &'static str, per_sample: usize, call: &mut dyn FnMut()| {
        let (first, best) = time_calls(repeats, call);
        KernelFigures {
            kernel,
            backend: backend.name(),
            samples,
            clusters: k,
            first_call_seconds: first,
            seconds: best,
            samples_per_second: (samples * per_sample) as f64 / best,
        }
    };
    [
        figures("lm_normal_equations", 1, &mut || {
            std::hint::black_box(backend.lm_normal_equations(data, &job));
        }),
        figures("texel_errors", k, &mut || {
            std::hint::black_box(backend.texel_errors(data, &texels, params));
        }),
        figures("projection", k, &mut || {
            std::hint::black_box(backend.projection(data, &texels, params));
        }),
    ]
}

/// Calls, seconds and sample evaluations of one [`Backend`] method.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct MethodTime {
    pub calls: usize,
    pub seconds: f64,
    /// Samples evaluated, counted once per cluster (`lm_normal_equations`), candidate
    /// (`texel_errors`) or basis BRDF (`projection`) they are evaluated against.
    pub evaluations: u64,
}

/// A backend that times every call of the one it wraps, for `bench fit`. It forwards
/// every [`Backend`] method: a default method not forwarded here would bypass the
/// wrapped backend's own.
pub struct TimedBackend<'a> {
    pub inner: &'a dyn Backend,
    times: std::sync::Mutex<[MethodTime; 4]>,
}

impl<'a> TimedBackend<'a> {
    pub fn new(inner: &'a dyn Backend) -> Self {
        TimedBackend {
            inner,
            times: Default::default(),
        }
    }

    /// (`lm_normal_equations`, `texel_errors`, `projection` with `projection_weights`,
    /// `normal_fit`); `normal_fit`'s evaluations are texels.
    pub fn times(&self) -> [(&'static str, MethodTime); 4] {
        let t = *self.times.lock().expect("not poisoned");
        [
            ("lm_normal_equations", t[0]),
            ("texel_errors", t[1]),
            ("projection", t[2]),
            ("normal_fit", t[3]),
        ]
    }

    fn record<T>(&self, method: usize, evaluations: u64, call: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = call();
        let mut times = self.times.lock().expect("not poisoned");
        times[method].calls += 1;
        times[method].seconds += start.elapsed().as_secs_f64();
        times[method].evaluations += evaluations;
        out
    }
}

fn samples_of(data: &Lumitexels, texels: &[u32]) -> u64 {
    texels
        .iter()
        .map(|&t| data.samples_of(t as usize) as u64)
        .sum()
}

impl Backend for TimedBackend<'_> {
    fn name(&self) -> String {
        self.inner.name()
    }

    fn adapter(&self) -> Option<serde_json::Value> {
        self.inner.adapter()
    }

    fn cost_precision(&self) -> f64 {
        self.inner.cost_precision()
    }

    fn release_lm_cache(&self) {
        self.inner.release_lm_cache()
    }

    fn relit(
        &self,
        data: &crate::model::lumitexels::Lumitexels,
        normals: &[glam::Vec3],
    ) -> crate::model::lumitexels::Lumitexels {
        self.inner.relit(data, normals)
    }

    fn normal_fit(
        &self,
        problems: &crate::backend::normal_problems::NormalProblems,
        basis: &[ClusterParams],
        options: &crate::backend::normal_problems::NormalFitOptions,
    ) -> Vec<crate::backend::normal_problems::NormalResult> {
        let start = Instant::now();
        let out = self.inner.normal_fit(problems, basis, options);
        let mut times = self.times.lock().expect("not poisoned");
        times[3].calls += 1;
        times[3].seconds += start.elapsed().as_secs_f64();
        times[3].evaluations += out.len() as u64;
        out
    }

    fn lm_normal_equations(
        &self,
        data: &Lumitexels,
        job: &ClusterJob,
    ) -> Vec<[crate::math::lm::NormalEquations; 3]> {
        self.record(0, samples_of(data, job.texels), || {
            self.inner.lm_normal_equations(data, job)
        })
    }

    fn texel_errors(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        candidates: &[ClusterParams],
    ) -> Vec<f64> {
        let evaluations = samples_of(data, texels) * candidates.len() as u64;
        self.record(1, evaluations, || {
            self.inner.texel_errors(data, texels, candidates)
        })
    }

    fn projection(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
    ) -> crate::backend::ProjectionSystems {
        let evaluations = samples_of(data, texels) * basis.len() as u64;
        self.record(2, evaluations, || {
            self.inner.projection(data, texels, basis)
        })
    }

    /// The timed normal equations of [`Backend::projection`], solved by the CPU reference:
    /// the benchmark times the projection kernel on every backend alike.
    fn projection_weights(
        &self,
        data: &Lumitexels,
        texels: &[u32],
        basis: &[ClusterParams],
        nearest: &[u32],
    ) -> crate::backend::ProjectionWeights {
        crate::backend::cpu::projection::projection_weights(
            data,
            texels,
            &self.projection(data, texels, basis),
            nearest,
        )
    }
}
