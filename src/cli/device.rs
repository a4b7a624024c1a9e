//! The one place that turns `--backend`, `--adapter`, `--visibility` and the global GPU
//! options into where a run computes: a [`Chosen`] backend and resampler.

use std::sync::Arc;

use anyhow::Result;

use crate::backend::cpu::resample_image::CpuResampler;
use crate::backend::cpu::CpuBackend;
use crate::backend::gpu::device::{probe_adapter, GpuContext, GpuOptions};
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
    /// What `--backend auto` chose and why; None for `cpu` and `gpu`.
    pub auto: Option<AutoChoice>,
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
        auto: None,
    }
}

/// The kind of adapter `--backend auto` is offered, as far as its choice depends on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterKind {
    /// A GPU: discrete, integrated, virtual or unknown hardware.
    Hardware,
    /// A driver that runs the kernels on the host's cores (lavapipe/llvmpipe,
    /// SwiftShader): the same cores the CPU backend uses.
    Software,
}

/// What `--backend auto` knows of the adapter it would open.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterFacts {
    pub name: String,
    /// As wgpu reports it (`DiscreteGpu`, `Cpu`, ...), for the report.
    pub device_type: String,
    pub kind: AdapterKind,
}

impl AdapterFacts {
    pub fn from_info(info: &wgpu::AdapterInfo) -> AdapterFacts {
        AdapterFacts::new(&info.name, info.device_type)
    }

    /// Software: a CPU device type, or the name of a known software driver (some report
    /// another type).
    pub fn new(name: &str, device_type: wgpu::DeviceType) -> AdapterFacts {
        let lower = name.to_lowercase();
        let software = device_type == wgpu::DeviceType::Cpu
            || ["llvmpipe", "lavapipe", "swiftshader", "softpipe"]
                .iter()
                .any(|s| lower.contains(s));
        AdapterFacts {
            name: name.to_string(),
            device_type: format!("{device_type:?}"),
            kind: if software {
                AdapterKind::Software
            } else {
                AdapterKind::Hardware
            },
        }
    }
}

/// The work a run is about to do, as far as `--backend auto`'s choice depends on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Work {
    /// A scan's fit: photographs, atlas texels, the fits the run makes (validation's
    /// candidates and the refit on all photographs, or one) and their most lobes.
    Scan {
        photographs: usize,
        texels: u64,
        fits: usize,
        max_lobes: usize,
    },
    /// `fit-samples`: rows of the samples CSV.
    Samples { samples: usize },
    /// Not known when the backend is chosen (benchmarks, the demo before synthesis):
    /// decided as a scan.
    Unknown,
}

/// Below this many samples even a hardware GPU is not worth opening: the CPU backend fits
/// 100,000 two-lobe samples in about 0.65 s on 2 cores, less on more, and opening a
/// device and compiling its kernels costs a few tenths of a second on any driver (not
/// measured on a hardware GPU here).
pub const HARDWARE_GPU_MIN_SAMPLES: usize = 100_000;

/// A software adapter takes sample fits from this many samples on. lavapipe fits 1M
/// two-lobe samples in 0.35–0.6 s against the CPU backend's 0.5–1.2 s (the CPU's time
/// is the one that suffers when another process shares the cores), but costs about
/// 0.6 s to open and compile its kernels: the break-even is 0.6 / (0.5 − 0.35) = 4M
/// samples on an idle machine, under 1M on a busy one. Whole processes, 3M samples:
/// CPU 1.96–3.60 s, lavapipe 2.16–2.33 s.
pub const SOFTWARE_GPU_MIN_SAMPLES: usize = 4_000_000;

/// A software adapter takes a validated multi-lobe fit from this many photograph–texel
/// pairs on: below, its fixed costs (about 0.6 s to open and compile its kernels here)
/// are not won back. Measured on 2 cores: 16 photographs × 64² (65,536 pairs) within
/// the noise (4.08–4.52 s on the CPU, 3.51–4.94 s on lavapipe, which fits a different
/// model there), 48 × 64² (196,608) 1.2–1.37 times faster on lavapipe.
pub const SOFTWARE_GPU_MIN_PAIRS: u64 = 150_000;

