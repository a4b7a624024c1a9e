//! `import ... --align-silhouettes`: the similarity that carries an imported camera
//! frame (COLMAP's, Metashape's) onto the mesh, found from the object's silhouettes
//! where no marker points are measured. It reuses `register`'s silhouette machinery (the
//! renderer, the anti-aliased coverage mismatch, the object masks, downhill simplex),
//! but searches the seven parameters of one similarity for all cameras at once: the
//! other tool's relative poses are kept, and only the frame moves.
//!
//! Start: the model's object centre is the point nearest every camera's optical axis,
//! the mesh's the centre of its bounds; the scale makes the cameras' distance to the
//! centre match the distance at which the mesh's silhouette has the masks' area. Each of
//! the 24 rotations of the cube (the model frame's axes onto the mesh's, the usual
//! ambiguity of a reconstruction) and of seeded random rotations (no rotation is far from
//! one) then gets its own translation and scale, matched to the masks' centroids and total
//! area at the coarsest level, and is scored by its mismatch there; without that match
//! every start's mismatch is dominated by the first guess of size and offset, and the
//! ranking does not tell rotations apart. The best starts are refined by downhill simplex
//! on (rotation vector, translation, log scale), coarse to fine.

use glam::{DMat3, DVec3};

use crate::backend::SilhouetteRenderer;
use crate::io::import::Similarity;
use crate::math::simplex::downhill_simplex;
use crate::model::camera::{rotation_exp, Intrinsics, Pose};
use crate::model::mask::Coverage;
use crate::model::mesh::Mesh;

/// Search settings.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AlignOptions {
    /// Resolution divisors, coarse to fine; empty (the default): three levels halving
    /// down from the power of two that leaves the first camera's shorter side about 60
    /// pixels (an object a few pixels wide does not tell rotations apart), the finest no
    /// finer than full resolution.
    pub levels: Vec<u32>,
    /// Samples per pixel side of the anti-aliased silhouettes. Default 4.
    pub supersample: u32,
    /// Most mismatch evaluations per level. Default 300.
    pub max_evaluations: usize,
    /// Most cameras searched with (spread over the list; all are carried). Default 12.
    pub max_cameras: usize,
    /// Random start rotations besides the 24 axis-aligned ones, scored at the coarsest
    /// level. Default 480.
    pub random_starts: usize,
    /// The best-scoring starts refined at the coarsest level. Default 3.
    pub refined_starts: usize,
}

impl Default for AlignOptions {
    fn default() -> Self {
        AlignOptions {
            levels: Vec::new(),
            supersample: 4,
            max_evaluations: 300,
            max_cameras: 12,
            random_starts: 480,
            refined_starts: 3,
        }
    }
}

/// A camera in the imported frame with its object coverage.
pub struct AlignView {
    pub k: Intrinsics,
    pub pose: Pose,
    pub mask: Coverage,
}

/// The similarity found and how well the silhouettes agree.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Alignment {
    #[serde(skip)]
    pub similarity: Similarity,
    pub scale: f64,
    /// Mismatch (anti-aliased XOR area over the masks' area) at the start (best cube
    /// rotation) and at the end, at the finest level.
    pub initial_mismatch_fraction: f64,
    pub final_mismatch_fraction: f64,
    pub cameras: usize,
    pub evaluations: usize,
}

/// Rounds of [`match_moments`] per start.
const MOMENT_ROUNDS: usize = 2;

/// A coverage's area and centroid, in pixels (pixel centres at +0.5).
#[derive(Clone, Copy, Debug)]
struct Moments {
    area: f64,
    centroid: glam::DVec2,
}

