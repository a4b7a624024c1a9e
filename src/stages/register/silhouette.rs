//! Silhouette registration: the mesh's silhouette rendered at a pose
//! ([`crate::backend::SilhouetteRenderer`]) against the object mask, the anti-aliased
//! mismatch minimised by downhill simplex, coarse to fine; and the object masks read or
//! thresholded from the photographs.

use std::path::{Path, PathBuf};

use glam::DVec3;

use crate::backend::SilhouetteRenderer;
use crate::io::error::ScanError;
use crate::math::simplex::downhill_simplex;
use crate::model::camera::{rotation_exp, Intrinsics, Pose};
use crate::model::mask::Coverage;
use crate::model::mesh::Mesh;
use crate::stages::register::RegisterError;

/// How the silhouette search runs.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SilhouetteOptions {
    /// Resolution divisors from coarse to fine. Default 4, 2, 1.
    pub levels: Vec<u32>,
    /// Initial simplex step at the coarsest level, in pixels of the full image (each
    /// parameter is scaled so that one unit moves the silhouette by about a pixel).
    /// Default 6; each finer level starts at half the previous level's step.
    pub initial_step_px: f64,
    /// Most mismatch evaluations per level and restart. Default 400.
    pub max_evaluations: usize,
    /// Simplex runs at the finest level (a restart escapes a collapsed simplex). Default 3.
    pub restarts: usize,
    /// Samples per pixel side of the anti-aliased silhouettes (see [`Coverage`]); 1 is
    /// the binary XOR. Default 4 (16 samples a pixel).
    pub supersample: u32,
    /// How much mismatch (pixels) counts as noise when judging how well the outline pins
    /// the pose: the larger of this and `noise_fraction` of the final mismatch.
    /// Defaults 1 and 0.02.
    pub noise_px: f64,
    pub noise_fraction: f64,
    /// A registration is refused (not written) when the mask's area is outside this
    /// range of the mesh silhouette's area at the given pose (a mask that misses the
    /// unlit part of the object, or takes in the background). Default 0.9 to 1.1.
    pub mask_coverage: (f64, f64),
    /// ... when some motion moves the outline by more than this many pixels without the
    /// mismatch leaving its noise (the outline does not pin the pose). Default 1.
    pub max_uncertainty_px: f64,
    /// ... when the final mismatch exceeds this fraction of the mask's area. Default 0.05.
    pub max_mismatch_fraction: f64,
    /// When the outline's answer is refined with the photographs against the mesh
    /// rendered under the scan's lights ([`super::photometric`]), which pins what the
    /// outline cannot. Default [`PhotometryUse::Auto`].
    pub photometry: PhotometryUse,
    /// A thresholded mask's dark pixels this close (pixels) to where the mesh would be
    /// unlit in every photograph are not compared ([`super::photometric::known_region`]).
    /// Default 12 (more than a 2°/2% pose error moves the outline).
    pub unlit_margin_px: f64,
}

impl Default for SilhouetteOptions {
    fn default() -> Self {
        SilhouetteOptions {
            levels: vec![4, 2, 1],
            initial_step_px: 6.0,
            max_evaluations: 400,
            restarts: 3,
            supersample: 4,
            noise_px: 1.0,
            noise_fraction: 0.02,
            mask_coverage: (0.9, 1.1),
            max_uncertainty_px: 1.0,
            max_mismatch_fraction: 0.05,
            photometry: PhotometryUse::Auto,
            unlit_margin_px: 12.0,
        }
    }
}

/// When the silhouette search adds the photometric term.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PhotometryUse {
    /// Only where the outline alone leaves some motion unpinned (an uncertainty above
    /// `max_uncertainty_px`): where it pins the pose its answer is kept, since the
    /// Lambertian rendering's own error pulls a pinned pose (on the lumpy synth scan,
    /// photometry on every camera left 0.72 px where the outline reaches under 0.3 px,
    /// `tests/calibration.rs`); where it does not (a near-sphere, a torus about its
    /// axis), the shading decides and the curvature of the sum is judged.
    Auto,
    /// On every camera.
    Always,
    /// Never: the outline alone.
    Never,
}

impl PhotometryUse {
    /// Whether to refine an outline answer `fit` with the photographs.
    pub fn wanted(self, fit: &SilhouetteFit, options: &SilhouetteOptions) -> bool {
        match self {
            PhotometryUse::Always => true,
            PhotometryUse::Never => false,
            PhotometryUse::Auto => fit
                .uncertainty_px
                .first()
                .is_some_and(|u| u.is_nan() || *u > options.max_uncertainty_px),
        }
    }
}

