//! `lumifit calibrate-lights`: light positions from photographs of mirror (chrome)
//! spheres of known centres and radius, taken with calibrated cameras.
//!
//! Per photograph and sphere: the sphere's pixels are those whose viewing ray meets that
//! sphere first; the highlight is the connected blob (8-neighbours) above
//! `background + blob_level · (peak − background)` with the most energy
//! `Σ (Y − background)` — a second reflection (the light seen via another sphere) is
//! minified twice and dimmer, so it carries less — and its position is the
//! energy-weighted centroid of the blob grown by one pixel (the antialiased rim belongs to
//! it). The viewing ray through that sub-pixel position is reflected at the sphere; each
//! light's position is the point nearest (least squares, weight cos² of the view at the
//! sphere) to all its reflected rays, over all spheres and views, solved again without
//! rays farther than `outlier_factor` times the median (counted), and its residual is the
//! distance of those rays from it.
//!
//! The centroid is biased (see [`highlight`]); with the light's distance known from that
//! first solution, every highlight is then fitted with a model of its image and the
//! lights are solved again from the fitted specular points (`model_passes` times, each
//! with the distances of the previous solution). The rays' nearest point then only
//! starts and selects (outliers): each light's position is refined to its highlights in
//! the images ([`refine_in_images`]: the position whose specular points project nearest
//! to them, in pixels, where the highlights' errors are), and its covariance is that
//! fit's `s² (JᵀJ)⁻¹` (`s²` the squared pixel residuals over their `2n − 3` degrees of
//! freedom): the error to expect, and with it what would shrink it. (Where that
//! refinement fails the lines' `s² A⁻¹` stands in, `A = Σ w (I − d dᵀ)`.)

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::{DMat3, DVec2, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use highlight::{Crop, FittedHighlight, HighlightGeometry};

use crate::io::error::ScanError;
use crate::io::scan::CameraFile;
use crate::model::camera::{Intrinsics, Pose};

pub mod highlight;
pub mod spheres;

pub const CALIBRATION_FORMAT: &str = "lumifit-light-calibration/1";

/// The calibration input: cameras as in scan.json, spheres, photographs.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CalibrationFile {
    pub format: String,
    pub cameras: BTreeMap<String, CameraFile>,
    /// Absent or empty: found from `flash_images` ([`spheres::find_spheres`]).
    #[serde(default)]
    pub spheres: Vec<SphereFile>,
    pub images: Vec<CalibrationImage>,
    /// Photographs lit by a flash at the camera, to find the spheres from.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub flash_images: Vec<spheres::FlashImage>,
    /// Intensities of lights that the scan does not have yet (optional).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub intensities: BTreeMap<String, [f64; 3]>,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct SphereFile {
    pub centre: [f64; 3],
    pub radius: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CalibrationImage {
    pub file: String,
    pub camera: String,
    pub light: String,
}

#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error("{path}: {problem}", path = .path.display())]
    Invalid { path: PathBuf, problem: String },
    #[error(transparent)]
    Scan(#[from] ScanError),
    #[error(transparent)]
    Export(#[from] crate::io::error::ExportError),
}

impl From<crate::io::error::Error> for CalibrateError {
    fn from(e: crate::io::error::Error) -> Self {
        match e {
            crate::io::error::Error::Scan(s) => CalibrateError::Scan(s),
            crate::io::error::Error::Export(x) => CalibrateError::Export(x),
        }
    }
}

/// Detection settings.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct HighlightOptions {
    /// A blob is the pixels above `background + blob_level · (peak − background)`.
    /// Default 0.1.
    pub blob_level: f32,
    /// A highlight needs a peak at least this many times the background (the sphere's
    /// median luminance) plus a tiny floor. Default 5.
    pub min_contrast: f32,
    /// Rays whose reflection is more grazing than this (cosine between the normal and
    /// the view direction) are skipped: the highlight is compressed at the limb.
    /// Default 0.3.
    pub min_cos_view: f64,
    /// The same for model-fitted highlights, whose footprint integral models the
    /// compression at the limb. Default 0.3, as for centroids: on the Mitsuba rigs, 0.2
    /// added rays whose errors outweighed what they added (docs/measurements.md).
    pub min_cos_view_model: f64,
    /// A ray farther from the first solution than this many times the median distance
    /// is an outlier (a blob that was not this light's highlight); the light is solved
    /// again without its outliers. Default 3.
    pub outlier_factor: f64,
    /// Rounds of model-fitted highlights after the centroid solution (0: centroids
    /// only). Default 2.
    pub model_passes: usize,
    /// A light whose expected position error (RMS, from its covariance) exceeds this
    /// fraction of its distance to the spheres' centroid gets advice. Default 0.005.
    pub advise_above: f64,
    /// A fitted highlight farther than this from the blob's centroid (pixels) is a failed
    /// fit: the centroid's ray is used. Default 2.
    pub max_model_shift_px: f64,
}

impl Default for HighlightOptions {
    fn default() -> Self {
        HighlightOptions {
            blob_level: 0.1,
            min_contrast: 5.0,
            min_cos_view: 0.3,
            min_cos_view_model: 0.3,
            outlier_factor: 3.0,
            model_passes: 2,
            advise_above: 0.005,
            max_model_shift_px: 2.0,
        }
    }
}

/// A reflected ray towards a light.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct LightRay {
    pub image: usize,
    pub sphere: usize,
    /// The highlight's specular point in the image: model-fitted, or the centroid where
    /// no model was fitted.
    pub pixel: [f64; 2],
    /// Energy-weighted centroid of the blob.
    pub centroid: [f64; 2],
    /// The sphere's radius in the image (pixels, from its distance to the camera).
    pub sphere_radius_px: f64,
    /// The highlight model's fit, where one was made.
    pub fit: Option<FittedHighlight>,
    pub origin: [f64; 3],
    pub direction: [f64; 3],
    /// Cosine between the sphere's normal and the direction to the camera.
    pub cos_view: f64,
    /// Whether its light's solution used it (false: left out as an outlier).
    pub used: bool,
}

