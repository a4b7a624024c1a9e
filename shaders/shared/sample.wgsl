// One sample as the kernels read it and resample_image writes it (GpuSample in
// src/backend/layout.rs). Prepended to every stage that touches samples, before
// lafortune.wgsl.
//
// Samples live in an rgba32float texture, two texels per sample and SAMPLES_PER_ROW
// samples per row: texture fetches are vectorised on SIMD CPU drivers, where a
// storage-buffer load with a per-invocation index is a scalar loop. Every stage declares
// the texture as `samples` (and its BRDFs as `params`).
const SAMPLES_PER_ROW: u32 = 4096u;

struct Sample {
    cos_i: f32,
    cos_o: f32,
    cos_io: f32,
    // 1 / (samples of the sample's lumitexel): the seed's per-lumitexel mean.
    weight: f32,
    r: f32,
    g: f32,
    b: f32,
    // The pixel footprint's normal spread (rad²).
    spread: f32,
}