/// Result of silhouette registration of one camera.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SilhouetteFit {
    #[serde(skip)]
    pub pose: Pose,
    /// The minimised mismatch (anti-aliased XOR area, pixels) at the start and the end,
    /// and the end's as a fraction of the object's area.
    pub initial_mismatch: f64,
    pub final_mismatch: f64,
    pub final_mismatch_fraction: f64,
    pub mask_area: f64,
    pub evaluations: usize,
    /// How well the outline pins the pose: the curvature of the mismatch at the end
    /// (eigenvalues of its Hessian in the search's parameters, pixels of mismatch per
    /// pixel² of movement), and per eigen-direction the movement (pixels of the outline
    /// or the object's front) that changes the mismatch by its noise level, largest
    /// first, with the motion that dominates it.
    pub curvature: Vec<f64>,
    /// Infinite (no curvature: the motion is not pinned at all) is written as null.
    #[serde(serialize_with = "finite_or_null")]
    pub uncertainty_px: Vec<f64>,
    pub weakest_motion: String,
    /// With photometry: its residual at the end (fraction of the photographs' energy)
    /// and how many vertices it read.
    pub photometric_residual: Option<f64>,
    pub photometric_points: Option<usize>,
    /// With photometry: what predicted the photographs, "lambertian" or the fit's
    /// rendering (`register --fit`: "fit FIT_DIR").
    pub photometric_model: Option<String>,
}

/// A list of numbers with the non-finite ones as null (JSON has no infinity, and the
/// report writer refuses non-finite numbers).
fn finite_or_null<S: serde::Serializer>(values: &[f64], s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeSeq;
    let mut seq = s.serialize_seq(Some(values.len()))?;
    for v in values {
        seq.serialize_element(&v.is_finite().then_some(*v))?;
    }
    seq.end()
}

/// Names of the search's six motions ([`pose_at`]).
pub const MOTIONS: [&str; 6] = [
    "pan",
    "tilt",
    "roll about the view axis",
    "orbit about the object (horizontal)",
    "orbit about the object (vertical)",
    "distance",
];

/// The pose with parameters `x` relative to `start`, chosen so that they move the
/// silhouette in nearly independent ways and each unit moves it (or, for the orbit, the
/// object's front) by about one pixel: `x[0..2]` pan and tilt the camera about its centre
/// (the image shifts), `x[2]` rolls it about its axis, `x[3..5]` orbit it about the
/// object's centre `o` keeping `o` in place in the image (only the outline's shape
/// changes), `x[5]` moves it towards `o` (the silhouette scales). `depth`: distance to
/// `o`, `radius`: the object's.
pub(crate) fn pose_at(
    start: &Pose,
    k: &Intrinsics,
    o: DVec3,
    depth: f64,
    radius: f64,
    x: &[f64],
) -> Pose {
    let f = 0.5 * (k.fx + k.fy);
    let rim_px = f * radius / depth;
    let front_px = f * radius / (depth - radius).max(0.1 * depth);
    let r0 = start.rotation;
    // Orbit: a rotation about o by angles about the camera's x and y axes.
    let orbit_cam = rotation_exp(DVec3::new(x[3] / front_px, x[4] / front_px, 0.0));
    let orbit = r0.transpose() * orbit_cam * r0;
    let c1 = o + orbit * (start.centre() - o);
    let r1 = r0 * orbit.transpose();
    let away = (c1 - o).normalize();
    let c2 = c1 + away * (x[5] * depth * depth / (f * radius));
    let rotation = rotation_exp(DVec3::new(-x[1] / f, x[0] / f, x[2] / rim_px)) * r1;
    Pose {
        rotation,
        translation: -(rotation * c2),
    }
}

