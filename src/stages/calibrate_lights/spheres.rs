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

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use super::{line_distance, nearest_point, ray_direction, CalibrateError, SphereFile};
use crate::io::scan::CameraFile;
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
}

impl Default for SphereOptions {
    fn default() -> Self {
        SphereOptions {
            level: 0.1,
            min_energy: 0.2,
            match_px: 3.0,
            directions: 96,
        }
    }
}

/// One sphere found.
#[derive(Clone, Debug, Serialize)]
pub struct FoundSphere {
    pub centre: [f64; 3],
    pub radius: f64,
    /// Photographs whose highlight placed it.
    pub views: usize,
    /// RMS distance of the highlight rays from the centre (scene units).
    pub residual_rms: f64,
    /// Spread (median absolute deviation) of the per-photograph radii.
    pub radius_spread: f64,
    /// Per photograph (index into `flash_images`): radius from its outline, and the
    /// outline's profiles that found an edge.
    pub radii: Vec<(usize, f64, usize)>,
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
            views: m.len(),
            residual_rms,
            radius_spread: median(&mut deviations),
            radii,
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
