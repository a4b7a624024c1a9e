//! Visibility and resampling on both paths, side by side: the CPU reference (obvhs ray
//! casting, [`crate::backend::cpu::resample_image::resample`]) against the GPU's depth and shadow maps
//! ([`crate::backend::gpu::resample_image`]). Used by `lumifit compare` and `lumifit bench resample`.
//!
//! Every (texel, image) decision is compared; a disagreement is located by whether the
//! reference's own decisions change between occlusion, shadow or edge and anything else
//! within two atlas texels (the 5x5 window, same image): the depth maps sample the
//! geometry at their own resolution, so their boundaries sit up to a texel or so away
//! from the ray-cast ones. Where both accept a sample its values are compared.

use std::time::Instant;

use rayon::prelude::*;

use crate::backend::cpu::resample_image::resample;
use crate::backend::gpu::device::GpuContext;
use crate::backend::gpu::resample_image::{GpuResampler, ACCEPTED};
use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::model::atlas::{Atlas, AtlasOptions, NO_TEXEL};
use crate::model::lumitexels::Lumitexels;
use crate::model::photo::PixelStatus;
use crate::model::visibility::{classify, MeshBvh, Rejection};
use crate::stages::resample::ResampleOptions;

/// Reference decisions of one image for every texel: as `resample_image` decides (classify,
/// then the bad-pixel check), coded as the GPU's count pass codes them.
pub fn reference_decisions(
    scan: &Scan,
    atlas: &Atlas,
    bvh: &MeshBvh,
    options: &ResampleOptions,
    image: usize,
) -> Result<Vec<u8>, ScanError> {
    let photo = scan.load_photo(image)?;
    let entry = &scan.images[image];
    let camera = &scan.cameras[entry.camera];
    let light = &scan.lights[entry.light];
    Ok(atlas
        .texels
        .par_iter()
        .map(|texel| {
            match classify(bvh, &options.visibility, texel, camera, light, |px| {
                photo.tap_status(px) == PixelStatus::Masked
            }) {
                Err(r) => r as u8,
                Ok(v) if photo.tap_status(v.pixel) == PixelStatus::Bad => Rejection::BadPixel as u8,
                Ok(_) => ACCEPTED,
            }
        })
        .collect())
}

/// Whether a decision is made by the occlusion, shadow or edge tests (the depth maps).
fn depth_tested(code: u8) -> bool {
    code == Rejection::Occluded as u8
        || code == Rejection::Shadowed as u8
        || code == Rejection::DepthEdge as u8
        || code == Rejection::ShadowEdge as u8
}

/// One path's run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PathRun {
    pub path: &'static str,
    pub seconds: f64,
    pub samples: usize,
    /// Peak resident memory of the process during the run (MiB; the peak is reset before
    /// each run where Linux allows it). On lavapipe GPU memory is host memory and counts.
    pub peak_mib: f64,
}

/// The two paths against each other.
#[derive(Clone, Debug, serde::Serialize)]
pub struct VisibilityComparison {
    pub pairs: u64,
    pub identical: u64,
    /// Pairs the reference decides by its ray tests or after them (accepted, occluded,
    /// shadowed, edge guard, bad pixel), and how many of those are identical.
    pub depth_test_pairs: u64,
    pub depth_test_identical: u64,
    /// Disagreeing pairs within two atlas texels of a shadow or occlusion boundary.
    pub near_boundary: u64,
    /// `confusion[reference][gpu]` over the codes (10 = accepted).
    pub confusion: Vec<Vec<u64>>,
    /// Pairs both accept, and the largest and mean relative difference of `r` (per
    /// channel, against the reference's largest channel) and of the cosines.
    pub both_accepted: u64,
    pub max_r_difference: f64,
    pub mean_r_difference: f64,
    pub max_cos_difference: f64,
    /// The largest difference of the footprint's spread, relative to the reference's
    /// (a floor of 1e-9 rad² keeps flat texels' zeros from dividing).
    pub max_spread_difference: f64,
    pub worst_r: String,
    pub shadow_map_size: u32,
    pub cpu: PathRun,
    pub gpu: PathRun,
}

