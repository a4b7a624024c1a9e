//! The stages up to lumitexels, run in order with progress and timings; shared by
//! `inspect`, `demo`, `bench` and (later) `fit`.

use std::time::Instant;

use crate::atlas::{Atlas, AtlasOptions};
use crate::progress;
use crate::resample::{resample, Lumitexels, ResampleOptions, ResampleStats};
use crate::scan::{Scan, ScanError};
use crate::visibility::MeshBvh;

/// Everything resampling produced, with per-stage seconds.
pub struct Prepared {
    pub atlas: Atlas,
    pub bvh: MeshBvh,
    pub lumitexels: Lumitexels,
    pub stats: ResampleStats,
    pub atlas_seconds: f64,
    pub bvh_seconds: f64,
}

pub fn prepare(scan: &Scan, options: &ResampleOptions, quiet: bool) -> Result<Prepared, ScanError> {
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
    let bar = progress::bar(quiet, scan.images.len() as u64, "resampling");
    let (lumitexels, stats) = resample(scan, &atlas, &bvh, options, |_| bar.inc(1))?;
    bar.finish_and_clear();
    Ok(Prepared {
        atlas,
        bvh,
        lumitexels,
        stats,
        atlas_seconds,
        bvh_seconds,
    })
}