/// A software adapter takes a single fit (one lobe, `--validate 0`) within this range of
/// photograph–texel pairs. Measured on 2 cores (docs/measurements.md, issue 20,
/// `scripts/speed_bench.py`): 48 × 64² (196,608 pairs) 3.80 s on the CPU against 5.75 s
/// on lavapipe, 48 × 256² (3.1M) 34.2 s against 28.2 s (its clustering 1.6 times the
/// CPU's): the break-even, linearly between them, is near 0.9M pairs. Above the range
/// neither speed nor lavapipe's peak memory (6.4 times the CPU's at 3.1M pairs) is
/// measured, so the CPU keeps those.
pub const SOFTWARE_GPU_SINGLE_FIT_PAIRS: std::ops::RangeInclusive<u64> = 1_000_000..=4_000_000;

/// What `--backend auto` chose, and why (printed on standard error, kept in reports).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AutoChoice {
    /// `Cpu` or `Gpu`.
    pub backend: BackendChoice,
    pub reason: String,
    /// The adapter it was offered, if any.
    pub adapter: Option<AdapterFacts>,
}

/// `--backend auto`: a pure function of the adapter on offer, the host's cores and the
/// work. A hardware GPU takes every scan and all but small sample sets. A software
/// adapter computes on the same cores as the CPU backend; measured on 2 cores
/// (docs/measurements.md, issue 20, 48 photographs, 64² atlas) it is slower on one fit
/// (1 lobe 5.74 s against 2.86 s; 2 lobes 7.75 against 8.13; 3 lobes 7.80 against 7.41:
/// its resampling costs more than its clustering saves) and faster on a validated fit,
/// whose multi-lobe candidates it clusters 1.4–2.3 times faster (19.1–21.4 s against
/// 25.6–26.1 s).
/// So scans go to it for several fits with two lobes or more from
/// [`SOFTWARE_GPU_MIN_PAIRS`] photograph–texel pairs on, and for other fits within
/// [`SOFTWARE_GPU_SINGLE_FIT_PAIRS`] (its resampling no longer renders each depth map once
/// per pass: at the default scan's size its clustering wins); sample fits from
/// [`SOFTWARE_GPU_MIN_SAMPLES`] on.
pub fn auto_choice(adapter: Option<&AdapterFacts>, cores: usize, work: Work) -> AutoChoice {
    let choice = |backend, reason: String| AutoChoice {
        backend,
        reason,
        adapter: adapter.cloned(),
    };
    let Some(facts) = adapter else {
        return choice(BackendChoice::Cpu, "no GPU adapter".into());
    };
    let name = &facts.name;
    match (facts.kind, work) {
        (AdapterKind::Hardware, Work::Samples { samples }) if samples < HARDWARE_GPU_MIN_SAMPLES => {
            choice(
                BackendChoice::Cpu,
                format!("{samples} samples are too few to pay for opening the GPU {name} (below {HARDWARE_GPU_MIN_SAMPLES})"),
            )
        }
        (AdapterKind::Hardware, _) => {
            choice(BackendChoice::Gpu, format!("hardware GPU {name} ({})", facts.device_type))
        }
        (AdapterKind::Software, Work::Samples { samples }) if samples >= SOFTWARE_GPU_MIN_SAMPLES => {
            choice(
                BackendChoice::Gpu,
                format!("software adapter {name} on {cores} cores, {samples} samples: from {SOFTWARE_GPU_MIN_SAMPLES} on its faster fit outweighs its fixed costs"),
            )
        }
        (AdapterKind::Software, Work::Samples { samples }) => choice(
            BackendChoice::Cpu,
            format!("software adapter {name} on {cores} cores, {samples} samples: below {SOFTWARE_GPU_MIN_SAMPLES} its fixed costs outweigh its faster fit"),
        ),
        (
            AdapterKind::Software,
            Work::Scan {
                photographs,
                texels,
                fits,
                max_lobes,
            },
        ) if fits > 1 && max_lobes >= 2 => {
            let pairs = photographs as u64 * texels;
            if pairs >= SOFTWARE_GPU_MIN_PAIRS {
                choice(
                    BackendChoice::Gpu,
                    format!("software adapter {name} on {cores} cores, {fits} fits of up to {max_lobes} lobes on {photographs} photographs x {texels} texels: it clusters multi-lobe fits faster than the CPU backend"),
                )
            } else {
                choice(
                    BackendChoice::Cpu,
                    format!("software adapter {name} on {cores} cores, {photographs} photographs x {texels} texels: too small a scan to win back its fixed costs (below {SOFTWARE_GPU_MIN_PAIRS} pairs)"),
                )
            }
        }
        (
            AdapterKind::Software,
            Work::Scan {
                photographs,
                texels,
                ..
            },
        ) if SOFTWARE_GPU_SINGLE_FIT_PAIRS.contains(&(photographs as u64 * texels)) => choice(
            BackendChoice::Gpu,
            format!("software adapter {name} on {cores} cores, {photographs} photographs x {texels} texels: between {} and {} pairs it clusters faster than the CPU backend by more than its resampling costs", SOFTWARE_GPU_SINGLE_FIT_PAIRS.start(), SOFTWARE_GPU_SINGLE_FIT_PAIRS.end()),
        ),
        (AdapterKind::Software, _) => choice(
            BackendChoice::Cpu,
            format!("software adapter {name} computes on the same {cores} cores as the CPU backend and is slower on a single fit of this size (it is faster between {} and {} photograph-texel pairs)", SOFTWARE_GPU_SINGLE_FIT_PAIRS.start(), SOFTWARE_GPU_SINGLE_FIT_PAIRS.end()),
        ),
    }
}

