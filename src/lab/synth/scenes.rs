//! Procedural scenes with clean UV atlases, and how materials are laid out on them.

use glam::{Vec2, Vec3};

use crate::model::lafortune::{Lafortune, Lobe};
use crate::model::mesh::Mesh;

/// Which procedural object to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// A closed sphere with smooth low-frequency bumps; latitude–longitude atlas.
    Bumpy,
    /// A torus: strong self-shadowing and self-occlusion on its inner side; (φ, θ) atlas.
    Torus,
    /// The bumpy sphere's mesh, photographed with fine detail it lacks: small bumps,
    /// grooves and an engraving (the shading normals of a height field on the surface).
    Engraved,
    /// The bumpy sphere with four large, low-frequency lobes in unrelated directions: an
    /// outline that pins the camera pose from every side (silhouette registration of a
    /// near-sphere or a torus about its axis is ill-posed); same atlas and materials.
    Lumpy,
    /// The bumpy sphere with real relief: the photographs are rendered from a fine mesh
    /// displaced along the surface normal by a height field ([`Relief`]: bumps and
    /// grooves), so they carry parallax, self-shadowing and masking; scan.json gives the
    /// smooth base mesh. `ground_truth/` has the displaced surface's normals and heights.
    Displaced,
}

impl SceneKind {
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Bumpy => "bumpy",
            SceneKind::Torus => "torus",
            SceneKind::Engraved => "engraved",
            SceneKind::Lumpy => "lumpy",
            SceneKind::Displaced => "displaced",
        }
    }
}

/// Radius of the bumpy sphere in direction `d` (unit).
fn bumpy_radius(d: Vec3) -> f32 {
    1.0 + 0.05 * ((4.0 * d.x + 0.3).sin() * (3.0 * d.y + 1.1).sin())
        + 0.04 * ((5.0 * d.z + 2.0).sin() * (2.0 * d.x).cos())
}

/// The lumpy scene's lobes: (direction, height, width). A lobe adds
/// `height * exp((d·c - 1) / width)` to the bumpy radius: smooth, radial (the mesh stays
/// star-shaped, so the latitude–longitude atlas stays clean), and no two lobes are
/// opposite or coplanar with the centre, so no rotation maps the outline onto itself.
const LUMPS: [([f32; 3], f32, f32); 4] = [
    ([0.8, 0.35, 0.5], 0.30, 0.12),
    ([-0.6, -0.55, 0.45], 0.22, 0.10),
    ([0.15, 0.75, -0.65], 0.18, 0.08),
    ([-0.35, -0.15, -0.9], 0.12, 0.15),
];

/// Radius of the lumpy object in direction `d` (unit).
fn lumpy_radius(d: Vec3) -> f32 {
    bumpy_radius(d)
        + LUMPS
            .iter()
            .map(|(c, h, w)| h * ((d.dot(Vec3::from_array(*c).normalize()) - 1.0) / w).exp())
            .sum::<f32>()
}

/// Build a grid mesh where `position(i, j)` is evaluated once per distinct grid point
/// (`wrap_j`: column `nj` repeats column 0, so seam vertices are bit-identical).
fn finish(mut mesh: Mesh) -> Mesh {
    mesh.normals = mesh.area_weighted_normals();
    mesh
}

/// Latitude–longitude sphere with bumps. Pole rows are triangle fans whose pole vertex
/// sits at the middle of each column, so no triangle is degenerate in 3D or in UV.
pub fn bumpy_sphere(n_lon: usize, n_lat: usize) -> Mesh {
    radial_sphere(n_lon, n_lat, bumpy_radius)
}

/// The `lumpy` scene: [`bumpy_sphere`]'s grid and atlas with [`LUMPS`] added.
pub fn lumpy_sphere(n_lon: usize, n_lat: usize) -> Mesh {
    radial_sphere(n_lon, n_lat, lumpy_radius)
}

