//! The one place that turns `--backend`, `--adapter`, `--visibility` and the global GPU
//! options into where a run computes: a [`Chosen`] backend and resampler.

use std::sync::Arc;

use anyhow::Result;

use crate::backend::cpu::resample_image::CpuResampler;
use crate::backend::cpu::CpuBackend;
use crate::backend::gpu::device::{GpuContext, GpuOptions};
use crate::backend::gpu::resample_image::{GpuResampler, GpuVisibilityOptions};
use crate::backend::gpu::GpuBackend;
use crate::backend::{Backend, Device, Resampler};

/// The options every command shares (`lumifit --help`).
#[derive(Clone, Debug)]
pub struct Global {
    pub quiet: bool,
    pub adapter: Option<String>,
    pub gpu: GpuOptions,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendChoice {
    Auto,
    Cpu,
    Gpu,
}

/// `--visibility`: where visibility and resampling run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum VisibilityChoice {
    Cpu,
    Gpu,
}

/// `--gpu-samples`: see [`GpuOptions::samples_on_device`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SamplesPlace {
    Device,
    Host,
}

/// `--gpu-projection-solve`: see [`GpuOptions::solve_projection_on_gpu`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SolvePlace {
    Gpu,
    Cpu,
}

/// The fitting kernels' backend of a run.
pub enum Kernels {
    Cpu(CpuBackend),
    Gpu(Box<GpuBackend>),
}

impl Kernels {
    pub fn backend(&self) -> &dyn Backend {
        match self {
            Kernels::Cpu(b) => b,
            Kernels::Gpu(b) => b.as_ref(),
        }
    }

    /// The GPU backend, for benchmarks that read its counters.
    pub fn gpu(&self) -> Option<&GpuBackend> {
        match self {
            Kernels::Cpu(_) => None,
            Kernels::Gpu(b) => Some(b.as_ref()),
        }
    }
}

enum Resamplers {
    Cpu(CpuResampler),
    Gpu(Box<GpuResampler>),
}

/// Where a run computes: the backend and the resampler, sharing one GPU context.
pub struct Chosen {
    pub kernels: Kernels,
    resampler: Resamplers,
}

impl Chosen {
    pub fn backend(&self) -> &dyn Backend {
        self.kernels.backend()
    }

    pub fn resampler(&self) -> &dyn Resampler {
        match &self.resampler {
            Resamplers::Cpu(r) => r,
            Resamplers::Gpu(r) => r.as_ref(),
        }
    }

    pub fn device(&self) -> Device<'_> {
        Device {
            backend: self.backend(),
            resampler: self.resampler(),
        }
    }
}

/// The CPU pair (reference backend, ray-cast resampling).
pub fn cpu() -> Chosen {
    Chosen {
        kernels: Kernels::Cpu(CpuBackend),
        resampler: Resamplers::Cpu(CpuResampler),
    }
}

/// The backend asked for. `gpu` needs an adapter (lavapipe counts) and fails without
/// one; `auto` takes a GPU adapter when one exists and otherwise the CPU, with a
/// one-line warning.
pub fn kernels(choice: BackendChoice, global: &Global) -> Result<Kernels> {
    let gpu = |ctx: GpuContext| Kernels::Gpu(Box::new(GpuBackend::with_options(ctx, global.gpu)));
    match choice {
        BackendChoice::Cpu => Ok(Kernels::Cpu(CpuBackend)),
        BackendChoice::Gpu => Ok(gpu(GpuContext::new(global.adapter.as_deref())?)),
        BackendChoice::Auto => match GpuContext::new(global.adapter.as_deref()) {
            Ok(ctx) => Ok(gpu(ctx)),
            Err(e) => {
                eprintln!("warning: {e}; using the CPU backend");
                Ok(Kernels::Cpu(CpuBackend))
            }
        },
    }
}

/// The backend asked for and the resampler: `--visibility`, or by default the backend's
/// device (the GPU's depth and shadow maps for a GPU backend, ray casting for the CPU).
/// A GPU resampler shares the GPU backend's context, so the samples it leaves on the
/// device are the ones the kernels read.
pub fn choose(
    choice: BackendChoice,
    visibility: Option<VisibilityChoice>,
    global: &Global,
) -> Result<Chosen> {
    let kernels = kernels(choice, global)?;
    let on_gpu = visibility.map_or(kernels.gpu().is_some(), |v| v == VisibilityChoice::Gpu);
    let resampler = if on_gpu {
        let ctx: Arc<GpuContext> = match kernels.gpu() {
            Some(g) => g.ctx.clone(),
            None => Arc::new(
                GpuContext::new(global.adapter.as_deref())
                    .map_err(|e| anyhow::anyhow!("--visibility gpu: {e}"))?,
            ),
        };
        Resamplers::Gpu(Box::new(GpuResampler::new(
            ctx,
            &GpuVisibilityOptions::default(),
        )))
    } else {
        Resamplers::Cpu(CpuResampler)
    };
    Ok(Chosen { kernels, resampler })
}

/// A GPU context for silhouette rendering (`register`): none on the CPU; with `auto`, none
/// (and a warning) when no adapter opens.
pub fn silhouette_context(
    choice: BackendChoice,
    global: &Global,
) -> Result<Option<Arc<GpuContext>>> {
    let adapter = global.adapter.as_deref();
    match choice {
        BackendChoice::Cpu => Ok(None),
        BackendChoice::Gpu => Ok(Some(Arc::new(GpuContext::new(adapter)?))),
        BackendChoice::Auto => match GpuContext::new(adapter) {
            Ok(ctx) => Ok(Some(Arc::new(ctx))),
            Err(e) => {
                eprintln!("warning: {e}; rendering silhouettes on the CPU");
                Ok(None)
            }
        },
    }
}