impl Moments {
    fn of(c: &Coverage) -> Option<Moments> {
        let (mut area, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for (i, &v) in c.values.iter().enumerate() {
            let v = v as f64;
            area += v;
            sx += v * ((i % c.width) as f64 + 0.5);
            sy += v * ((i / c.width) as f64 + 0.5);
        }
        (area > 0.0).then(|| Moments {
            area,
            centroid: glam::DVec2::new(sx / area, sy / area),
        })
    }
}

/// One Gauss–Newton step that moves the similarity's translation so that the rendered
/// silhouettes' centroids land on the masks' (linearised at the mesh centre's
/// projection), then scales the frame about the mesh centre so that their total area
/// matches the masks' (area goes as the inverse square of the distance).
#[allow(clippy::too_many_arguments)]
fn match_moments(
    renderer: &dyn SilhouetteRenderer,
    views: &[&AlignView],
    masks: &[Option<Moments>],
    sim: &Similarity,
    factor: u32,
    supersample: u32,
    pivot: DVec3,
    radius: f64,
) -> Similarity {
    let (mut rendered_area, mut mask_area) = (0.0, 0.0);
    let mut normal = DMat3::ZERO;
    let mut rhs = DVec3::ZERO;
    for (v, m) in views.iter().zip(masks) {
        let k = v.k.scaled(factor);
        let pose = sim.carry(&v.pose);
        let c = renderer.coverage(&k, &pose, supersample);
        let (Some(r), Some(m)) = (Moments::of(&c), m) else {
            continue;
        };
        rendered_area += r.area;
        mask_area += m.area;
        let q = pose.apply(pivot);
        if q.z <= 0.0 {
            continue;
        }
        // Moving the cameras by d (the translation's change) moves the pivot by -R d in
        // each camera's frame; u = fx X/Z + cx, v = fy Y/Z + cy.
        let gx = DVec3::new(k.fx / q.z, 0.0, -k.fx * q.x / (q.z * q.z));
        let gy = DVec3::new(0.0, k.fy / q.z, -k.fy * q.y / (q.z * q.z));
        let rt = pose.rotation.transpose();
        for (g, residual) in [
            (-(rt * gx), m.centroid.x - r.centroid.x),
            (-(rt * gy), m.centroid.y - r.centroid.y),
        ] {
            normal += DMat3::from_cols(g * g.x, g * g.y, g * g.z);
            rhs += g * residual;
        }
    }
    let mut out = *sim;
    // A little damping keeps a step from two nearly parallel views finite.
    let damped = normal
        + DMat3::from_diagonal(DVec3::splat(
            1e-9 + 1e-6
                * normal
                    .col(0)
                    .x
                    .abs()
                    .max(normal.col(1).y.abs())
                    .max(normal.col(2).z.abs()),
        ));
    if damped.determinant().abs() > 0.0 {
        out.translation += damped.inverse() * rhs;
    }
    if rendered_area > 0.0 && mask_area > 0.0 {
        let log_scale = 0.5 * (rendered_area / mask_area).ln();
        out = similarity_at(
            &out,
            pivot,
            radius,
            &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, log_scale],
        );
    }
    out
}

/// Start rotations: the 24 that map the coordinate axes onto (signed) axes (the usual
/// ambiguity of a reconstruction's frame) and `extra` seeded uniform random ones, so
/// that every rotation is within about 20° of a start.
fn start_rotations(extra: usize) -> Vec<DMat3> {
    use rand::{Rng, SeedableRng};
    let mut out = cube_rotations();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0xA11C);
    for _ in 0..extra {
        // Shoemake's uniform quaternion.
        let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
        let tau = std::f64::consts::TAU;
        let q = glam::DQuat::from_xyzw(
            (1.0 - u1).sqrt() * (tau * u2).sin(),
            (1.0 - u1).sqrt() * (tau * u2).cos(),
            u1.sqrt() * (tau * u3).sin(),
            u1.sqrt() * (tau * u3).cos(),
        );
        out.push(DMat3::from_quat(q.normalize()));
    }
    out
}