/// A latitude–longitude sphere whose radius in direction `d` is `radius(d)`.
fn radial_sphere(n_lon: usize, n_lat: usize, radius: impl Fn(Vec3) -> f32) -> Mesh {
    let dir = |lat: usize, lon: usize| {
        let theta = std::f32::consts::PI * lat as f32 / n_lat as f32;
        let phi = 2.0 * std::f32::consts::PI * (lon % n_lon) as f32 / n_lon as f32;
        Vec3::new(
            theta.sin() * phi.cos(),
            theta.cos(),
            -theta.sin() * phi.sin(),
        )
    };
    let point = |lat: usize, lon: usize| {
        let d = dir(lat, lon);
        d * radius(d)
    };
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    // Ring vertices for lat 1..n_lat-1, lon 0..=n_lon (the last column duplicates column 0).
    let ring = |lat: usize, lon: usize| ((lat - 1) * (n_lon + 1) + lon) as u32;
    for lat in 1..n_lat {
        for lon in 0..=n_lon {
            positions.push(point(lat, lon));
            uvs.push(Vec2::new(
                lon as f32 / n_lon as f32,
                1.0 - lat as f32 / n_lat as f32,
            ));
        }
    }
    let mut triangles = Vec::new();
    for lat in 1..n_lat - 1 {
        for lon in 0..n_lon {
            let (a, b) = (ring(lat, lon), ring(lat, lon + 1));
            let (c, d) = (ring(lat + 1, lon), ring(lat + 1, lon + 1));
            // Outward-facing (counter-clockwise seen from outside).
            triangles.push([a, c, d]);
            triangles.push([a, d, b]);
        }
    }
    let north = point(0, 0);
    let south = point(n_lat, 0);
    for lon in 0..n_lon {
        let u = (lon as f32 + 0.5) / n_lon as f32;
        let n = positions.len() as u32;
        positions.push(north);
        uvs.push(Vec2::new(u, 1.0));
        triangles.push([n, ring(1, lon), ring(1, lon + 1)]);
        let s = positions.len() as u32;
        positions.push(south);
        uvs.push(Vec2::new(u, 0.0));
        triangles.push([s, ring(n_lat - 1, lon + 1), ring(n_lat - 1, lon)]);
    }
    finish(Mesh {
        normals: Vec::new(),
        positions,
        uvs,
        triangles,
        skipped_degenerate: 0,
        normals_from_file: true,
    })
}

pub const TORUS_MAJOR: f32 = 0.72;

pub const TORUS_MINOR: f32 = 0.32;

/// Torus around the y axis; u runs around the ring, v around the tube.
pub fn torus(n_u: usize, n_v: usize) -> Mesh {
    let point = |i: usize, j: usize| {
        let phi = 2.0 * std::f32::consts::PI * (i % n_u) as f32 / n_u as f32;
        let theta = 2.0 * std::f32::consts::PI * (j % n_v) as f32 / n_v as f32;
        let rho = TORUS_MAJOR + TORUS_MINOR * theta.cos();
        Vec3::new(rho * phi.cos(), TORUS_MINOR * theta.sin(), -rho * phi.sin())
    };
    let idx = |i: usize, j: usize| (j * (n_u + 1) + i) as u32;
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    for j in 0..=n_v {
        for i in 0..=n_u {
            positions.push(point(i, j));
            uvs.push(Vec2::new(
                i as f32 / n_u as f32,
                1.0 - j as f32 / n_v as f32,
            ));
        }
    }
    let mut triangles = Vec::new();
    for j in 0..n_v {
        for i in 0..n_u {
            let (a, b) = (idx(i, j), idx(i + 1, j));
            let (c, d) = (idx(i, j + 1), idx(i + 1, j + 1));
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
    }
    let mut mesh = finish(Mesh {
        normals: Vec::new(),
        positions,
        uvs,
        triangles,
        skipped_degenerate: 0,
        normals_from_file: true,
    });
    // Orientation check: normals must point away from the tube's centre circle.
    let p = mesh.positions[0];
    let centre = Vec3::new(p.x, 0.0, p.z).normalize() * TORUS_MAJOR;
    if mesh.normals[0].dot(p - centre) < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
        mesh.normals = mesh.area_weighted_normals();
    }
    mesh
}

/// The three basis materials of every synthetic scene.
pub fn basis_materials() -> Vec<Lafortune> {
    vec![
        // Diffuse-dominant, one broad lobe.
        Lafortune {
            ggx: None,
            rho_d: [0.70, 0.52, 0.36],
            lobes: vec![Lobe {
                cxy: [-0.58, -0.56, -0.54],
                cz: [0.60, 0.58, 0.56],
                n: [4.0, 4.0, 4.0],
            }],
        },
        // Shiny blue plastic: exponent 60.
        Lafortune {
            ggx: None,
            rho_d: [0.10, 0.18, 0.45],
            lobes: vec![Lobe {
                cxy: [-1.02, -1.02, -1.02],
                cz: [1.02, 1.02, 1.02],
                n: [60.0, 60.0, 60.0],
            }],
        },
        // Metal-like (gold): weak diffuse, coloured off-specular lobe.
        Lafortune {
            ggx: None,
            rho_d: [0.06, 0.05, 0.035],
            lobes: vec![Lobe {
                cxy: [-1.04, -1.03, -1.012],
                cz: [1.00, 0.99, 0.975],
                n: [18.0, 18.0, 18.0],
            }],
        },
    ]
}

