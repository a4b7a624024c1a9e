//! Visibility, CPU reference: which (texel, image) pairs yield a sample.
//!
//! A pair yields a sample only if, in this order: the view is not grazing
//! (`cos_o > min_cos_view`), the point is in front of the camera, it projects inside the
//! image, no pixel it reads is masked, the light is not grazing (`cos_i > min_cos_light`),
//! the segment to the camera centre is clear, and the segment to the light is clear.
//! Segments start and stop `ray_epsilon × bounding-box diagonal` short of their ends so
//! that the surface the point lies on does not occlude itself.
//!
//! Then the edge guard: a pixel that straddles a silhouette, an occlusion boundary or a
//! shadow boundary mixes two radiances, and so does the bilinear read around it. The
//! camera rays `edge_guard` pixels left, right, above and below the projection must hit
//! the surface near the point (else `depth_edge`), and those hits must be lit (else
//! `shadow_edge`).

use glam::{Vec2, Vec3, Vec3A};
use obvhs::cwbvh::CwBvh;
use obvhs::ray::Ray;
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;

use crate::model::atlas::AtlasTexel;
use crate::model::camera::{Camera, Light};
use crate::model::mesh::Mesh;

/// Which path decides visibility and resamples: the CPU reference (obvhs ray casting) or
/// the GPU's depth and shadow maps (`backend/gpu/resample_image.rs`), which follow the
/// same rules.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum VisibilityPath {
    Cpu,
    Gpu,
}

/// Thresholds of the acceptance rules.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct VisibilityOptions {
    /// Minimum `dot(n, w_o)`; default 0.1 (about 84°): grazing views smear the footprint.
    pub min_cos_view: f32,
    /// Minimum `dot(n, w_i)`; default 0.1: grazing light makes `cos_i` noise-dominated.
    pub min_cos_light: f32,
    /// Ray offset relative to the bounding-box diagonal; default 1e-4.
    pub ray_epsilon: f32,
    /// Distance in pixels of the edge guard's four probe rays; default 1.5 (the reach of
    /// a bilinear read plus half a pixel). 0 turns the guard off.
    pub edge_guard: f32,
}

impl Default for VisibilityOptions {
    fn default() -> Self {
        VisibilityOptions {
            min_cos_view: 0.1,
            min_cos_light: 0.1,
            ray_epsilon: 1e-4,
            edge_guard: 1.5,
        }
    }
}

impl VisibilityOptions {
    /// The thresholds are cosines in [0, 1); the guard and epsilon finite and >= 0.
    pub fn validate(&self) -> Result<(), String> {
        for (name, x) in [
            ("--min-cos-view", self.min_cos_view),
            ("--min-cos-light", self.min_cos_light),
        ] {
            if !(x.is_finite() && (0.0..1.0).contains(&x)) {
                return Err(format!("{name} is {x}; it must be a number in [0, 1)"));
            }
        }
        let ok = |x: f32| x.is_finite() && x >= 0.0;
        if !(ok(self.ray_epsilon) && ok(self.edge_guard)) {
            return Err("ray_epsilon and edge_guard must be finite and >= 0".into());
        }
        Ok(())
    }
}

/// Why a (texel, image) pair gave no sample. Each pair is counted under the first rule
/// it fails.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Rejection {
    GrazingView = 0,
    BehindCamera = 1,
    OutsideImage = 2,
    Masked = 3,
    GrazingLight = 4,
    Occluded = 5,
    Shadowed = 6,
    /// The photograph has a NaN, infinite or negative value where the sample reads.
    BadPixel = 7,
    /// A neighbouring pixel sees background or another surface (silhouette, occlusion boundary).
    DepthEdge = 8,
    /// A neighbouring pixel sees the surface in shadow.
    ShadowEdge = 9,
}

impl Rejection {
    /// In the order the rules are applied (bad pixels are found when the photograph is read).
    pub const ALL: [Rejection; 10] = [
        Rejection::GrazingView,
        Rejection::BehindCamera,
        Rejection::OutsideImage,
        Rejection::Masked,
        Rejection::GrazingLight,
        Rejection::Occluded,
        Rejection::Shadowed,
        Rejection::DepthEdge,
        Rejection::ShadowEdge,
        Rejection::BadPixel,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Rejection::GrazingView => "grazing_view",
            Rejection::BehindCamera => "behind_camera",
            Rejection::OutsideImage => "outside_image",
            Rejection::Masked => "masked",
            Rejection::GrazingLight => "grazing_light",
            Rejection::Occluded => "occluded",
            Rejection::Shadowed => "shadowed",
            Rejection::BadPixel => "bad_pixel",
            Rejection::DepthEdge => "depth_edge",
            Rejection::ShadowEdge => "shadow_edge",
        }
    }
}

