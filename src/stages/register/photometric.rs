//! What the outline cannot pin, the shading can. A near-sphere (or a body of revolution
//! seen along its axis) keeps its outline when the camera orbits it, so silhouettes alone
//! leave that motion free; but the scan's lights are calibrated, and orbiting the camera
//! moves the lit side of the object across the image. Two things come from that:
//!
//! - [`Photometry`]: the camera's photographs against a rendering of the mesh under the
//!   scan's lights, evaluated at mesh vertices the camera sees, with one gain per
//!   photograph (fitted in closed form at every pose). Without a fit the rendering is
//!   Lambertian: the gain absorbs albedo and exposure, a vertex's predicted value depends
//!   only on where it is and where the light is, and a pose only moves where each vertex
//!   reads the photograph (bilinear, so the cost is smooth in the pose). With a
//!   [`Reflectance`] (a previous fit's materials, weights and normals: `register --fit`)
//!   the prediction is that fit's rendering, which depends on the view direction too, so
//!   it is recomputed at every pose; the gain stays as the photographs' exposure (1 for
//!   the photographs the fit was made from).
//! - [`known_region`]: a mask thresholded from photographs loses the object's unlit part.
//!   The mesh at the current pose says which pixels would be unlit in every photograph of
//!   the camera; near them a dark pixel may be unlit object or background, so the outline
//!   there is not compared (weight 0), and the coverage the report gives is that of the
//!   part that can be told.
//!
//! [`refine_with_photometry`] then minimises the silhouette mismatch and the photometric
//! residual together, each in units of its noise, and measures the curvature of that sum.

use glam::{DVec3, Vec2, Vec3};

use crate::backend::SilhouetteRenderer;
use crate::io::scan::Scan;
use crate::math::simplex::downhill_simplex;
use crate::model::camera::{Intrinsics, Light, Pose};
use crate::model::mask::Coverage;
use crate::model::mesh::Mesh;
use crate::model::photo::{bilinear_taps, PixelStatus};
use crate::model::visibility::MeshBvh;
use crate::stages::register::silhouette::{
    pose_at, pose_curvature, pose_uncertainty, weighted_mismatch, SilhouetteFit, SilhouetteOptions,
};
use crate::stages::register::RegisterError;

const LUMA: [f32; 3] = [0.2126, 0.7152, 0.0722];

/// Vertices facing the camera at less than this angle's cosine are left out: near the
/// outline a vertex's read mixes background in.
const MIN_COS_VIEW: f32 = 0.3;

/// At most this many vertices (evenly strided) carry the photometric term.
const MAX_POINTS: usize = 4000;

/// One photograph of the camera: luminance, usable pixels, its light, and per point the
/// Lambertian shading (without a fit) or 1 where the light reaches the point and 0 in a
/// cast shadow (with one: the fit's BRDF and normal give the rest).
struct ImageTerm {
    width: usize,
    height: usize,
    luminance: Vec<f32>,
    usable: Vec<bool>,
    light: Light,
    shade: Vec<f32>,
}

/// A surface the photometric term can render: what a previous fit says the object's
/// materials are (`register --fit`; the fit layer implements it with the renderer's own
/// shading). Without one the term is Lambertian.
pub trait Reflectance: Sync {
    /// The surface at mesh vertices `vertices` (what does not change with the pose:
    /// blend weights, shading normal), prepared once per camera.
    fn at_vertices<'s>(&'s self, mesh: &Mesh, vertices: &[usize])
        -> Box<dyn PointReflectance + 's>;
    /// What the report calls it.
    fn name(&self) -> String;
}

/// [`Reflectance::at_vertices`]' answer.
pub trait PointReflectance: Sync {
    /// Radiance (RGB, SPEC radiometry: BRDF × cos × intensity / d²) towards `eye` from
    /// prepared vertex `i` under `light`, the light taken as unblocked (the term tests
    /// cast shadows itself).
    fn radiance(&self, i: usize, eye: Vec3, light: &Light) -> [f32; 3];
}

