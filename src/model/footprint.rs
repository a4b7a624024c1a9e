//! A pixel's footprint on the surface, as the spread of shading normals it averages over
//! (`SampleGeometry::spread`): the CPU reference of `footprint_spread` in
//! shaders/resample_image.wgsl.
//!
//! A photograph's pixel integrates the radiance of the patch of surface it sees, and a
//! resampled sample is a bilinear read of such pixels. Over that patch the shading normal
//! turns (the surface is curved), so a sharp lobe is seen blurred: fitted as if it were
//! the sample of one point, its exponent comes out low (`n' ≈ n / (1 + n s)`). The models
//! predict each sample as the BRDF averaged over its footprint's normal spread instead.
//!
//! The spread is the per-axis variance of the normal over the footprint, from the two
//! factors that make it: how fast the normal turns along the surface (the mesh's
//! [`normal_curvature`], the isotropic mean over directions) and how large the footprint
//! is on the surface ([`normal_spread`]: the pixel's square, variance 1/12 px² per axis,
//! plus the bilinear read's `t (1 − t)`, mapped onto the tangent plane through the
//! pinhole; a lens's distortion changes the footprint's size by its few percent and is
//! left out). Flat facets (a flat-shaded mesh) have no spread.

use glam::{Vec2, Vec3};

use crate::model::camera::Camera;
use crate::model::mesh::Mesh;