/// Per light: the solution and how well its rays agree.
#[derive(Clone, Debug, Serialize)]
pub struct LightSolution {
    pub light: String,
    pub position: [f64; 3],
    pub rays: usize,
    /// RMS and largest distance of the reflected rays from the position.
    pub residual_rms: f64,
    pub residual_max: f64,
    /// RMS distance (pixels) of the rays' highlights from the specular points the
    /// position predicts in their photographs: what the position is fitted to.
    /// None where the lines' nearest point stands (the refinement failed).
    pub reprojection_rms_px: Option<f64>,
    /// The position's covariance (scene units²: `s² (JᵀJ)⁻¹` of the highlights'
    /// reprojection, `s²` their squared residuals over `2n − 3`), and
    /// its RMS (`√trace`) and largest axis (`√λmax`), also as % of the light's distance
    /// to the spheres' centroid.
    pub covariance: [[f64; 3]; 3],
    pub expected_error: f64,
    pub expected_error_axis: f64,
    pub expected_error_percent: f64,
    /// What would make it more precise, where it exceeds `advise_above`.
    pub advice: Option<String>,
}

/// Why a (photograph, sphere) pair gave no ray.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct SkipCounts {
    /// No pixel of the photograph sees the sphere.
    pub sphere_not_visible: usize,
    /// No blob bright enough against the sphere's background.
    pub no_highlight: usize,
    /// The highlight lies too near the sphere's limb (`min_cos_view`).
    pub grazing: usize,
    /// Rays left out of a light's solution as outliers (`outlier_factor`).
    pub outliers: usize,
    /// Highlights whose model fit failed (the centroid's ray is used).
    pub model_failed: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct Calibration {
    pub lights: Vec<LightSolution>,
    /// Every ray found, outliers included.
    pub rays: Vec<LightRay>,
    pub skipped: SkipCounts,
}

/// Load and validate a calibration file (cameras, spheres, image ids).
pub fn load_calibration(path: &Path) -> Result<(CalibrationFile, PathBuf), CalibrateError> {
    let invalid = |problem: String| CalibrateError::Invalid {
        path: path.to_path_buf(),
        problem,
    };
    let text = std::fs::read_to_string(path).map_err(|source| ScanError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file: CalibrationFile = serde_json::from_str(&text).map_err(|source| ScanError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    if file.format != CALIBRATION_FORMAT {
        return Err(invalid(format!(
            "format is \"{}\", expected \"{CALIBRATION_FORMAT}\"",
            file.format
        )));
    }
    for (id, c) in &file.cameras {
        crate::io::scan::camera_from_file(id, c).map_err(|e| invalid(e.to_string()))?;
    }
    if file.spheres.is_empty() && file.flash_images.is_empty() {
        return Err(invalid(
            "no spheres listed and no flash_images to find them from".into(),
        ));
    }
    for (i, s) in file.spheres.iter().enumerate() {
        if !(s.centre.iter().all(|v| v.is_finite()) && s.radius.is_finite() && s.radius > 0.0) {
            return Err(invalid(format!(
                "sphere {i}: centre must be finite and radius > 0"
            )));
        }
    }
    if file.images.is_empty() {
        return Err(invalid("no images listed".into()));
    }
    for img in &file.images {
        if !file.cameras.contains_key(&img.camera) {
            return Err(invalid(format!(
                "image {} refers to unknown camera id \"{}\"",
                img.file, img.camera
            )));
        }
    }
    let dir = path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    Ok((file, dir))
}

/// First hit of a ray with a sphere (t > 0), if any.
pub(crate) fn hit_sphere(origin: DVec3, dir: DVec3, centre: DVec3, radius: f64) -> Option<f64> {
    let oc = origin - centre;
    let b = oc.dot(dir);
    let c = oc.length_squared() - radius * radius;
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t > 0.0).then_some(t)
}

/// World-space unit ray direction through continuous pixel coordinates (through the
/// camera's lens, if it has one).
pub(crate) fn ray_direction(k: &Intrinsics, pose: &Pose, pixel: DVec2) -> DVec3 {
    let d = k.unproject(pixel).extend(1.0);
    (pose.rotation.transpose() * d).normalize()
}

/// The highlight of one sphere in one photograph: sub-pixel centroid and the blob's
/// pixels, or why not.
pub(crate) fn find_highlight(
    luminance: &[f32],
    usable: &[bool],
    region: &[bool],
    width: usize,
    options: &HighlightOptions,
) -> Result<(DVec2, Vec<usize>), Skip> {
    let pixels: Vec<usize> = (0..luminance.len())
        .filter(|&i| region[i] && usable[i])
        .collect();
    if pixels.is_empty() {
        return Err(Skip::NotVisible);
    }
    let mut values: Vec<f32> = pixels.iter().map(|&i| luminance[i]).collect();
    values.sort_by(f32::total_cmp);
    let background = values[values.len() / 2];
    let peak = *values.last().expect("non-empty");
    if peak <= options.min_contrast * background + 1e-12 {
        return Err(Skip::NoHighlight);
    }
    let level = background + options.blob_level * (peak - background);
    let height = luminance.len() / width;
    let above = |i: usize| region[i] && usable[i] && luminance[i] > level;
    let mut seen = vec![false; luminance.len()];
    let mut best: Option<(f64, Vec<usize>)> = None;
    for &seed in &pixels {
        if !above(seed) || seen[seed] {
            continue;
        }
        let blob = grow_blob(seed, width, height, &mut seen, above);
        let energy: f64 = blob
            .iter()
            .map(|&i| (luminance[i] - background) as f64)
            .sum();
        if best.as_ref().is_none_or(|(e, _)| energy > *e) {
            best = Some((energy, blob));
        }
    }
    let (_, blob) = best.ok_or(Skip::NoHighlight)?;
    // The blob and its rim (one pixel around): antialiased edge pixels carry weight too.
    let mut members = vec![false; luminance.len()];
    for &i in &blob {
        let (x, y) = ((i % width) as i64, (i / width) as i64);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (nx, ny) = (x + dx, y + dy);
                if nx >= 0 && ny >= 0 && nx < width as i64 && ny < height as i64 {
                    let j = ny as usize * width + nx as usize;
                    if region[j] && usable[j] {
                        members[j] = true;
                    }
                }
            }
        }
    }
    let (mut sum, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
    for (i, _) in members.iter().enumerate().filter(|(_, m)| **m) {
        let w = (luminance[i] - background).max(0.0) as f64;
        sum += w;
        sx += w * ((i % width) as f64 + 0.5);
        sy += w * ((i / width) as f64 + 0.5);
    }
    Ok((DVec2::new(sx / sum, sy / sum), blob))
}

