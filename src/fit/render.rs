//! A CPU ray caster with shadows and supersampling, direct light only (SPEC
//! radiometry). It renders the synthetic scans (jittered, so silhouettes are
//! antialiased like real photographs), the `render` command and the previews; what the
//! surface looks like comes from an [`Appearance`].

use std::path::Path;

use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::fit::{FitError, FitMaps};
use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::model::camera::{Camera, Light};
use crate::model::lafortune::{eval_blend, Lafortune, MaterialsFile, SampleGeometry};
use crate::model::mesh::Mesh;
use crate::model::visibility::MeshBvh;

/// The materials of a surface point.
pub trait Appearance: Sync {
    /// The basis BRDFs blended by [`Appearance::shading`].
    fn materials(&self) -> &[Lafortune];
    /// Blend weights and unit shading normal at a traced point.
    fn shading(&self, hit: &PixelTrace) -> (Vec<f32>, Vec3);
}

/// What a camera ray through one pixel position sees.
#[derive(Clone, Copy, Debug)]
pub struct PixelTrace {
    pub triangle: u32,
    /// Distance from the camera centre.
    pub t: f32,
    pub position: Vec3,
    /// Barycentric coordinates on `triangle`.
    pub barycentric: [f32; 3],
    /// Interpolated mesh normal and texture coordinates.
    pub normal: Vec3,
    pub uv: glam::Vec2,
    /// The light is blocked at the hit point.
    pub shadowed: bool,
}

/// The renderer's ray epsilon, relative to the bounding-box diagonal.
pub const RENDER_EPSILON: f32 = 1e-4;

pub struct Renderer<'a, A: Appearance + ?Sized> {
    pub mesh: &'a Mesh,
    pub bvh: &'a MeshBvh,
    pub appearance: &'a A,
}

/// How to place the samples within a pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PixelSampling {
    /// Random within each cell of a square grid, seeded (photographs).
    Jittered { seed: u64 },
    /// At the centres of the grid cells (re-renderings, deterministic).
    Stratified,
}