/// What auto chose, for a run's report: `backend` with the reason appended, and the
/// adapter object with the reason (the adapter on offer, `"used": false`, when the CPU
/// was chosen over it).
pub fn explain_in_report(
    auto: &AutoChoice,
    backend: &mut String,
    adapter: &mut Option<serde_json::Value>,
) {
    backend.push_str(&format!(" (auto: {})", auto.reason));
    match (adapter.as_mut(), &auto.adapter) {
        (Some(serde_json::Value::Object(map)), _) => {
            map.insert("auto".into(), auto.reason.clone().into());
        }
        (None, Some(facts)) => {
            *adapter = Some(serde_json::json!({
                "name": facts.name,
                "device_type": facts.device_type,
                "used": false,
                "auto": auto.reason,
            }));
        }
        _ => {}
    }
}

/// The adapter probe of `--backend auto`, started early on its own thread: loading the
/// Vulkan drivers to enumerate adapters takes about 0.1 s here, which then overlaps the
/// reading of the inputs instead of adding to it.
pub struct Probe(Option<std::thread::JoinHandle<Option<AdapterFacts>>>);

impl Probe {
    /// Start probing when `choice` is `auto` (nothing otherwise).
    pub fn start(choice: BackendChoice, global: &Global) -> Probe {
        if choice != BackendChoice::Auto {
            return Probe(None);
        }
        let filter = global.adapter.clone();
        Probe(Some(std::thread::spawn(move || {
            probe_adapter(filter.as_deref()).map(|info| AdapterFacts::from_info(&info))
        })))
    }

    fn facts(mut self, global: &Global) -> Option<AdapterFacts> {
        match self.0.take() {
            Some(handle) => handle.join().unwrap_or(None),
            None => probe_adapter(global.adapter.as_deref()).map(|i| AdapterFacts::from_info(&i)),
        }
    }
}

/// A probe not asked for (the command failed first) is waited for: the process must not
/// exit while a thread is inside the Vulkan loader.
impl Drop for Probe {
    fn drop(&mut self) {
        if let Some(handle) = self.0.take() {
            let _ = handle.join();
        }
    }
}

/// The backend asked for. `gpu` needs an adapter (lavapipe counts) and fails without
/// one; `auto` decides by [`auto_choice`], says so in one line on standard error, and
/// falls back to the CPU (with a warning) when the adapter it chose does not open.
pub fn kernels(choice: BackendChoice, work: Work, global: &Global) -> Result<Kernels> {
    Ok(kernels_explained(choice, work, global)?.0)
}

/// [`kernels`], with auto's choice when it chose.
pub fn kernels_explained(
    choice: BackendChoice,
    work: Work,
    global: &Global,
) -> Result<(Kernels, Option<AutoChoice>)> {
    kernels_probed(choice, work, Probe(None), global)
}