/// Counts of rejected pairs, indexed by [`Rejection`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RejectionCounts(pub [u64; 10]);

impl RejectionCounts {
    pub fn add(&mut self, r: Rejection) {
        self.0[r as usize] += 1;
    }
    pub fn get(&self, r: Rejection) -> u64 {
        self.0[r as usize]
    }
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }
    pub fn merge(&mut self, other: &RejectionCounts) {
        for (a, b) in self.0.iter_mut().zip(other.0) {
            *a += b;
        }
    }
}

/// A pair that passed: where it projects and the directions it was seen and lit from.
#[derive(Clone, Copy, Debug)]
pub struct Visible {
    pub pixel: Vec2,
    /// Unit direction to the light, and its distance.
    pub w_i: Vec3,
    pub light_distance: f32,
    /// Unit direction to the camera centre.
    pub w_o: Vec3,
    pub cos_i: f32,
    pub cos_o: f32,
}

/// The mesh in a BVH, for closest-hit and segment queries.
#[derive(Clone)]
pub struct MeshBvh {
    bvh: CwBvh,
    triangles: Vec<Triangle>,
    /// Bounding-box diagonal, the unit of the ray epsilon.
    pub diagonal: f32,
}

/// A ray's first hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub triangle: u32,
    pub t: f32,
}

impl MeshBvh {
    pub fn build(mesh: &Mesh) -> MeshBvh {
        let triangles: Vec<Triangle> = mesh
            .triangles
            .iter()
            .map(|t| {
                let [v0, v1, v2] = t.map(|i| Vec3A::from(mesh.positions[i as usize]));
                Triangle { v0, v1, v2 }
            })
            .collect();
        let bvh = obvhs::cwbvh::builder::build_cwbvh_from_tris(
            &triangles,
            BvhBuildParams::medium_build(),
            &mut std::time::Duration::default(),
        );
        MeshBvh {
            bvh,
            triangles,
            diagonal: mesh.bounds_diagonal(),
        }
    }

    /// Nearest hit along `origin + t dir`, `t` in `[tmin, tmax]`; `dir` unit length.
    pub fn closest_hit(&self, origin: Vec3, dir: Vec3, tmin: f32, tmax: f32) -> Option<Hit> {
        let ray = Ray::new(origin.into(), dir.into(), tmin, tmax);
        let mut hit = obvhs::ray::RayHit::none();
        if self.bvh.ray_traverse(ray, &mut hit, |ray, id| {
            intersect(
                &self.triangles[self.bvh.primitive_indices[id] as usize],
                ray,
            )
        }) {
            Some(Hit {
                triangle: self.bvh.primitive_indices[hit.primitive_id as usize],
                t: hit.t,
            })
        } else {
            None
        }
    }

    /// Whether nothing lies on the segment between `from` and `to`, `eps` short of both ends.
    pub fn segment_clear(&self, from: Vec3, to: Vec3, eps: f32) -> bool {
        let d = to - from;
        let len = d.length();
        if len <= 2.0 * eps {
            return true;
        }
        let ray = Ray::new(from.into(), (d / len).into(), eps, len - eps);
        self.bvh.ray_traverse_miss(ray, |ray, id| {
            intersect(
                &self.triangles[self.bvh.primitive_indices[id] as usize],
                ray,
            )
        })
    }

    /// The absolute ray epsilon for these options.
    pub fn epsilon(&self, options: &VisibilityOptions) -> f32 {
        options.ray_epsilon * self.diagonal
    }
}

/// Barycentric slack of the ray–triangle test. Plain Möller–Trumbore is not watertight:
/// a ray in the plane of a shared edge can slip between both triangles (seen as a row
/// of missed pixels along a UV seam). Widening every triangle by this much closes the gap.
const EDGE_SLACK: f32 = 1e-6;