/// Materials in patches: each seed point owns a Voronoi cell (3D distance) of one
/// material, and across the border of two materials their weights blend smoothly over
/// a band of `band` scene units.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct MaterialLayout {
    pub materials: Vec<Lafortune>,
    pub seeds: Vec<([f32; 3], usize)>,
    pub band: f32,
    /// Fine detail the mesh lacks, seen by the photographs only.
    #[serde(default)]
    pub detail: Option<SurfaceDetail>,
}

/// Fine surface detail as a height field `h(p)` over the surface (scene units): the
/// photographs are shaded with the normals of the displaced surface,
/// `normalize(n - (∇h - (∇h·n) n))`, while the mesh stays smooth.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SurfaceDetail {
    /// Amplitude and spatial frequency of the bumps.
    pub bump_height: f32,
    pub bump_frequency: f32,
    /// Depth and spacing (along y) of the grooves.
    pub groove_depth: f32,
    pub groove_spacing: f32,
    /// Depth and width of the engraved strokes.
    pub engraving_depth: f32,
    pub engraving_width: f32,
}

/// Strokes of the engraving (a letter-like pattern on the side facing +z).
const STROKES: [([f64; 3], [f64; 3]); 7] = [
    ([-0.45, 0.35, 0.82], [-0.45, -0.25, 0.86]),
    ([-0.45, -0.25, 0.86], [-0.2, -0.25, 0.95]),
    ([-0.05, 0.35, 0.93], [-0.05, -0.25, 0.97]),
    ([-0.05, -0.25, 0.97], [0.2, -0.25, 0.95]),
    ([0.2, -0.25, 0.95], [0.2, 0.35, 0.91]),
    ([0.35, 0.35, 0.87], [0.5, 0.0, 0.86]),
    ([0.5, 0.0, 0.86], [0.65, 0.35, 0.68]),
];

impl SurfaceDetail {
    pub fn engraved() -> SurfaceDetail {
        SurfaceDetail {
            bump_height: 0.008,
            bump_frequency: 16.0,
            groove_depth: 0.006,
            groove_spacing: 0.3,
            engraving_depth: 0.005,
            engraving_width: 0.035,
        }
    }

    /// The height field at a point (f64: its gradient is taken by differences).
    pub fn height(&self, p: [f64; 3]) -> f64 {
        let f = self.bump_frequency as f64;
        let bumps = self.bump_height as f64
            * (f * p[0] + 0.4).sin()
            * (f * p[1] + 1.3).sin()
            * (f * p[2] + 2.1).sin();
        // Narrow smooth grooves: cos^8 of the phase across the spacing.
        let phase = std::f64::consts::PI * p[1] / self.groove_spacing as f64;
        let grooves = -(self.groove_depth as f64) * phase.cos().powi(8);
        let mut engraving = 0.0;
        let w = self.engraving_width as f64;
        // Strokes are drawn on the unit sphere of directions: distances between the
        // point's direction and the stroke's arc (chords sag below the surface).
        let q = glam::DVec3::from_array(p).normalize_or_zero();
        for (a, b) in STROKES {
            let (a, b) = (glam::DVec3::from_array(a), glam::DVec3::from_array(b));
            let ab = b - a;
            let t = ((q - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
            let d2 = q.distance_squared((a + ab * t).normalize());
            engraving = f64::min(
                engraving,
                -(self.engraving_depth as f64) * (-d2 / (w * w)).exp(),
            );
        }
        bumps + grooves + engraving
    }

    /// The shading normal of the detailed surface at `p` with mesh normal `n`.
    pub fn normal(&self, p: Vec3, n: Vec3) -> Vec3 {
        let p = p.as_dvec3();
        let n = n.as_dvec3();
        let eps = 1e-5;
        let grad = glam::DVec3::new(
            self.height((p + glam::DVec3::X * eps).to_array())
                - self.height((p - glam::DVec3::X * eps).to_array()),
            self.height((p + glam::DVec3::Y * eps).to_array())
                - self.height((p - glam::DVec3::Y * eps).to_array()),
            self.height((p + glam::DVec3::Z * eps).to_array())
                - self.height((p - glam::DVec3::Z * eps).to_array()),
        ) / (2.0 * eps);
        let surface_grad = grad - n * grad.dot(n);
        (n - surface_grad).normalize().as_vec3()
    }
}

/// Real relief over the bumpy sphere (the `displaced` scene): a height field `h(p)` in
/// scene units, bumps of rms `amplitude` and wavelength `wavelength` plus grooves along y
/// (depth 2.7 times the bump rms, 8 wavelengths apart: the proportions of a cast or
/// embossed surface). The photographed surface is the base displaced by `h` along its
/// radius ([`displaced_sphere`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Relief {
    pub amplitude: f32,
    pub wavelength: f32,
}

impl Relief {
    /// The bump field is a product of three sines, whose rms is `peak / (2 sqrt 2)`.
    fn peak(&self) -> f64 {
        self.amplitude as f64 * 2.0 * std::f64::consts::SQRT_2
    }

