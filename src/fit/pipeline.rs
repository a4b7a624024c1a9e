//! The stages up to lumitexels, run in order with progress and timings; shared by
//! `fit`, `inspect`, `demo` and the benchmarks.

use std::time::Instant;

use crate::backend::{ResampleStats, Resampler};
use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::model::atlas::{Atlas, AtlasOptions};
use crate::model::lumitexels::Lumitexels;
use crate::model::visibility::{MeshBvh, VisibilityPath};
use crate::stages::resample::{resample, ResampleOptions};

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

/// Build the atlas and the mesh's BVH, then resample the scan on `resampler`.
pub fn prepare(
    scan: &Scan,
    resampler: &dyn Resampler,
    options: &ResampleOptions,
    progress: &dyn crate::progress::Progress,
) -> Result<Prepared, ScanError> {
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
    let out = resample(scan, &atlas, &bvh, resampler, options, progress)?;
    Ok(Prepared {
        atlas,
        bvh,
        lumitexels: out.lumitexels,
        stats: out.stats,
        atlas_seconds,
        bvh_seconds,
        visibility_path: resampler.path(),
        shadow_map_size: out.shadow_map_size,
    })
}

/// The relief pass's preparation: the mesh of `base` displaced by per-texel `heights`
/// ([`crate::stages::height::displaced_mesh`]), every texel moved onto it along its mesh
/// normal (its frame stays the mesh's, so fitted normals keep their meaning), and the
/// photographs resampled against that surface.
pub fn prepare_relief(
    scan: &Scan,
    base: &Prepared,
    heights: &[f32],
    resampler: &dyn Resampler,
    options: &ResampleOptions,
    progress: &dyn crate::progress::Progress,
) -> Result<Prepared, ScanError> {
    use crate::stages::height::{displaced_mesh, surface_along_normal};
    let t = Instant::now();
    let mesh = displaced_mesh(&scan.mesh, &base.atlas, heights);
    let bvh = MeshBvh::build(&mesh);
    let reach = 4.0 * heights.iter().fold(0.0f32, |m, h| m.max(h.abs())) + 1e-3 * bvh.diagonal;
    let mut atlas = base.atlas.clone();
    for (texel, h) in atlas.texels.iter_mut().zip(heights) {
        // On the displaced mesh exactly (its bilinear heights differ from the texel's own
        // by a little), so visibility does not see the texel's own surface as a blocker.
        let t = surface_along_normal(&mesh, &bvh, texel.position, texel.normal, reach)
            .map_or(*h, |(t, _)| t);
        texel.position += texel.normal * t;
    }
    let displaced = Scan {
        mesh,
        ..scan.clone()
    };
    // What comes after the fit (previews, renders) draws the scan's own mesh, so the
    // preparation hands on that mesh's BVH (base's, built once); the displaced one served
    // the resampling.
    let base_bvh = base.bvh.clone();
    let bvh_seconds = t.elapsed().as_secs_f64();
    let out = resample(&displaced, &atlas, &bvh, resampler, options, progress)?;
    Ok(Prepared {
        atlas,
        bvh: base_bvh,
        lumitexels: out.lumitexels,
        stats: out.stats,
        atlas_seconds: 0.0,
        bvh_seconds,
        visibility_path: resampler.path(),
        shadow_map_size: out.shadow_map_size,
    })
}