/// The photometric residual of one camera's photographs (see the module docs).
pub struct Photometry<'r> {
    points: Vec<DVec3>,
    images: Vec<ImageTerm>,
    /// The fit's surface at the points; None: Lambertian.
    surface: Option<Box<dyn PointReflectance + 'r>>,
    model: String,
    /// Σ y² over the points and photographs at the pose it was built at: the unit of
    /// [`Photometry::cost`].
    scale: f64,
}

/// Mesh, BVH and ray epsilon: what the light and view tests need.
pub struct Scene<'a> {
    pub mesh: &'a Mesh,
    pub bvh: &'a MeshBvh,
    pub epsilon: f32,
}

impl<'a> Scene<'a> {
    pub fn new(mesh: &'a Mesh, bvh: &'a MeshBvh) -> Scene<'a> {
        Scene {
            mesh,
            bvh,
            epsilon: 1e-3 * bvh.diagonal,
        }
    }

    /// Lambertian shading of point `p` with normal `n` under light `l`: cos / d² times
    /// the light's luminance, 0 in its own or a cast shadow.
    fn shade(&self, p: Vec3, n: Vec3, light: &Light) -> f32 {
        let to = light.position - p;
        let d2 = to.length_squared().max(1e-12);
        let cos = n.dot(to) / d2.sqrt();
        if cos <= 0.0 || !self.bvh.segment_clear(p, light.position, self.epsilon) {
            return 0.0;
        }
        let lum: f32 = (0..3).map(|c| LUMA[c] * light.intensity[c]).sum();
        cos / d2 * lum
    }
}

fn luminance_of(photo: &crate::model::photo::Photo) -> (Vec<f32>, Vec<bool>) {
    (
        photo
            .rgb
            .iter()
            .map(|p| LUMA[0] * p[0] + LUMA[1] * p[1] + LUMA[2] * p[2])
            .collect(),
        photo.status.iter().map(|s| *s == PixelStatus::Ok).collect(),
    )
}

impl<'r> Photometry<'r> {
    /// The term for camera `camera` of `scan` at `pose`: the vertices it sees there
    /// (facing it, unoccluded, inside the image) and their shading in each of its
    /// photographs, Lambertian or `reflectance`'s. None when it has no photograph or sees
    /// no vertex.
    pub fn build(
        scan: &Scan,
        scene: &Scene,
        camera: usize,
        k: &Intrinsics,
        pose: &Pose,
        reflectance: Option<&'r dyn Reflectance>,
    ) -> Result<Option<Photometry<'r>>, RegisterError> {
        let photos: Vec<usize> = (0..scan.images.len())
            .filter(|&i| scan.images[i].camera == camera)
            .collect();
        let mut loaded = Vec::new();
        for &i in &photos {
            loaded.push((scan.load_photo(i)?, &scan.lights[scan.images[i].light]));
        }
        Ok(Photometry::from_photographs(
            scene,
            &loaded,
            k,
            pose,
            reflectance,
        ))
    }

    /// The term for photographs already loaded, each with the light it was taken under,
    /// over the vertices the camera sees at `pose`. None without vertices or photographs.
    pub fn from_photographs(
        scene: &Scene,
        photos: &[(crate::model::photo::Photo, &Light)],
        k: &Intrinsics,
        pose: &Pose,
        reflectance: Option<&'r dyn Reflectance>,
    ) -> Option<Photometry<'r>> {
        let chosen = seen_vertices(scene, k, pose);
        Photometry::from_photos(scene, &chosen, photos, k, pose, reflectance)
    }
}

