//! Resampling: photographs → lumitexels.
//!
//! For every (texel, image) pair that [`visibility::classify`] accepts, the radiance is
//! read bilinearly at the projected point and turned into a BRDF sample per channel,
//! `r = L_o d² / I = f_r(w_i, w_o) cos_i` (SPEC section 1).
//!
//! Lumitexels are stored flat: `offsets[t]..offsets[t + 1]` are the samples of texel `t`
//! (the atlas texel of the same index) in structure-of-arrays columns, ordered by image.
//! That is the layout the GPU consumes.

/// All lumitexels of a scan, CSR over the atlas texels.
#[derive(Clone, Debug, Default)]
pub struct Lumitexels {
    /// `texels + 1` entries; texel `t` owns samples `offsets[t]..offsets[t+1]`.
    pub offsets: Vec<u32>,
    /// Per sample: the image it came from.
    pub image: Vec<u32>,
    /// World-space unit directions to the light and to the camera.
    pub w_i: Vec<[f32; 3]>,
    pub w_o: Vec<[f32; 3]>,
    /// Local-frame quantities: `dot(n, w_i)`, `dot(n, w_o)`, `dot(w_i, w_o)`.
    pub cos_i: Vec<f32>,
    pub cos_o: Vec<f32>,
    pub cos_io: Vec<f32>,
    /// `L_o d² / I` per channel.
    pub r: Vec<[f32; 3]>,
}

/// A data set's identity, cheap to take: its address, sizes, and a sample of its values.
/// The GPU backend keys what it holds on the device by it.
pub type DataIdentity = (usize, usize, usize, u64);

impl Lumitexels {
    pub fn identity(&self) -> DataIdentity {
        let mut h: u64 = 1469598103934665603;
        let n = self.r.len();
        for i in (0..n).step_by((n / 64).max(1)) {
            h = (h ^ self.r[i][0].to_bits() as u64 ^ (self.cos_i[i].to_bits() as u64) << 32)
                .wrapping_mul(1099511628211);
        }
        (self.r.as_ptr() as usize, n, self.offsets.len(), h)
    }

    pub fn texel_count(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
    pub fn sample_count(&self) -> usize {
        self.image.len()
    }
    pub fn range(&self, texel: usize) -> std::ops::Range<usize> {
        self.offsets[texel] as usize..self.offsets[texel + 1] as usize
    }
    pub fn samples_of(&self, texel: usize) -> usize {
        (self.offsets[texel + 1] - self.offsets[texel]) as usize
    }
}

/// Summary of the samples-per-texel distribution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleCountSummary {
    pub min: usize,
    pub median: usize,
    pub max: usize,
    pub zero: usize,
    /// Share of texels with fewer than 5 samples.
    pub share_below_5: f64,
}

impl Lumitexels {
    pub fn count_summary(&self) -> SampleCountSummary {
        let mut counts: Vec<usize> = (0..self.texel_count())
            .map(|t| self.samples_of(t))
            .collect();
        if counts.is_empty() {
            return SampleCountSummary {
                min: 0,
                median: 0,
                max: 0,
                zero: 0,
                share_below_5: 0.0,
            };
        }
        counts.sort_unstable();
        SampleCountSummary {
            min: counts[0],
            median: counts[counts.len() / 2],
            max: counts[counts.len() - 1],
            zero: counts.iter().filter(|&&c| c == 0).count(),
            share_below_5: counts.iter().filter(|&&c| c < 5).count() as f64 / counts.len() as f64,
        }
    }
}