/// Möller–Trumbore with [`EDGE_SLACK`]; distance along the ray or infinity.
#[inline(always)]
fn intersect(tri: &Triangle, ray: &Ray) -> f32 {
    let e1 = tri.v1 - tri.v0;
    let e2 = tri.v2 - tri.v0;
    let p = ray.direction.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-20 {
        return f32::INFINITY;
    }
    let inv_det = 1.0 / det;
    let s = ray.origin - tri.v0;
    let u = s.dot(p) * inv_det;
    if !(-EDGE_SLACK..=1.0 + EDGE_SLACK).contains(&u) {
        return f32::INFINITY;
    }
    let q = s.cross(e1);
    let v = ray.direction.dot(q) * inv_det;
    if v < -EDGE_SLACK || u + v > 1.0 + EDGE_SLACK {
        return f32::INFINITY;
    }
    let t = e2.dot(q) * inv_det;
    if t >= ray.tmin && t <= ray.tmax {
        t
    } else {
        f32::INFINITY
    }
}

/// Decide one (texel, image) pair. `masked(pixel)` says whether any pixel the sample would
/// read is excluded by the image's mask.
pub fn classify(
    bvh: &MeshBvh,
    options: &VisibilityOptions,
    texel: &AtlasTexel,
    camera: &Camera,
    light: &Light,
    masked: impl Fn(Vec2) -> bool,
) -> Result<Visible, Rejection> {
    let p = texel.position;
    let n = texel.normal;
    let to_camera = camera.centre - p;
    let w_o = to_camera.normalize();
    let cos_o = n.dot(w_o);
    if cos_o <= options.min_cos_view {
        return Err(Rejection::GrazingView);
    }
    let pc = camera.to_camera(p);
    if pc.z <= 0.0 {
        return Err(Rejection::BehindCamera);
    }
    let pixel = camera.project_camera(pc);
    if !camera.inside(pixel) {
        return Err(Rejection::OutsideImage);
    }
    if masked(pixel) {
        return Err(Rejection::Masked);
    }
    let to_light = light.position - p;
    let light_distance = to_light.length();
    let w_i = to_light / light_distance;
    let cos_i = n.dot(w_i);
    if cos_i <= options.min_cos_light {
        return Err(Rejection::GrazingLight);
    }
    let eps = bvh.epsilon(options);
    if !bvh.segment_clear(p, camera.centre, eps) {
        return Err(Rejection::Occluded);
    }
    if !bvh.segment_clear(p, light.position, eps) {
        return Err(Rejection::Shadowed);
    }
    if options.edge_guard > 0.0 {
        let d = options.edge_guard;
        let probes = [
            Vec2::new(-d, 0.0),
            Vec2::new(d, 0.0),
            Vec2::new(0.0, -d),
            Vec2::new(0.0, d),
        ];
        footprint_check(
            bvh,
            eps,
            camera,
            light,
            p,
            pixel,
            cos_o.max(options.min_cos_view),
            &probes,
        )?;
    }
    Ok(Visible {
        pixel,
        w_i,
        light_distance,
        w_o,
        cos_i,
        cos_o,
    })
}

/// The edge guard: camera rays through `pixel + probe` must hit the surface within the
/// reach of a footprint of that size around `p` (stretched by `1 / cos_o` on the surface,
/// with a margin of 3 for curvature), and the hits must be lit.
#[allow(clippy::too_many_arguments)]
pub fn footprint_check(
    bvh: &MeshBvh,
    eps: f32,
    camera: &Camera,
    light: &Light,
    p: Vec3,
    pixel: Vec2,
    cos_o: f32,
    probes: &[Vec2],
) -> Result<(), Rejection> {
    let footprint = camera.centre.distance(p) / camera.fx.min(camera.fy);
    let longest = probes.iter().map(|o| o.length()).fold(0.0, f32::max);
    let reach = 3.0 * longest * footprint / cos_o;
    for &offset in probes {
        let dir = camera.ray_direction(pixel + offset);
        let Some(hit) = bvh.closest_hit(camera.centre, dir, 0.0, f32::INFINITY) else {
            return Err(Rejection::DepthEdge);
        };
        let q = camera.centre + dir * hit.t;
        if q.distance(p) > reach {
            return Err(Rejection::DepthEdge);
        }
        if !bvh.segment_clear(q, light.position, eps) {
            return Err(Rejection::ShadowEdge);
        }
    }
    Ok(())
}