impl VisibilityComparison {
    pub fn agreement(&self) -> f64 {
        self.identical as f64 / self.pairs.max(1) as f64
    }
    pub fn depth_test_agreement(&self) -> f64 {
        self.depth_test_identical as f64 / self.depth_test_pairs.max(1) as f64
    }
    pub fn disagreements(&self) -> u64 {
        self.pairs - self.identical
    }
    pub fn near_boundary_share(&self) -> f64 {
        self.near_boundary as f64 / self.disagreements().max(1) as f64
    }
}

/// Reset the process's peak resident memory (Linux); false where not allowed.
pub fn reset_peak_memory() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Peak resident memory of this process (Linux), MiB.
pub fn peak_memory_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Run both paths on `scan` and compare them. Each path's time is its own resampling
/// (photograph loading included), without the reference decisions computed for the
/// comparison.
pub fn compare_visibility(
    scan: &Scan,
    ctx: &std::sync::Arc<GpuContext>,
    options: &ResampleOptions,
    gpu: &crate::backend::gpu::resample_image::GpuVisibilityOptions,
) -> Result<VisibilityComparison, ScanError> {
    let atlas = Atlas::build(
        &scan.mesh,
        scan.texture_size[0],
        scan.texture_size[1],
        AtlasOptions::default(),
    );
    let bvh = MeshBvh::build(&scan.mesh);
    let images = scan.images.len();
    let texels = atlas.texels.len();

    reset_peak_memory();
    let t = Instant::now();
    let (cpu_lt, _) = resample(scan, &atlas, &bvh, &options.visibility, |_| {})?;
    let cpu = PathRun {
        path: "cpu",
        seconds: t.elapsed().as_secs_f64(),
        samples: cpu_lt.sample_count(),
        peak_mib: peak_memory_mib(),
    };

    let resampler = GpuResampler::new(ctx.clone(), gpu);
    let mut gpu_codes = vec![0u8; texels * images];
    reset_peak_memory();
    let t = Instant::now();
    let out = resampler.resample(
        scan,
        &atlas,
        &options.visibility,
        gpu,
        |first, count, codes| {
            for (t, row) in codes.chunks(count).enumerate() {
                for (k, &c) in row.iter().enumerate() {
                    gpu_codes[(first + k) * texels + t] = c;
                }
            }
        },
        |_| {},
    )?;
    let gpu = PathRun {
        path: "gpu",
        seconds: t.elapsed().as_secs_f64(),
        samples: out.lumitexels.sample_count(),
        peak_mib: peak_memory_mib(),
    };
    drop(resampler);

    let mut cmp = VisibilityComparison {
        pairs: 0,
        identical: 0,
        depth_test_pairs: 0,
        depth_test_identical: 0,
        near_boundary: 0,
        confusion: vec![vec![0; 11]; 11],
        both_accepted: 0,
        max_r_difference: 0.0,
        mean_r_difference: 0.0,
        max_cos_difference: 0.0,
        max_spread_difference: 0.0,
        worst_r: String::new(),
        shadow_map_size: out.shadow_map_size,
        cpu,
        gpu,
    };
    let (aw, ah) = (atlas.width as i64, atlas.height as i64);
    for k in 0..images {
        let reference = reference_decisions(scan, &atlas, &bvh, options, k)?;
        let ours = &gpu_codes[k * texels..(k + 1) * texels];
        for (t, (&a, &b)) in reference.iter().zip(ours).enumerate() {
            cmp.pairs += 1;
            cmp.confusion[a as usize][b as usize] += 1;
            let reaches = a == ACCEPTED || depth_tested(a) || a == Rejection::BadPixel as u8;
            cmp.depth_test_pairs += reaches as u64;
            if a == b {
                cmp.identical += 1;
                cmp.depth_test_identical += reaches as u64;
                continue;
            }
            let texel = &atlas.texels[t];
            let (c, r) = (texel.column as i64, texel.row as i64);
            let mut near = false;
            'window: for y in (r - 2).max(0)..=(r + 2).min(ah - 1) {
                for x in (c - 2).max(0)..=(c + 2).min(aw - 1) {
                    let u = atlas.index[(y * aw + x) as usize];
                    if u == NO_TEXEL {
                        continue;
                    }
                    let n = reference[u as usize];
                    if n != a && (depth_tested(n) || depth_tested(a)) {
                        near = true;
                        break 'window;
                    }
                }
            }
            cmp.near_boundary += near as u64;
        }
    }
    compare_values(&cpu_lt, &out.lumitexels, &mut cmp);
    Ok(cmp)
}