pub(crate) enum Skip {
    NotVisible,
    NoHighlight,
}

/// The point nearest to a set of weighted lines `(origin, unit direction, weight)`
/// (weighted least squares of the distances), or None when they are (nearly) parallel.
pub fn nearest_point(rays: &[(DVec3, DVec3, f64)]) -> Option<DVec3> {
    let mut a = DMat3::ZERO;
    let mut b = DVec3::ZERO;
    for (o, d, w) in rays {
        let p = (DMat3::IDENTITY - DMat3::from_cols(*d * d.x, *d * d.y, *d * d.z)) * *w;
        a += p;
        b += p * *o;
    }
    // Condition: the smallest eigenvalue of A must not vanish against the largest.
    let flat = a.transpose().to_cols_array();
    let (values, _) = crate::math::linalg::symmetric_eigen(&flat, 3);
    if values[0].is_nan() || values[0] <= 1e-9 * values[2] {
        return None;
    }
    Some(a.inverse() * b)
}

/// Distance of point x from the line (o, unit d).
pub(crate) fn line_distance(x: DVec3, o: DVec3, d: DVec3) -> f64 {
    let v = x - o;
    (v - d * v.dot(d)).length()
}

/// A highlight found in one photograph of one sphere.
struct Detection {
    light: String,
    image: usize,
    sphere: usize,
    camera: String,
    centroid: DVec2,
    crop: Crop,
}

/// Find every light's highlights and triangulate the lights.
pub fn calibrate_lights(
    file: &CalibrationFile,
    dir: &Path,
    options: &HighlightOptions,
    mut on_image: impl FnMut(usize, usize),
) -> Result<Calibration, CalibrateError> {
    let mut skipped = SkipCounts::default();
    let mut detections = Vec::new();
    for (index, img) in file.images.iter().enumerate() {
        let cam = &file.cameras[&img.camera];
        let k = Intrinsics::from_camera(cam);
        let pose = Pose::from_rows(&cam.world_to_camera);
        let photo = read_photo(&dir.join(&img.file), &img.camera, cam, "calibration image")?;
        let (w, h) = (photo.width, photo.height);
        let luminance: Vec<f32> = photo
            .rgb
            .iter()
            .map(|p| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2])
            .collect();
        let usable: Vec<bool> = photo
            .status
            .iter()
            .map(|s| *s == crate::model::photo::PixelStatus::Ok)
            .collect();
        // The exposure's saturation: the photograph's largest usable value where at least
        // two pixels share it. A highlight can clip in only one of its pixels (so its own
        // blob cannot show it) while the photograph shows the level elsewhere.
        let peak = luminance
            .iter()
            .zip(&usable)
            .filter(|(_, u)| **u)
            .map(|(v, _)| *v)
            .fold(0.0f32, f32::max);
        let at_peak = luminance
            .iter()
            .zip(&usable)
            .filter(|(v, u)| **u && **v >= peak * (1.0 - 1e-5))
            .count();
        let saturation = (at_peak >= 2 && peak > 0.0).then_some(peak);
        let owner = sphere_owners(&k, &pose, &file.spheres, w, h);
        for s in 0..file.spheres.len() {
            let region: Vec<bool> = owner.iter().map(|&o| o == s).collect();
            match find_highlight(&luminance, &usable, &region, w, options) {
                Ok((centroid, blob)) => detections.push(Detection {
                    light: img.light.clone(),
                    image: index,
                    sphere: s,
                    camera: img.camera.clone(),
                    centroid,
                    crop: Crop::around(
                        &blob,
                        &luminance,
                        |i| region[i] && usable[i],
                        w,
                        saturation,
                    ),
                }),
                Err(Skip::NotVisible) => skipped.sphere_not_visible += 1,
                Err(Skip::NoHighlight) => skipped.no_highlight += 1,
            }
        }
        on_image(index + 1, file.images.len());
    }
    let mut light_ids: Vec<String> = file.images.iter().map(|i| i.light.clone()).collect();
    light_ids.sort();
    light_ids.dedup();
    // Centroids first, then model-fitted highlights at the distances found.
    let mut estimate: Option<BTreeMap<String, DVec3>> = None;
    let mut result = None;
    for _ in 0..=options.model_passes {
        let mut counts = skipped;
        let rays = reflected_rays(file, &detections, estimate.as_ref(), options, &mut counts);
        let (lights, outliers, used) = solve_lights(file, dir, &light_ids, &rays, options)?;
        counts.outliers = outliers;
        estimate = Some(
            lights
                .iter()
                .map(|l| (l.light.clone(), DVec3::from_array(l.position)))
                .collect(),
        );
        result = Some(Calibration {
            lights,
            rays: rays
                .into_iter()
                .zip(used)
                .map(|((_, r), used)| LightRay { used, ..r })
                .collect(),
            skipped: counts,
        });
    }
    Ok(result.expect("at least one pass"))
}

