//! Height from the fitted normals, and the surface it describes.
//!
//! The normal fit gives per-texel normals of a surface the mesh only approximates. Where
//! the real surface has relief, its height `h` along the mesh normal is what the normals
//! integrate to: between two neighbouring texels `i`, `j` of one chart (positions `p`,
//! mesh normals `N`, fitted normals `n`) the surface `p + h N` is perpendicular to the
//! fitted normal, `(p_j - p_i + (h_j - h_i) N) · n = 0`. [`integrate_heights`] solves
//! these equations in least squares over the atlas (a screened Poisson problem: a small
//! pull of every height towards 0 keeps the mesh right at scales of many texels, where
//! the normals say nothing reliable). [`displaced_mesh`] turns the heights into a mesh fine
//! enough to carry them, for the fit's visibility and resampling to see the relief
//! (parallax, self-shadowing and masking).

use glam::{Vec2, Vec3};

use crate::model::atlas::Atlas;
use crate::model::mesh::Mesh;
use crate::model::visibility::MeshBvh;

/// Options of [`integrate_heights`].
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct HeightOptions {
    /// Weight of the pull of each height towards 0, relative to one neighbour equation:
    /// heights settle to 0 over about `1 / sqrt(screening)` texels. Default 1e-3 (about
    /// 30 texels).
    pub screening: f64,
    /// Conjugate-gradient iterations at most; default 4000.
    pub max_iterations: usize,
    /// Stop when the residual norm falls below this fraction of the right-hand side's;
    /// default 1e-6.
    pub tolerance: f64,
}

impl Default for HeightOptions {
    fn default() -> Self {
        HeightOptions {
            screening: 1e-3,
            max_iterations: 4000,
            tolerance: 1e-6,
        }
    }
}

/// What [`integrate_heights`] found.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct HeightReport {
    /// Neighbour equations used (pairs of texels of one chart).
    pub equations: usize,
    pub iterations: usize,
    /// Root mean square and largest magnitude of the heights, scene units.
    pub rms: f64,
    pub max_abs: f64,
    /// Seconds of the pass this height belongs to (integration, resampling, refit); set
    /// by the caller.
    pub seconds: f64,
}