/// Vertices (at most about [`MAX_POINTS`], evenly strided) that the camera at `pose`
/// sees: facing it, unoccluded, inside the image.
fn seen_vertices(scene: &Scene, k: &Intrinsics, pose: &Pose) -> Vec<usize> {
    let eye = pose.centre().as_vec3();
    let mesh = scene.mesh;
    let stride = mesh.positions.len().div_ceil(MAX_POINTS).max(1);
    let mut chosen = Vec::new();
    for v in (0..mesh.positions.len()).step_by(stride) {
        let (p, n) = (mesh.positions[v], mesh.normals[v]);
        let to = eye - p;
        if n.dot(to) < MIN_COS_VIEW * to.length() {
            continue;
        }
        let Some(px) = k.project(pose, p.as_dvec3()) else {
            continue;
        };
        let margin = 2.0;
        if px.x < margin
            || px.y < margin
            || px.x > k.width as f64 - margin
            || px.y > k.height as f64 - margin
        {
            continue;
        }
        if scene.bvh.segment_clear(p, eye, scene.epsilon) {
            chosen.push(v);
        }
    }
    chosen
}

impl<'r> Photometry<'r> {
    /// The term over vertices `chosen` of the scene's mesh, from photographs and the
    /// light each was taken under. None without vertices or photographs.
    fn from_photos(
        scene: &Scene,
        chosen: &[usize],
        photos: &[(crate::model::photo::Photo, &Light)],
        k: &Intrinsics,
        pose: &Pose,
        reflectance: Option<&'r dyn Reflectance>,
    ) -> Option<Photometry<'r>> {
        if chosen.is_empty() || photos.is_empty() {
            return None;
        }
        let mesh = scene.mesh;
        let images = photos
            .iter()
            .map(|(photo, light)| {
                let (luminance, usable) = luminance_of(photo);
                let shade = chosen
                    .iter()
                    .map(|&v| {
                        let (p, n) = (mesh.positions[v], mesh.normals[v]);
                        match reflectance {
                            None => scene.shade(p, n, light),
                            // Lifted off the surface along the mesh normal (no
                            // self-hit at a grazing light); the fit's own normal decides
                            // whether the point faces the light.
                            Some(_) => f32::from(u8::from(scene.bvh.segment_clear(
                                p + n * scene.epsilon,
                                light.position,
                                scene.epsilon,
                            ))),
                        }
                    })
                    .collect();
                ImageTerm {
                    width: photo.width,
                    height: photo.height,
                    luminance,
                    usable,
                    light: (*light).clone(),
                    shade,
                }
            })
            .collect();
        let mut term = Photometry {
            points: chosen
                .iter()
                .map(|&v| mesh.positions[v].as_dvec3())
                .collect(),
            images,
            surface: reflectance.map(|r| r.at_vertices(mesh, chosen)),
            model: reflectance.map_or_else(|| "lambertian".to_string(), |r| r.name()),
            scale: 1.0,
        };
        let (_, energy) = term.residual(k, pose);
        term.scale = energy.max(1e-300);
        Some(term)
    }

    /// Vertices the term reads.
    pub fn points(&self) -> usize {
        self.points.len()
    }

    /// Per photograph, the predicted luminance of every point seen from `pose`: the
    /// Lambertian shading, or the fit's rendering from the camera's centre.
    pub fn predicted(&self, pose: &Pose) -> Vec<Vec<f32>> {
        let eye = pose.centre().as_vec3();
        self.images
            .iter()
            .map(|img| match &self.surface {
                None => img.shade.clone(),
                Some(surface) => img
                    .shade
                    .iter()
                    .enumerate()
                    .map(|(i, lit)| {
                        if *lit > 0.0 {
                            let l = surface.radiance(i, eye, &img.light);
                            LUMA[0] * l[0] + LUMA[1] * l[1] + LUMA[2] * l[2]
                        } else {
                            0.0
                        }
                    })
                    .collect(),
            })
            .collect()
    }

    /// The points' positions (world).
    pub fn positions(&self) -> &[DVec3] {
        &self.points
    }

    /// Σ over photographs of `min_g Σ (y − g·s)²` and Σ y², where `y` is the photograph
    /// read (bilinear) where `pose` projects a point and `s` its predicted value.
    fn residual(&self, k: &Intrinsics, pose: &Pose) -> (f64, f64) {
        let pixels: Vec<Option<Vec2>> = self
            .points
            .iter()
            .map(|p| k.project(pose, *p).map(|v| v.as_vec2()))
            .collect();
        let predicted = self.predicted(pose);
        let (mut cost, mut energy) = (0.0, 0.0);
        for (img, shade) in self.images.iter().zip(&predicted) {
            let (mut yy, mut ys, mut ss) = (0.0f64, 0.0f64, 0.0f64);
            for (px, s) in pixels.iter().zip(shade) {
                // Behind the camera or off the image: the point reads nothing.
                let y = match px {
                    Some(px)
                        if px.x >= 0.0
                            && px.y >= 0.0
                            && px.x <= img.width as f32
                            && px.y <= img.height as f32 =>
                    {
                        let taps = bilinear_taps(*px, img.width, img.height);
                        if taps.iter().any(|(i, w)| *w > 0.0 && !img.usable[*i]) {
                            continue;
                        }
                        taps.iter()
                            .map(|(i, w)| (w * img.luminance[*i]) as f64)
                            .sum::<f64>()
                    }
                    _ => 0.0,
                };
                let s = *s as f64;
                yy += y * y;
                ys += y * s;
                ss += s * s;
            }
            let gain = if ss > 0.0 { (ys / ss).max(0.0) } else { 0.0 };
            cost += yy - 2.0 * gain * ys + gain * gain * ss;
            energy += yy;
        }
        (cost.max(0.0), energy)
    }

    /// The residual as a fraction of the photographs' energy at the pose it was built
    /// at (dimensionless; 0 where the rendering explains them exactly).
    pub fn cost(&self, k: &Intrinsics, pose: &Pose) -> f64 {
        self.residual(k, pose).0 / self.scale
    }

    /// What predicts the photographs: "lambertian" or the reflectance's name.
    pub fn model(&self) -> &str {
        &self.model
    }
}

