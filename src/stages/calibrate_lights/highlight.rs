//! Model-fitted highlights. The energy-weighted centroid of a highlight is biased: on a
//! convex mirror the bulb's image is not symmetric about the specular point (least of all
//! towards the limb), and a clipped or rough highlight moves it further. Instead, the
//! photograph near the blob is fitted with a model of the highlight:
//!
//! - every pixel is integrated over its footprint (`SUBSAMPLES`² stratified rays), each
//!   ray reflected at the sphere of known centre and radius;
//! - the light is a disc of angular radius `α` (as seen from the sphere's centre, scaled
//!   by distance for every reflection point) at distance `D` from the centre, in a
//!   direction `u` that the fit moves. A rough mirror's microfacets spread about the
//!   normal, so the profile is a function of the angle `θ` between the surface normal and
//!   the half vector of the directions to camera and light: the disc (`α/2` in that
//!   space) convolved with the GGX distribution of width `σ` ([`disc_profile`], in
//!   closed form; `σ`: the roughness and the lens' blur, in radians of the normal; a
//!   perfect mirror is the limit of small `σ`);
//! - a microfacet mirror's radiance is `D · (o·h) / (n·o)` in the half vector's measure
//!   (`o` towards the camera): the profile is weighted by `(o·h) / (n·o)`, 1 at the
//!   specular point and rising towards the limb across the highlight;
//! - the value is `background + amplitude · profile`, clipped at the exposure's
//!   saturation level where the photograph is clipped.
//!
//! The six parameters (`u` as two tangent angles, `ln α`, `ln σ`, amplitude, background)
//! are fitted by LM ([`crate::math::lm`], central-difference Jacobian). The result is the
//! specular point of the fitted light: the point of the sphere whose normal bisects the
//! directions to the camera and to the light, and the line from it to the light.

use glam::{DVec2, DVec3};

use super::{hit_sphere, ray_direction};
use crate::math::lm::{LmOptions, LmParameters, NormalEquations, MAX_PARAMS};
use crate::model::camera::{Intrinsics, Pose};

/// Rays per pixel side of the footprint integral.
const SUBSAMPLES: usize = 5;
const PARAMS: usize = 6;

/// The geometry a highlight is fitted in: camera, sphere, and the light's distance from
/// the sphere's centre (from an earlier triangulation).
pub(crate) struct HighlightGeometry<'a> {
    pub k: &'a Intrinsics,
    pub pose: &'a Pose,
    pub centre: DVec3,
    pub radius: f64,
    pub light_distance: f64,
}

/// A fitted highlight.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct FittedHighlight {
    /// The image of the specular point of the fitted light.
    #[serde(skip)]
    pub pixel: DVec2,
    #[serde(skip)]
    pub specular_point: DVec3,
    /// Unit direction from the specular point to the fitted light.
    #[serde(skip)]
    pub direction: DVec3,
    /// The light's angular radius seen from the sphere's centre and the blur, radians.
    pub angular_radius: f64,
    pub blur: f64,
    pub amplitude: f64,
    pub background: f64,
    /// Pixels fitted, and those at the exposure's clipping level.
    pub pixels: usize,
    pub clipped: usize,
    /// RMS residual over the fitted pixels relative to the amplitude.
    pub relative_rms: f64,
}

#[derive(Clone, Copy)]
struct Params {
    p: [f64; MAX_PARAMS],
    min_log_blur: f64,
}

