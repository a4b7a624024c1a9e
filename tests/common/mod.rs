//! Shared fixtures: synthetic scans written to temporary folders.
#![allow(dead_code)]

use lumifit::lab::synth::{generate, SceneKind, SynthOptions};
use std::path::{Path, PathBuf};

/// A small, fast scan: 3 views, 1 light each, 48x36 images, 16x16 atlas.
pub fn tiny_options() -> SynthOptions {
    SynthOptions {
        scene: SceneKind::Bumpy,
        views: 3,
        lights: 2,
        lights_per_view: 1,
        width: 48,
        height: 36,
        atlas: 16,
        spp: 1,
        noise: 0.0,
        seed: 7,
        camera_turn: 0.13,
        ..SynthOptions::default()
    }
}

pub fn write_scan(options: &SynthOptions, dir: &Path) -> PathBuf {
    generate(options, dir, |_, _| {}).expect("synth writes a scan");
    dir.to_path_buf()
}

/// Edit scan.json as JSON.
pub fn edit_json(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("scan.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

/// Atlas, BVH and lumitexels of `scan` on the CPU reference (ray-cast visibility), with
/// the default resampling options and no progress shown.
pub fn prepare_cpu(scan: &lumifit::io::scan::Scan) -> lumifit::fit::pipeline::Prepared {
    lumifit::fit::pipeline::prepare(
        scan,
        &lumifit::backend::cpu::resample_image::CpuResampler,
        &lumifit::stages::resample::ResampleOptions::default(),
        &lumifit::progress::Quiet,
    )
    .expect("the scan resamples")
}

/// An error with its chain of sources, as the command line prints it.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(inner) = src {
        s.push_str(": ");
        s.push_str(&inner.to_string());
        src = inner.source();
    }
    s
}