/// The 24 proper rotations that map the coordinate axes onto (signed) axes.
fn cube_rotations() -> Vec<DMat3> {
    let axes = [DVec3::X, DVec3::Y, DVec3::Z];
    let mut out = Vec::new();
    for (i, a) in axes.iter().enumerate() {
        for (j, b) in axes.iter().enumerate() {
            if i == j {
                continue;
            }
            for sa in [1.0, -1.0] {
                for sb in [1.0, -1.0] {
                    let x = *a * sa;
                    let y = *b * sb;
                    out.push(DMat3::from_cols(x, y, x.cross(y)));
                }
            }
        }
    }
    out
}

fn similarity_at(base: &Similarity, pivot: DVec3, radius: f64, x: &[f64]) -> Similarity {
    // Rotation and scale about the mesh's centre `pivot`, so that they barely move it.
    let r = rotation_exp(DVec3::new(x[0], x[1], x[2]));
    let s = x[6].exp();
    let shift = DVec3::new(x[3], x[4], x[5]) * radius;
    Similarity {
        scale: base.scale * s,
        rotation: r * base.rotation,
        translation: s * (r * (base.translation - pivot)) + pivot + shift,
    }
}

/// Find the similarity from the cameras' frame onto the mesh's.
pub fn align_by_silhouettes(
    renderer: &dyn SilhouetteRenderer,
    mesh: &Mesh,
    views: &[AlignView],
    options: &AlignOptions,
) -> Result<Alignment, String> {
    if views.len() < 2 {
        return Err(format!(
            "{} camera(s) with an object mask; aligning by silhouettes needs at least 2",
            views.len()
        ));
    }
    let levels: Vec<u32> = if options.levels.is_empty() {
        let side = views[0].k.width.min(views[0].k.height).max(1);
        let coarse = (side / 60).max(1).next_power_of_two();
        let coarse = if coarse > (side / 60).max(1) {
            coarse / 2
        } else {
            coarse
        }
        .max(1);
        let mut l = vec![coarse];
        while l.len() < 3 && *l.last().expect("one") > 1 {
            l.push(l.last().expect("one") / 2);
        }
        l
    } else {
        options.levels.clone()
    };
    let options = &AlignOptions {
        levels,
        ..options.clone()
    };
    // A spread subset of the cameras for the search.
    let step = views.len().div_ceil(options.max_cameras.max(1));
    let chosen: Vec<&AlignView> = views.iter().step_by(step.max(1)).collect();
    let axes: Vec<(DVec3, DVec3, f64)> = chosen
        .iter()
        .map(|v| {
            (
                v.pose.centre(),
                (v.pose.rotation.transpose() * DVec3::Z).normalize(),
                1.0,
            )
        })
        .collect();
    let model_centre = crate::stages::calibrate_lights::nearest_point(&axes)
        .ok_or("the cameras' optical axes are (nearly) parallel: they do not look at one object")?;
    let (lo, hi) = mesh.bounds();
    let mesh_centre = ((lo + hi) * 0.5).as_dvec3();
    let radius = mesh
        .positions
        .iter()
        .map(|p| p.as_dvec3().distance(mesh_centre))
        .fold(0.0, f64::max);
    if radius.is_nan() || radius <= 0.0 {
        return Err("the mesh has no extent".into());
    }
    let areas: Vec<f64> = chosen.iter().map(|v| v.mask.area()).collect();
    if areas.iter().any(|a| *a < 1.0) {
        return Err("a camera's object mask has no object pixels".into());
    }
    // Scale: at distance d the mesh's silhouette covers about pi (f r / d)^2 pixels.
    let mut ratio = 0.0;
    for (v, area) in chosen.iter().zip(&areas) {
        let f = 0.5 * (v.k.fx + v.k.fy);
        let d_mesh = f * radius * (std::f64::consts::PI / area).sqrt();
        ratio += d_mesh / v.pose.centre().distance(model_centre).max(1e-300);
    }
    let scale0 = ratio / chosen.len() as f64;
    let total_area: f64 = areas.iter().sum();
    let masks: Vec<Vec<Coverage>> = chosen
        .iter()
        .map(|v| {
            options
                .levels
                .iter()
                .map(|&l| Coverage::box_filtered(&v.mask, l as usize))
                .collect()
        })
        .collect();
    let mut evaluations = 0usize;
    let mismatch = |sim: &Similarity, level: usize, evaluations: &mut usize| -> f64 {
        *evaluations += 1;
        let factor = options.levels[level];
        let mut sum = 0.0;
        for (v, m) in chosen.iter().zip(&masks) {
            let k = v.k.scaled(factor);
            let pose = sim.carry(&v.pose);
            let c = renderer.coverage(&k, &pose, options.supersample);
            sum += c.mismatch(&m[level]) * (factor * factor) as f64;
        }
        sum / total_area
    };
    // Each start's scale and translation are matched to the masks before it is scored:
    // a start's mismatch is otherwise dominated by a wrong size or offset (the radius
    // of a lumpy mesh overstates its silhouette), and does not tell rotations apart.
    let mask_moments: Vec<Option<Moments>> = masks.iter().map(|m| Moments::of(&m[0])).collect();
    let matched = |start: Similarity, evaluations: &mut usize| -> Similarity {
        let mut sim = start;
        for _ in 0..MOMENT_ROUNDS {
            *evaluations += 1;
            sim = match_moments(
                renderer,
                &chosen,
                &mask_moments,
                &sim,
                options.levels[0],
                options.supersample,
                mesh_centre,
                radius,
            );
        }
        sim
    };
    let start_of = |r: DMat3| Similarity {
        scale: scale0,
        rotation: r,
        translation: mesh_centre - scale0 * (r * model_centre),
    };
    let mut candidates: Vec<(f64, Similarity)> = start_rotations(options.random_starts)
        .into_iter()
        .map(|r| {
            let s = matched(start_of(r), &mut evaluations);
            (mismatch(&s, 0, &mut evaluations), s)
        })
        .collect();
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Refine the best starts at the coarsest level, keep the best.
    let mut best: Option<(f64, Similarity)> = None;
    for (_, start) in candidates.iter().take(options.refined_starts.max(1)) {
        let (x, v, n) = downhill_simplex(
            |x| mismatch(&similarity_at(start, mesh_centre, radius, x), 0, &mut 0),
            &[0.0; 7],
            &[0.3, 0.3, 0.3, 0.1, 0.1, 0.1, 0.1],
            options.max_evaluations,
            1e-7,
        );
        evaluations += n;
        if best.as_ref().is_none_or(|(b, _)| v < *b) {
            best = Some((v, similarity_at(start, mesh_centre, radius, &x)));
        }
    }
    let (_, mut sim) = best.expect("24 starts");
    let last = options.levels.len() - 1;
    let initial = mismatch(&candidates[0].1, last, &mut evaluations);
    let mut step = 0.05;
    for level in 1..options.levels.len() {
        let start = sim;
        let (x, _, n) = downhill_simplex(
            |x| {
                mismatch(
                    &similarity_at(&start, mesh_centre, radius, x),
                    level,
                    &mut 0,
                )
            },
            &[0.0; 7],
            &[
                step,
                step,
                step,
                step * 0.5,
                step * 0.5,
                step * 0.5,
                step * 0.5,
            ],
            options.max_evaluations,
            1e-9,
        );
        evaluations += n;
        sim = similarity_at(&start, mesh_centre, radius, &x);
        step *= 0.5;
    }
    let final_fraction = mismatch(&sim, last, &mut evaluations);
    Ok(Alignment {
        similarity: sim,
        scale: sim.scale,
        initial_mismatch_fraction: initial,
        final_mismatch_fraction: final_fraction,
        cameras: chosen.len(),
        evaluations,
    })
}
