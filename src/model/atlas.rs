//! The UV atlas: for every texel centre (SPEC texel convention) the triangle that holds
//! it, the surface point, the interpolated shading normal and a tangent frame.
//!
//! A texel whose centre lies inside no triangle but within [`AtlasOptions::border_reach`]
//! texels of one (chart borders, seams) is assigned to the nearest triangle with its
//! centre clamped onto that triangle, so per-texel outputs have no cracks along seams.

use glam::{Vec2, Vec3};

use crate::model::mesh::Mesh;

/// Marks an atlas cell without surface.
pub const NO_TEXEL: u32 = u32::MAX;

#[derive(Clone, Copy, Debug)]
pub struct AtlasOptions {
    /// How far (in texels) outside every triangle a texel centre may lie and still be
    /// covered by the nearest one. Default 1.0.
    pub border_reach: f32,
}

impl Default for AtlasOptions {
    fn default() -> Self {
        AtlasOptions { border_reach: 1.0 }
    }
}

/// One covered texel: a surface point with its frame.
#[derive(Clone, Copy, Debug)]
pub struct AtlasTexel {
    /// Column i and row j in the atlas (row 0 is the top, v = 1).
    pub column: u32,
    pub row: u32,
    pub triangle: u32,
    /// Barycentric coordinates on `triangle` (after clamping for border texels).
    pub barycentric: [f32; 3],
    pub position: Vec3,
    /// Unit interpolated shading normal.
    pub normal: Vec3,
    /// Unit tangent (along +u, orthogonal to the normal) and bitangent = normal × tangent.
    pub tangent: Vec3,
    pub bitangent: Vec3,
    /// Whether the centre lies inside its triangle (false: a border texel).
    pub inside: bool,
    /// How fast the shading normal turns along the surface here (1/length²,
    /// [`crate::model::footprint::normal_curvature`]): what makes a pixel's footprint a
    /// spread of normals.
    pub curvature: f32,
}

/// All covered texels of a W x H atlas, in row-major order.
#[derive(Clone, Debug)]
pub struct Atlas {
    pub width: u32,
    pub height: u32,
    pub texels: Vec<AtlasTexel>,
    /// W*H entries: index into `texels`, or [`NO_TEXEL`].
    pub index: Vec<u32>,
}

/// The texel centre in UV (SPEC): `u = (i + 0.5) / W`, `v = 1 - (j + 0.5) / H`.
#[inline]
pub fn texel_centre_uv(column: u32, row: u32, width: u32, height: u32) -> Vec2 {
    Vec2::new(
        (column as f32 + 0.5) / width as f32,
        1.0 - (row as f32 + 0.5) / height as f32,
    )
}

/// UV → continuous texel coordinates where texel (i, j) has its centre at (i, j).
#[inline]
fn uv_to_texel_space(uv: Vec2, width: u32, height: u32) -> Vec2 {
    Vec2::new(
        uv.x * width as f32 - 0.5,
        (1.0 - uv.y) * height as f32 - 0.5,
    )
}

impl Atlas {
    /// The texels of the `(2 radius + 1)²` atlas window around texel `t` that are also its
    /// neighbours on the surface: a chart's texels sit beside other charts' texels in the
    /// atlas (a torus's last column beside a sphere's first), and a window that crosses the
    /// gap would carry one object's material onto another. A window texel counts when its
    /// distance in space is at most `1.5 ×` its atlas offset times the texel's own spacing
    /// (the shortest step to a 4-neighbour) and its normal is within 60° of `t`'s.
    pub fn surface_window(&self, t: u32, radius: u32) -> Vec<u32> {
        let (aw, ah) = (self.width as i64, self.height as i64);
        let texel = &self.texels[t as usize];
        let (c, r) = (texel.column as i64, texel.row as i64);
        let at = |x: i64, y: i64| -> Option<u32> {
            if x < 0 || y < 0 || x >= aw || y >= ah {
                return None;
            }
            let u = self.index[(y * aw + x) as usize];
            (u != NO_TEXEL).then_some(u)
        };
        let spacing = [(1, 0), (-1, 0), (0, 1), (0, -1)]
            .iter()
            .filter_map(|&(dx, dy)| at(c + dx, r + dy))
            .map(|u| self.texels[u as usize].position.distance(texel.position))
            .filter(|d| *d > 0.0)
            .fold(f32::INFINITY, f32::min);
        let radius = radius as i64;
        let mut out = Vec::with_capacity(((2 * radius + 1) * (2 * radius + 1)) as usize);
        for y in r - radius..=r + radius {
            for x in c - radius..=c + radius {
                let Some(u) = at(x, y) else { continue };
                if u == t {
                    continue;
                }
                let other = &self.texels[u as usize];
                let offset = (((x - c).pow(2) + (y - r).pow(2)) as f32).sqrt();
                let near = spacing.is_finite()
                    && other.position.distance(texel.position) <= 1.5 * offset * spacing;
                if near && other.normal.dot(texel.normal) >= 0.5 {
                    out.push(u);
                }
            }
        }
        out
    }

