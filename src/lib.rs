//! lumifit: spatially varying Lafortune BRDFs from HDR photographs of a scanned object.
//!
//! The modules follow the pipeline of Lensch et al. (ACM TOG 2003):
//! [`scan`] loading → [`atlas`] (one lumitexel per texel) → [`visibility`] →
//! [`resample`] (lumitexels) → fitting. [`synth`] makes scans with exact ground truth,
//! [`inspect`] summarises a scan before fitting, [`export`] writes outputs atomically.

// Per-channel and per-axis loops index several arrays at once; indices read better there.
#![allow(clippy::needless_range_loop)]

pub mod atlas;
pub mod backend;
pub mod bench;
pub mod calibrate;
pub mod calibration_bench;
pub mod cluster;
pub mod compare;
pub mod compare_visibility;
pub mod evaluate;
pub mod export;
pub mod fit;
pub mod gpu;
pub mod inspect;
pub mod lafortune;
pub mod lm;
pub mod mesh;
pub mod normal_bench;
pub mod normal_fit;
pub mod pipeline;
pub mod progress;
pub mod projection;
pub mod register;
pub mod render;
pub mod resample;
pub mod samples;
pub mod scan;
pub mod synth;
pub mod visibility;

pub use scan::{Scan, ScanError};

/// Any failure of a lumifit stage.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Scan(#[from] ScanError),
    #[error(transparent)]
    Export(#[from] export::ExportError),
    #[error(transparent)]
    Synth(#[from] synth::SynthError),
}