/// Per texel of `atlas`: the height along its mesh normal that the unit `normals` (one
/// per texel, object coordinates) integrate to. See the module documentation.
pub fn integrate_heights(
    atlas: &Atlas,
    normals: &[Vec3],
    options: &HeightOptions,
) -> (Vec<f32>, HeightReport) {
    let n = atlas.texels.len();
    let (w, h) = (atlas.width as usize, atlas.height as usize);
    let mut texel_at = vec![u32::MAX; w * h];
    for (t, texel) in atlas.texels.iter().enumerate() {
        texel_at[atlas.cell(texel)] = t as u32;
    }
    // Neighbours across the atlas grid that are neighbours on the surface too: not farther
    // apart than four times the median neighbour distance (a chart border or a seam puts
    // unrelated points side by side in the atlas).
    let mut pairs = Vec::new();
    for texel in &atlas.texels {
        let i = texel_at[atlas.cell(texel)];
        let (c, r) = (texel.column as usize, texel.row as usize);
        for (dc, dr) in [(1, 0), (0, 1)] {
            let (c2, r2) = (c + dc, r + dr);
            if c2 < w && r2 < h {
                let j = texel_at[r2 * w + c2];
                if j != u32::MAX {
                    pairs.push((i, j));
                }
            }
        }
    }
    let distance = |&(i, j): &(u32, u32)| {
        atlas.texels[i as usize]
            .position
            .distance(atlas.texels[j as usize].position)
    };
    let mut d: Vec<f32> = pairs.iter().map(distance).collect();
    let median = if d.is_empty() {
        0.0
    } else {
        let m = d.len() / 2;
        *d.select_nth_unstable_by(m, f32::total_cmp).1
    };
    // One equation per pair: h_j - h_i = g.
    let mut edges: Vec<(u32, u32, f64)> = Vec::with_capacity(pairs.len());
    for &(i, j) in &pairs {
        if distance(&(i, j)) > 4.0 * median {
            continue;
        }
        let (a, b) = (&atlas.texels[i as usize], &atlas.texels[j as usize]);
        let m = (normals[i as usize] + normals[j as usize]).normalize_or_zero();
        let base = (a.normal + b.normal).normalize_or_zero();
        let denom = base.dot(m);
        // A fitted normal more than 60° from the mesh normal says nothing usable here.
        if denom < 0.5 {
            continue;
        }
        let g = -((b.position - a.position).dot(m) / denom) as f64;
        if g.is_finite() {
            edges.push((i, j, g));
        }
    }
    // Normal equations (L + s I) h = rhs, L the graph Laplacian of the edges.
    let s = options.screening.max(0.0);
    let mut degree = vec![s; n];
    let mut rhs = vec![0.0f64; n];
    for &(i, j, g) in &edges {
        degree[i as usize] += 1.0;
        degree[j as usize] += 1.0;
        rhs[j as usize] += g;
        rhs[i as usize] -= g;
    }
    let apply = |x: &[f64], out: &mut [f64]| {
        for (o, (x, d)) in out.iter_mut().zip(x.iter().zip(&degree)) {
            *o = d * x;
        }
        for &(i, j, _) in &edges {
            let (i, j) = (i as usize, j as usize);
            out[i] -= x[j];
            out[j] -= x[i];
        }
    };
    // Jacobi-preconditioned conjugate gradients; an isolated texel (degree 0 without
    // screening) keeps height 0.
    let inv_diag: Vec<f64> = degree
        .iter()
        .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
        .collect();
    let mut x = vec![0.0f64; n];
    let mut r = rhs.clone();
    let mut z: Vec<f64> = r.iter().zip(&inv_diag).map(|(r, m)| r * m).collect();
    let mut p = z.clone();
    let mut ap = vec![0.0f64; n];
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(a, b)| a * b).sum::<f64>();
    let rhs_norm = dot(&rhs, &rhs).sqrt();
    let mut rz = dot(&r, &z);
    let mut iterations = 0;
    while iterations < options.max_iterations && rhs_norm > 0.0 {
        if dot(&r, &r).sqrt() <= options.tolerance * rhs_norm {
            break;
        }
        apply(&p, &mut ap);
        let pap = dot(&p, &ap);
        if pap <= 0.0 || !pap.is_finite() {
            break;
        }
        let alpha = rz / pap;
        for k in 0..n {
            x[k] += alpha * p[k];
            r[k] -= alpha * ap[k];
        }
        for k in 0..n {
            z[k] = r[k] * inv_diag[k];
        }
        let rz_next = dot(&r, &z);
        let beta = rz_next / rz;
        rz = rz_next;
        for k in 0..n {
            p[k] = z[k] + beta * p[k];
        }
        iterations += 1;
    }
    let heights: Vec<f32> = x
        .iter()
        .map(|&v| if v.is_finite() { v as f32 } else { 0.0 })
        .collect();
    let report = HeightReport {
        equations: edges.len(),
        iterations,
        rms: (heights.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / n.max(1) as f64).sqrt(),
        max_abs: heights.iter().fold(0.0f64, |m, &v| m.max(v.abs() as f64)),
        seconds: 0.0,
    };
    (heights, report)
}

/// The heights per atlas cell (`width * height`, 0 where no texel), sampled bilinearly
/// at `uv` from the texels around it (cells without a texel left out).
fn sample_height(atlas: &Atlas, cells: &[f32], covered: &[bool], uv: Vec2) -> f32 {
    let (w, h) = (atlas.width as usize, atlas.height as usize);
    // Texel centres sit at ((c + 0.5) / w, 1 - (r + 0.5) / h).
    let x = uv.x * w as f32 - 0.5;
    let y = (1.0 - uv.y) * h as f32 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let mut sum = 0.0;
    let mut weight = 0.0;
    for (dx, dy, wt) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        let (c, r) = (x0 as i64 + dx, y0 as i64 + dy);
        if c < 0 || r < 0 || c >= w as i64 || r >= h as i64 {
            continue;
        }
        let cell = r as usize * w + c as usize;
        if covered[cell] && wt > 0.0 {
            sum += wt * cells[cell];
            weight += wt;
        }
    }
    if weight > 0.0 {
        sum / weight
    } else {
        0.0
    }
}