    pub fn build(mesh: &Mesh, width: u32, height: u32, options: AtlasOptions) -> Atlas {
        let cells = (width * height) as usize;
        // Per cell: distance (0 inside), triangle and barycentrics of the best candidate.
        let mut best_dist = vec![f32::INFINITY; cells];
        let mut best_tri = vec![NO_TEXEL; cells];
        let mut best_bary = vec![[0.0f32; 3]; cells];
        let reach = options.border_reach.max(0.0);
        for (t, tri) in mesh.triangles.iter().enumerate() {
            let [a, b, c] = tri.map(|i| uv_to_texel_space(mesh.uvs[i as usize], width, height));
            let lo = a.min(b).min(c) - Vec2::splat(reach);
            let hi = a.max(b).max(c) + Vec2::splat(reach);
            let i0 = lo.x.ceil().max(0.0) as u32;
            let j0 = lo.y.ceil().max(0.0) as u32;
            let i1 = (hi.x.floor() as i64).min(width as i64 - 1);
            let j1 = (hi.y.floor() as i64).min(height as i64 - 1);
            if i1 < 0 || j1 < 0 {
                continue;
            }
            for j in j0..=j1 as u32 {
                for i in i0..=i1 as u32 {
                    let p = Vec2::new(i as f32, j as f32);
                    let (bary, dist) = closest_barycentric(p, a, b, c);
                    let cell = (j * width + i) as usize;
                    if dist <= reach && dist < best_dist[cell] {
                        best_dist[cell] = dist;
                        best_tri[cell] = t as u32;
                        best_bary[cell] = bary;
                    }
                }
            }
        }
        let tangents = triangle_tangents(mesh);
        let mut texels = Vec::new();
        let mut index = vec![NO_TEXEL; cells];
        for cell in 0..cells {
            let t = best_tri[cell];
            if t == NO_TEXEL {
                continue;
            }
            let bary = best_bary[cell];
            let tri = mesh.triangles[t as usize];
            let interp = |v: &[Vec3]| {
                v[tri[0] as usize] * bary[0]
                    + v[tri[1] as usize] * bary[1]
                    + v[tri[2] as usize] * bary[2]
            };
            let position = interp(&mesh.positions);
            let [pa, pb, pc] = mesh.corners(t as usize);
            let geometric = (pb - pa).cross(pc - pa).normalize_or_zero();
            let normal = interp(&mesh.normals).try_normalize().unwrap_or(geometric);
            let (tangent, bitangent) = tangent_frame(normal, tangents[t as usize]);
            index[cell] = texels.len() as u32;
            texels.push(AtlasTexel {
                column: cell as u32 % width,
                row: cell as u32 / width,
                triangle: t,
                barycentric: bary,
                position,
                normal,
                tangent,
                bitangent,
                inside: best_dist[cell] == 0.0,
                curvature: crate::model::footprint::normal_curvature(mesh, t as usize, bary),
            });
        }
        Atlas {
            width,
            height,
            texels,
            index,
        }
    }

    /// Number of texels covered although their centre lies outside every triangle.
    pub fn border_texels(&self) -> usize {
        self.texels.iter().filter(|t| !t.inside).count()
    }

    /// Linear cell index (row-major, row 0 at the top) of a covered texel.
    #[inline]
    pub fn cell(&self, texel: &AtlasTexel) -> usize {
        (texel.row * self.width + texel.column) as usize
    }
}

/// Per-triangle dP/du (the direction of +u on the surface); zero when UVs are degenerate.
fn triangle_tangents(mesh: &Mesh) -> Vec<Vec3> {
    mesh.triangles
        .iter()
        .map(|tri| {
            let [p0, p1, p2] = tri.map(|i| mesh.positions[i as usize]);
            let [t0, t1, t2] = tri.map(|i| mesh.uvs[i as usize]);
            let (e1, e2) = (p1 - p0, p2 - p0);
            let (d1, d2) = (t1 - t0, t2 - t0);
            let det = d1.x * d2.y - d2.x * d1.y;
            if det.abs() < 1e-20 {
                Vec3::ZERO
            } else {
                (e1 * d2.y - e2 * d1.y) / det
            }
        })
        .collect()
}

/// Gram–Schmidt the triangle tangent against the shading normal; any perpendicular if
/// the tangent is unusable.
fn tangent_frame(normal: Vec3, dpdu: Vec3) -> (Vec3, Vec3) {
    let t = dpdu - normal * normal.dot(dpdu);
    let tangent = t
        .try_normalize()
        .unwrap_or_else(|| normal.any_orthonormal_vector());
    (tangent, normal.cross(tangent))
}