/// Which sphere each pixel's ray (through its centre) meets first.
fn sphere_owners(
    k: &Intrinsics,
    pose: &Pose,
    spheres: &[SphereFile],
    w: usize,
    h: usize,
) -> Vec<usize> {
    let centre = pose.centre();
    let mut owner = vec![usize::MAX; w * h];
    for y in 0..h {
        for x in 0..w {
            let d = ray_direction(k, pose, DVec2::new(x as f64 + 0.5, y as f64 + 0.5));
            let mut nearest = f64::INFINITY;
            for (s, sphere) in spheres.iter().enumerate() {
                if let Some(t) =
                    hit_sphere(centre, d, DVec3::from_array(sphere.centre), sphere.radius)
                {
                    if t < nearest {
                        nearest = t;
                        owner[y * w + x] = s;
                    }
                }
            }
        }
    }
    owner
}

/// The reflected ray of every detection: through its centroid, or, with light
/// positions estimated, through the specular point of its fitted highlight.
fn reflected_rays(
    file: &CalibrationFile,
    detections: &[Detection],
    estimate: Option<&BTreeMap<String, DVec3>>,
    options: &HighlightOptions,
    skipped: &mut SkipCounts,
) -> Vec<(String, LightRay)> {
    let found: Vec<Option<(LightRay, bool)>> = detections
        .par_iter()
        .map(|det| {
            let cam = &file.cameras[&det.camera];
            let k = Intrinsics::from_camera(cam);
            let pose = Pose::from_rows(&cam.world_to_camera);
            let sphere = &file.spheres[det.sphere];
            let c = DVec3::from_array(sphere.centre);
            let eye = pose.centre();
            // The centroid's reflected ray; the model starts where it points, at the light's
            // estimated distance (never at the estimate itself, which a failed fit would
            // then only confirm).
            let d = ray_direction(&k, &pose, det.centroid);
            let t = hit_sphere(eye, d, c, sphere.radius)?;
            let hit = eye + d * t;
            let n = (hit - c) / sphere.radius;
            let reflected = d - 2.0 * d.dot(n) * n;
            let fit = estimate.and_then(|e| e.get(&det.light)).map(|light| {
                let distance = light.distance(c);
                let start = hit + reflected * light.distance(hit);
                HighlightGeometry {
                    k: &k,
                    pose: &pose,
                    centre: c,
                    radius: sphere.radius,
                    light_distance: distance,
                }
                .fit(&det.crop, (start - c).normalize())
                // A fit that left the blob found something else.
                .filter(|f| f.pixel.distance(det.centroid) <= options.max_model_shift_px)
            });
            let failed = matches!(fit, Some(None));
            let fit = fit.flatten();
            let (origin, direction, pixel, n) = match &fit {
                Some(f) => (
                    f.specular_point,
                    f.direction,
                    f.pixel,
                    (f.specular_point - c) / sphere.radius,
                ),
                None => (hit, reflected, det.centroid, n),
            };
            let cos_view = n.dot((eye - origin).normalize());
            let least = if fit.is_some() {
                options.min_cos_view_model
            } else {
                options.min_cos_view
            };
            if cos_view < least {
                return None;
            }
            let distance = c.distance(eye);
            Some((
                LightRay {
                    image: det.image,
                    sphere: det.sphere,
                    pixel: pixel.to_array(),
                    centroid: det.centroid.to_array(),
                    sphere_radius_px: 0.5 * (k.fx + k.fy) * sphere.radius
                        / (distance * distance - sphere.radius * sphere.radius)
                            .max(1e-300)
                            .sqrt(),
                    origin: origin.to_array(),
                    direction: direction.to_array(),
                    cos_view,
                    fit,
                    used: false,
                },
                failed,
            ))
        })
        .collect();
    let mut rays = Vec::new();
    for (det, f) in detections.iter().zip(found) {
        match f {
            Some((ray, failed)) => {
                skipped.model_failed += usize::from(failed);
                rays.push((det.light.clone(), ray));
            }
            None => skipped.grazing += 1,
        }
    }
    rays
}