/// Which pixels of a thresholded mask can be trusted at `pose`: 0 where the photograph
/// is dark (coverage below ½) within `margin_px` of a pixel where the mesh would be unlit
/// in every one of the camera's photographs (unlit object and background look the
/// same there), 1 elsewhere. Also returns the fraction of the mesh's silhouette (at
/// `pose`) that is known.
pub fn known_region(
    scan: &Scan,
    scene: &Scene,
    camera: usize,
    k: &Intrinsics,
    pose: &Pose,
    mask: &Coverage,
    margin_px: f64,
) -> (Coverage, f64) {
    let lights: Vec<&Light> = scan
        .images
        .iter()
        .filter(|e| e.camera == camera)
        .map(|e| &scan.lights[e.light])
        .collect();
    let (w, h) = (k.width as usize, k.height as usize);
    let eye = pose.centre().as_vec3();
    let rt = pose.rotation.transpose();
    let mut unlit = vec![false; w * h];
    let mut object = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let d = DVec3::new(
                (x as f64 + 0.5 - k.cx) / k.fx,
                (y as f64 + 0.5 - k.cy) / k.fy,
                1.0,
            );
            let dir = (rt * d).normalize().as_vec3();
            let Some(hit) = scene.bvh.closest_hit(eye, dir, 0.0, f32::INFINITY) else {
                continue;
            };
            object[y * w + x] = true;
            let [a, b, c] = scene.mesh.corners(hit.triangle as usize);
            let mut n = (b - a).cross(c - a).normalize_or_zero();
            if n.dot(dir) > 0.0 {
                n = -n;
            }
            let p = eye + dir * hit.t + n * scene.epsilon;
            unlit[y * w + x] = !lights.iter().any(|l| scene.shade(p, n, l) > 0.0);
        }
    }
    // Dilate the unlit pixels by the margin (a square max filter, rows then columns).
    let m = margin_px.max(0.0).ceil() as usize;
    let mut rows = vec![false; w * h];
    for y in 0..h {
        let mut last: Option<usize> = None;
        let line = &unlit[y * w..(y + 1) * w];
        // Distance to the nearest unlit pixel on the row, both directions.
        let mut near = vec![usize::MAX; w];
        for x in 0..w {
            if line[x] {
                last = Some(x);
            }
            if let Some(l) = last {
                near[x] = x - l;
            }
        }
        last = None;
        for x in (0..w).rev() {
            if line[x] {
                last = Some(x);
            }
            if let Some(l) = last {
                near[x] = near[x].min(l - x);
            }
        }
        for x in 0..w {
            rows[y * w + x] = near[x] <= m;
        }
    }
    let mut dilated = vec![false; w * h];
    for x in 0..w {
        for y in 0..h {
            if rows[y * w + x] {
                for yy in y.saturating_sub(m)..(y + m + 1).min(h) {
                    dilated[yy * w + x] = true;
                }
            }
        }
    }
    let values: Vec<f32> = (0..w * h)
        .map(|i| f32::from(u8::from(!(dilated[i] && mask.values[i] < 0.5))))
        .collect();
    let silhouette = object.iter().filter(|o| **o).count();
    let known = object
        .iter()
        .zip(&values)
        .filter(|(o, v)| **o && **v > 0.0)
        .count();
    (
        Coverage {
            width: w,
            height: h,
            values,
        },
        known as f64 / silhouette.max(1) as f64,
    )
}

