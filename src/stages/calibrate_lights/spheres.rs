//! The mirror spheres' centres and radii from ring-flash photographs (the seed's "finds
//! the spheres from the ring flash's reflections"), so that a calibration file may omit
//! `spheres`.
//!
//! With the flash at the camera's centre, the flash's reflection on a mirror sphere sits
//! where the normal points back at the camera, i.e. on the line from the camera's centre
//! through the sphere's centre: the highlight's ray (through the lens's inverse) passes
//! through the centre. Per photograph every bright blob is a candidate; blobs are matched
//! across the calibrated cameras by triangulating pairs and keeping the point that most
//! cameras see a blob at (within `match_px`), greedily, and each centre is the point
//! nearest its rays. Its residual is the rays' RMS distance from it.
//!
//! The radius: the sphere subtends `asin(R / D)` from a camera at distance `D`. In each
//! photograph the outline is found along `directions` radial profiles from the
//! projected centre (the first strong luminance step beyond the highlight, to a
//! sub-pixel by a parabola through the gradient's peak), each edge pixel's ray gives
//! the angle `α` to the centre's ray, and `R = D sin α` with the median `α` of the
//! photograph; the sphere's radius is the median over its photographs.
//!
//! The outline reads the radius short on real chrome (its reflectance rises towards
//! grazing, so the rim is as bright as the room behind it), and a light's ray turns with
//! the normal at its highlight: 0.15% of radius moves far lights by more than the light
//! calibration's own error. So the spheres are then refined with the lights
//! ([`refine_spheres`]): every light's highlights constrain every sphere it is seen in
//! (the specular points of one light position must land on all its highlights), and the
//! flash highlights keep each centre on its cameras' lines. [`calibrate_from_flash`]
//! runs the whole sequence: find, calibrate, refine, calibrate again.

use std::collections::BTreeMap;

use glam::{DMat3, DVec2, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{
    line_distance, nearest_point, ray_direction, refine_to_highlights, CalibrateError, Calibration,
    CalibrationFile, HighlightOptions, HighlightView, SphereFile,
};
use crate::io::scan::CameraFile;
use crate::math::lm::{LmOptions, LmParameters, NormalEquations, MAX_PARAMS};
use crate::model::camera::{Intrinsics, Pose};

/// A photograph lit by a flash at the camera (`flash_images` of a calibration file).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FlashImage {
    pub file: String,
    pub camera: String,
}

/// Settings of the sphere search.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SphereOptions {
    /// A flash highlight is a blob above `median + level (peak − median)`; default 0.1.
    pub level: f32,
    /// Blobs with less than this fraction of the photograph's strongest blob's energy
    /// are not highlights of the flash (second reflections); default 0.2.
    pub min_energy: f64,
    /// A camera sees a candidate centre when a blob lies this close (pixels) to its
    /// projection; default 3.
    pub match_px: f64,
    /// Radial profiles per photograph; default 96.
    pub directions: usize,
    /// Rounds of [`refine_spheres`] (each followed by the light calibration again) in
    /// [`calibrate_from_flash`]; 0: the flash centres and outline radii stand. Default 1.
    pub refine_rounds: usize,
}

impl Default for SphereOptions {
    fn default() -> Self {
        SphereOptions {
            level: 0.1,
            min_energy: 0.2,
            match_px: 3.0,
            directions: 96,
            refine_rounds: 1,
        }
    }
}

/// One sphere found.
#[derive(Clone, Debug, Serialize)]
pub struct FoundSphere {
    /// The sphere as calibrated: refined with the lights where [`refine_spheres`] ran,
    /// else the flash's centre and the outlines' radius.
    pub centre: [f64; 3],
    pub radius: f64,
    /// The point nearest the flash highlights' rays, and the outlines' radius.
    pub flash_centre: [f64; 3],
    pub outline_radius: f64,
    /// Photographs whose highlight placed it.
    pub views: usize,
    /// Its flash highlight per photograph: index into `flash_images`, pixel.
    pub flash_highlights: Vec<(usize, [f64; 2])>,
    /// RMS distance of the flash highlight rays from the flash centre (scene units).
    pub residual_rms: f64,
    /// Spread (median absolute deviation) of the per-photograph radii.
    pub radius_spread: f64,
    /// Per photograph (index into `flash_images`): radius from its outline, and the
    /// outline's profiles that found an edge.
    pub radii: Vec<(usize, f64, usize)>,
    /// The refinement with the lights, where it ran.
    pub refined: Option<SphereRefinement>,
}

/// How a sphere was refined with the lights ([`refine_spheres`]).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SphereRefinement {
    /// Light highlights on this sphere, and the lights they belong to.
    pub rays: usize,
    pub lights: usize,
    /// Expected errors (RMS) of the centre and of the radius, scene units: `s² (JᵀJ)⁻¹`
    /// of this sphere's parameters with the lights eliminated (the other spheres held);
    /// None where `JᵀJ` is singular.
    pub centre_sd: Option<f64>,
    pub radius_sd: Option<f64>,
}

/// A flash photograph's camera and luminance.
struct FlashView {
    k: Intrinsics,
    pose: Pose,
    width: usize,
    height: usize,
    luminance: Vec<f32>,
    /// The photograph's median luminance: the flash's reflection has faded into the
    /// scene where it falls below twice this.
    median: f64,
    /// Highlight blobs: energy-weighted centroid and equivalent radius (pixels).
    blobs: Vec<(DVec2, f64)>,
}