    pub fn groove_depth(&self) -> f64 {
        2.7 * self.amplitude as f64
    }

    pub fn groove_spacing(&self) -> f64 {
        8.0 * self.wavelength as f64
    }

    /// The height at a base-surface point `p`.
    pub fn height(&self, p: Vec3) -> f64 {
        let p = p.as_dvec3();
        let f = 2.0 * std::f64::consts::PI / self.wavelength as f64;
        let bumps =
            self.peak() * (f * p.x + 0.4).sin() * (f * p.y + 1.3).sin() * (f * p.z + 2.1).sin();
        let phase = std::f64::consts::PI * p.y / self.groove_spacing();
        bumps - self.groove_depth() * phase.cos().powi(8)
    }

    /// Grid of the fine mesh: about 12 vertices per wavelength around the equator.
    pub fn grid(&self) -> (usize, usize) {
        let n_lon = ((2.0 * std::f32::consts::PI * 12.0 / self.wavelength).ceil() as usize)
            .clamp(320, 2400);
        (n_lon, n_lon / 2)
    }
}

/// The bumpy sphere displaced by `relief` along its radius, on an `n_lon` x `n_lat` grid
/// (fine enough to resolve the relief: the mesh the `displaced` scene is rendered from).
pub fn displaced_sphere(relief: &Relief) -> Mesh {
    let (n_lon, n_lat) = relief.grid();
    radial_sphere(n_lon, n_lat, |d| {
        let r = bumpy_radius(d);
        r + relief.height(d * r) as f32
    })
}

impl MaterialLayout {
    pub fn for_scene(kind: SceneKind) -> MaterialLayout {
        let materials = basis_materials();
        let k = materials.len();
        let seeds = match kind {
            SceneKind::Bumpy | SceneKind::Engraved | SceneKind::Lumpy | SceneKind::Displaced => {
                fibonacci_sphere(12, 0.37)
                    .into_iter()
                    .enumerate()
                    .map(|(i, d)| (d.to_array(), i % k))
                    .collect()
            }
            SceneKind::Torus => (0..9)
                .map(|i| {
                    let phi = 2.0 * std::f32::consts::PI * (i as f32 + 0.3) / 9.0;
                    let lift = if i % 2 == 0 { 0.25 } else { -0.25 };
                    let p = Vec3::new(TORUS_MAJOR * phi.cos(), lift, -TORUS_MAJOR * phi.sin());
                    (p.to_array(), i % k)
                })
                .collect(),
        };
        MaterialLayout {
            materials,
            seeds,
            band: 0.3,
            detail: (kind == SceneKind::Engraved).then(SurfaceDetail::engraved),
        }
    }

    /// The shading normal at surface point p with mesh normal n (with the detail, if any).
    pub fn shading_normal(&self, p: Vec3, n: Vec3) -> Vec3 {
        match &self.detail {
            Some(d) => d.normal(p, n),
            None => n,
        }
    }