/// [`kernels_explained`] with the adapter probe already started ([`Probe::start`]).
pub fn kernels_probed(
    choice: BackendChoice,
    work: Work,
    probe: Probe,
    global: &Global,
) -> Result<(Kernels, Option<AutoChoice>)> {
    let gpu = |ctx: GpuContext| Kernels::Gpu(Box::new(GpuBackend::with_options(ctx, global.gpu)));
    let filter = global.adapter.as_deref();
    match choice {
        BackendChoice::Cpu => Ok((Kernels::Cpu(CpuBackend), None)),
        BackendChoice::Gpu => Ok((gpu(GpuContext::new(filter)?), None)),
        BackendChoice::Auto => {
            let facts = probe.facts(global);
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            let mut auto = auto_choice(facts.as_ref(), cores, work);
            let kernels = if auto.backend == BackendChoice::Gpu {
                match GpuContext::new(filter) {
                    Ok(ctx) => gpu(ctx),
                    Err(e) => {
                        auto.backend = BackendChoice::Cpu;
                        auto.reason = format!("{e}");
                        Kernels::Cpu(CpuBackend)
                    }
                }
            } else {
                Kernels::Cpu(CpuBackend)
            };
            let name = if auto.backend == BackendChoice::Gpu {
                "gpu"
            } else {
                "cpu"
            };
            eprintln!("backend auto: {name}: {}", auto.reason);
            Ok((kernels, Some(auto)))
        }
    }
}

/// The work of one fit (default options) of a synthetic scan made with `options`: what
/// the demo and the benchmarks run.
pub fn synth_work(options: &crate::lab::synth::SynthOptions) -> Work {
    Work::Scan {
        photographs: options.views * options.lights_per_view,
        texels: options.atlas as u64 * options.atlas as u64,
        fits: 1,
        max_lobes: crate::fit::FitOptions::default().cluster.lobes,
    }
}

/// The work of `lumifit fit` on `scan`: with validation, a fit per candidate (each
/// Lafortune lobe count, the GGX model, the chosen one on the mesh's normals and with the
/// projection's sparsity prior) and the refit; without, one fit of `lobes`.
pub fn scan_work(
    scan: &crate::io::scan::Scan,
    validation: &crate::fit::validate::ValidationOptions,
    lobes: usize,
) -> Work {
    let (fits, max_lobes) = if validation.fraction > 0.0 {
        let (lo, hi) = validation.lobes;
        let lafortune = validation.lafortune || !validation.ggx;
        let lobe_counts = if lafortune {
            hi.saturating_sub(lo) + 1
        } else {
            0
        };
        // Models, mesh normals, sparsity, shared shapes, the other folds, at most two
        // cluster counts on every fold, the refit.
        let folds = validation.folds.max(1);
        let fits = lobe_counts
            + usize::from(validation.ggx)
            + 1
            + usize::from(validation.try_sparsity)
            + usize::from(validation.try_shared_shape)
            + (folds - 1)
            + if validation.try_cluster_counts {
                2 * folds
            } else {
                0
            }
            + 1;
        (fits, if lafortune { hi } else { 1 })
    } else {
        (1, lobes)
    };
    Work::Scan {
        photographs: scan.images.len(),
        texels: scan.texture_size[0] as u64 * scan.texture_size[1] as u64,
        fits,
        max_lobes,
    }
}

/// The backend asked for and the resampler: `--visibility`, or by default the backend's
/// device (the GPU's depth and shadow maps for a GPU backend, ray casting for the CPU).
/// A GPU resampler shares the GPU backend's context, so the samples it leaves on the
/// device are the ones the kernels read.
pub fn choose(
    choice: BackendChoice,
    visibility: Option<VisibilityChoice>,
    work: Work,
    global: &Global,
) -> Result<Chosen> {
    choose_probed(choice, visibility, work, Probe(None), global)
}

/// [`choose`] with the adapter probe already started ([`Probe::start`]).
pub fn choose_probed(
    choice: BackendChoice,
    visibility: Option<VisibilityChoice>,
    work: Work,
    probe: Probe,
    global: &Global,
) -> Result<Chosen> {
    let (kernels, auto) = kernels_probed(choice, work, probe, global)?;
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
    Ok(Chosen {
        kernels,
        resampler,
        auto,
    })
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