/// Values of the samples both paths have (matched by texel and image).
fn compare_values(reference: &Lumitexels, other: &Lumitexels, cmp: &mut VisibilityComparison) {
    let mut sum = 0.0;
    let mut worst = (0usize, 0u32);
    for t in 0..reference.texel_count().min(other.texel_count()) {
        let (ra, rb) = (reference.range(t), other.range(t));
        let (mut i, mut j) = (ra.start, rb.start);
        while i < ra.end && j < rb.end {
            let (ia, ib) = (reference.image[i], other.image[j]);
            if ia < ib {
                i += 1;
                continue;
            }
            if ib < ia {
                j += 1;
                continue;
            }
            cmp.both_accepted += 1;
            let scale = reference.r[i]
                .iter()
                .fold(0f32, |m, v| m.max(v.abs()))
                .max(1e-12) as f64;
            let d = (0..3)
                .map(|c| (reference.r[i][c] - other.r[j][c]).abs() as f64 / scale)
                .fold(0.0, f64::max);
            sum += d;
            if d > cmp.max_r_difference {
                cmp.max_r_difference = d;
                worst = (t, ia);
            }
            for (x, y) in [
                (reference.cos_i[i], other.cos_i[j]),
                (reference.cos_o[i], other.cos_o[j]),
                (reference.cos_io[i], other.cos_io[j]),
            ] {
                cmp.max_cos_difference = cmp.max_cos_difference.max((x - y).abs() as f64);
            }
            let (sa, sb) = (reference.spread_of(i) as f64, other.spread_of(j) as f64);
            cmp.max_spread_difference = cmp
                .max_spread_difference
                .max((sa - sb).abs() / sa.abs().max(1e-9));
            i += 1;
            j += 1;
        }
    }
    cmp.mean_r_difference = sum / cmp.both_accepted.max(1) as f64;
    cmp.worst_r = format!("texel {}, image {}", worst.0, worst.1);
}

/// The comparison as the commands print it.
pub fn print_comparison(
    cmp: &VisibilityComparison,
    out: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    writeln!(
        out,
        "visibility+resampling, cpu (ray casting) against gpu (depth maps, shadow maps {0}x{0}):",
        cmp.shadow_map_size
    )?;
    writeln!(
        out,
        "  decisions identical: {} of {} pairs ({:.3}%); of the {} pairs the reference decides by its ray tests or later: {:.3}%",
        cmp.identical,
        cmp.pairs,
        100.0 * cmp.agreement(),
        cmp.depth_test_pairs,
        100.0 * cmp.depth_test_agreement()
    )?;
    writeln!(
        out,
        "  disagreements: {}, within two texels of a shadow or occlusion boundary: {} ({:.1}%)",
        cmp.disagreements(),
        cmp.near_boundary,
        100.0 * cmp.near_boundary_share()
    )?;
    let name = |code: usize| {
        if code == ACCEPTED as usize {
            "accepted"
        } else {
            crate::backend::gpu::resample_image::rejection_of(code as u8).name()
        }
    };
    for a in 0..11 {
        for b in 0..11 {
            if a != b && cmp.confusion[a][b] > 0 {
                writeln!(
                    out,
                    "    cpu {:<14} gpu {:<14} {:>9}",
                    name(a),
                    name(b),
                    cmp.confusion[a][b]
                )?;
            }
        }
    }
    writeln!(
        out,
        "  values where both accept ({} samples): r max {:.3e} mean {:.3e} (relative to the sample's largest channel; worst at {}), cosines max {:.3e}, footprint spread max {:.3e} (relative)",
        cmp.both_accepted, cmp.max_r_difference, cmp.mean_r_difference, cmp.worst_r, cmp.max_cos_difference, cmp.max_spread_difference
    )?;
    writeln!(
        out,
        "  {:<4} {:>9} {:>10} {:>10}",
        "path", "seconds", "samples", "peak MiB"
    )?;
    for run in [&cmp.cpu, &cmp.gpu] {
        writeln!(
            out,
            "  {:<4} {:>9.3} {:>10} {:>10.0}",
            run.path, run.seconds, run.samples, run.peak_mib
        )?;
    }
    Ok(())
}