impl<A: Appearance + ?Sized> Renderer<'_, A> {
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
        let uv = self.mesh.uvs[tri[0] as usize] * bary[0]
            + self.mesh.uvs[tri[1] as usize] * bary[1]
            + self.mesh.uvs[tri[2] as usize] * bary[2];
        let eps = RENDER_EPSILON * self.bvh.diagonal;
        let shadowed = !self.bvh.segment_clear(position, light.position, eps);
        Some(PixelTrace {
            triangle: hit.triangle,
            t: hit.t,
            position,
            barycentric: bary,
            normal,
            uv,
            shadowed,
        })
    }

    /// Radiance towards the camera at a traced point (SPEC radiometry, direct light only).
    pub fn shade(&self, camera: &Camera, light: &Light, hit: &PixelTrace) -> [f32; 3] {
        if hit.shadowed {
            return [0.0; 3];
        }
        let (weights, normal) = self.appearance.shading(hit);
        radiance(
            self.appearance.materials(),
            &weights,
            normal,
            hit.position,
            camera.centre,
            light,
        )
    }

    /// Render one image: `spp` samples per pixel (rounded to a square grid) placed by
    /// `sampling`, multiplicative Gaussian noise of relative `noise` (jittered only).
    pub fn render(
        &self,
        camera: &Camera,
        light: &Light,
        spp: usize,
        sampling: PixelSampling,
        noise: f32,
    ) -> Vec<[f32; 3]> {
        let (seed, jitter) = match sampling {
            PixelSampling::Jittered { seed } => (seed, true),
            PixelSampling::Stratified => (0, false),
        };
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
                        let offset: (f32, f32) = if jitter {
                            (rng.random(), rng.random())
                        } else {
                            (0.5, 0.5)
                        };
                        let px = Vec2::new(
                            x as f32 + (sx as f32 + offset.0) / grid as f32,
                            y as f32 + (sy as f32 + offset.1) / grid as f32,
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
                    let factor = if noise > 0.0 && jitter {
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

/// Radiance towards `eye` from a point at `position` with blend weights `weights` of
/// `materials` and unit shading normal `normal`, under `light` taken as unblocked: 0 where
/// the light or the eye is below the normal. [`Renderer::shade`] and the registration's
/// [`FitReflectance`] both shade with it.
fn radiance(
    materials: &[Lafortune],
    weights: &[f32],
    normal: Vec3,
    position: Vec3,
    eye: Vec3,
    light: &Light,
) -> [f32; 3] {
    let to_light = light.position - position;
    let d2 = to_light.length_squared();
    let w_i = to_light / d2.sqrt();
    let w_o = (eye - position).normalize();
    let g = SampleGeometry::from_directions(
        normal.as_dvec3().to_array(),
        w_i.as_dvec3().to_array(),
        w_o.as_dvec3().to_array(),
    );
    if g.cos_i <= 0.0 || g.cos_o <= 0.0 {
        return [0.0; 3];
    }
    let f = eval_blend(materials, weights, &g);
    [0, 1, 2].map(|c| (f[c] * g.cos_i) as f32 * light.intensity[c] / d2)
}

/// A fit folder as the registration's photometric term sees it (`register --fit`): the
/// fit's materials, weights and normals at mesh vertices, shaded like [`Renderer::shade`]
/// (the weights and normal interpolated as [`FitAppearance`] does at the vertex's UV).
pub struct FitReflectance {
    pub materials: Vec<Lafortune>,
    pub maps: FitMaps,
    /// The folder it was read from (for the report).
    pub dir: std::path::PathBuf,
}

impl FitReflectance {
    /// Read a fit folder made for `scan` ([`load_fit_for`]: materials.json, weights.exr,
    /// normals.exr, checked, at the scan's texture size).
    pub fn load(fit_dir: &Path, scan: &Scan) -> Result<FitReflectance, FitError> {
        if !fit_dir.is_dir() {
            return Err(ScanError::Invalid {
                path: fit_dir.to_path_buf(),
                problem: "is not a folder; --fit takes the output folder of `lumifit fit`".into(),
            }
            .into());
        }
        if !fit_dir.join("materials.json").is_file() {
            return Err(ScanError::Invalid {
                path: fit_dir.join("materials.json"),
                problem: "does not exist: the folder is not a fit (--fit takes the output folder of `lumifit fit`)".into(),
            }
            .into());
        }
        let (materials, maps) = load_fit_for(fit_dir, scan)?;
        Ok(FitReflectance {
            materials,
            maps,
            dir: fit_dir.to_path_buf(),
        })
    }
}

/// [`FitReflectance`] at chosen vertices: per vertex its position, blend weights and
/// shading normal.
struct FitAtVertices<'a> {
    materials: &'a [Lafortune],
    clusters: usize,
    positions: Vec<Vec3>,
    weights: Vec<f32>,
    normals: Vec<Vec3>,
}

impl crate::stages::register::photometric::Reflectance for FitReflectance {
    fn at_vertices<'s>(
        &'s self,
        mesh: &Mesh,
        vertices: &[usize],
    ) -> Box<dyn crate::stages::register::photometric::PointReflectance + 's> {
        let appearance = FitAppearance {
            materials: &self.materials,
            maps: &self.maps,
        };
        let clusters = self.maps.clusters;
        let mut at = FitAtVertices {
            materials: &self.materials,
            clusters,
            positions: Vec::with_capacity(vertices.len()),
            weights: Vec::with_capacity(vertices.len() * clusters),
            normals: Vec::with_capacity(vertices.len()),
        };
        for &v in vertices {
            // The vertex as a traced point: FitAppearance reads only its UV and normal.
            let hit = PixelTrace {
                triangle: 0,
                t: 0.0,
                position: mesh.positions[v],
                barycentric: [1.0, 0.0, 0.0],
                normal: mesh.normals[v],
                uv: mesh.uvs[v],
                shadowed: false,
            };
            let (weights, normal) = appearance.shading(&hit);
            at.positions.push(mesh.positions[v]);
            at.weights.extend_from_slice(&weights);
            at.normals.push(normal);
        }
        Box::new(at)
    }

    fn name(&self) -> String {
        format!("fit {}", self.dir.display())
    }
}

impl crate::stages::register::photometric::PointReflectance for FitAtVertices<'_> {
    fn radiance(&self, i: usize, eye: Vec3, light: &Light) -> [f32; 3] {
        let k = self.clusters;
        radiance(
            self.materials,
            &self.weights[i * k..(i + 1) * k],
            self.normals[i],
            self.positions[i],
            eye,
            light,
        )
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

/// A fitted object as the renderer sees it: weights and normals interpolated bilinearly
/// between texel centres (cells without surface left out).
pub struct FitAppearance<'a> {
    pub materials: &'a [Lafortune],
    pub maps: &'a FitMaps,
}

