//! The stages up to lumitexels, run in order with progress and timings; shared by
//! `inspect`, `demo`, `bench` and (later) `fit`.

use std::time::Instant;

use crate::backend::cpu::resample_image::resample;
use crate::backend::gpu::device::GpuContext;
use crate::backend::gpu::resample_image::GpuResampler;
use crate::backend::gpu::GpuBackend;
use crate::backend::ResampleStats;
use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::model::atlas::{Atlas, AtlasOptions};
use crate::model::lumitexels::Lumitexels;
use crate::model::visibility::{MeshBvh, VisibilityPath};
use crate::stages::resample::ResampleOptions;

/// Everything resampling produced, with per-stage seconds.
pub struct Prepared {
    pub atlas: Atlas,
    pub bvh: MeshBvh,
    pub lumitexels: Lumitexels,
    pub stats: ResampleStats,
    pub atlas_seconds: f64,
    pub bvh_seconds: f64,
    /// Which path resampled, and the GPU path's shadow map side.
    pub visibility_path: VisibilityPath,
    pub shadow_map_size: Option<u32>,
}

pub fn prepare(scan: &Scan, options: &ResampleOptions, quiet: bool) -> Result<Prepared, ScanError> {
    prepare_on(scan, options, None, quiet)
}

/// As [`prepare`], resampling on `gpu`'s device when the options' path says so (by
/// default whenever `gpu` is given); the samples then stay on the device as `gpu`'s upload.
pub fn prepare_on(
    scan: &Scan,
    options: &ResampleOptions,
    gpu: Option<&GpuBackend>,
    quiet: bool,
) -> Result<Prepared, ScanError> {
    let path = options.path.unwrap_or(if gpu.is_some() {
        VisibilityPath::Gpu
    } else {
        VisibilityPath::Cpu
    });
    let t = Instant::now();
    let atlas = Atlas::build(
        &scan.mesh,
        scan.texture_size[0],
        scan.texture_size[1],
        AtlasOptions::default(),
    );
    let atlas_seconds = t.elapsed().as_secs_f64();
    if atlas.texels.is_empty() {
        return Err(ScanError::Invalid {
            path: scan.mesh_path.clone(),
            problem: "no texel centre falls on the mesh's UV atlas".into(),
        });
    }
    let t = Instant::now();
    let bvh = MeshBvh::build(&scan.mesh);
    let bvh_seconds = t.elapsed().as_secs_f64();
    let (lumitexels, stats, shadow_map_size) = match path {
        VisibilityPath::Gpu => {
            // Without the GPU backend, a context of its own (LUMIFIT_ADAPTER picks it).
            let own;
            let ctx = match gpu {
                Some(g) => &g.ctx,
                None => {
                    own = GpuContext::new(None).map_err(|e| ScanError::Invalid {
                        path: scan.json_path.clone(),
                        problem: format!("--visibility gpu: {e}"),
                    })?;
                    &own
                }
            };
            // The count pass and (at least) one write pass each stream every photograph.
            let bar = crate::progress::bar(quiet, 2 * scan.images.len() as u64, "resampling (GPU)");
            let resampler = GpuResampler::new(ctx, &options.gpu);
            let out = resampler.resample(
                scan,
                &atlas,
                &options.visibility,
                &options.gpu,
                |_, _, _| {},
                |_| bar.inc(1),
            )?;
            bar.finish_and_clear();
            if let Some(g) = gpu {
                g.adopt_samples(&out.lumitexels, out.textures, out.extras);
            }
            (out.lumitexels, out.stats, Some(out.shadow_map_size))
        }
        VisibilityPath::Cpu => {
            let bar = crate::progress::bar(quiet, scan.images.len() as u64, "resampling");
            let (lt, stats) = resample(scan, &atlas, &bvh, options, |_| bar.inc(1))?;
            bar.finish_and_clear();
            (lt, stats, None)
        }
    };
    Ok(Prepared {
        atlas,
        bvh,
        lumitexels,
        stats,
        atlas_seconds,
        bvh_seconds,
        visibility_path: path,
        shadow_map_size,
    })
}