/// Minimise the mismatch of the mesh's anti-aliased silhouette and the object coverage
/// `mask` over the pose, coarse to fine; only where `known` (weights) says, if given.
pub fn register_silhouette(
    renderer: &dyn SilhouetteRenderer,
    mesh: &Mesh,
    k: &Intrinsics,
    start: &Pose,
    mask: &Coverage,
    known: Option<&Coverage>,
    options: &SilhouetteOptions,
) -> SilhouetteFit {
    let (lo, hi) = mesh.bounds();
    let centre = ((lo + hi) * 0.5).as_dvec3();
    let radius = (0.5 * (hi - lo).length() as f64).max(1e-9);
    let depth = start.apply(centre).z.max(radius);
    let ss = options.supersample.max(1);
    let initial_mismatch = weighted_mismatch(&renderer.coverage(k, start, ss), mask, known);
    let mut x = vec![0.0; 6];
    let mut step = options.initial_step_px;
    let mut evaluations = 1;
    let finest = *options.levels.last().unwrap_or(&1);
    for &level in &options.levels {
        let kl = k.scaled(level);
        let ml = Coverage::box_filtered(mask, level as usize);
        let known_l = known.map(|w| Coverage::box_filtered(w, level as usize));
        let runs = if level == finest {
            options.restarts.max(1)
        } else {
            1
        };
        for _ in 0..runs {
            // Parameters in full-resolution pixels; the coarse image's steps are `level` px.
            let (best, _, used) = downhill_simplex(
                |p| {
                    let pose = pose_at(start, k, centre, depth, radius, p);
                    weighted_mismatch(&renderer.coverage(&kl, &pose, ss), &ml, known_l.as_ref())
                },
                &x,
                &[step; 6],
                options.max_evaluations,
                0.01 * level as f64,
            );
            evaluations += used;
            x = best;
            step = (step * 0.5).max(0.1 * level as f64);
        }
    }
    let pose = pose_at(start, k, centre, depth, radius, &x);
    let final_mismatch = weighted_mismatch(&renderer.coverage(k, &pose, ss), mask, known);
    let mask_area = known_area(mask, known);
    // The objective's curvature at the end: central differences of one pixel.
    let f = |p: &[f64]| {
        weighted_mismatch(
            &renderer.coverage(k, &pose_at(start, k, centre, depth, radius, p), ss),
            mask,
            known,
        )
    };
    let (values, vectors) = pose_curvature(f, &x, final_mismatch);
    let noise = options
        .noise_px
        .max(options.noise_fraction * final_mismatch);
    let (uncertainty, weakest) = pose_uncertainty(&values, &vectors, noise);
    SilhouetteFit {
        pose,
        initial_mismatch,
        final_mismatch,
        final_mismatch_fraction: final_mismatch / mask_area.max(1.0),
        mask_area,
        evaluations: evaluations + 73,
        curvature: values,
        uncertainty_px: uncertainty,
        weakest_motion: weakest,
        photometric_residual: None,
        photometric_points: None,
        photometric_model: None,
    }
}

// ---------------------------------------------------------------------------------------
// Object masks

/// How the object mask of a camera is found: an 8-bit PNG whose value / 255 (the largest
/// colour channel) is the fraction of the pixel the object covers (a 0/255 mask is
/// binary; partial values at the outline, as a matting or an anti-aliased segmentation
/// gives, let the search place the outline to a fraction of a pixel), or where no PNG
/// exists, the pixels where the brightest of the camera's photographs (luminance, max
/// over the images of that camera) exceeds `threshold` times its 99.9th percentile
/// (coverage 0 or 1).
#[derive(Clone, Debug)]
pub struct MaskSource {
    /// Folder with `CAMERA_ID.png`; default `SCAN/silhouettes`.
    pub dir: Option<PathBuf>,
    /// Default 0.01.
    pub threshold: f32,
}

impl Default for MaskSource {
    fn default() -> Self {
        MaskSource {
            dir: None,
            threshold: 0.01,
        }
    }
}

/// An 8-bit (or 16-bit, stripped to 8) PNG as coverage: the largest colour channel / 255.
pub fn read_coverage(path: &Path) -> Result<Coverage, ScanError> {
    let (width, height, levels) = crate::io::png::read_mask_levels(path)?;
    Ok(Coverage {
        width,
        height,
        values: levels.into_iter().map(|v| v as f32 / 255.0).collect(),
    })
}

