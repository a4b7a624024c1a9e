//! Silhouette masks: a rendered object mask ([`Mask`], one bit per pixel) and an object's
//! coverage of each pixel ([`Coverage`], 0 to 1) as registration compares them.

// ---------------------------------------------------------------------------------------
// (c) Silhouettes

/// A binary image, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub inside: Vec<bool>,
}

impl Mask {
    pub fn count(&self) -> usize {
        self.inside.iter().filter(|&&b| b).count()
    }

    /// Pixels set in one and not the other.
    pub fn xor_area(&self, other: &Mask) -> usize {
        self.inside
            .iter()
            .zip(&other.inside)
            .filter(|(a, b)| a != b)
            .count()
    }
}

/// The fraction of each pixel's area the object covers, in [0, 1], row 0 at the top: an
/// anti-aliased silhouette. The XOR area of binary masks is piecewise constant in the
/// pose (it changes only when an edge crosses a pixel centre), so a search on it stops
/// anywhere within about a pixel; the L1 distance of coverages changes with every
/// sub-pixel move of the outline.
#[derive(Clone, Debug, PartialEq)]
pub struct Coverage {
    pub width: usize,
    pub height: usize,
    pub values: Vec<f32>,
}

impl Coverage {
    /// A binary mask as coverage 0 or 1.
    pub fn from_mask(m: &Mask) -> Coverage {
        Coverage {
            width: m.width,
            height: m.height,
            values: m.inside.iter().map(|&b| f32::from(u8::from(b))).collect(),
        }
    }

    /// The mean of every `factor`×`factor` block (partial blocks at the right and bottom
    /// edges: of the pixels they have) of a binary mask rendered at `factor` times the
    /// resolution, or of a finer coverage.
    pub fn box_filtered(fine: &Coverage, factor: usize) -> Coverage {
        if factor == 1 {
            return fine.clone();
        }
        let (w, h) = (fine.width.div_ceil(factor), fine.height.div_ceil(factor));
        let mut sum = vec![0.0f32; w * h];
        let mut count = vec![0u32; w * h];
        for y in 0..fine.height {
            let row = &fine.values[y * fine.width..(y + 1) * fine.width];
            let out = (y / factor) * w;
            for (x, v) in row.iter().enumerate() {
                sum[out + x / factor] += v;
                count[out + x / factor] += 1;
            }
        }
        Coverage {
            width: w,
            height: h,
            values: sum.iter().zip(&count).map(|(s, &n)| s / n as f32).collect(),
        }
    }

    /// Sum over pixels of |self - other|: the anti-aliased XOR area, in pixels.
    pub fn mismatch(&self, other: &Coverage) -> f64 {
        self.values
            .iter()
            .zip(&other.values)
            .map(|(a, b)| (a - b).abs() as f64)
            .sum()
    }

    /// The pixels more than half covered.
    pub fn thresholded(&self) -> Mask {
        Mask {
            width: self.width,
            height: self.height,
            inside: self.values.iter().map(|&v| v > 0.5).collect(),
        }
    }

    /// Covered area in pixels.
    pub fn area(&self) -> f64 {
        self.values.iter().map(|&v| v as f64).sum()
    }
}