/// The mean square rate (1/length²) at which the unit interpolated shading normal turns
/// per unit length along the surface of `triangle`, at barycentric `bary`: half the sum
/// over two orthonormal directions of the triangle's plane of `|dN/dx|²`.
pub fn normal_curvature(mesh: &Mesh, triangle: usize, bary: [f32; 3]) -> f32 {
    let [i0, i1, i2] = mesh.triangles[triangle].map(|i| i as usize);
    let (p0, p1, p2) = (mesh.positions[i0], mesh.positions[i1], mesh.positions[i2]);
    let (n0, n1, n2) = (mesh.normals[i0], mesh.normals[i1], mesh.normals[i2]);
    let (e1, e2) = (p1 - p0, p2 - p0);
    let unnormalised = n0 * bary[0] + n1 * bary[1] + n2 * bary[2];
    let length = unnormalised.length();
    let face = e1.cross(e2);
    if length < 1e-6 || face.length_squared() < 1e-30 || e1.length_squared() < 1e-30 {
        return 0.0;
    }
    let normal = unnormalised / length;
    // An orthonormal basis of the plane, each written as a e1 + b e2 (2x2 Gram solve).
    let u1 = e1.normalize();
    let u2 = face.normalize().cross(u1);
    let (g11, g12, g22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let det = g11 * g22 - g12 * g12;
    if det.abs() < 1e-30 {
        return 0.0;
    }
    let turn = |u: Vec3| {
        let (r1, r2) = (u.dot(e1), u.dot(e2));
        let a = (g22 * r1 - g12 * r2) / det;
        let b = (g11 * r2 - g12 * r1) / det;
        let d = (n1 - n0) * a + (n2 - n0) * b;
        // The unit normal's derivative: the part across the normal, over the length.
        (d - normal * normal.dot(d)) / length
    };
    0.5 * (turn(u1).length_squared() + turn(u2).length_squared())
}

/// Per-axis variance (px²) of the pixel area a bilinear read at `pixel` averages: the
/// square pixel's 1/12 plus the read's `t (1 − t)` (pixel centres at +0.5).
#[inline]
pub fn pixel_variance(pixel: Vec2) -> Vec2 {
    let t = (pixel - Vec2::splat(0.5)).fract_gl();
    Vec2::splat(1.0 / 12.0) + t * (Vec2::ONE - t)
}

/// The footprint's normal spread (rad², per axis) of a sample read at `pixel` of `camera`
/// from the surface point `position` with unit normal `normal` and [`normal_curvature`]
/// `curvature`.
pub fn normal_spread(
    camera: &Camera,
    position: Vec3,
    normal: Vec3,
    pixel: Vec2,
    curvature: f32,
) -> f32 {
    if curvature <= 0.0 {
        return 0.0;
    }
    let m = camera.world_to_camera;
    let z = m.transform_point3(position).z;
    // The camera's x and y axes in the world (rows of the rotation), and the ray through
    // the point scaled to unit depth.
    let ex = Vec3::new(m.x_axis.x, m.y_axis.x, m.z_axis.x);
    let ey = Vec3::new(m.x_axis.y, m.y_axis.y, m.z_axis.y);
    let ray = (position - camera.centre) / z;
    let along = normal.dot(ray);
    if z <= 0.0 || along.abs() < 1e-6 {
        return 0.0;
    }
    // A pixel step moves the ray by e/f at unit depth; where it meets the tangent plane:
    // dP = (z / f) (e − (N·e)/(N·r) r).
    let du = (ex - ray * (normal.dot(ex) / along)) * (z / camera.fx);
    let dv = (ey - ray * (normal.dot(ey) / along)) * (z / camera.fy);
    let var = pixel_variance(pixel);
    0.5 * curvature * (var.x * du.length_squared() + var.y * dv.length_squared())
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Mat4, Vec2};

    /// A sphere of radius R turns its normal at 1/R everywhere: curvature 1/R².
    #[test]
    fn a_sphere_s_curvature_is_one_over_r_squared() {
        let r = 0.5f32;
        // One small triangle of the sphere, with its true normals.
        let dirs = [
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(0.05, 0.0, 1.0).normalize(),
            Vec3::new(0.0, 0.05, 1.0).normalize(),
        ];
        let mut mesh = Mesh {
            positions: dirs.iter().map(|d| *d * r).collect(),
            normals: dirs.to_vec(),
            uvs: vec![Vec2::ZERO; 3],
            triangles: vec![[0, 1, 2]],
            skipped_degenerate: 0,
            normals_from_file: true,
        };
        let k = normal_curvature(&mesh, 0, [1.0 / 3.0; 3]);
        assert!((k - 1.0 / (r * r)).abs() < 0.02 / (r * r), "{k}");
        // Flat shading: no turn.
        mesh.normals = vec![Vec3::Z; 3];
        assert!(normal_curvature(&mesh, 0, [1.0 / 3.0; 3]).abs() < 1e-9);
    }

    /// Facing the camera at depth z, a pixel covers z/f on the surface: the spread is
    /// curvature · (z/f)² · the pixel variance.
    #[test]
    fn spread_of_a_facing_point() {
        let camera = Camera {
            id: "c".into(),
            width: 100,
            height: 100,
            fx: 200.0,
            fy: 200.0,
            cx: 50.0,
            cy: 50.0,
            world_to_camera: Mat4::IDENTITY,
            centre: Vec3::ZERO,
            lens: None,
        };
        let p = Vec3::new(0.0, 0.0, 2.0);
        // A pixel centre: only the square's 1/12.
        let s = normal_spread(&camera, p, -Vec3::Z, Vec2::new(50.5, 50.5), 4.0);
        let expected = 4.0 * (2.0f32 / 200.0).powi(2) / 12.0;
        assert!((s - expected).abs() < 1e-3 * expected, "{s} {expected}");
        // Between four pixels the read adds 1/4 per axis.
        let s = normal_spread(&camera, p, -Vec3::Z, Vec2::new(51.0, 51.0), 4.0);
        let expected = 4.0 * (2.0f32 / 200.0).powi(2) * (1.0 / 12.0 + 0.25);
        assert!((s - expected).abs() < 1e-3 * expected, "{s} {expected}");
        // A slanted surface stretches the footprint along the slant by 1/cos.
        let n = Vec3::new(0.6, 0.0, -0.8);
        let s = normal_spread(&camera, p, n, Vec2::new(50.5, 50.5), 4.0);
        let expected = 0.5 * 4.0 * (2.0f32 / 200.0).powi(2) / 12.0 * (1.0 / 0.64 + 1.0);
        assert!((s - expected).abs() < 1e-3 * expected, "{s} {expected}");
    }
}