impl Appearance for FitAppearance<'_> {
    fn materials(&self) -> &[Lafortune] {
        self.materials
    }

    fn shading(&self, hit: &PixelTrace) -> (Vec<f32>, Vec3) {
        let (w, h) = (self.maps.width, self.maps.height);
        // Continuous texel coordinates with centres at integers (SPEC texel convention).
        let x = hit.uv.x * w as f32 - 0.5;
        let y = (1.0 - hit.uv.y) * h as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let k = self.maps.clusters;
        let mut weights = vec![0.0f32; k];
        let mut normal = Vec3::ZERO;
        let mut total = 0.0;
        for (dx, dy, bw) in [
            (0, 0, (1.0 - fx) * (1.0 - fy)),
            (1, 0, fx * (1.0 - fy)),
            (0, 1, (1.0 - fx) * fy),
            (1, 1, fx * fy),
        ] {
            let cx = (x0 as i64 + dx).clamp(0, w as i64 - 1) as usize;
            let cy = (y0 as i64 + dy).clamp(0, h as i64 - 1) as usize;
            let cell = cy * w + cx;
            let n = Vec3::from_array(self.maps.normals[cell]);
            if n == Vec3::ZERO || bw <= 0.0 {
                continue;
            }
            total += bw;
            normal += n * bw;
            for (acc, v) in weights.iter_mut().zip(self.maps.weights_at(cell)) {
                *acc += bw * v;
            }
        }
        if total <= 0.0 {
            return (weights, hit.normal);
        }
        for v in &mut weights {
            *v /= total;
        }
        (weights, normal.try_normalize().unwrap_or(hit.normal))
    }
}

/// A fit folder's basis BRDFs and per-texel maps (`materials.json`, `weights.exr`,
/// `normals.exr`), checked to be a Lafortune fit of finite, physical parameters.
pub fn load_fit(fit_dir: &Path) -> Result<(Vec<Lafortune>, FitMaps), FitError> {
    let path = fit_dir.join("materials.json");
    let text = std::fs::read_to_string(&path).map_err(|source| ScanError::Io {
        path: path.clone(),
        source,
    })?;
    let materials: MaterialsFile =
        serde_json::from_str(&text).map_err(|source| ScanError::Json {
            path: path.clone(),
            source,
        })?;
    if let Err(problem) = materials.check_model() {
        return Err(ScanError::Invalid { path, problem }.into());
    }
    for (k, m) in materials.clusters.iter().enumerate() {
        m.check_physical().map_err(|why| ScanError::Invalid {
            path: path.clone(),
            problem: format!("cluster {k} {why}; refusing to render it"),
        })?;
    }
    let maps = FitMaps::load(fit_dir, materials.clusters.len())?;
    maps.check_renderable(fit_dir)?;
    Ok((materials.clusters, maps))
}

/// [`load_fit`], checked against `scan` (its `texture_size`).
pub fn load_fit_for(fit_dir: &Path, scan: &Scan) -> Result<(Vec<Lafortune>, FitMaps), FitError> {
    let (materials, maps) = load_fit(fit_dir)?;
    if [maps.width as u32, maps.height as u32] != scan.texture_size {
        return Err(ScanError::Invalid {
            path: fit_dir.join("weights.exr"),
            problem: format!(
                "is {}x{} but the scan's texture_size is {}x{}",
                maps.width, maps.height, scan.texture_size[0], scan.texture_size[1]
            ),
        }
        .into());
    }
    Ok((materials, maps))
}

