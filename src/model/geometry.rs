//! The geometry of a sample as an isotropic BRDF sees it, shared by the basis models
//! (`lafortune.rs`, `ggx.rs`, `metal_rough.rs`).

/// The geometry of one sample in the local frame: all an isotropic BRDF needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleGeometry {
    pub cos_i: f64,
    pub cos_o: f64,
    /// `dot(w_i, w_o)`.
    pub cos_io: f64,
    /// The pixel footprint's spread of shading normals: the per-axis variance (rad²) of
    /// the normal over the patch of surface whose radiance the sample averages (the
    /// pixel's square and the bilinear read, mapped onto the surface and through its
    /// curvature). 0 for a sample of one point. The basis models predict the sample as
    /// their BRDF averaged over that spread (a sharp lobe photographed at modest
    /// resolution is seen blurred): see [`crate::model::lafortune::lobe_value`] and
    /// [`crate::model::ggx`].
    pub spread: f64,
}

impl SampleGeometry {
    /// From unit directions in any frame where `normal` is the unit shading normal.
    pub fn from_directions(normal: [f64; 3], w_i: [f64; 3], w_o: [f64; 3]) -> Self {
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        SampleGeometry {
            cos_i: dot(normal, w_i),
            cos_o: dot(normal, w_o),
            cos_io: dot(w_i, w_o),
            spread: 0.0,
        }
    }

    /// The same geometry seen through a footprint of normal spread `spread` (rad²).
    pub fn with_spread(self, spread: f64) -> Self {
        SampleGeometry { spread, ..self }
    }

    /// From unit directions in the local frame (z = normal), as in the samples CSV.
    pub fn from_local(w_i: [f64; 3], w_o: [f64; 3]) -> Self {
        Self::from_directions([0.0, 0.0, 1.0], w_i, w_o)
    }
}

impl SampleGeometry {
    /// Light at `theta_i` from the normal in the x–z plane, view at `theta_o` and azimuth
    /// `phi` from it (radians): the parametrisation of BRDF plots and tests.
    pub fn from_angles(theta_i: f64, theta_o: f64, phi: f64) -> Self {
        let wi = [theta_i.sin(), 0.0, theta_i.cos()];
        let wo = [
            theta_o.sin() * phi.cos(),
            theta_o.sin() * phi.sin(),
            theta_o.cos(),
        ];
        Self::from_local(wi, wo)
    }
}

/// A random pair of directions above the horizon (`z ≥ 0.05` before normalising), for
/// the models' gradient tests.
#[cfg(test)]
pub(crate) fn random_geometry(rng: &mut impl rand::Rng) -> SampleGeometry {
    let mut dir = || loop {
        let v = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(0.05..1.0f64),
        ];
        let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if len > 0.1 && len <= 1.0 {
            break v.map(|x| x / len);
        }
    };
    SampleGeometry::from_local(dir(), dir())
}

/// As [`random_geometry`], with a footprint spread of up to 0.01 rad² half of the time.
#[cfg(test)]
pub(crate) fn random_geometry_with_spread(rng: &mut impl rand::Rng) -> SampleGeometry {
    let g = random_geometry(rng);
    if rng.random_bool(0.5) {
        g.with_spread(rng.random_range(0.0..0.01))
    } else {
        g
    }
}