/// Triangulate every light from its rays (outliers removed, counted); also which rays
/// the solutions used.
fn solve_lights(
    file: &CalibrationFile,
    dir: &Path,
    light_ids: &[String],
    rays: &[(String, LightRay)],
    options: &HighlightOptions,
) -> Result<(Vec<LightSolution>, usize, Vec<bool>), CalibrateError> {
    let centroid = file
        .spheres
        .iter()
        .map(|s| DVec3::from_array(s.centre))
        .sum::<DVec3>()
        / file.spheres.len() as f64;
    let mut outliers = 0;
    let mut lights = Vec::new();
    let mut used_rays = vec![false; rays.len()];
    for light in light_ids {
        let indexed: Vec<usize> = (0..rays.len()).filter(|&i| rays[i].0 == *light).collect();
        let list: Vec<&LightRay> = indexed.iter().map(|&i| &rays[i].1).collect();
        // Towards the limb the sphere compresses the highlight: a pixel of centroid error
        // turns the normal by about 1/cos more, so rays weigh cos².
        let mut lines: Vec<(DVec3, DVec3, f64)> = list
            .iter()
            .map(|r| {
                (
                    DVec3::from_array(r.origin),
                    DVec3::from_array(r.direction),
                    r.cos_view * r.cos_view,
                )
            })
            .collect();
        let (position, kept) = robust_nearest_point(&lines, options.outlier_factor);
        outliers += lines.len() - kept.len();
        let mut used_here = indexed.clone();
        if position.is_some() {
            used_here.retain(|&i| {
                let r = &rays[i].1;
                let (o, d) = (DVec3::from_array(r.origin), DVec3::from_array(r.direction));
                kept.iter().any(|(ko, kd, _)| *ko == o && *kd == d)
            });
            lines = kept;
        }
        for &i in &used_here {
            used_rays[i] = true;
        }
        let used: Vec<&LightRay> = used_here.iter().map(|&i| &rays[i].1).collect();
        // The lines' nearest point weighs every ray alike in its normal plane; the
        // highlights' errors are in pixels, and a pixel turns a reflected ray more
        // towards the limb (radially, not along it) and by more the farther the light.
        // So the position is refined to the highlights themselves.
        let refined = position.and_then(|x| refine_in_images(file, &used, x));
        let position = refined.map(|(x, _, _)| x).or(position);
        let Some(x) = position else {
            return Err(CalibrateError::Invalid {
                path: dir.to_path_buf(),
                problem: format!(
                    "light \"{light}\": {} usable highlight ray(s) that do not meet (it needs at least two from different spheres or views)",
                    lines.len()
                ),
            });
        };
        let distances: Vec<f64> = lines
            .iter()
            .map(|(o, d, _)| line_distance(x, *o, *d))
            .collect();
        let (covariance, reprojection_rms_px) = match refined {
            Some((_, c, rms)) => (c, Some(rms)),
            None => (position_covariance(&lines, x), None),
        };
        let trace = covariance.x_axis.x + covariance.y_axis.y + covariance.z_axis.z;
        let (values, _) =
            crate::math::linalg::symmetric_eigen(&covariance.transpose().to_cols_array(), 3);
        let reach = x.distance(centroid).max(1e-300);
        let expected = trace.max(0.0).sqrt();
        let radius_px = list
            .iter()
            .map(|r| r.sphere_radius_px)
            .fold(f64::INFINITY, f64::min);
        let advice = (expected / reach > options.advise_above).then(|| {
            format!(
                "expected error {:.2}% of the distance exceeds {:.2}%: it shrinks as 1/√rays ({} now: 4x the cameras or spheres halve it) and as 1/(sphere radius in the image) ({radius_px:.0} px now, smallest: spheres twice as large in the image halve it){}",
                100.0 * expected / reach,
                100.0 * options.advise_above,
                lines.len(),
                if values[2] > 25.0 * values[0].max(1e-300) {
                    "; the error is mostly along one axis: the rays are nearly parallel, so spread the spheres or the cameras wider"
                } else {
                    ""
                }
            )
        });
        lights.push(LightSolution {
            light: light.clone(),
            position: x.to_array(),
            rays: lines.len(),
            residual_rms: (distances.iter().map(|d| d * d).sum::<f64>() / distances.len() as f64)
                .sqrt(),
            residual_max: distances.iter().copied().fold(0.0, f64::max),
            reprojection_rms_px,
            covariance: [
                covariance.x_axis.to_array(),
                covariance.y_axis.to_array(),
                covariance.z_axis.to_array(),
            ],
            expected_error: expected,
            expected_error_axis: values[2].max(0.0).sqrt(),
            expected_error_percent: 100.0 * expected / reach,
            advice,
        });
    }
    Ok((lights, outliers, used_rays))
}

/// A light's position as LM parameters (three unbounded coordinates).
#[derive(Clone, Copy, Debug)]
struct LightPosition {
    p: [f64; crate::math::lm::MAX_PARAMS],
}

impl LightPosition {
    fn new(x: DVec3) -> Self {
        let mut p = [0.0; crate::math::lm::MAX_PARAMS];
        p[..3].copy_from_slice(&x.to_array());
        LightPosition { p }
    }
    fn position(&self) -> DVec3 {
        DVec3::new(self.p[0], self.p[1], self.p[2])
    }
}

impl crate::math::lm::LmParameters for LightPosition {
    fn count(&self) -> usize {
        3
    }
    fn values(&self) -> &[f64] {
        &self.p
    }
    fn values_mut(&mut self) -> &mut [f64] {
        &mut self.p
    }
    fn bounds(&self, _: usize) -> (f64, f64) {
        (f64::NEG_INFINITY, f64::INFINITY)
    }
}

/// A light's position fitted to its rays' highlights: the `x` whose specular point on
/// each ray's sphere projects nearest (least squares, pixels) to the ray's `pixel` in its
/// photograph, by the project's LM (`math::lm`) from `x0` (central-difference Jacobian), with its
/// covariance `s² (JᵀJ)⁻¹` (`s²` the squared residuals over `2n − 3`; zero with two
/// rays that meet exactly) and the residuals' RMS. None when a specular point leaves
/// its camera's view or the normal equations are singular.
pub(crate) fn refine_in_images(
    file: &CalibrationFile,
    rays: &[&LightRay],
    x0: DVec3,
) -> Option<(DVec3, DMat3, f64)> {
    let views: Vec<HighlightView> = rays
        .iter()
        .map(|r| {
            let cam = &file.cameras[&file.images[r.image].camera];
            let sphere = &file.spheres[r.sphere];
            HighlightView {
                k: Intrinsics::from_camera(cam),
                pose: Pose::from_rows(&cam.world_to_camera),
                centre: DVec3::from_array(sphere.centre),
                radius: sphere.radius,
                pixel: DVec2::from_array(r.pixel),
            }
        })
        .collect();
    refine_to_highlights(&views, x0)
}

/// One highlight as a light's image-space refinement sees it: its camera, its sphere
/// and its specular point's pixel.
#[derive(Clone, Copy, Debug)]
pub(crate) struct HighlightView {
    pub k: Intrinsics,
    pub pose: Pose,
    pub centre: DVec3,
    pub radius: f64,
    pub pixel: DVec2,
}

