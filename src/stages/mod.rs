//! The pipeline's stages, written against the backend traits: resampling, clustering,
//! projection, normal fitting, light calibration, registration, and merging exposure
//! brackets.

pub mod align;
pub mod calibrate_lights;
pub mod cluster;
pub mod hdr;
pub mod height;
pub mod metal_rough;
pub mod normal_fit;
pub mod projection;
pub mod register;
pub mod resample;