/// The mesh displaced by per-texel `heights` along its normals: every triangle split into
/// a grid of about one texel per step (so the relief the atlas holds is not lost between
/// the mesh's vertices), each new vertex moved by the bilinearly sampled height.
pub fn displaced_mesh(mesh: &Mesh, atlas: &Atlas, heights: &[f32]) -> Mesh {
    let (w, h) = (atlas.width as usize, atlas.height as usize);
    let mut cells = vec![0.0f32; w * h];
    let mut covered = vec![false; w * h];
    for (t, texel) in atlas.texels.iter().enumerate() {
        cells[atlas.cell(texel)] = heights[t];
        covered[atlas.cell(texel)] = true;
    }
    let size = Vec2::new(w as f32, h as f32);
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    let mut triangles = Vec::new();
    for tri in &mesh.triangles {
        let [p0, p1, p2] = tri.map(|i| mesh.positions[i as usize]);
        let [n0, n1, n2] = tri.map(|i| mesh.normals[i as usize]);
        let [t0, t1, t2] = tri.map(|i| mesh.uvs[i as usize]);
        let longest = [(t1 - t0) * size, (t2 - t1) * size, (t0 - t2) * size]
            .iter()
            .map(|e| e.length())
            .fold(0.0f32, f32::max);
        // At most 32 steps a side: 1024 triangles for one of the mesh's.
        let m = (longest.ceil() as usize).clamp(1, 32);
        let base = positions.len() as u32;
        let index = |i: usize, j: usize| base + (i * (2 * m + 3 - i) / 2 + j) as u32;
        for i in 0..=m {
            for j in 0..=m - i {
                let (b1, b2) = (i as f32 / m as f32, j as f32 / m as f32);
                let b0 = 1.0 - b1 - b2;
                let p = p0 * b0 + p1 * b1 + p2 * b2;
                let nn = (n0 * b0 + n1 * b1 + n2 * b2).normalize_or_zero();
                let uv = t0 * b0 + t1 * b1 + t2 * b2;
                positions.push(p + nn * sample_height(atlas, &cells, &covered, uv));
                uvs.push(uv);
            }
        }
        for i in 0..m {
            for j in 0..m - i {
                triangles.push([index(i, j), index(i + 1, j), index(i, j + 1)]);
                if j + 1 < m - i {
                    triangles.push([index(i + 1, j), index(i + 1, j + 1), index(i, j + 1)]);
                }
            }
        }
    }
    let mut out = Mesh {
        positions,
        normals: Vec::new(),
        uvs,
        triangles,
        skipped_degenerate: 0,
        normals_from_file: false,
    };
    out.normals = out.area_weighted_normals();
    out
}

/// Where the line through `p` along the unit `n` meets the surface of `mesh` (in `bvh`)
/// nearest `p`, within `reach` either way: the signed distance along `n` and the mesh's
/// interpolated normal there. None where it misses.
pub fn surface_along_normal(
    mesh: &Mesh,
    bvh: &MeshBvh,
    p: Vec3,
    n: Vec3,
    reach: f32,
) -> Option<(f32, Vec3)> {
    let normal_at = |t: f32, triangle: u32| {
        let q = p + n * t;
        let tri = mesh.triangles[triangle as usize];
        let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
        let w = barycentric(q, a, b, c);
        let m = mesh.normals[tri[0] as usize] * w[0]
            + mesh.normals[tri[1] as usize] * w[1]
            + mesh.normals[tri[2] as usize] * w[2];
        (t, m.normalize_or_zero())
    };
    // A line exactly through a shared edge can slip between its two triangles; a second
    // try a hair to the side finds the surface.
    let side = n.any_orthonormal_vector() * (1e-6 * bvh.diagonal);
    for origin in [p, p + side] {
        let up = bvh
            .closest_hit(origin, n, 0.0, reach)
            .map(|h| normal_at(h.t, h.triangle));
        let down = bvh
            .closest_hit(origin, -n, 0.0, reach)
            .map(|h| normal_at(-h.t, h.triangle));
        let nearest = match (up, down) {
            (Some(u), Some(d)) => Some(if u.0 <= -d.0 { u } else { d }),
            (u, d) => u.or(d),
        };
        if nearest.is_some() {
            return nearest;
        }
    }
    None
}