/// Bright blobs of a photograph (8-neighbour components above the level), strongest
/// first, those with at least `min_energy` of the strongest's energy.
fn blobs(
    luminance: &[f32],
    usable: &[bool],
    width: usize,
    options: &SphereOptions,
) -> Vec<(DVec2, f64)> {
    let height = luminance.len() / width;
    let mut values: Vec<f32> = luminance
        .iter()
        .zip(usable)
        .filter(|(_, u)| **u)
        .map(|(v, _)| *v)
        .collect();
    if values.is_empty() {
        return Vec::new();
    }
    values.sort_by(f32::total_cmp);
    let median = values[values.len() / 2];
    let peak = *values.last().expect("non-empty");
    if peak <= 5.0 * median + 1e-12 {
        return Vec::new();
    }
    let level = median + options.level * (peak - median);
    let above = |i: usize| usable[i] && luminance[i] > level;
    let mut seen = vec![false; luminance.len()];
    let mut found: Vec<(f64, DVec2, f64)> = Vec::new();
    for seed in 0..luminance.len() {
        if seen[seed] || !above(seed) {
            continue;
        }
        let blob = super::grow_blob(seed, width, height, &mut seen, above);
        let (mut e, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for &i in &blob {
            let w = (luminance[i] - median).max(0.0) as f64;
            e += w;
            sx += w * ((i % width) as f64 + 0.5);
            sy += w * ((i / width) as f64 + 0.5);
        }
        if e > 0.0 {
            let r = (blob.len() as f64 / std::f64::consts::PI).sqrt();
            found.push((e, DVec2::new(sx / e, sy / e), r));
        }
    }
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    let strongest = found.first().map_or(0.0, |f| f.0);
    found
        .into_iter()
        .filter(|f| f.0 >= options.min_energy * strongest)
        .map(|(_, c, r)| (c, r))
        .collect()
}

/// Luminance at continuous pixel coordinates (bilinear between pixel centres), None
/// outside the image.
fn sample(view: &FlashView, p: DVec2) -> Option<f64> {
    let (x, y) = (p.x - 0.5, p.y - 0.5);
    if x < 0.0 || y < 0.0 || x > (view.width - 1) as f64 || y > (view.height - 1) as f64 {
        return None;
    }
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(view.width - 1), (y0 + 1).min(view.height - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let at = |x: usize, y: usize| view.luminance[y * view.width + x] as f64;
    Some(
        (1.0 - fy) * ((1.0 - fx) * at(x0, y0) + fx * at(x1, y0))
            + fy * ((1.0 - fx) * at(x0, y1) + fx * at(x1, y1)),
    )
}

/// The outline's edge along the profile from `centre` in `direction` (unit, pixels),
/// from `r0` outwards and beyond the flash reflection's tail (where the profile first
/// falls below twice the photograph's median). An outline is a step between two flat
/// runs, where a glossy reflection's tail is a slope: each position is scored by the
/// difference of the means of the 2 pixels before and after it over their spreads, and
/// the edge is the best scoring position within `range` (pixels from `centre`), to a
/// sub-pixel where the profile crosses midway between the two runs' levels. Returns its
/// distance from `centre` in pixels.
fn edge_along(
    view: &FlashView,
    centre: DVec2,
    direction: DVec2,
    r0: f64,
    range: (f64, f64),
) -> Option<f64> {
    const STEP: f64 = 0.25;
    // Window (samples) each side and the gap left for the anti-aliased edge itself.
    const WINDOW: usize = 8;
    const GAP: usize = 2;
    let mut profile = Vec::new();
    let mut r = r0;
    while let Some(v) = sample(view, centre + direction * r) {
        profile.push(v);
        r += STEP;
        if profile.len() > 4 * 4096 {
            break;
        }
    }
    let reach = WINDOW + GAP;
    if profile.len() < 2 * reach + 4 {
        return None;
    }
    let tail = profile
        .iter()
        .position(|v| *v < 2.0 * view.median)
        .unwrap_or(profile.len());
    let stats = |run: &[f64]| {
        let m = run.iter().sum::<f64>() / run.len() as f64;
        let var = run.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / run.len() as f64;
        (m, var.sqrt())
    };
    let mut score = vec![0.0f64; profile.len()];
    for (i, out) in score
        .iter_mut()
        .enumerate()
        .take(profile.len() - reach)
        .skip((tail + reach).max(reach))
    {
        let (ml, sl) = stats(&profile[i - reach..i - GAP]);
        let (mr, sr) = stats(&profile[i + GAP..i + reach]);
        *out = (mr - ml).abs() / (sl + sr + 1e-3 * (ml.abs() + mr.abs()) + 1e-30);
    }
    let at = |r: f64| ((r - r0) / STEP).max(0.0) as usize;
    let (lo, hi) = (at(range.0), at(range.1).min(score.len()));
    let i = (lo..hi).max_by(|a, b| score[*a].total_cmp(&score[*b]))?;
    if score[i] <= 0.0 {
        return None;
    }
    // Where the profile crosses midway between the two runs' levels, nearest the step:
    // for a box-filtered (anti-aliased) edge sampled bilinearly, the edge itself.
    let (ml, _) = stats(&profile[i - reach..i - GAP]);
    let (mr, _) = stats(&profile[i + GAP..i + reach]);
    let mid = 0.5 * (ml + mr);
    let crossing = (i - reach..i + reach - 1)
        .filter(|&j| {
            (profile[j] - mid) * (profile[j + 1] - mid) <= 0.0 && profile[j] != profile[j + 1]
        })
        .min_by_key(|&j| j.abs_diff(i))?;
    let t = (mid - profile[crossing]) / (profile[crossing + 1] - profile[crossing]);
    Some(r0 + (crossing as f64 + t) * STEP)
}

/// The sphere's radius from one photograph's outline: `D sin(median α)` and the number
/// of profiles that found an edge.
fn radius_in(
    view: &FlashView,
    centre: DVec3,
    r0: f64,
    options: &SphereOptions,
) -> Option<(f64, usize)> {
    let eye = view.pose.centre();
    let pixel = view.k.project(&view.pose, centre)?;
    let axis = (centre - eye).normalize();
    // Twice: the strongest step of each whole profile, then the strongest within 15% of
    // their median (a neighbouring sphere's outline or a reflection inside the disc is
    // out of that range, and noise has less room).
    let mut range = (r0, f64::INFINITY);
    let mut angles = Vec::new();
    for pass in 0..2 {
        let mut radii = Vec::new();
        angles.clear();
        for i in 0..options.directions {
            let phi = std::f64::consts::TAU * i as f64 / options.directions as f64;
            let dir = DVec2::new(phi.cos(), phi.sin());
            if let Some(r) = edge_along(view, pixel, dir, r0, range) {
                let ray = ray_direction(&view.k, &view.pose, pixel + dir * r);
                angles.push(ray.dot(axis).clamp(-1.0, 1.0).acos());
                radii.push(r);
            }
        }
        if pass == 0 {
            if radii.is_empty() {
                return None;
            }
            let m = median(&mut radii);
            range = (0.85 * m, 1.15 * m);
        }
    }
    if angles.len() < options.directions / 4 {
        return None;
    }
    let alpha = median(&mut angles);
    Some((centre.distance(eye) * alpha.sin(), angles.len()))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Find the spheres of a rig from its flash photographs (files relative to `dir`).
pub fn find_spheres(
    cameras: &std::collections::BTreeMap<String, CameraFile>,
    images: &[FlashImage],
    dir: &std::path::Path,
    options: &SphereOptions,
) -> Result<Vec<FoundSphere>, CalibrateError> {
    let mut views = Vec::with_capacity(images.len());
    for img in images {
        let cam = cameras
            .get(&img.camera)
            .ok_or_else(|| CalibrateError::Invalid {
                path: dir.to_path_buf(),
                problem: format!(
                    "flash image {} refers to unknown camera id \"{}\"",
                    img.file, img.camera
                ),
            })?;
        let photo = super::read_photo(&dir.join(&img.file), &img.camera, cam, "flash image")?;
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
        let found = blobs(&luminance, &usable, photo.width, options);
        let mut sorted: Vec<f32> = luminance
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .collect();
        sorted.sort_by(f32::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0) as f64;
        views.push(FlashView {
            k: Intrinsics::from_camera(cam),
            pose: Pose::from_rows(&cam.world_to_camera),
            width: photo.width,
            height: photo.height,
            luminance,
            median,
            blobs: found,
        });
    }
    let rays: Vec<Vec<(DVec3, DVec3)>> = views
        .iter()
        .map(|v| {
            v.blobs
                .iter()
                .map(|(c, _)| (v.pose.centre(), ray_direction(&v.k, &v.pose, *c)))
                .collect()
        })
        .collect();
    // Per view, the blob nearest to the projection of x within match_px.
    let members = |x: DVec3, used: &[Vec<bool>]| -> Vec<(usize, usize, f64)> {
        let mut m = Vec::new();
        for (v, view) in views.iter().enumerate() {
            let Some(p) = view.k.project(&view.pose, x) else {
                continue;
            };
            let best = view
                .blobs
                .iter()
                .enumerate()
                .filter(|(b, _)| !used[v][*b])
                .map(|(b, (c, _))| (b, c.distance(p)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((b, d)) = best {
                if d <= options.match_px {
                    m.push((v, b, d));
                }
            }
        }
        m
    };
    let mut used: Vec<Vec<bool>> = views.iter().map(|v| vec![false; v.blobs.len()]).collect();
    let mut spheres = Vec::new();
    loop {
        // Every pair of unused blobs of two views proposes a centre.
        let mut best: Option<(usize, f64, DVec3)> = None;
        for v in 0..views.len() {
            for u in v + 1..views.len() {
                for (a, ra) in rays[v].iter().enumerate() {
                    for (b, rb) in rays[u].iter().enumerate() {
                        if used[v][a] || used[u][b] {
                            continue;
                        }
                        let Some(x) = nearest_point(&[(ra.0, ra.1, 1.0), (rb.0, rb.1, 1.0)]) else {
                            continue;
                        };
                        let m = members(x, &used);
                        let count = m.len();
                        let spread: f64 = m.iter().map(|(_, _, d)| d).sum();
                        if count >= 2
                            && best
                                .as_ref()
                                .is_none_or(|(c, s, _)| count > *c || (count == *c && spread < *s))
                        {
                            best = Some((count, spread, x));
                        }
                    }
                }
            }
        }
        let Some((_, _, x)) = best else { break };
        let m = members(x, &used);
        let lines: Vec<(DVec3, DVec3, f64)> = m
            .iter()
            .map(|(v, b, _)| (rays[*v][*b].0, rays[*v][*b].1, 1.0))
            .collect();
        let Some(centre) = nearest_point(&lines) else {
            break;
        };
        for (v, b, _) in &m {
            used[*v][*b] = true;
        }
        let residual_rms = (lines
            .iter()
            .map(|(o, d, _)| line_distance(centre, *o, *d).powi(2))
            .sum::<f64>()
            / lines.len() as f64)
            .sqrt();
        let mut radii = Vec::new();
        for (v, b, _) in &m {
            let r0 = views[*v].blobs[*b].1 + 3.0;
            if let Some((r, n)) = radius_in(&views[*v], centre, r0, options) {
                radii.push((*v, r, n));
            }
        }
        if radii.is_empty() {
            return Err(CalibrateError::Invalid {
                path: dir.to_path_buf(),
                problem: format!(
                    "the sphere at [{:.4}, {:.4}, {:.4}] (from {} flash highlights) shows no outline in any flash image: photograph the spheres against a background that differs from their reflection",
                    centre.x, centre.y, centre.z, m.len()
                ),
            });
        }
        let mut values: Vec<f64> = radii.iter().map(|r| r.1).collect();
        let radius = median(&mut values);
        let mut deviations: Vec<f64> = values.iter().map(|r| (r - radius).abs()).collect();
        spheres.push(FoundSphere {
            centre: centre.to_array(),
            radius,
            flash_centre: centre.to_array(),
            outline_radius: radius,
            views: m.len(),
            flash_highlights: m
                .iter()
                .map(|(v, b, _)| (*v, views[*v].blobs[*b].0.to_array()))
                .collect(),
            residual_rms,
            radius_spread: median(&mut deviations),
            radii,
            refined: None,
        });
    }
    if spheres.is_empty() {
        return Err(CalibrateError::Invalid {
            path: dir.to_path_buf(),
            problem: format!(
                "no sphere found in the {} flash image(s): no flash highlight is seen by two cameras at one point (are the cameras calibrated, and is the flash at the camera?)",
                images.len()
            ),
        });
    }
    Ok(spheres)
}

/// The spheres as the calibration uses them.
pub fn as_sphere_files(found: &[FoundSphere]) -> Vec<SphereFile> {
    found
        .iter()
        .map(|s| SphereFile {
            centre: s.centre,
            radius: s.radius,
        })
        .collect()
}

/// Find the spheres from `file`'s flash photographs, calibrate the lights with them,
/// and `options.refine_rounds` times refine the spheres with the lights
/// ([`refine_spheres`]) and calibrate again. `file.spheres` ends as the spheres the
/// returned calibration used. `on_image(round, done, total)` reports the highlights'
/// progress of each calibration (round 0 with the spheres as found).
pub fn calibrate_from_flash(
    file: &mut CalibrationFile,
    dir: &std::path::Path,
    highlight_options: &HighlightOptions,
    options: &SphereOptions,
    mut on_image: impl FnMut(usize, usize, usize),
) -> Result<(Vec<FoundSphere>, Calibration, Vec<RefineSummary>), CalibrateError> {
    let mut found = find_spheres(&file.cameras, &file.flash_images, dir, options)?;
    file.spheres = as_sphere_files(&found);
    let mut calibration =
        super::calibrate_lights(file, dir, highlight_options, |d, t| on_image(0, d, t))?;
    let mut summaries = Vec::new();
    for round in 1..=options.refine_rounds {
        let Some(summary) = refine_spheres(file, &calibration, &mut found) else {
            break;
        };
        summaries.push(summary);
        file.spheres = as_sphere_files(&found);
        calibration =
            super::calibrate_lights(file, dir, highlight_options, |d, t| on_image(round, d, t))?;
    }
    Ok((found, calibration, summaries))
}

/// What one [`refine_spheres`] did.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct RefineSummary {
    /// Sweeps over the spheres.
    pub sweeps: usize,
    /// RMS (pixels) of all residuals, light highlights and flash highlights, before and
    /// after.
    pub rms_px_before: f64,
    pub rms_px_after: f64,
}

/// A sphere's centre and radius as LM parameters; the radius kept within a factor 2 of
/// its start.
#[derive(Clone, Copy, Debug)]
struct SphereParams {
    p: [f64; MAX_PARAMS],
    radius: (f64, f64),
}

impl SphereParams {
    fn new(c: DVec3, r: f64, r0: f64) -> Self {
        let mut p = [0.0; MAX_PARAMS];
        p[..3].copy_from_slice(&c.to_array());
        p[3] = r;
        SphereParams {
            p,
            radius: (0.5 * r0, 2.0 * r0),
        }
    }
    fn sphere(&self) -> (DVec3, f64) {
        (DVec3::new(self.p[0], self.p[1], self.p[2]), self.p[3])
    }
}

impl LmParameters for SphereParams {
    fn count(&self) -> usize {
        4
    }
    fn values(&self) -> &[f64] {
        &self.p
    }
    fn values_mut(&mut self) -> &mut [f64] {
        &mut self.p
    }
    fn bounds(&self, i: usize) -> (f64, f64) {
        if i == 3 {
            self.radius
        } else {
            (f64::NEG_INFINITY, f64::INFINITY)
        }
    }
}

/// A light's highlight as the refinement holds it: camera, sphere, pixel.
struct RayObs {
    k: Intrinsics,
    pose: Pose,
    sphere: usize,
    pixel: DVec2,
}

/// Residuals (pixels) of light `x`'s highlights with the spheres `spheres`; None where
/// one does not project.
fn light_residuals(rays: &[RayObs], spheres: &[(DVec3, f64)], x: DVec3) -> Option<Vec<DVec2>> {
    rays.iter()
        .map(|o| view_of(o, spheres).residual(x))
        .collect()
}

fn view_of(o: &RayObs, spheres: &[(DVec3, f64)]) -> HighlightView {
    HighlightView {
        k: o.k,
        pose: o.pose,
        centre: spheres[o.sphere].0,
        radius: spheres[o.sphere].1,
        pixel: o.pixel,
    }
}

/// The light refined to its highlights with the spheres `spheres`, from `x0`.
fn refit_light(rays: &[RayObs], spheres: &[(DVec3, f64)], x0: DVec3) -> Option<DVec3> {
    let views: Vec<HighlightView> = rays.iter().map(|o| view_of(o, spheres)).collect();
    refine_to_highlights(&views, x0).map(|(x, _, _)| x)
}

/// Refine the spheres of `calibration` (`file.spheres`, found as `found`, in that order)
/// jointly with its lights, in pixels: every light's used highlights must be the
/// images of its specular points on the spheres, and every flash highlight the image
/// of its sphere's centre (the flash sits at the camera, so its reflection is where the
/// normal points back at it). Sphere by sphere (centre and radius, 4 parameters, by the
/// project's LM) with the lights eliminated: for a trial sphere every light seen in it
/// is refined to its highlights again, and the step's Jacobian is the sphere's with the
/// part the lights can absorb projected out (variable projection); sweeps until no
/// sphere moves. Updates `found` (centre, radius, `refined`); None, with `found`
/// untouched, when no light has a highlight to refine with or the refinement does not
/// lower the residuals.
pub fn refine_spheres(
    file: &CalibrationFile,
    calibration: &Calibration,
    found: &mut [FoundSphere],
) -> Option<RefineSummary> {
    // Sweeps converge linearly (the spheres share the lights): about half the remaining
    // error a sweep on the test rigs.
    const MAX_SWEEPS: usize = 25;
    let n = found.len();
    if n == 0 || file.spheres.len() != n {
        return None;
    }
    let camera = |id: &str| {
        let cam = &file.cameras[id];
        (
            Intrinsics::from_camera(cam),
            Pose::from_rows(&cam.world_to_camera),
        )
    };
    // The lights and their used highlights.
    let index: BTreeMap<&str, usize> = calibration
        .lights
        .iter()
        .enumerate()
        .map(|(i, l)| (l.light.as_str(), i))
        .collect();
    let mut rays: Vec<Vec<RayObs>> = (0..calibration.lights.len()).map(|_| Vec::new()).collect();
    for r in calibration.rays.iter().filter(|r| r.used) {
        let img = &file.images[r.image];
        let Some(&l) = index.get(img.light.as_str()) else {
            continue;
        };
        let (k, pose) = camera(&img.camera);
        rays[l].push(RayObs {
            k,
            pose,
            sphere: r.sphere,
            pixel: DVec2::from_array(r.pixel),
        });
    }
    let mut lights: Vec<DVec3> = calibration
        .lights
        .iter()
        .map(|l| DVec3::from_array(l.position))
        .collect();
    let flash: Vec<Vec<(Intrinsics, Pose, DVec2)>> = found
        .iter()
        .map(|f| {
            f.flash_highlights
                .iter()
                .filter_map(|(v, p)| {
                    let img = file.flash_images.get(*v)?;
                    let (k, pose) = camera(&img.camera);
                    Some((k, pose, DVec2::from_array(*p)))
                })
                .collect()
        })
        .collect();
    let mut spheres: Vec<(DVec3, f64)> = file
        .spheres
        .iter()
        .map(|s| (DVec3::from_array(s.centre), s.radius))
        .collect();
    // Lights with at least two highlights (the others cannot be refined); per sphere,
    // the lights seen in it.
    let active: Vec<usize> = (0..rays.len()).filter(|&l| rays[l].len() >= 2).collect();
    let seen_in: Vec<Vec<usize>> = (0..n)
        .map(|s| {
            active
                .iter()
                .copied()
                .filter(|&l| rays[l].iter().any(|o| o.sphere == s))
                .collect()
        })
        .collect();
    if seen_in.iter().all(|l| l.is_empty()) {
        return None;
    }
    let flash_residuals = |s: usize, c: DVec3| -> Option<Vec<DVec2>> {
        flash[s]
            .iter()
            .map(|(k, pose, p)| k.project(pose, c).map(|q| q - *p))
            .collect()
    };
    // All residuals' sum of squares and count.
    let total = |spheres: &[(DVec3, f64)], lights: &[DVec3]| -> Option<(f64, usize)> {
        let (mut sum, mut count) = (0.0, 0);
        for &l in &active {
            for e in light_residuals(&rays[l], spheres, lights[l])? {
                sum += e.length_squared();
                count += 1;
            }
        }
        for (s, sphere) in spheres.iter().enumerate() {
            for e in flash_residuals(s, sphere.0)? {
                sum += e.length_squared();
                count += 1;
            }
        }
        Some((sum, count))
    };
    let (before, count) = total(&spheres, &lights)?;
    // Lights first refined with every sphere (the calibration's are).
    let lm = LmOptions {
        max_iterations: 30,
        ..Default::default()
    };
    let mut sweeps = 0;
    let mut normal: Vec<Option<NormalEquations>> = vec![None; n];
    for _ in 0..MAX_SWEEPS {
        sweeps += 1;
        let mut moved = 0.0f64;
        for s in 0..n {
            if seen_in[s].is_empty() {
                continue;
            }
            let (c0, r0) = spheres[s];
            let start = SphereParams::new(c0, r0, found[s].outline_radius);
            // The normal equations of sphere `s` at trial parameters, the lights seen in
            // it refined to them; also those lights.
            let evaluate = |p: &SphereParams| -> Option<(NormalEquations, Vec<DVec3>)> {
                let mut trial = spheres.clone();
                trial[s] = p.sphere();
                let refits: Vec<Option<DVec3>> = seen_in[s]
                    .par_iter()
                    .map(|&l| refit_light(&rays[l], &trial, lights[l]))
                    .collect();
                let refits: Vec<DVec3> = refits.into_iter().collect::<Option<_>>()?;
                let h = 1e-6 * p.p[3];
                let mut ne = NormalEquations::default();
                // Rows of one light: residuals, their derivatives by the sphere (4) and by
                // the light (3); the sphere's columns with the light's span projected out.
                for (&l, &x) in seen_in[s].iter().zip(&refits) {
                    let e = light_residuals(&rays[l], &trial, x)?;
                    let mut by_sphere = Vec::with_capacity(4);
                    for i in 0..4 {
                        let (mut a, mut b) = (*p, *p);
                        a.p[i] += h;
                        b.p[i] -= h;
                        let (mut ta, mut tb) = (trial.clone(), trial.clone());
                        ta[s] = a.sphere();
                        tb[s] = b.sphere();
                        let (ea, eb) = (
                            light_residuals(&rays[l], &ta, x)?,
                            light_residuals(&rays[l], &tb, x)?,
                        );
                        by_sphere.push(column(&ea, &eb, h));
                    }
                    let hx = 1e-6 * x.distance(trial[s].0).max(1e-9);
                    let mut by_light = Vec::with_capacity(3);
                    for axis in [DVec3::X, DVec3::Y, DVec3::Z] {
                        let (ea, eb) = (
                            light_residuals(&rays[l], &trial, x + axis * hx)?,
                            light_residuals(&rays[l], &trial, x - axis * hx)?,
                        );
                        by_light.push(column(&ea, &eb, hx));
                    }
                    let reduced = project_out(&by_sphere, &by_light)?;
                    accumulate(&mut ne, &reduced, &flatten(&e));
                }
                let e = flash_residuals(s, p.sphere().0)?;
                let mut by_sphere = Vec::with_capacity(4);
                for i in 0..4 {
                    let (mut a, mut b) = (*p, *p);
                    a.p[i] += h;
                    b.p[i] -= h;
                    by_sphere.push(column(
                        &flash_residuals(s, a.sphere().0)?,
                        &flash_residuals(s, b.sphere().0)?,
                        h,
                    ));
                }
                accumulate(&mut ne, &by_sphere, &flatten(&e));
                Some((ne, refits))
            };
            let (solved, _) = crate::math::lm::solve(&lm, &[start], |ps, _| {
                ps.iter()
                    .map(|p| {
                        evaluate(p).map_or_else(
                            || NormalEquations {
                                cost: f64::INFINITY,
                                ..Default::default()
                            },
                            |(ne, _)| ne,
                        )
                    })
                    .collect()
            });
            let p = solved[0];
            let Some((ne, refits)) = evaluate(&p) else {
                continue;
            };
            let (c, r) = p.sphere();
            moved = moved.max(c.distance(c0).max((r - r0).abs()) / r0);
            spheres[s] = (c, r);
            for (&l, x) in seen_in[s].iter().zip(refits) {
                lights[l] = x;
            }
            normal[s] = Some(ne);
        }
        if moved < 1e-7 {
            break;
        }
    }
    let (after, _) = total(&spheres, &lights)?;
    if !(after.is_finite() && after <= before) {
        return None;
    }
    // Residual variance over the degrees of freedom left by lights and spheres.
    let unknowns = 3 * active.len() + 4 * seen_in.iter().filter(|l| !l.is_empty()).count();
    let s2 = after / (2 * count).saturating_sub(unknowns).max(1) as f64;
    for (s, f) in found.iter_mut().enumerate() {
        let Some(ne) = &normal[s] else { continue };
        // (JᵀJ)⁻¹'s diagonal, column by column.
        let cov: Option<Vec<f64>> = (0..4)
            .map(|i| {
                let mut unit = [0.0; 4];
                unit[i] = 1.0;
                crate::math::lm::cholesky_solve(&ne.jtj, &unit, 4).map(|x| x[i].max(0.0))
            })
            .collect();
        f.centre = spheres[s].0.to_array();
        f.radius = spheres[s].1;
        f.refined = Some(SphereRefinement {
            rays: seen_in[s]
                .iter()
                .map(|&l| rays[l].iter().filter(|o| o.sphere == s).count())
                .sum(),
            lights: seen_in[s].len(),
            centre_sd: cov.as_ref().map(|c| (s2 * (c[0] + c[1] + c[2])).sqrt()),
            radius_sd: cov.as_ref().map(|c| (s2 * c[3]).sqrt()),
        });
    }
    Some(RefineSummary {
        sweeps,
        rms_px_before: (before / count as f64).sqrt(),
        rms_px_after: (after / count as f64).sqrt(),
    })
}

/// Central-difference column of residuals, flattened (x, y per residual).
fn column(a: &[DVec2], b: &[DVec2], h: f64) -> Vec<f64> {
    a.iter()
        .zip(b)
        .flat_map(|(p, m)| {
            let d = (*p - *m) / (2.0 * h);
            [d.x, d.y]
        })
        .collect()
}

fn flatten(e: &[DVec2]) -> Vec<f64> {
    e.iter().flat_map(|v| [v.x, v.y]).collect()
}

/// The columns `b` with their projection onto the span of the columns `a` removed
/// (`b − A (AᵀA)⁻¹ Aᵀ b`); None where `AᵀA` is singular.
fn project_out(b: &[Vec<f64>], a: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(x, y)| x * y).sum::<f64>();
    let mut ata = DMat3::ZERO;
    for i in 0..3 {
        for j in 0..3 {
            ata.col_mut(j)[i] = dot(&a[i], &a[j]);
        }
    }
    if ata.determinant().abs() <= 1e-300 {
        return None;
    }
    let inv = ata.inverse();
    Some(
        b.iter()
            .map(|col| {
                let atb = DVec3::new(dot(&a[0], col), dot(&a[1], col), dot(&a[2], col));
                let w = inv * atb;
                col.iter()
                    .enumerate()
                    .map(|(r, v)| v - w.x * a[0][r] - w.y * a[1][r] - w.z * a[2][r])
                    .collect()
            })
            .collect(),
    )
}

/// Add rows (given as 4 columns) with residuals `e` to the normal equations.
fn accumulate(ne: &mut NormalEquations, columns: &[Vec<f64>], e: &[f64]) {
    for (r, er) in e.iter().enumerate() {
        ne.cost += er * er;
        for a in 0..4 {
            ne.jtr[a] += columns[a][r] * er;
            for b in 0..4 {
                ne.jtj[a][b] += columns[a][r] * columns[b][r];
            }
        }
    }
    ne.samples += e.len() as u64;
}

#[cfg(test)]
mod tests {
    use super::super::tests::camera_at;
    use super::super::{CalibrationImage, LightRay, LightSolution, SkipCounts, CALIBRATION_FORMAT};
    use super::*;

    /// A rig of four cameras, three spheres and five lights; every highlight the exact
    /// image of its specular point moved by up to `noise` pixels (a fixed pseudo-random
    /// pattern), every flash highlight the image of its sphere's centre. Returns the
    /// true spheres and lights, the calibration file (its spheres spoiled as an outline
    /// would: radii 0.3% short, centres moved by a millimetre) and a calibration whose
    /// lights start 1 cm off, and the spheres as found.
    #[allow(clippy::type_complexity)]
    fn rig(
        noise: f64,
    ) -> (
        Vec<(DVec3, f64)>,
        Vec<DVec3>,
        CalibrationFile,
        Calibration,
        Vec<FoundSphere>,
    ) {
        let spheres = vec![
            (DVec3::new(-0.3, 0.0, 0.0), 0.1),
            (DVec3::new(0.28, 0.05, 0.1), 0.12),
            (DVec3::new(0.0, -0.2, -0.25), 0.09),
        ];
        let lights = vec![
            DVec3::new(0.4, 1.3, 0.9),
            DVec3::new(-1.1, 0.8, 1.2),
            DVec3::new(1.3, 0.2, 1.0),
            DVec3::new(-0.2, -0.9, 1.4),
            DVec3::new(0.1, 1.5, -0.6),
        ];
        let eyes = [
            DVec3::new(0.0, 0.3, 2.2),
            DVec3::new(-1.2, 0.1, 1.9),
            DVec3::new(1.4, -0.2, 1.7),
            DVec3::new(0.3, 1.2, 1.9),
        ];
        let mut cameras = BTreeMap::new();
        let mut images = Vec::new();
        let mut flash_images = Vec::new();
        for (i, eye) in eyes.iter().enumerate() {
            let id = format!("cam{i}");
            cameras.insert(id.clone(), camera_at(*eye));
            flash_images.push(FlashImage {
                file: format!("{id}_flash.exr"),
                camera: id.clone(),
            });
            for l in 0..lights.len() {
                images.push(CalibrationImage {
                    file: format!("{id}_l{l}.exr"),
                    camera: id.clone(),
                    light: format!("l{l}"),
                });
            }
        }
        let spoiled: Vec<SphereFile> = spheres
            .iter()
            .enumerate()
            .map(|(s, (c, r))| SphereFile {
                centre: (*c + DVec3::new(1e-3, -5e-4, 7e-4) * (1.0 - s as f64)).to_array(),
                radius: 0.997 * r,
            })
            .collect();
        let file = CalibrationFile {
            format: CALIBRATION_FORMAT.into(),
            cameras,
            spheres: spoiled.clone(),
            images,
            flash_images,
            intensities: BTreeMap::new(),
        };
        let wobble = |i: usize| {
            let phase = i as f64;
            DVec2::new((1.7 * phase).sin(), (2.3 * phase + 1.0).cos()) * noise
        };
        let view = |id: &str| {
            let cam = &file.cameras[id];
            (
                Intrinsics::from_camera(cam),
                Pose::from_rows(&cam.world_to_camera),
            )
        };
        let mut rays = Vec::new();
        for (image, img) in file.images.iter().enumerate() {
            let (k, pose) = view(&img.camera);
            let light = lights[img.light[1..].parse::<usize>().unwrap()];
            for (s, (c, r)) in spheres.iter().enumerate() {
                let p = super::super::highlight::specular_point(pose.centre(), light, *c, *r);
                let pixel = k.project(&pose, p).unwrap() + wobble(rays.len());
                rays.push(LightRay {
                    image,
                    sphere: s,
                    pixel: pixel.to_array(),
                    centroid: pixel.to_array(),
                    sphere_radius_px: 50.0,
                    fit: None,
                    origin: p.to_array(),
                    direction: (light - p).normalize().to_array(),
                    cos_view: 0.8,
                    used: true,
                });
            }
        }
        let solutions = lights
            .iter()
            .enumerate()
            .map(|(l, x)| LightSolution {
                light: format!("l{l}"),
                position: (*x + DVec3::new(0.01, -0.006, 0.008)).to_array(),
                rays: eyes.len() * spheres.len(),
                residual_rms: 0.0,
                residual_max: 0.0,
                reprojection_rms_px: None,
                covariance: [[0.0; 3]; 3],
                expected_error: 0.0,
                expected_error_axis: 0.0,
                expected_error_percent: 0.0,
                advice: None,
            })
            .collect();
        let found = spheres
            .iter()
            .zip(&spoiled)
            .enumerate()
            .map(|(s, ((c, _), f))| FoundSphere {
                centre: f.centre,
                radius: f.radius,
                flash_centre: f.centre,
                outline_radius: f.radius,
                views: eyes.len(),
                flash_highlights: file
                    .flash_images
                    .iter()
                    .enumerate()
                    .map(|(v, img)| {
                        let (k, pose) = view(&img.camera);
                        (
                            v,
                            (k.project(&pose, *c).unwrap() + wobble(1000 + 7 * s + v)).to_array(),
                        )
                    })
                    .collect(),
                residual_rms: 0.0,
                radius_spread: 0.0,
                radii: Vec::new(),
                refined: None,
            })
            .collect();
        let calibration = Calibration {
            lights: solutions,
            rays,
            skipped: SkipCounts::default(),
        };
        (spheres, lights, file, calibration, found)
    }

    #[test]
    fn refinement_with_the_lights_recovers_spoiled_spheres() {
        // Exact highlights: the spheres and lights themselves.
        let (truth, lights, file, calibration, mut found) = rig(0.0);
        let summary = refine_spheres(&file, &calibration, &mut found).unwrap();
        assert!(summary.rms_px_before > 0.3, "{summary:?}");
        assert!(summary.rms_px_after < 1e-5, "{summary:?}");
        for (f, (c, r)) in found.iter().zip(&truth) {
            let e = DVec3::from_array(f.centre).distance(*c);
            assert!(e < 1e-6 * r, "centre {:?} off by {e}", f.centre);
            assert!(
                (f.radius - r).abs() < 1e-6 * r,
                "radius {} against {r}",
                f.radius
            );
            let refined = f.refined.unwrap();
            assert_eq!(refined.lights, lights.len());
            assert_eq!(refined.rays, 4 * lights.len());
        }
        // Highlights 0.03 px off: within a few expected errors, which are small.
        let (truth, _, file, calibration, mut found) = rig(0.03);
        refine_spheres(&file, &calibration, &mut found).unwrap();
        for (f, (c, r)) in found.iter().zip(&truth) {
            let refined = f.refined.unwrap();
            let (centre_sd, radius_sd) = (refined.centre_sd.unwrap(), refined.radius_sd.unwrap());
            let (ec, er) = (
                DVec3::from_array(f.centre).distance(*c),
                (f.radius - r).abs(),
            );
            assert!(
                ec < 4.0 * centre_sd && er < 4.0 * radius_sd,
                "centre off {ec} (±{}), radius off {er} (±{})",
                centre_sd,
                radius_sd
            );
            // The spoiling was 0.3% of the radius; the noise leaves much less.
            assert!(er < 5e-4 * r, "radius off {:.4}%", 100.0 * er / r);
        }
        // Without a light's highlight nothing can be refined.
        let (_, _, file, mut calibration, mut found) = rig(0.0);
        for r in &mut calibration.rays {
            r.used = false;
        }
        assert!(refine_spheres(&file, &calibration, &mut found).is_none());
        assert!(found.iter().all(|f| f.refined.is_none()));
    }
}