/// Render a fit (`materials.json`, `weights.exr`, `normals.exr` in `fit_dir`) for every
/// image of `scan` into `out`, under the images' own file names ([`crate::io::paths::inside_output`]).
pub fn render_fit(
    fit_dir: &Path,
    scan: &Scan,
    out: &Path,
    spp: usize,
    progress: &dyn crate::progress::Progress,
) -> Result<usize, FitError> {
    if !(1..=MAX_SPP).contains(&spp) {
        return Err(FitError::Options(format!(
            "--spp is {spp}; it must be between 1 and {MAX_SPP}"
        )));
    }
    let (materials, maps) = load_fit_for(fit_dir, scan)?;
    let bvh = crate::model::visibility::MeshBvh::build(&scan.mesh);
    let appearance = FitAppearance {
        materials: &materials,
        maps: &maps,
    };
    let renderer = Renderer {
        mesh: &scan.mesh,
        bvh: &bvh,
        appearance: &appearance,
    };
    let mut inputs = scan.input_paths();
    inputs.extend(["materials.json", "weights.exr", "normals.exr"].map(|f| fit_dir.join(f)));
    let set = crate::io::atomic::OutputSet::begin(out, "render", &inputs)?;
    let bar = progress.bar(scan.images.len() as u64, "rendering");
    for entry in &scan.images {
        let camera = &scan.cameras[entry.camera];
        let light = &scan.lights[entry.light];
        let pixels = renderer.render(camera, light, spp, PixelSampling::Stratified, 0.0);
        crate::io::exr::write_exr_rgb(
            &set.dir().join(crate::io::paths::inside_output(&entry.name)),
            camera.width as usize,
            camera.height as usize,
            &pixels,
        )?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    set.commit()?;
    Ok(scan.images.len())
}

/// Most samples per pixel of `render` (a 32x32 grid); more only costs time.
pub const MAX_SPP: usize = 1024;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::cpu::silhouette::CpuSilhouette;
    use crate::backend::SilhouetteRenderer;
    use crate::model::atlas::{Atlas, AtlasOptions};
    use crate::model::camera::{Intrinsics, Pose};
    use crate::model::lafortune::Lobe;
    use crate::model::photo::{Photo, PixelStatus};
    use crate::stages::register::photometric::{
        mean_vertex_error, refine_with_photometry, Photometry, Scene,
    };
    use crate::stages::register::silhouette::{
        pose_at, register_silhouette, SilhouetteFit, SilhouetteOptions,
    };
    use glam::{DVec3, Mat4};

    /// A unit sphere (its outline is the same from everywhere: only the shading can pin
    /// an orbit), with a glossy checkerboard fit on the bumpy scene's lat-long atlas.
    fn glossy_checker_sphere() -> (Mesh, Vec<Lafortune>, FitMaps) {
        let mut mesh = crate::lab::synth::scenes::bumpy_sphere(96, 48);
        for (p, n) in mesh.positions.iter_mut().zip(mesh.normals.iter_mut()) {
            *p = p.normalize();
            *n = *p;
        }
        let (w, h) = (64u32, 32u32);
        let atlas = Atlas::build(&mesh, w, h, AtlasOptions::default());
        let mut maps = FitMaps {
            width: w as usize,
            height: h as usize,
            clusters: 2,
            weights: vec![0.0; (w * h * 2) as usize],
            normals: vec![[0.0; 3]; (w * h) as usize],
            error: vec![0.0; (w * h) as usize],
            displacement: None,
        };
        for t in &atlas.texels {
            let cell = atlas.cell(t);
            maps.normals[cell] = t.normal.to_array();
            // Squares of 8x8 texels.
            let k = ((t.column / 8 + t.row / 8) % 2) as usize;
            maps.weights[cell * 2 + k] = 1.0;
        }
        let glossy = Lafortune {
            rho_d: [0.55, 0.45, 0.35],
            lobes: vec![Lobe {
                cxy: [-0.9; 3],
                cz: [0.9; 3],
                n: [40.0; 3],
            }],
            ggx: None,
        };
        let dark = Lafortune {
            rho_d: [0.08, 0.1, 0.12],
            lobes: vec![Lobe {
                cxy: [-0.8; 3],
                cz: [0.8; 3],
                n: [15.0; 3],
            }],
            ggx: None,
        };
        (mesh, vec![glossy, dark], maps)
    }

    /// On a glossy, textured sphere the Lambertian term (one gain per photograph) is
    /// wrong and pulls the orbit off; the fit's rendering explains the photographs and
    /// pins it.
    #[test]
    fn the_fits_shading_pins_the_orbit_where_lambert_is_wrong() {
        let (mesh, materials, maps) = glossy_checker_sphere();
        maps.check_renderable(Path::new("test")).unwrap();
        let bvh = MeshBvh::build(&mesh);
        let k = Intrinsics {
            width: 120,
            height: 90,
            fx: 150.0,
            fy: 150.0,
            cx: 60.3,
            cy: 44.8,
            lens: None,
        };
        let truth = Pose {
            rotation: crate::model::camera::rotation_exp(DVec3::new(0.3, -0.4, 0.1)),
            translation: DVec3::new(0.0, 0.0, 4.0),
        };
        let rows = truth.to_rows().map(|r| r.map(|v| v as f32));
        let camera = Camera {
            id: "c".into(),
            width: k.width,
            height: k.height,
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            world_to_camera: Mat4::from_cols_array_2d(&rows).transpose(),
            centre: truth.centre().as_vec3(),
            lens: None,
        };
        // Two lights (one leaves a turn about the axis through it free), near the camera's
        // side so the highlights are on the visible half.
        let eye = truth.centre().as_vec3();
        let side = (truth.rotation.transpose() * DVec3::X).as_vec3();
        let up = (truth.rotation.transpose() * DVec3::Y).as_vec3();
        let lights = [
            Light {
                id: "l".into(),
                position: eye + side * 2.5 - up * 1.5,
                intensity: [20.0; 3],
            },
            Light {
                id: "m".into(),
                position: eye - side * 2.0 + up * 2.0,
                intensity: [20.0; 3],
            },
        ];
        let appearance = FitAppearance {
            materials: &materials,
            maps: &maps,
        };
        let renderer = Renderer {
            mesh: &mesh,
            bvh: &bvh,
            appearance: &appearance,
        };
        let (w, h) = (k.width as usize, k.height as usize);
        let photos: Vec<(Photo, &Light)> = lights
            .iter()
            .map(|l| {
                let rgb = renderer.render(&camera, l, 9, PixelSampling::Stratified, 0.0);
                let photo = Photo {
                    width: w,
                    height: h,
                    status: vec![PixelStatus::Ok; w * h],
                    rgb,
                    bad_pixels: 0,
                    masked_pixels: 0,
                };
                (photo, l)
            })
            .collect();
        let fit = FitReflectance {
            materials: materials.clone(),
            maps: maps.clone(),
            dir: "fit".into(),
        };
        let silhouettes = CpuSilhouette(&mesh);
        let mask = silhouettes.coverage(&k, &truth, 4);
        let start = pose_at(
            &truth,
            &k,
            DVec3::ZERO,
            4.0,
            1.0,
            &[2.0, -1.5, 1.0, 3.0, -3.0, 1.0],
        );
        let options = SilhouetteOptions::default();
        let outline = register_silhouette(&silhouettes, &mesh, &k, &start, &mask, None, &options);
        let scene = Scene::new(&mesh, &bvh);
        let refine = |reflectance: Option<
            &dyn crate::stages::register::photometric::Reflectance,
        >|
         -> (SilhouetteFit, f64, f64) {
            let term =
                Photometry::from_photographs(&scene, &photos, &k, &outline.pose, reflectance)
                    .unwrap();
            let fit = refine_with_photometry(
                &silhouettes,
                &mesh,
                &k,
                &mask,
                None,
                &term,
                &outline,
                &options,
            );
            let at_truth = term.cost(&k, &truth);
            (fit, at_truth, term.cost(&k, &outline.pose))
        };
        let (lambert, lambert_truth, lambert_outline) = refine(None);
        let (with_fit, fit_truth, fit_outline) = refine(Some(&fit));
        let e = |p: &Pose| mean_vertex_error(&mesh, &k, p, &truth);
        eprintln!(
            "start {:.2} px, outline {:.2} px, Lambertian {:.3} px, fit {:.3} px; cost at truth / outline: Lambert {lambert_truth:.3e} / {lambert_outline:.3e}, fit {fit_truth:.3e} / {fit_outline:.3e}",
            e(&start),
            e(&outline.pose),
            e(&lambert.pose),
            e(&with_fit.pose)
        );
        // The fit's rendering is the photographs' (up to the pixel integration); the
        // Lambertian shading is not.
        assert!(fit_truth < 1e-3, "{fit_truth}");
        assert!(
            lambert_truth > 30.0 * fit_truth,
            "{lambert_truth} vs {fit_truth}"
        );
        assert!(e(&with_fit.pose) < 0.3, "{}", e(&with_fit.pose));
        assert!(
            e(&lambert.pose) > 2.0 * e(&with_fit.pose),
            "Lambertian {} px, fit {} px",
            e(&lambert.pose),
            e(&with_fit.pose)
        );
        assert_eq!(with_fit.photometric_model.as_deref(), Some("fit fit"));
        assert_eq!(lambert.photometric_model.as_deref(), Some("lambertian"));
    }
}