/// Barycentric coordinates of `p` (projected on the plane of `abc`).
fn barycentric(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> [f32; 3] {
    let (v0, v1, v2) = (b - a, c - a, p - a);
    let (d00, d01, d11) = (v0.dot(v0), v0.dot(v1), v1.dot(v1));
    let (d20, d21) = (v2.dot(v0), v2.dot(v1));
    let denom = d00 * d11 - d01 * d01;
    if denom.abs() < f32::MIN_POSITIVE {
        return [1.0, 0.0, 0.0];
    }
    let v = (d11 * d20 - d01 * d21) / denom;
    let w = (d00 * d21 - d01 * d20) / denom;
    [1.0 - v - w, v, w]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::atlas::AtlasOptions;

    /// The square's frame: turned out of the axes (the BVH can miss rays along an axis,
    /// whose inverse direction has infinities).
    fn turn() -> glam::Quat {
        glam::Quat::from_rotation_x(0.2) * glam::Quat::from_rotation_z(0.3)
    }

    /// A flat unit square (turned by [`turn`]) of one triangle pair.
    fn plane() -> Mesh {
        let mut mesh = Mesh {
            positions: [
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(1.0, 1.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
            ]
            .map(|p| turn() * p)
            .to_vec(),
            normals: Vec::new(),
            uvs: vec![
                Vec2::new(0.0, 0.0),
                Vec2::new(1.0, 0.0),
                Vec2::new(1.0, 1.0),
                Vec2::new(0.0, 1.0),
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            skipped_degenerate: 0,
            normals_from_file: false,
        };
        mesh.normals = mesh.area_weighted_normals();
        mesh
    }

    fn bump(p: Vec3) -> f32 {
        let p = turn().inverse() * p;
        0.01 * (6.0 * p.x).sin() * (5.0 * p.y + 0.3).cos()
    }

    fn bump_normal(p: Vec3) -> Vec3 {
        let p = turn().inverse() * p;
        let gx = 0.06 * (6.0 * p.x).cos() * (5.0 * p.y + 0.3).cos();
        let gy = -0.05 * (6.0 * p.x).sin() * (5.0 * p.y + 0.3).sin();
        turn() * Vec3::new(-gx, -gy, 1.0).normalize()
    }

    #[test]
    fn normals_of_a_height_field_integrate_back_to_it() {
        let mesh = plane();
        let atlas = Atlas::build(&mesh, 64, 64, AtlasOptions::default());
        let normals: Vec<Vec3> = atlas
            .texels
            .iter()
            .map(|t| bump_normal(t.position))
            .collect();
        let options = HeightOptions {
            screening: 1e-6,
            ..HeightOptions::default()
        };
        let (h, report) = integrate_heights(&atlas, &normals, &options);
        assert!(report.equations > 7000, "{report:?}");
        // Up to a constant (the screening hardly pins it on this small patch).
        let truth: Vec<f32> = atlas.texels.iter().map(|t| bump(t.position)).collect();
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        let (mh, mt) = (mean(&h), mean(&truth));
        let rms = |f: &dyn Fn(usize) -> f32| {
            ((0..h.len()).map(|i| f(i).powi(2)).sum::<f32>() / h.len() as f32).sqrt()
        };
        let err = rms(&|i| (h[i] - mh) - (truth[i] - mt));
        let size = rms(&|i| truth[i] - mt);
        assert!(err < 0.02 * size, "height error {err} of {size}");
        // Mesh normals integrate to a flat zero.
        let flat: Vec<Vec3> = atlas.texels.iter().map(|t| t.normal).collect();
        let (h0, _) = integrate_heights(&atlas, &flat, &HeightOptions::default());
        assert!(h0.iter().all(|v| v.abs() < 1e-6));
    }

    #[test]
    fn the_displaced_mesh_carries_the_heights() {
        let mesh = plane();
        let atlas = Atlas::build(&mesh, 30, 30, AtlasOptions::default());
        let heights: Vec<f32> = atlas.texels.iter().map(|t| bump(t.position)).collect();
        let fine = displaced_mesh(&mesh, &atlas, &heights);
        assert!(
            fine.triangles.len() >= 2 * 30 * 30,
            "{}",
            fine.triangles.len()
        );
        let bvh = MeshBvh::build(&fine);
        // Inside the square: texels on its rim lie on the mesh's open border.
        let inside = |p: Vec3| {
            let p = turn().inverse() * p;
            (0.02..0.98).contains(&p.x) && (0.02..0.98).contains(&p.y)
        };
        let (mut worst, mut tried, mut missed) = (0.0f32, 0, 0);
        for texel in atlas.texels.iter().filter(|t| inside(t.position)) {
            tried += 1;
            let Some((t, n)) = surface_along_normal(&fine, &bvh, texel.position, texel.normal, 0.1)
            else {
                missed += 1;
                continue;
            };
            worst = worst.max((t - bump(texel.position)).abs());
            assert!(n.dot(turn() * Vec3::Z) > 0.9);
        }
        // The BVH misses a few of these rays although the mesh is watertight (an open
        // finding); prepare_relief keeps the texel's own height there.
        assert!(missed * 50 < tried, "{missed} of {tried} missed");
        // Bilinear between texel centres of a 0.01 bump at 1/30 spacing.
        assert!(worst < 1e-3, "worst {worst}");
    }
}