/// The object coverage of camera `camera` of `scan`, and where it came from.
pub fn object_mask(
    scan: &crate::io::scan::Scan,
    camera: usize,
    source: &MaskSource,
) -> Result<(Coverage, String), RegisterError> {
    let cam = &scan.cameras[camera];
    let dir = source
        .dir
        .clone()
        .unwrap_or_else(|| scan.dir.join("silhouettes"));
    let png = dir.join(format!("{}.png", cam.id));
    if png.is_file() {
        let coverage = read_coverage(&png)?;
        let (w, h) = (coverage.width, coverage.height);
        if w != cam.width as usize || h != cam.height as usize {
            return Err(RegisterError::Invalid {
                path: png,
                problem: format!(
                    "mask is {w}x{h} but camera \"{}\" is {}x{}",
                    cam.id, cam.width, cam.height
                ),
            });
        }
        return Ok((coverage, png.display().to_string()));
    }
    let images: Vec<usize> = (0..scan.images.len())
        .filter(|&i| scan.images[i].camera == camera)
        .collect();
    if images.is_empty() {
        return Err(RegisterError::Invalid {
            path: png,
            problem: format!(
                "no object mask and no photograph of camera \"{}\" to threshold",
                cam.id
            ),
        });
    }
    let n = (cam.width * cam.height) as usize;
    let mut brightest = vec![0.0f32; n];
    for &i in &images {
        let photo = scan.load_photo(i)?;
        for (b, (px, st)) in brightest
            .iter_mut()
            .zip(photo.rgb.iter().zip(&photo.status))
        {
            if *st == crate::model::photo::PixelStatus::Ok {
                *b = b.max(0.2126 * px[0] + 0.7152 * px[1] + 0.0722 * px[2]);
            }
        }
    }
    let mut sorted = brightest.clone();
    sorted.sort_by(f32::total_cmp);
    let p999 = sorted[((n as f64 * 0.999) as usize).min(n - 1)];
    let cut = source.threshold * p999;
    Ok((
        Coverage {
            width: cam.width as usize,
            height: cam.height as usize,
            values: brightest
                .iter()
                .map(|&b| f32::from(u8::from(b > cut && cut > 0.0)))
                .collect(),
        },
        format!(
            "threshold {} x 99.9th percentile of {} photograph(s)",
            source.threshold,
            images.len()
        ),
    ))
}

/// The mask's area counted only where `known` (weights 0 to 1) says so; its plain area
/// without it.
pub fn known_area(mask: &Coverage, known: Option<&Coverage>) -> f64 {
    match known {
        Some(w) => mask
            .values
            .iter()
            .zip(&w.values)
            .map(|(m, k)| (m * k) as f64)
            .sum(),
        None => mask.area(),
    }
}

/// The silhouette mismatch counted only where `known` (weights 0 to 1) says so; the
/// plain mismatch without it.
pub fn weighted_mismatch(a: &Coverage, b: &Coverage, known: Option<&Coverage>) -> f64 {
    match known {
        None => a.mismatch(b),
        Some(w) => a
            .values
            .iter()
            .zip(&b.values)
            .zip(&w.values)
            .map(|((x, y), k)| (k * (x - y).abs()) as f64)
            .sum(),
    }
}

/// The curvature of `f` over the six pose motions at `x` (`f(x) = at_x`), by central
/// differences of one pixel, as its eigenvalues (ascending) and eigenvectors.
pub(crate) fn pose_curvature(
    f: impl Fn(&[f64]) -> f64,
    x: &[f64],
    at_x: f64,
) -> (Vec<f64>, Vec<Vec<f64>>) {
    let h = 1.0;
    let mut hessian = [0.0f64; 36];
    let at = |i: usize, j: usize, si: f64, sj: f64| {
        let mut p = x.to_vec();
        p[i] += si * h;
        p[j] += sj * h;
        f(&p)
    };
    for i in 0..6 {
        hessian[i * 6 + i] = (at(i, i, 0.5, 0.5) + at(i, i, -0.5, -0.5) - 2.0 * at_x) / (h * h);
        for j in 0..i {
            let v = (at(i, j, 1.0, 1.0) - at(i, j, 1.0, -1.0) - at(i, j, -1.0, 1.0)
                + at(i, j, -1.0, -1.0))
                / (4.0 * h * h);
            hessian[i * 6 + j] = v;
            hessian[j * 6 + i] = v;
        }
    }
    crate::math::linalg::symmetric_eigen(&hessian, 6)
}

/// From the eigen-decomposition of an objective's curvature over the six pose motions
/// (eigenvalues ascending) and its noise: per eigenvector the motion in pixels that
/// changes the objective by its noise, `√(2 noise / λ)` (infinite where `λ ≤ 0`), and the
/// motion the weakest eigenvector is mostly made of.
pub(crate) fn pose_uncertainty(
    values: &[f64],
    vectors: &[Vec<f64>],
    noise: f64,
) -> (Vec<f64>, String) {
    let uncertainty = values
        .iter()
        .map(|l| {
            if *l > 0.0 {
                (2.0 * noise / l).sqrt()
            } else {
                f64::INFINITY
            }
        })
        .collect();
    let weakest = vectors
        .first()
        .map(|v| {
            let (i, _) = v
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .expect("six components");
            MOTIONS[i].to_string()
        })
        .unwrap_or_default();
    (uncertainty, weakest)
}