impl LmParameters for Params {
    fn count(&self) -> usize {
        PARAMS
    }
    fn values(&self) -> &[f64] {
        &self.p
    }
    fn values_mut(&mut self) -> &mut [f64] {
        &mut self.p
    }
    fn bounds(&self, i: usize) -> (f64, f64) {
        match i {
            0 | 1 => (-0.3, 0.3),
            2 => (1e-6f64.ln(), 0.5f64.ln()),
            3 => (self.min_log_blur, 0.5f64.ln()),
            4 => (0.0, f64::INFINITY),
            _ => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }
}

/// The part of a photograph a highlight is fitted on: the blob and a margin.
pub(crate) struct Crop {
    /// Its top-left pixel in the photograph and its size.
    pub x0: usize,
    pub y0: usize,
    pub width: usize,
    pub luminance: Vec<f32>,
    /// The sphere's usable pixels (the others are not fitted).
    pub usable: Vec<bool>,
    /// The blob's pixels (indices into the crop).
    pub blob: Vec<usize>,
    /// The photograph's saturation level, where it shows one.
    pub saturation: Option<f32>,
}

impl Crop {
    /// The blob (indices into the photograph of `width`) with a margin of at least 3
    /// pixels, and half the blob's size.
    pub fn around(
        blob: &[usize],
        luminance: &[f32],
        usable: impl Fn(usize) -> bool,
        width: usize,
        saturation: Option<f32>,
    ) -> Crop {
        let height = luminance.len() / width;
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for &i in blob {
            x0 = x0.min(i % width);
            x1 = x1.max(i % width);
            y0 = y0.min(i / width);
            y1 = y1.max(i / width);
        }
        let margin = 3.max((x1 - x0).max(y1 - y0) / 2);
        let (x0, y0) = (x0.saturating_sub(margin), y0.saturating_sub(margin));
        let (x1, y1) = ((x1 + margin + 1).min(width), (y1 + margin + 1).min(height));
        let cw = x1 - x0;
        let index = |i: usize| (i / width - y0) * cw + (i % width - x0);
        let all: Vec<usize> = (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| y * width + x))
            .collect();
        Crop {
            x0,
            y0,
            width: cw,
            luminance: all.iter().map(|&i| luminance[i]).collect(),
            usable: all.iter().map(|&i| usable(i)).collect(),
            blob: blob.iter().map(|&i| index(i)).collect(),
            saturation,
        }
    }
}

/// The reflected footprint rays of the fitted pixels: reflection point and direction,
/// and which pixel they belong to.
struct Footprint {
    points: Vec<DVec3>,
    /// Unit directions from the points to the camera.
    directions: Vec<DVec3>,
    /// Per fitted pixel, its rays' range (rays missing the sphere count as background).
    ranges: Vec<(usize, usize)>,
    observed: Vec<f64>,
}

/// The specular point on the sphere (centre `c`, radius `r`) for a camera at `eye` and a
/// light at `light`: its normal bisects the directions to both (fixed-point iteration; it
/// contracts by about `r / distance` a step).
pub fn specular_point(eye: DVec3, light: DVec3, c: DVec3, r: f64) -> DVec3 {
    let mut n = ((eye - c).normalize() + (light - c).normalize()).normalize();
    for _ in 0..100 {
        let p = c + n * r;
        let m = ((eye - p).normalize() + (light - p).normalize()).normalize();
        let done = m.distance(n) < 1e-15;
        n = m;
        if done {
            break;
        }
    }
    c + n * r
}

/// The light's disc (angular radius `a` in the half vector's space) seen through
/// microfacets distributed as GGX of width `sigma` about the normal, at angle `theta`
/// from the disc's centre: the convolution of the disc with the small-angle GGX kernel
/// `σ² / (π (σ² + θ²)²)`. That kernel is the view factor of a small patch at height `σ`
/// below the plane, so the convolution is the patch's view factor of the disc, which
/// has a closed form: `½ (1 − (σ² + θ² − a²) / √((σ² + θ² + a²)² − 4 θ² a²))`. It is 1 at
/// the centre of a disc much wider than `σ`, ½ at its edge, and falls off as the
/// distribution beyond. (A flat disc with a GGX tail added at its edge, the earlier
/// model, is sharper at the edge than the convolution; with clipped highlights only the
/// edge is seen, and the difference moved the fitted specular point.)
pub(crate) fn disc_profile(theta: f64, a: f64, sigma: f64) -> f64 {
    let (z2, r2, a2) = (sigma * sigma, theta * theta, a * a);
    let s = z2 + r2 + a2;
    let root = (s * s - 4.0 * r2 * a2).max(1e-300).sqrt();
    0.5 * (1.0 - (z2 + r2 - a2) / root)
}