/// Start from the silhouette's answer `fit` and minimise `mismatch / noise_s + cost /
/// noise_p` (both in units of their noise: `noise_s` as the silhouette search judges it,
/// `noise_p` the options' `noise_fraction` of the photometric cost at the outline's
/// answer), then measure the sum's curvature: with its noise at 1, a
/// motion of `√(2/λ)` pixels along an eigenvector of curvature `λ` changes it by its
/// noise.
#[allow(clippy::too_many_arguments)]
pub fn refine_with_photometry(
    renderer: &dyn SilhouetteRenderer,
    mesh: &Mesh,
    k: &Intrinsics,
    mask: &Coverage,
    known: Option<&Coverage>,
    photometry: &Photometry,
    fit: &SilhouetteFit,
    options: &SilhouetteOptions,
) -> SilhouetteFit {
    let (lo, hi) = mesh.bounds();
    let centre = ((lo + hi) * 0.5).as_dvec3();
    let radius = (0.5 * (hi - lo).length() as f64).max(1e-9);
    let start = fit.pose;
    let depth = start.apply(centre).z.max(radius);
    let ss = options.supersample.max(1);
    let pose = |x: &[f64]| pose_at(&start, k, centre, depth, radius, x);
    let mismatch = |x: &[f64]| weighted_mismatch(&renderer.coverage(k, &pose(x), ss), mask, known);
    let noise_s = options
        .noise_px
        .max(options.noise_fraction * fit.final_mismatch);
    let mut x = vec![0.0; 6];
    let mut evaluations = 0;
    // The photometric noise: a fraction of its cost at the outline's answer, fixed. (Set
    // afresh from each round's minimum it shrank round by round until the Lambertian
    // rendering's own error outweighed the outline: on a test sphere the shading then
    // settled 16 pixels of mismatch away from the true pose, at a lower cost than there.)
    let noise_p = (options.noise_fraction * photometry.cost(k, &pose(&x))).max(1e-12);
    // Each round restarts the simplex (a collapsed one stops short).
    for step in [3.0, 1.5, 0.75, 0.35] {
        let (best, _, used) = downhill_simplex(
            |p| mismatch(p) / noise_s + photometry.cost(k, &pose(p)) / noise_p,
            &x,
            &[step; 6],
            options.max_evaluations,
            0.005,
        );
        evaluations += used;
        x = best;
    }
    let objective = |p: &[f64]| mismatch(p) / noise_s + photometry.cost(k, &pose(p)) / noise_p;
    let at_min = objective(&x);
    let (values, vectors) = pose_curvature(objective, &x, at_min);
    // The objective is in units of its noise already.
    let (uncertainty, weakest) = pose_uncertainty(&values, &vectors, 1.0);
    let pose = pose(&x);
    let final_mismatch = weighted_mismatch(&renderer.coverage(k, &pose, ss), mask, known);
    let mask_area = crate::stages::register::silhouette::known_area(mask, known);
    SilhouetteFit {
        pose,
        initial_mismatch: fit.initial_mismatch,
        final_mismatch,
        final_mismatch_fraction: final_mismatch / mask_area.max(1.0),
        mask_area,
        evaluations: fit.evaluations + evaluations + 73,
        curvature: values,
        uncertainty_px: uncertainty,
        weakest_motion: weakest,
        photometric_residual: Some(photometry.cost(k, &pose)),
        photometric_points: Some(photometry.points()),
        photometric_model: Some(photometry.model().to_string()),
    }
}