/// Barycentrics of the point of triangle abc closest to p, and the distance (0 inside).
pub fn closest_barycentric(p: Vec2, a: Vec2, b: Vec2, c: Vec2) -> ([f32; 3], f32) {
    let area = (b - a).perp_dot(c - a);
    if area.abs() > 0.0 {
        let wa = (b - p).perp_dot(c - p) / area;
        let wb = (c - p).perp_dot(a - p) / area;
        let wc = 1.0 - wa - wb;
        // A little slack so centres exactly on shared edges count as inside.
        const EDGE_SLACK: f32 = -1e-6;
        if wa >= EDGE_SLACK && wb >= EDGE_SLACK && wc >= EDGE_SLACK {
            let clamp = [wa.max(0.0), wb.max(0.0), wc.max(0.0)];
            let s = clamp[0] + clamp[1] + clamp[2];
            return (clamp.map(|w| w / s), 0.0);
        }
    }
    // Outside: the nearest point lies on one of the edges.
    let mut best = ([1.0, 0.0, 0.0], f32::INFINITY);
    for (x, y, ix, iy) in [(a, b, 0, 1), (b, c, 1, 2), (c, a, 2, 0)] {
        let e = y - x;
        let len2 = e.length_squared();
        let s = if len2 > 0.0 {
            ((p - x).dot(e) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d = (x + e * s - p).length();
        if d < best.1 {
            let mut bary = [0.0; 3];
            bary[ix] = 1.0 - s;
            bary[iy] = s;
            best = (bary, d);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit quad in the plane z = 0 with UVs equal to xy, split into two triangles.
    fn quad(uv_scale: f32) -> Mesh {
        let positions = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
        ];
        let uvs = positions
            .iter()
            .map(|p| Vec2::new(p.x, p.y) * uv_scale + Vec2::splat((1.0 - uv_scale) / 2.0))
            .collect();
        Mesh {
            normals: vec![Vec3::Z; 4],
            positions,
            uvs,
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            skipped_degenerate: 0,
            normals_from_file: true,
        }
    }

    #[test]
    fn full_square_covers_every_texel_with_the_right_point() {
        let atlas = Atlas::build(&quad(1.0), 8, 4, AtlasOptions::default());
        assert_eq!(atlas.texels.len(), 32);
        assert_eq!(atlas.border_texels(), 0);
        for t in &atlas.texels {
            let uv = texel_centre_uv(t.column, t.row, 8, 4);
            assert!((t.position.x - uv.x).abs() < 1e-6 && (t.position.y - uv.y).abs() < 1e-6);
            assert!((t.normal - Vec3::Z).length() < 1e-6);
            assert!((t.tangent - Vec3::X).length() < 1e-5, "tangent follows +u");
            assert!((t.bitangent - Vec3::Y).length() < 1e-5);
        }
        // Row 0 is the top: v close to 1.
        let top = &atlas.texels[atlas.index[0] as usize];
        assert!(top.position.y > 0.8);
    }

    #[test]
    fn border_texels_within_reach_are_covered_and_clamped() {
        // The quad covers UV [0.25, 0.75]² minus a sliver: shrink so centres fall just outside.
        let mesh = quad(0.49);
        let atlas = Atlas::build(&mesh, 16, 16, AtlasOptions::default());
        let strict = Atlas::build(&mesh, 16, 16, AtlasOptions { border_reach: 0.0 });
        assert!(atlas.texels.len() > strict.texels.len());
        assert!(atlas.border_texels() > 0);
        for t in atlas.texels.iter().filter(|t| !t.inside) {
            // Clamped onto the surface: inside the unit quad.
            assert!(t.position.x >= -1e-6 && t.position.x <= 1.0 + 1e-6);
            assert!(t.position.y >= -1e-6 && t.position.y <= 1.0 + 1e-6);
        }
        // Nothing beyond one texel of the chart.
        let far = atlas
            .texels
            .iter()
            .filter(|t| t.column == 0 || t.column == 15)
            .count();
        assert_eq!(far, 0);
    }

    #[test]
    fn the_surface_window_stays_on_its_chart() {
        // Two charts side by side in UV (u < 0.5 and u > 0.5) whose surfaces lie a metre
        // apart: the atlas window of a texel at the seam reaches across, the surface
        // window must not.
        let positions = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(0.5, 0.0, 0.0),
            Vec3::new(0.5, 1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.5, 0.0, 1.0),
            Vec3::new(1.0, 0.0, 1.0),
            Vec3::new(1.0, 1.0, 1.0),
            Vec3::new(0.5, 1.0, 1.0),
        ];
        let uvs = positions.iter().map(|p| Vec2::new(p.x, p.y)).collect();
        let mesh = Mesh {
            normals: vec![Vec3::Z; 8],
            positions,
            uvs,
            triangles: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]],
            skipped_degenerate: 0,
            normals_from_file: true,
        };
        let atlas = Atlas::build(&mesh, 16, 16, AtlasOptions { border_reach: 0.0 });
        let at = |c: u32, r: u32| atlas.index[(r * 16 + c) as usize];
        let seam = at(7, 8);
        let window = atlas.surface_window(seam, 2);
        assert_eq!(window.len(), 5 * 3 - 1, "the 3 columns of its own chart");
        for u in &window {
            assert!(atlas.texels[*u as usize].column <= 7);
        }
        // Inside a chart the whole window counts.
        assert_eq!(atlas.surface_window(at(3, 8), 2).len(), 24);
    }
}