impl HighlightGeometry<'_> {
    /// Light position for tangent angles `(a, b)` about `u0` (`e1`, `e2` span its
    /// tangent plane).
    fn light(&self, u0: DVec3, e: (DVec3, DVec3), a: f64, b: f64) -> DVec3 {
        self.centre + (u0 + e.0 * a + e.1 * b).normalize() * self.light_distance
    }

    fn footprint(&self, crop: &Crop) -> Footprint {
        let eye = self.pose.centre();
        let mut f = Footprint {
            points: Vec::new(),
            directions: Vec::new(),
            ranges: Vec::new(),
            observed: Vec::new(),
        };
        for (i, _) in crop.usable.iter().enumerate().filter(|(_, u)| **u) {
            let x = (crop.x0 + i % crop.width) as f64;
            let y = (crop.y0 + i / crop.width) as f64;
            let start = f.points.len();
            for s in 0..SUBSAMPLES * SUBSAMPLES {
                let px = DVec2::new(
                    x + ((s % SUBSAMPLES) as f64 + 0.5) / SUBSAMPLES as f64,
                    y + ((s / SUBSAMPLES) as f64 + 0.5) / SUBSAMPLES as f64,
                );
                let d = ray_direction(self.k, self.pose, px);
                if let Some(t) = hit_sphere(eye, d, self.centre, self.radius) {
                    let p = eye + d * t;
                    f.points.push(p);
                    f.directions.push(-d);
                }
            }
            f.ranges.push((start, f.points.len()));
            f.observed.push(crop.luminance[i] as f64);
        }
        f
    }

    /// The model's value of every fitted pixel: the profile is a function of the angle
    /// between the surface normal and the half vector of the directions to the camera and
    /// to the light (a rough mirror's microfacets are distributed about the normal), and
    /// the light's disc is half its angular radius in that space.
    fn predict(
        &self,
        f: &Footprint,
        u0: DVec3,
        e: (DVec3, DVec3),
        p: &[f64],
        clip: Option<f64>,
    ) -> Vec<f64> {
        let light = self.light(u0, e, p[0], p[1]);
        let (alpha, sigma) = (p[2].exp(), p[3].exp());
        f.ranges
            .iter()
            .map(|&(a, b)| {
                let mut sum = 0.0;
                for j in a..b {
                    let v = light - f.points[j];
                    let dist = v.length();
                    let h = (f.directions[j] + v / dist).normalize();
                    let n = (f.points[j] - self.centre) / self.radius;
                    let theta = n.cross(h).length().atan2(n.dot(h));
                    let alpha_p = 0.5 * alpha * self.light_distance / dist;
                    // The microfacet BRDF's radiance, D · (o·h) / (n·o) in the half
                    // vector's measure: 1 at the specular point, rising towards the limb
                    // across the highlight; without it the fit pulls the specular point
                    // limbwards (0.01-0.02 px on rig B, most at grazing views).
                    let o = f.directions[j];
                    let shading = o.dot(h) / n.dot(o).max(1e-6);
                    sum += shading * disc_profile(theta, alpha_p, sigma);
                }
                let profile = sum / (SUBSAMPLES * SUBSAMPLES) as f64;
                let value = p[5] + p[4] * profile;
                clip.map_or(value, |c| value.min(c))
            })
            .collect()
    }

    /// Fit the highlight of `crop` (the blob and a margin around it), starting from the
    /// light direction `u0` (unit, from the sphere's centre). None when there is too
    /// little to fit or the fit fails.
    pub(crate) fn fit(&self, crop: &Crop, u0: DVec3) -> Option<FittedHighlight> {
        let pixels = crop.usable.iter().filter(|u| **u).count();
        if pixels < PARAMS + 2 || crop.blob.is_empty() {
            return None;
        }
        let footprint = self.footprint(crop);
        // Saturation: the blob's largest value, where at least two pixels share it.
        let peak = crop
            .blob
            .iter()
            .map(|&i| crop.luminance[i])
            .fold(0.0f32, f32::max) as f64;
        let at_peak = crop
            .blob
            .iter()
            .filter(|&&i| crop.luminance[i] as f64 >= peak * (1.0 - 1e-5))
            .count();
        // Else the photograph's level (the model clips at it whether or not this
        // highlight reaches it).
        let clip = (at_peak >= 2)
            .then_some(peak)
            .or(crop.saturation.map(f64::from));
        let mut sorted: Vec<f64> = footprint.observed.clone();
        sorted.sort_by(f64::total_cmp);
        let background = sorted[sorted.len() / 4];
        // Tangent frame of the light's direction.
        let e1 = u0.any_orthonormal_vector();
        let e2 = u0.cross(e1);
        let e = (e1, e2);
        // The reflected ray's turn across one pixel at the blob: the blur cannot be
        // finer than the footprint's rays resolve.
        let c = crop.x0 as f64 + (crop.blob[0] % crop.width) as f64 + 0.5;
        let r = crop.y0 as f64 + (crop.blob[0] / crop.width) as f64 + 0.5;
        let eye = self.pose.centre();
        let turn = |px: DVec2| {
            let d = ray_direction(self.k, self.pose, px);
            hit_sphere(eye, d, self.centre, self.radius).map(|t| {
                let n = (eye + d * t - self.centre) / self.radius;
                d - 2.0 * d.dot(n) * n
            })
        };
        let per_pixel = match (turn(DVec2::new(c, r)), turn(DVec2::new(c + 1.0, r))) {
            (Some(a), Some(b)) => a.angle_between(b).max(1e-9),
            _ => return None,
        };
        // In normal space the turn is half the reflected ray's.
        let min_log_blur = (per_pixel / (4.0 * SUBSAMPLES as f64)).ln();
        // Start: a point-like light blurred over about a pixel, amplitude from the peak.
        let area = crop.blob.len() as f64;
        let mut start = Params {
            p: [0.0; MAX_PARAMS],
            min_log_blur,
        };
        start.p[2] = (0.5 * per_pixel * area.sqrt()).max(1e-6).ln();
        start.p[3] = (0.25 * per_pixel).ln().max(min_log_blur);
        start.p[4] = (peak - background).max(1e-9) * 2.0;
        start.p[5] = background;
        let residuals = |p: &Params| -> Vec<f64> {
            self.predict(&footprint, u0, e, &p.p[..PARAMS], clip)
                .iter()
                .zip(&footprint.observed)
                .map(|(m, o)| m - o)
                .collect()
        };
        let steps = |p: &Params, i: usize| match i {
            0 | 1 => 1e-3 * per_pixel,
            2 | 3 => 1e-4,
            4 => 1e-6 * p.p[4].abs().max(1e-9),
            _ => 1e-6 * p.p[4].abs().max(p.p[5].abs()).max(1e-9),
        };
        let options = LmOptions {
            max_iterations: 60,
            ..LmOptions::default()
        };
        let (found, _) = crate::math::lm::solve(&options, &[start], |ps, _| {
            ps.iter()
                .map(|p| {
                    let e0 = residuals(p);
                    let mut jac = vec![[0.0; PARAMS]; e0.len()];
                    for i in 0..PARAMS {
                        let h = steps(p, i);
                        let (mut a, mut b) = (*p, *p);
                        a.p[i] += h;
                        b.p[i] -= h;
                        let (ea, eb) = (residuals(&a), residuals(&b));
                        for (row, (x, y)) in jac.iter_mut().zip(ea.iter().zip(&eb)) {
                            row[i] = (x - y) / (2.0 * h);
                        }
                    }
                    let mut ne = NormalEquations::default();
                    for (ei, row) in e0.iter().zip(&jac) {
                        ne.cost += ei * ei;
                        for a in 0..PARAMS {
                            ne.jtr[a] += row[a] * ei;
                            for b in 0..PARAMS {
                                ne.jtj[a][b] += row[a] * row[b];
                            }
                        }
                    }
                    ne.samples = e0.len() as u64;
                    ne
                })
                .collect()
        });
        let p = found[0];
        if !p.is_finite() || p.p[4] <= 0.0 {
            return None;
        }
        let light = self.light(u0, e, p.p[0], p.p[1]);
        let specular = specular_point(eye, light, self.centre, self.radius);
        let pixel = self.k.project(self.pose, specular)?;
        let res = residuals(&p);
        let rms = (res.iter().map(|v| v * v).sum::<f64>() / res.len() as f64).sqrt();
        Some(FittedHighlight {
            pixel,
            specular_point: specular,
            direction: (light - specular).normalize(),
            angular_radius: p.p[2].exp(),
            blur: p.p[3].exp(),
            amplitude: p.p[4],
            background: p.p[5],
            pixels,
            clipped: clip.map_or(0, |c| {
                footprint
                    .observed
                    .iter()
                    .filter(|o| **o >= c * (1.0 - 1e-5))
                    .count()
            }),
            relative_rms: rms / p.p[4].max(1e-300),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disc_profile_is_the_disc_convolved_with_the_ggx_kernel() {
        // Numerical convolution on a polar grid around the evaluation point.
        let (a, sigma) = (0.02, 0.007);
        for theta in [0.0, 0.01, 0.019, 0.021, 0.03, 0.06] {
            let (n_r, n_phi) = (4000, 720);
            let mut sum = 0.0;
            for i in 0..n_r {
                // rho in [0, 0.5): substitution rho = t / (1 - t) would be neater; a fine
                // grid to 0.5 rad is enough here (the kernel's tail beyond is < 1e-3).
                let rho = (i as f64 + 0.5) * 0.5 / n_r as f64;
                let k =
                    sigma * sigma / (std::f64::consts::PI * (sigma * sigma + rho * rho).powi(2));
                for j in 0..n_phi {
                    let phi = (j as f64 + 0.5) * std::f64::consts::TAU / n_phi as f64;
                    let (x, y) = (theta + rho * phi.cos(), rho * phi.sin());
                    if x * x + y * y < a * a {
                        sum +=
                            k * rho * (0.5 / n_r as f64) * (std::f64::consts::TAU / n_phi as f64);
                    }
                }
            }
            let closed = disc_profile(theta, a, sigma);
            assert!(
                (closed - sum).abs() < 2e-3,
                "theta {theta}: closed {closed}, numerical {sum}"
            );
        }
        // A sharp mirror: the disc itself.
        assert!((disc_profile(0.0, 0.02, 1e-6) - 1.0).abs() < 1e-6);
        assert!((disc_profile(0.02, 0.02, 1e-6) - 0.5).abs() < 1e-3);
        assert!(disc_profile(0.03, 0.02, 1e-6) < 1e-6);
    }

    #[test]
    fn specular_point_reflects_the_eye_into_the_light() {
        let c = DVec3::new(0.1, -0.2, 0.3);
        let (eye, light) = (DVec3::new(0.5, 0.4, 3.0), DVec3::new(-2.0, 1.5, 0.5));
        let p = specular_point(eye, light, c, 0.4);
        let n = (p - c).normalize();
        assert!((p.distance(c) - 0.4).abs() < 1e-12);
        let d = (p - eye).normalize();
        let r = d - 2.0 * d.dot(n) * n;
        assert!(
            r.angle_between(light - p) < 1e-9,
            "{}",
            r.angle_between(light - p)
        );
    }
}