impl HighlightView {
    /// The image of the specular point of a light at `x` minus the highlight's pixel;
    /// None where it does not project.
    pub fn residual(&self, x: DVec3) -> Option<DVec2> {
        let p = highlight::specular_point(self.pose.centre(), x, self.centre, self.radius);
        self.k.project(&self.pose, p).map(|q| q - self.pixel)
    }
}

/// [`refine_in_images`] on highlights given with their geometry.
pub(crate) fn refine_to_highlights(
    views: &[HighlightView],
    x0: DVec3,
) -> Option<(DVec3, DMat3, f64)> {
    if views.len() < 2 {
        return None;
    }
    let residuals =
        |x: DVec3| -> Option<Vec<DVec2>> { views.iter().map(|v| v.residual(x)).collect() };
    let cost = |e: &[DVec2]| e.iter().map(|v| v.length_squared()).sum::<f64>();
    let scale = views
        .iter()
        .map(|v| x0.distance(v.centre))
        .fold(0.0, f64::max)
        .max(1e-9);
    let h = 1e-6 * scale;
    let normal_equations = |x: DVec3| -> Option<(DMat3, DVec3, Vec<DVec2>)> {
        let e = residuals(x)?;
        let mut columns = Vec::with_capacity(3);
        for axis in [DVec3::X, DVec3::Y, DVec3::Z] {
            let (a, b) = (residuals(x + axis * h)?, residuals(x - axis * h)?);
            columns.push(
                a.iter()
                    .zip(&b)
                    .map(|(p, m)| (*p - *m) / (2.0 * h))
                    .collect::<Vec<DVec2>>(),
            );
        }
        let mut jtj = DMat3::ZERO;
        let mut jte = DVec3::ZERO;
        for r in 0..e.len() {
            let row_x = DVec3::new(columns[0][r].x, columns[1][r].x, columns[2][r].x);
            let row_y = DVec3::new(columns[0][r].y, columns[1][r].y, columns[2][r].y);
            for row in [row_x, row_y] {
                jtj += DMat3::from_cols(row * row.x, row * row.y, row * row.z);
            }
            jte += row_x * e[r].x + row_y * e[r].y;
        }
        Some((jtj, jte, e))
    };
    // The project's LM (`math::lm`) on the three coordinates; a position whose specular
    // points do not all project has an infinite cost, a step the solver rejects.
    normal_equations(x0)?;
    let options = crate::math::lm::LmOptions {
        max_iterations: 50,
        ..Default::default()
    };
    let start = LightPosition::new(x0);
    let (found, _) = crate::math::lm::solve(&options, &[start], |ps, _| {
        ps.iter()
            .map(|p| {
                let mut ne = crate::math::lm::NormalEquations::default();
                match normal_equations(p.position()) {
                    Some((jtj, jte, e)) => {
                        ne.cost = cost(&e);
                        let (m, g) = (jtj.to_cols_array_2d(), jte.to_array());
                        for a in 0..3 {
                            ne.jtr[a] = g[a];
                            for b in 0..3 {
                                ne.jtj[a][b] = m[b][a];
                            }
                        }
                        ne.samples = e.len() as u64;
                    }
                    None => ne.cost = f64::INFINITY,
                }
                ne
            })
            .collect()
    });
    let x = found[0].position();
    let (jtj, _, e) = normal_equations(x)?;
    let (values, _) = crate::math::linalg::symmetric_eigen(&jtj.transpose().to_cols_array(), 3);
    if values[0].is_nan() || values[0] <= 1e-12 * values[2] {
        return None;
    }
    let dof = (2 * views.len()).saturating_sub(3).max(1);
    let squared = cost(&e);
    Some((
        x,
        jtj.inverse() * (squared / dof as f64),
        (squared / views.len() as f64).sqrt(),
    ))
}