/// Mean distance in pixels between the mesh's vertices projected at two poses (tests).
#[cfg(test)]
pub(crate) fn mean_vertex_error(mesh: &Mesh, k: &Intrinsics, a: &Pose, b: &Pose) -> f64 {
    let sum: f64 = mesh
        .positions
        .iter()
        .map(|p| {
            let (pa, pb) = (k.project(a, p.as_dvec3()), k.project(b, p.as_dvec3()));
            pa.unwrap().distance(pb.unwrap())
        })
        .sum();
    sum / mesh.positions.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::cpu::silhouette::CpuSilhouette;
    use crate::model::camera::Light;
    use crate::model::photo::Photo;
    use glam::{DMat3, DVec2};

    /// A unit sphere (the bumpy scene's grid pushed onto it): its outline is the same
    /// from every direction, so only the shading can pin an orbit.
    fn sphere() -> Mesh {
        let mut mesh = crate::lab::synth::scenes::bumpy_sphere(96, 48);
        for (p, n) in mesh.positions.iter_mut().zip(mesh.normals.iter_mut()) {
            *p = p.normalize();
            *n = *p;
        }
        mesh
    }

    fn camera() -> (Intrinsics, Pose) {
        let k = Intrinsics {
            width: 120,
            height: 90,
            fx: 150.0,
            fy: 150.0,
            cx: 60.3,
            cy: 44.8,
            lens: None,
        };
        let pose = Pose {
            rotation: DMat3::IDENTITY,
            translation: DVec3::new(0.0, 0.0, 4.0),
        };
        (k, pose)
    }

    /// A Lambertian photograph of the mesh (interpolated normals, 3x3 samples a pixel).
    fn photograph(mesh: &Mesh, bvh: &MeshBvh, k: &Intrinsics, pose: &Pose, light: &Light) -> Photo {
        let scene = Scene::new(mesh, bvh);
        let eye = pose.centre().as_vec3();
        let (w, h) = (k.width as usize, k.height as usize);
        let mut rgb = vec![[0.0f32; 3]; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut sum = 0.0;
                for s in 0..9 {
                    let px = DVec2::new(
                        x as f64 + (s % 3) as f64 / 3.0 + 1.0 / 6.0,
                        y as f64 + (s / 3) as f64 / 3.0 + 1.0 / 6.0,
                    );
                    let d = DVec3::new((px.x - k.cx) / k.fx, (px.y - k.cy) / k.fy, 1.0);
                    let dir = (pose.rotation.transpose() * d).normalize().as_vec3();
                    if let Some(hit) = bvh.closest_hit(eye, dir, 0.0, f32::INFINITY) {
                        let p = eye + dir * hit.t;
                        let t = mesh.triangles[hit.triangle as usize];
                        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
                        // Barycentric weights of p for the shading normal.
                        let (v0, v1, v2) = (b - a, c - a, p - a);
                        let (d00, d01, d11) = (v0.dot(v0), v0.dot(v1), v1.dot(v1));
                        let (d20, d21) = (v2.dot(v0), v2.dot(v1));
                        let den = d00 * d11 - d01 * d01;
                        let wb = (d11 * d20 - d01 * d21) / den;
                        let wc = (d00 * d21 - d01 * d20) / den;
                        let [na, nb, nc] = t.map(|i| mesh.normals[i as usize]);
                        let n = (na * (1.0 - wb - wc) + nb * wb + nc * wc).normalize();
                        sum += 0.6 * scene.shade(p + n * scene.epsilon, n, light);
                    }
                }
                let v = sum / 9.0;
                rgb[y * w + x] = [v, v, v];
            }
        }
        Photo {
            width: w,
            height: h,
            status: vec![PixelStatus::Ok; w * h],
            rgb,
            bad_pixels: 0,
            masked_pixels: 0,
        }
    }

    #[test]
    fn shading_pins_the_orbit_that_a_sphere_outline_leaves_free() {
        let mesh = sphere();
        let bvh = MeshBvh::build(&mesh);
        let scene = Scene::new(&mesh, &bvh);
        let (k, truth) = camera();
        // Two lights: a sphere under one point light looks the same after a turn about
        // the axis through its centre and the light (outline and shading both), so one
        // photograph leaves that turn free whatever the objective.
        let lights = [
            Light {
                id: "l".into(),
                position: Vec3::new(2.5, -1.5, -2.5),
                intensity: [20.0; 3],
            },
            Light {
                id: "m".into(),
                position: Vec3::new(-2.0, 2.0, -3.0),
                intensity: [20.0; 3],
            },
        ];
        let photos: Vec<(Photo, &Light)> = lights
            .iter()
            .map(|l| (photograph(&mesh, &bvh, &k, &truth, l), l))
            .collect();
        let renderer = CpuSilhouette(&mesh);
        let mask = renderer.coverage(&k, &truth, 4);
        let (c, depth, radius) = (DVec3::ZERO, 4.0, 1.0);
        // Panned, tilted, rolled, orbited by 3 px of the front and moved: 5-6 px off.
        let start = pose_at(
            &truth,
            &k,
            c,
            depth,
            radius,
            &[2.0, -1.5, 1.0, 3.0, -3.0, 1.0],
        );
        let before = mean_vertex_error(&mesh, &k, &start, &truth);
        assert!(before > 3.0, "{before}");
        let chosen = seen_vertices(&scene, &k, &start);
        let term = Photometry::from_photos(&scene, &chosen, &photos, &k, &start, None).unwrap();
        // The rendering explains the photograph at the true pose, not at an orbited one.
        let at_truth = term.cost(&k, &truth);
        let orbited = pose_at(
            &truth,
            &k,
            c,
            depth,
            radius,
            &[0.0, 0.0, 0.0, 2.0, 0.0, 0.0],
        );
        assert!(at_truth < 1e-3, "{at_truth}");
        assert!(
            term.cost(&k, &orbited) > 5.0 * at_truth,
            "{} vs {at_truth}",
            term.cost(&k, &orbited)
        );
        let options = SilhouetteOptions::default();
        let outline = crate::stages::register::silhouette::register_silhouette(
            &renderer, &mesh, &k, &start, &mask, None, &options,
        );
        let refined =
            refine_with_photometry(&renderer, &mesh, &k, &mask, None, &term, &outline, &options);
        let after = mean_vertex_error(&mesh, &k, &refined.pose, &truth);
        eprintln!(
            "photometric cost: truth {at_truth:.3e}, outline {:.3e}, refined {:.3e}; mismatch truth {:.2}, outline {:.2}, refined {:.2}",
            term.cost(&k, &outline.pose),
            term.cost(&k, &refined.pose),
            renderer.coverage(&k, &truth, 4).mismatch(&mask),
            renderer.coverage(&k, &outline.pose, 4).mismatch(&mask),
            renderer.coverage(&k, &refined.pose, 4).mismatch(&mask),
        );
        assert!(
            after < 0.3,
            "{before} px -> outline {} px -> with shading {after} px ({:?})",
            mean_vertex_error(&mesh, &k, &outline.pose, &truth),
            refined.uncertainty_px
        );
        // The outline alone says it cannot pin the orbit; with the shading every motion has
        // a finite uncertainty, the weakest smaller than the outline's. (At this image size
        // it is about a pixel: the 320x240 scan of docs/measurements.md has 0.4-0.5 px.)
        assert!(
            outline.uncertainty_px[0] > 1.0,
            "{:?}",
            outline.uncertainty_px
        );
        assert!(
            refined.uncertainty_px.iter().all(|u| u.is_finite())
                && refined.uncertainty_px[0] < outline.uncertainty_px[0],
            "{:?} vs {:?}",
            refined.uncertainty_px,
            outline.uncertainty_px
        );
    }

    #[test]
    fn known_region_drops_dark_pixels_only_near_the_unlit_side() {
        let mesh = sphere();
        let bvh = MeshBvh::build(&mesh);
        let scene = Scene::new(&mesh, &bvh);
        let (k, pose) = camera();
        let (w, h) = (k.width as usize, k.height as usize);
        // Lit from the right (+x world = image right): the left half is dark.
        let light = Light {
            id: "l".into(),
            position: Vec3::new(6.0, 0.0, -0.5),
            intensity: [20.0; 3],
        };
        let photo = photograph(&mesh, &bvh, &k, &pose, &light);
        let mask = Coverage {
            width: w,
            height: h,
            values: photo
                .rgb
                .iter()
                .map(|p| f32::from(u8::from(p[0] > 1e-3)))
                .collect(),
        };
        let full = CpuSilhouette(&mesh).coverage(&k, &pose, 1);
        // The thresholded mask misses about half the silhouette.
        assert!(
            mask.area() < 0.7 * full.area(),
            "{} of {}",
            mask.area(),
            full.area()
        );
        let scan = Scan {
            dir: std::path::PathBuf::new(),
            json_path: std::path::PathBuf::new(),
            mesh_path: std::path::PathBuf::new(),
            texture_size: [1, 1],
            mesh: mesh.clone(),
            cameras: Vec::new(),
            lights: vec![light],
            images: vec![crate::io::scan::ImageEntry {
                name: "a".into(),
                path: std::path::PathBuf::new(),
                camera: 0,
                light: 0,
                mask: None,
            }],
        };
        let (known, fraction) = known_region(&scan, &scene, 0, &k, &pose, &mask, 4.0);
        // Over the known pixels the mask is the silhouette; the unknown part is the dark
        // side and its surroundings, and nothing on the lit side.
        let over = |c: &Coverage| -> f64 {
            c.values
                .iter()
                .zip(&known.values)
                .map(|(a, b)| (a * b) as f64)
                .sum()
        };
        assert!(
            (over(&mask) / over(&full) - 1.0).abs() < 0.05,
            "{} {}",
            over(&mask),
            over(&full)
        );
        assert!((0.4..0.75).contains(&fraction), "{fraction}");
        let right = (h / 2) * w + (k.cx + 0.8 * k.fx / 15.0f64.sqrt()) as usize;
        // Just outside the dark limb (radius fx / √15 px): unknown; far outside: known.
        let left_outside = (h / 2) * w + (k.cx - k.fx / 15.0f64.sqrt() - 2.0) as usize;
        assert_eq!(known.values[right], 1.0);
        assert_eq!(known.values[left_outside], 0.0);
        assert_eq!(known.values[0], 1.0);
    }
}
