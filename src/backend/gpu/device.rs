//! The GPU context (adapter, device, queue, limits), its errors, and the GPU backend's
//! options.

use crate::backend::layout::SAMPLES_PER_ROW;

#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter{filter}: install a Vulkan driver (Debian: apt-get install mesa-vulkan-drivers) or use --backend cpu", filter = .0.as_ref().map(|f| format!(" matching \"{f}\"")).unwrap_or_default())]
    NoAdapter(Option<String>),
    #[error("GPU adapter {adapter} allows textures of only {found} texels a side; lumifit needs {needed} (use --backend cpu)")]
    TextureTooSmall {
        adapter: String,
        found: u32,
        needed: u32,
    },
    #[error("cannot open the GPU device {adapter}: {source}")]
    RequestDevice {
        adapter: String,
        #[source]
        source: wgpu::RequestDeviceError,
    },
}

/// What the report says about the adapter.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterReport {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub driver_info: String,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_compute_workgroups_per_dimension: u32,
    pub max_texture_dimension_2d: u32,
}

/// The one GPU context of a run: adapter, device and queue, created once and passed in.
pub struct GpuContext {
    /// Unique in the process: what device copies of a data set are matched by.
    pub id: u64,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: AdapterReport,
    pub limits: wgpu::Limits,
}

impl GpuContext {
    /// Open the first adapter whose name contains `filter` (case-insensitive), preferring
    /// real GPUs over software ones.
    pub fn new(filter: Option<&str>) -> Result<GpuContext, GpuError> {
        let adapter = pick_adapter(filter)?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let needed = 2 * SAMPLES_PER_ROW as u32;
        if limits.max_texture_dimension_2d < needed {
            return Err(GpuError::TextureTooSmall {
                adapter: info.name,
                found: limits.max_texture_dimension_2d,
                needed,
            });
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("lumifit"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|source| GpuError::RequestDevice {
            adapter: info.name.clone(),
            source,
        })?;
        static NEXT_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        Ok(GpuContext {
            id: NEXT_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            device,
            queue,
            adapter: AdapterReport {
                name: info.name.clone(),
                backend: format!("{:?}", info.backend),
                device_type: format!("{:?}", info.device_type),
                driver: info.driver.clone(),
                driver_info: info.driver_info.clone(),
                max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
                max_buffer_size: limits.max_buffer_size,
                max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
                max_texture_dimension_2d: limits.max_texture_dimension_2d,
            },
            limits,
        })
    }
}

/// The adapter [`GpuContext::new`] opens for `filter`: the first whose name contains it
/// (case-insensitive), real GPUs before software ones.
fn pick_adapter(filter: Option<&str>) -> Result<wgpu::Adapter, GpuError> {
    let filter = filter.map(str::to_string).filter(|f| !f.is_empty());
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN));
    if let Some(f) = &filter {
        let f = f.to_lowercase();
        adapters.retain(|a| a.get_info().name.to_lowercase().contains(&f));
    }
    // Discrete, integrated, virtual, then CPU (lavapipe).
    adapters.sort_by_key(|a| match a.get_info().device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    });
    adapters
        .into_iter()
        .next()
        .ok_or(GpuError::NoAdapter(filter))
}

/// What is known of the adapter [`GpuContext::new`] would open, without opening a
/// device on it (`--backend auto` decides by it): None when there is none.
pub fn probe_adapter(filter: Option<&str>) -> Option<wgpu::AdapterInfo> {
    pick_adapter(filter).ok().map(|a| a.get_info())
}

/// How the GPU backend runs; the defaults are what a fit uses (the command line's
/// `--gpu-samples` and `--gpu-projection-solve` change them, for comparisons).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct GpuOptions {
    /// Make the samples a GPU fit derives from its data set (LM member runs, relit copies,
    /// the normal fit's problems) on the device from the samples already there (`true`,
    /// the default), or by the CPU references on the host, uploaded (`false`).
    pub samples_on_device: bool,
    /// Solve the projection's regularised NNLS on the GPU (`projection_nnls`, up to four
    /// basis BRDFs; measured 2.4x faster on lavapipe by `lumifit compare`): `true`, the
    /// default. `false`: the kernel returns the normal equations and the CPU solves them.
    pub solve_projection_on_gpu: bool,
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions {
            samples_on_device: true,
            solve_projection_on_gpu: true,
        }
    }
}