/// The point nearest to weighted lines, robust to wrong ones (a second reflection taken
/// for the highlight): every pair of lines proposes its nearest point, the one with the
/// smallest median distance to all lines wins, and the lines within `factor` times that
/// median (at least 2) are solved again by least squares. Returns the point and the lines
/// kept; None with fewer than two lines that meet.
pub fn robust_nearest_point(
    lines: &[(DVec3, DVec3, f64)],
    factor: f64,
) -> (Option<DVec3>, Vec<(DVec3, DVec3, f64)>) {
    if lines.len() < 3 {
        let x = (lines.len() == 2).then(|| nearest_point(lines)).flatten();
        return (x, lines.to_vec());
    }
    let median_distance = |x: DVec3| {
        let mut d: Vec<f64> = lines
            .iter()
            .map(|(o, r, _)| line_distance(x, *o, *r))
            .collect();
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    let mut best: Option<(f64, DVec3)> = None;
    for i in 0..lines.len() {
        for j in 0..i {
            if let Some(x) = nearest_point(&[lines[i], lines[j]]) {
                let m = median_distance(x);
                if best.is_none_or(|(b, _)| m < b) {
                    best = Some((m, x));
                }
            }
        }
    }
    let Some((_, x)) = best else {
        return (None, lines.to_vec());
    };
    // Inliers of the best proposal, then least squares on them, twice.
    let mut x = x;
    let mut kept = lines.to_vec();
    for _ in 0..2 {
        let m = median_distance(x).max(1e-12 * x.length().max(1.0));
        let inliers: Vec<(DVec3, DVec3, f64)> = lines
            .iter()
            .filter(|(o, r, _)| line_distance(x, *o, *r) <= factor * m)
            .copied()
            .collect();
        if inliers.len() < 2 {
            break;
        }
        match nearest_point(&inliers) {
            Some(y) => {
                x = y;
                kept = inliers;
            }
            None => break,
        }
    }
    (Some(x), kept)
}

/// Covariance of the point nearest to weighted lines, from their scatter about it:
/// each line's offset is taken as isotropic in its normal plane with variance `s² / w`,
/// so that `cov = s² A⁻¹` with `s² = Σ w d² / (2n − 3)`. Two lines leave one degree of
/// freedom; fewer than two give zero.
pub fn position_covariance(lines: &[(DVec3, DVec3, f64)], x: DVec3) -> DMat3 {
    let mut a = DMat3::ZERO;
    let mut scatter = 0.0;
    for (o, d, w) in lines {
        a += (DMat3::IDENTITY - DMat3::from_cols(*d * d.x, *d * d.y, *d * d.z)) * *w;
        scatter += w * line_distance(x, *o, *d).powi(2);
    }
    let dof = (2 * lines.len()).saturating_sub(3);
    if dof == 0 || a.determinant().abs() < 1e-300 {
        return DMat3::ZERO;
    }
    a.inverse() * (scatter / dof as f64)
}

/// Write the solved positions into the `lights` of a scan.json: existing lights keep
/// their intensity (and any other field), new ones take `intensities` from the
/// calibration file.
pub fn update_scan_lights(
    json_path: &Path,
    calibration: &Calibration,
    intensities: &BTreeMap<String, [f64; 3]>,
) -> Result<(), CalibrateError> {
    crate::io::scan::update_scan_json(json_path, |value| {
        let lights = value
            .get_mut("lights")
            .and_then(|l| l.as_object_mut())
            .ok_or_else(|| "has no \"lights\" object".to_string())?;
        for s in &calibration.lights {
            match lights.get_mut(&s.light).and_then(|l| l.as_object_mut()) {
                Some(l) => {
                    l.insert("position".into(), serde_json::json!(s.position));
                }
                None => {
                    let intensity = intensities.get(&s.light).ok_or_else(|| {
                        format!(
                            "has no light \"{}\" and the calibration file gives no intensity for it (add it under \"intensities\")",
                            s.light
                        )
                    })?;
                    lights.insert(
                        s.light.clone(),
                        serde_json::json!({ "position": s.position, "intensity": intensity }),
                    );
                }
            }
        }
        Ok(())
    })
    .map_err(CalibrateError::from)
}

/// The 8-connected blob of pixels `above` that holds `seed` (an image `width` × `height`,
/// row-major), marking each in `seen`; pixels already seen are not taken again.
pub(crate) fn grow_blob(
    seed: usize,
    width: usize,
    height: usize,
    seen: &mut [bool],
    above: impl Fn(usize) -> bool,
) -> Vec<usize> {
    seen[seed] = true;
    let mut blob = vec![seed];
    let mut next = 0;
    while next < blob.len() {
        let i = blob[next];
        next += 1;
        let (x, y) = ((i % width) as i64, (i / width) as i64);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
                    continue;
                }
                let j = ny as usize * width + nx as usize;
                if !seen[j] && above(j) {
                    seen[j] = true;
                    blob.push(j);
                }
            }
        }
    }
    blob
}