    /// Material weights at surface point p (sum to 1, continuous in p).
    pub fn weights(&self, p: Vec3) -> Vec<f32> {
        let k = self.materials.len();
        let mut nearest = vec![f32::INFINITY; k];
        for (s, m) in &self.seeds {
            nearest[*m] = nearest[*m].min(p.distance(Vec3::from_array(*s)));
        }
        // Each material's share falls smoothly from 1 (nearest) to 0 (a band farther than
        // the nearest); normalising makes a continuous partition of unity, also where
        // three materials meet.
        let d_min = nearest.iter().copied().fold(f32::INFINITY, f32::min);
        let mut w: Vec<f32> = nearest
            .iter()
            .map(|d| {
                let x = ((d - d_min) / self.band).clamp(0.0, 1.0);
                1.0 - x * x * (3.0 - 2.0 * x)
            })
            .collect();
        let sum: f32 = w.iter().sum();
        for v in &mut w {
            *v /= sum;
        }
        w
    }
}

impl crate::fit::render::Appearance for MaterialLayout {
    fn materials(&self) -> &[Lafortune] {
        &self.materials
    }
    fn shading(&self, hit: &crate::fit::render::PixelTrace) -> (Vec<f32>, Vec3) {
        (
            self.weights(hit.position),
            self.shading_normal(hit.position, hit.normal),
        )
    }
}

/// `n` nearly uniform unit vectors (golden-angle spiral), rotated by `offset` turns.
pub fn fibonacci_sphere(n: usize, offset: f32) -> Vec<Vec3> {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - y * y).max(0.0).sqrt();
            let phi = golden * i as f32 + offset * 2.0 * std::f32::consts::PI;
            Vec3::new(r * phi.cos(), y, r * phi.sin())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_clean_closed_atlases_with_outward_normals() {
        for mesh in [bumpy_sphere(48, 24), torus(48, 24), lumpy_sphere(48, 24)] {
            assert!(mesh
                .uvs
                .iter()
                .all(|t| (0.0..=1.0).contains(&t.x) && (0.0..=1.0).contains(&t.y)));
            for t in &mesh.triangles {
                let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
                let area = (b - a).cross(c - a);
                assert!(area.length() > 1e-8, "no degenerate triangles");
                let [ta, tb, tc] = t.map(|i| mesh.uvs[i as usize]);
                assert!((tb - ta).perp_dot(tc - ta).abs() > 1e-9);
                // Geometric and shading normals agree in orientation.
                let n = mesh.normals[t[0] as usize];
                assert!(area.dot(n) > 0.0);
            }
        }
        let s = bumpy_sphere(48, 24);
        let p = s.positions[100];
        assert!(
            s.normals[100].dot(p) > 0.9 * p.length(),
            "sphere normals point outward"
        );
    }

    #[test]
    fn relief_has_the_asked_rms_and_a_mesh_that_resolves_it() {
        let relief = Relief {
            amplitude: 0.002,
            wavelength: 0.07,
        };
        // The bumps alone (grooves off: far from any groove the cos^8 term vanishes, so
        // sample the bump term directly through a relief with the groove subtracted).
        let pts = fibonacci_sphere(20000, 0.2);
        let bumps: Vec<f64> = pts
            .iter()
            .map(|&d| {
                let groove = -relief.groove_depth()
                    * (std::f64::consts::PI * d.y as f64 / relief.groove_spacing())
                        .cos()
                        .powi(8);
                relief.height(d) - groove
            })
            .collect();
        let rms = (bumps.iter().map(|h| h * h).sum::<f64>() / bumps.len() as f64).sqrt();
        assert!((rms / 0.002 - 1.0).abs() < 0.1, "bump rms {rms}");
        let (n_lon, n_lat) = relief.grid();
        // At least 10 vertices per wavelength around the equator and along a meridian.
        assert!(2.0 * std::f32::consts::PI / n_lon as f32 <= 0.007);
        assert!(std::f32::consts::PI / n_lat as f32 <= 0.007);
        let mesh = displaced_sphere(&Relief {
            amplitude: 0.002,
            wavelength: 0.5,
        });
        let base = |d: Vec3| bumpy_radius(d);
        let worst = mesh
            .positions
            .iter()
            .map(|p| (p.length() - base(p.normalize())).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst > 0.004 && worst < 0.02,
            "largest displacement {worst}"
        );
    }

    #[test]
    fn weights_blend_in_bands_and_are_pure_elsewhere() {
        let layout = MaterialLayout::for_scene(SceneKind::Bumpy);
        let mut pure = 0;
        let mut blended = 0;
        for d in fibonacci_sphere(2000, 0.1) {
            let w = layout.weights(d);
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
            if w.contains(&1.0) {
                pure += 1;
            } else {
                blended += 1;
            }
        }
        assert!(
            pure > blended && blended > 100,
            "pure {pure} blended {blended}"
        );
    }
}
