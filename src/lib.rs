//! lumifit: spatially varying Lafortune BRDFs from HDR photographs of a scanned object,
//! after Lensch et al. (ACM TOG 2003).
//!
//! The crate is layered; every module imports only its own layer or those below it
//! (see docs/architecture.md):
//! [`math`] → [`model`] → [`io`] → [`progress`] → [`backend`] (traits; [`backend::cpu`],
//! [`backend::gpu`]) → [`stages`] → [`fit`] → [`lab`] (evaluation, benchmarks) → [`cli`].

// Per-channel and per-axis loops index several arrays at once; indices read better there.
#![allow(clippy::needless_range_loop)]

pub mod backend;
pub mod cli;
pub mod fit;
pub mod io;
pub mod lab;
pub mod math;
pub mod model;
pub mod progress;
pub mod stages;