/// A calibration photograph of camera `camera_id`: present, an RGB EXR, of the camera's
/// size; `what` names it in the error.
pub(crate) fn read_photo(
    path: &Path,
    camera_id: &str,
    cam: &CameraFile,
    what: &str,
) -> Result<crate::model::photo::Photo, ScanError> {
    if !path.is_file() {
        return Err(ScanError::MissingFile {
            path: path.to_path_buf(),
            what: what.into(),
        });
    }
    let photo = crate::io::exr::read_exr_rgb(path)?;
    if photo.width != cam.width as usize || photo.height != cam.height as usize {
        return Err(ScanError::ImageSize {
            path: path.to_path_buf(),
            camera: camera_id.to_string(),
            found_w: photo.width,
            found_h: photo.height,
            want_w: cam.width,
            want_h: cam.height,
        });
    }
    Ok(photo)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_point_of_meeting_and_parallel_lines() {
        let x = DVec3::new(1.0, 2.0, -0.5);
        let rays: Vec<(DVec3, DVec3, f64)> = [DVec3::X, DVec3::Y, DVec3::new(1.0, 1.0, 1.0)]
            .iter()
            .map(|d| {
                let d = d.normalize();
                (x - 3.0 * d, d, 0.5)
            })
            .collect();
        let p = nearest_point(&rays).unwrap();
        assert!(p.distance(x) < 1e-12, "{p}");
        let parallel = [(DVec3::ZERO, DVec3::X, 1.0), (DVec3::Y, DVec3::X, 1.0)];
        assert!(nearest_point(&parallel).is_none());
    }

    /// A 640x480 camera at `eye` looking at the origin, y down.
    pub(super) fn camera_at(eye: DVec3) -> CameraFile {
        let z = (-eye).normalize();
        let x = z.cross(DVec3::Y).normalize();
        let y = z.cross(x);
        let r = DMat3::from_cols(x, y, z).transpose();
        let t = -(r * eye);
        CameraFile {
            width: 640,
            height: 480,
            fx: 900.0,
            fy: 900.0,
            cx: 321.0,
            cy: 238.5,
            world_to_camera: [
                [r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x],
                [r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y],
                [r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z],
                [0.0, 0.0, 0.0, 1.0],
            ],
            distortion: None,
        }
    }

    /// A rig of three cameras and two spheres, and the rays of a light at `light` whose
    /// highlights are its exact specular points moved by `noise` pixels (a fixed
    /// pseudo-random pattern).
    fn rig_rays(light: DVec3, noise: f64) -> (CalibrationFile, Vec<LightRay>) {
        let spheres = [
            SphereFile {
                centre: [-0.25, 0.0, 0.0],
                radius: 0.1,
            },
            SphereFile {
                centre: [0.25, 0.05, 0.1],
                radius: 0.12,
            },
        ];
        let mut cameras = BTreeMap::new();
        let mut images = Vec::new();
        for (i, eye) in [
            DVec3::new(0.0, 0.3, 2.2),
            DVec3::new(-1.2, 0.1, 1.9),
            DVec3::new(1.4, -0.2, 1.7),
        ]
        .iter()
        .enumerate()
        {
            let id = format!("cam{i}");
            cameras.insert(id.clone(), camera_at(*eye));
            images.push(CalibrationImage {
                file: format!("{id}.exr"),
                camera: id,
                light: "l".into(),
            });
        }
        let file = CalibrationFile {
            format: CALIBRATION_FORMAT.into(),
            cameras,
            spheres: spheres.to_vec(),
            images,
            flash_images: Vec::new(),
            intensities: BTreeMap::new(),
        };
        let mut rays = Vec::new();
        for (image, img) in file.images.iter().enumerate() {
            let cam = &file.cameras[&img.camera];
            let (k, pose) = (
                Intrinsics::from_camera(cam),
                Pose::from_rows(&cam.world_to_camera),
            );
            for (s, sphere) in file.spheres.iter().enumerate() {
                let c = DVec3::from_array(sphere.centre);
                let p = highlight::specular_point(pose.centre(), light, c, sphere.radius);
                let phase = (3 * image + s) as f64;
                let pixel = k.project(&pose, p).unwrap()
                    + DVec2::new((1.7 * phase).sin(), (2.3 * phase + 1.0).cos()) * noise;
                let n = (p - c) / sphere.radius;
                rays.push(LightRay {
                    image,
                    sphere: s,
                    pixel: pixel.to_array(),
                    centroid: pixel.to_array(),
                    sphere_radius_px: 50.0,
                    fit: None,
                    origin: p.to_array(),
                    direction: (light - p).normalize().to_array(),
                    cos_view: n.dot((pose.centre() - p).normalize()),
                    used: true,
                });
            }
        }
        (file, rays)
    }

    #[test]
    fn image_space_refinement_finds_the_light_its_highlights_point_to() {
        let light = DVec3::new(0.4, 1.3, 0.9);
        // Exact highlights: the light, from a start 5 cm off.
        let (file, rays) = rig_rays(light, 0.0);
        let list: Vec<&LightRay> = rays.iter().collect();
        let (x, _, rms) =
            refine_in_images(&file, &list, light + DVec3::new(0.05, -0.03, 0.04)).unwrap();
        assert!(x.distance(light) < 1e-8, "{x} against {light}");
        assert!(rms < 1e-6, "{rms} px");
        // Highlights 0.05 px off: the position moves, within a few of the covariance's
        // RMS, and the residuals' RMS is about the noise.
        let (file, rays) = rig_rays(light, 0.05);
        let list: Vec<&LightRay> = rays.iter().collect();
        let (x, cov, rms) = refine_in_images(&file, &list, light).unwrap();
        let expected = (cov.x_axis.x + cov.y_axis.y + cov.z_axis.z).sqrt();
        assert!(
            expected > 0.0 && x.distance(light) < 4.0 * expected,
            "{x}: {expected}"
        );
        assert!((0.01..0.08).contains(&rms), "{rms} px");
        // The least squares beat the lines' nearest point with cos² weights on these.
        let lines: Vec<(DVec3, DVec3, f64)> = rays
            .iter()
            .map(|r| {
                let cam = &file.cameras[&file.images[r.image].camera];
                let (k, pose) = (
                    Intrinsics::from_camera(cam),
                    Pose::from_rows(&cam.world_to_camera),
                );
                let sphere = &file.spheres[r.sphere];
                let (c, radius) = (DVec3::from_array(sphere.centre), sphere.radius);
                let eye = pose.centre();
                let d = ray_direction(&k, &pose, DVec2::from_array(r.pixel));
                let hit = eye + d * hit_sphere(eye, d, c, radius).unwrap();
                let n = (hit - c) / radius;
                let cos = -d.dot(n);
                (hit, d - 2.0 * d.dot(n) * n, cos * cos)
            })
            .collect();
        let by_lines = nearest_point(&lines).unwrap();
        assert!(
            x.distance(light) <= by_lines.distance(light),
            "image space {} m off, lines {} m",
            x.distance(light),
            by_lines.distance(light)
        );
    }

    #[test]
    fn highlight_centroid_is_sub_pixel_and_ignores_a_weaker_second_blob() {
        let (w, h) = (40, 30);
        let mut lum = vec![0.1f32; w * h];
        // A 2x2 blob centred at (10.75, 12.5): weights 3:1 between columns 10 and 11.
        for (x, y, v) in [
            (10, 12, 30.0),
            (10, 11, 30.0),
            (11, 12, 10.0),
            (11, 11, 10.0),
        ] {
            lum[y * w + x] = v;
        }
        // A second reflection: fainter and smaller.
        lum[20 * w + 30] = 25.0;
        let region = vec![true; w * h];
        let usable = vec![true; w * h];
        let (c, blob) = find_highlight(&lum, &usable, &region, w, &HighlightOptions::default())
            .ok()
            .unwrap();
        assert_eq!(blob.len(), 4);
        let want_x = (10.5 * 29.9 * 2.0 + 11.5 * 9.9 * 2.0) / (2.0 * 29.9 + 2.0 * 9.9);
        assert!((c.x - want_x).abs() < 1e-4, "{c}");
        assert!((c.y - 12.0).abs() < 1e-4, "{c}");
        // Nothing stands out: no highlight.
        let flat = vec![1.0f32; w * h];
        assert!(matches!(
            find_highlight(&flat, &usable, &region, w, &HighlightOptions::default()),
            Err(Skip::NoHighlight)
        ));
    }
}
