//! The geometry of a sample as an isotropic BRDF sees it, shared by the basis models
//! (`lafortune.rs`, `ggx.rs`, `metal_rough.rs`).

/// The geometry of one sample in the local frame: all an isotropic BRDF needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleGeometry {
    pub cos_i: f64,
    pub cos_o: f64,
    /// `dot(w_i, w_o)`.
    pub cos_io: f64,
}

impl SampleGeometry {
    /// From unit directions in any frame where `normal` is the unit shading normal.
    pub fn from_directions(normal: [f64; 3], w_i: [f64; 3], w_o: [f64; 3]) -> Self {
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        SampleGeometry {
            cos_i: dot(normal, w_i),
            cos_o: dot(normal, w_o),
            cos_io: dot(w_i, w_o),
        }
    }

    /// From unit directions in the local frame (z = normal), as in the samples CSV.
    pub fn from_local(w_i: [f64; 3], w_o: [f64; 3]) -> Self {
        Self::from_directions([0.0, 0.0, 1.0], w_i, w_o)
    }
}
