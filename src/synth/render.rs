//! The synthetic scan's renderer: a CPU ray caster with shadows and jittered
//! supersampling, so silhouettes are antialiased like real photographs.

use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::lafortune::{eval_blend, SampleGeometry};
use crate::mesh::Mesh;
use crate::scan::{Camera, Light};
use crate::synth::scenes::MaterialLayout;
use crate::visibility::MeshBvh;

/// What a camera ray through one pixel position sees.
#[derive(Clone, Copy, Debug)]
pub struct PixelTrace {
    pub triangle: u32,
    /// Distance from the camera centre.
    pub t: f32,
    pub position: Vec3,
    pub normal: Vec3,
    /// The light is blocked at the hit point.
    pub shadowed: bool,
}

/// The renderer's ray epsilon, relative to the bounding-box diagonal.
pub const RENDER_EPSILON: f32 = 1e-4;

pub struct Renderer<'a> {
    pub mesh: &'a Mesh,
    pub bvh: &'a MeshBvh,
    pub layout: &'a MaterialLayout,
}

impl Renderer<'_> {
    /// Trace the camera ray through continuous pixel coordinates; None on a miss.
    pub fn trace(&self, camera: &Camera, light: &Light, pixel: Vec2) -> Option<PixelTrace> {
        let dir = camera.ray_direction(pixel);
        let hit = self
            .bvh
            .closest_hit(camera.centre, dir, 0.0, f32::INFINITY)?;
        let position = camera.centre + dir * hit.t;
        let tri = self.mesh.triangles[hit.triangle as usize];
        let [a, b, c] = tri.map(|i| self.mesh.positions[i as usize]);
        let bary = barycentric(position, a, b, c);
        let normal = (self.mesh.normals[tri[0] as usize] * bary[0]
            + self.mesh.normals[tri[1] as usize] * bary[1]
            + self.mesh.normals[tri[2] as usize] * bary[2])
            .normalize_or_zero();
        let eps = RENDER_EPSILON * self.bvh.diagonal;
        let shadowed = !self.bvh.segment_clear(position, light.position, eps);
        Some(PixelTrace {
            triangle: hit.triangle,
            t: hit.t,
            position,
            normal,
            shadowed,
        })
    }

    /// Radiance towards the camera at a traced point (SPEC radiometry, direct light only).
    pub fn shade(&self, camera: &Camera, light: &Light, hit: &PixelTrace) -> [f32; 3] {
        if hit.shadowed {
            return [0.0; 3];
        }
        let to_light = light.position - hit.position;
        let d2 = to_light.length_squared();
        let w_i = to_light / d2.sqrt();
        let w_o = (camera.centre - hit.position).normalize();
        let g = SampleGeometry::from_directions(
            hit.normal.as_dvec3().to_array(),
            w_i.as_dvec3().to_array(),
            w_o.as_dvec3().to_array(),
        );
        if g.cos_i <= 0.0 || g.cos_o <= 0.0 {
            return [0.0; 3];
        }
        let weights = self.layout.weights(hit.position);
        let f = eval_blend(&self.layout.materials, &weights, &g);
        [0, 1, 2].map(|c| (f[c] * g.cos_i) as f32 * light.intensity[c] / d2)
    }

    /// Render one photograph: `spp` jittered samples per pixel (rounded to a square grid),
    /// multiplicative Gaussian noise of relative `noise`, deterministic in `seed`.
    pub fn render(
        &self,
        camera: &Camera,
        light: &Light,
        spp: usize,
        noise: f32,
        seed: u64,
    ) -> Vec<[f32; 3]> {
        let grid = (spp as f32).sqrt().round().max(1.0) as usize;
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut pixels = vec![[0.0f32; 3]; w * h];
        pixels.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            // Separate streams: turning noise on must not move the jitter.
            let row_seed = seed ^ (y as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(row_seed);
            let mut noise_rng = rand_pcg::Pcg64Mcg::seed_from_u64(row_seed ^ 0xD1B5_4A32_D192_ED03);
            let normal = rand_distr::Normal::new(1.0f32, noise.max(0.0)).expect("finite sigma");
            for (x, out) in row.iter_mut().enumerate() {
                let mut sum = [0.0f32; 3];
                for sy in 0..grid {
                    for sx in 0..grid {
                        let jitter: (f32, f32) = (rng.random(), rng.random());
                        let px = Vec2::new(
                            x as f32 + (sx as f32 + jitter.0) / grid as f32,
                            y as f32 + (sy as f32 + jitter.1) / grid as f32,
                        );
                        if let Some(hit) = self.trace(camera, light, px) {
                            let l = self.shade(camera, light, &hit);
                            for c in 0..3 {
                                sum[c] += l[c];
                            }
                        }
                    }
                }
                let inv = 1.0 / (grid * grid) as f32;
                for c in 0..3 {
                    let factor = if noise > 0.0 {
                        noise_rng.sample(normal)
                    } else {
                        1.0
                    };
                    out[c] = sum[c] * inv * factor;
                }
            }
        });
        pixels
    }
}

/// Barycentric coordinates of p (on the plane of abc).
pub fn barycentric(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> [f32; 3] {
    let (e0, e1, e2) = (b - a, c - a, p - a);
    let (d00, d01, d11) = (e0.dot(e0), e0.dot(e1), e1.dot(e1));
    let (d20, d21) = (e2.dot(e0), e2.dot(e1));
    let denom = d00 * d11 - d01 * d01;
    let v = (d11 * d20 - d01 * d21) / denom;
    let w = (d00 * d21 - d01 * d20) / denom;
    [1.0 - v - w, v, w]
}
