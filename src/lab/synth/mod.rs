//! `lumifit synth`: synthetic scans in exactly the SPEC format, with exact ground truth.
//!
//! The scan folder holds `scan.json`, `mesh.obj` and `images/*.exr`; `ground_truth/`
//! holds `materials.json`, `weights.exr` and `normals.exr` in the SPEC *output* format
//! (so an evaluation compares like with like) and `layout.json` (how materials were laid
//! out, and the generator options).

pub mod brackets;
pub mod calibration;
pub mod check;
pub mod ring_flash;
pub mod samples;
pub mod scenes;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
pub use scenes::{MaterialLayout, SceneKind};

use crate::fit::render::{PixelSampling, Renderer};
use crate::io::error::ExportError;
use crate::io::scan::{CameraFile, DistortionFile, ImageFile, LightFile, ScanFile, SCAN_FORMAT};
use crate::model::atlas::{Atlas, AtlasOptions};
use crate::model::camera::Distortion;
use crate::model::lafortune::MaterialsFile;
use crate::model::mesh::Mesh;
use crate::model::visibility::MeshBvh;

/// Generator options (the `synth` command's flags, `cli::synth::SynthArgs`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct SynthOptions {
    /// Which procedural object.
    pub scene: SceneKind,
    /// Number of camera positions, spread over a sphere around the object.
    pub views: usize,
    /// Number of light positions, spread over a larger sphere.
    pub lights: usize,
    /// Photographs per view: the light nearest the camera plus others on its side.
    pub lights_per_view: usize,
    /// Image width and height in pixels.
    pub width: u32,
    pub height: u32,
    /// Atlas size (texture_size is atlas x atlas).
    pub atlas: u32,
    /// Samples per pixel (rounded to a square grid, jittered).
    pub spp: usize,
    /// Relative multiplicative Gaussian noise per pixel and channel (0.02 = 2%).
    pub noise: f32,
    /// Random seed (jitter, noise, light pairing).
    pub seed: u64,
    /// Rotation of the camera spiral in turns: another value gives other viewpoints of
    /// the same object (held-out views).
    pub camera_turn: f32,
    /// The `displaced` scene's relief: rms height of its bumps (scene units) and their
    /// wavelength ([`scenes::Relief`]); other scenes ignore them.
    #[serde(default = "default_relief_amplitude")]
    pub relief_amplitude: f32,
    #[serde(default = "default_relief_wavelength")]
    pub relief_wavelength: f32,
}

fn default_relief_amplitude() -> f32 {
    0.0015
}

fn default_relief_wavelength() -> f32 {
    0.07
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            scene: SceneKind::Bumpy,
            views: 24,
            lights: 16,
            lights_per_view: 2,
            width: 640,
            height: 480,
            atlas: 256,
            spp: 4,
            noise: 0.0,
            seed: 1,
            camera_turn: 0.13,
            relief_amplitude: default_relief_amplitude(),
            relief_wavelength: default_relief_wavelength(),
        }
    }
}

impl SynthOptions {
    /// The `displaced` scene's relief.
    pub fn relief(&self) -> scenes::Relief {
        scenes::Relief {
            amplitude: self.relief_amplitude,
            wavelength: self.relief_wavelength,
        }
    }

    /// Held-out views of the same object: six other viewpoints, one light each, for
    /// judging a fit by views it never saw (`demo`, `bench normals`).
    pub fn held_out(&self) -> SynthOptions {
        SynthOptions {
            views: 6,
            lights_per_view: 1,
            camera_turn: 0.61,
            seed: 99,
            ..self.clone()
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("invalid synth options: {0}")]
    Options(String),
    #[error(transparent)]
    Export(#[from] ExportError),
}

/// What `generate` made.
#[derive(Clone, Debug)]
pub struct SynthSummary {
    pub dir: PathBuf,
    pub images: usize,
    pub triangles: usize,
    pub covered_texels: usize,
    pub render_seconds: f64,
    pub total_seconds: f64,
}

/// The scene before rendering: mesh, materials, cameras and lights as in scan.json.
pub struct SynthScene {
    pub mesh: Mesh,
    pub layout: MaterialLayout,
    pub scan: ScanFile,
}

/// A camera at `eye` looking at the origin, OpenCV frame (x right, y down, z forward),
/// as a row-major world_to_camera.
fn look_at(eye: Vec3) -> [[f64; 4]; 4] {
    let forward = (-eye).normalize();
    let up = if forward.y.abs() > 0.95 {
        Vec3::Z
    } else {
        Vec3::Y
    };
    let right = forward.cross(up).normalize();
    let down = forward.cross(right);
    let rot = Mat3::from_cols(right, down, forward).transpose();
    let t = -(rot * eye);
    let r = |row: Vec3, t: f32| [row.x as f64, row.y as f64, row.z as f64, t as f64];
    [
        r(right, t.x),
        r(down, t.y),
        r(forward, t.z),
        [0.0, 0.0, 0.0, 1.0],
    ]
}

impl SynthScene {
    pub fn build(options: &SynthOptions) -> Result<SynthScene, SynthError> {
        let bad = |m: &str| Err(SynthError::Options(m.to_string()));
        if options.views == 0 || options.lights == 0 || options.lights_per_view == 0 {
            return bad("views, lights and lights-per-view must be at least 1");
        }
        if options.lights_per_view > options.lights {
            return bad("lights-per-view cannot exceed lights");
        }
        if options.width < 8 || options.height < 8 || options.atlas < 8 {
            return bad("images and atlas must be at least 8 pixels a side");
        }
        if options.spp == 0 || !(0.0..0.5).contains(&options.noise) {
            return bad("spp must be >= 1 and noise in [0, 0.5)");
        }
        if options.spp > crate::fit::render::MAX_SPP {
            return bad(&format!(
                "spp must be at most {}",
                crate::fit::render::MAX_SPP
            ));
        }
        if !options.camera_turn.is_finite() {
            return bad("camera-turn must be a finite number");
        }
        use crate::io::limits;
        if let Some(why) = limits::image_too_large(options.width as u64, options.height as u64) {
            return bad(&format!("--width/--height: {why}"));
        }
        if let Some(why) = limits::atlas_too_large(options.atlas as u64, options.atlas as u64) {
            return bad(&format!("--atlas: {why}"));
        }
        if options.views > limits::MAX_CAMERAS
            || options.lights > limits::MAX_LIGHTS
            || options.views.saturating_mul(options.lights_per_view) > limits::MAX_IMAGES
        {
            return bad(&format!(
                "at most {} views, {} lights and {} photographs (views x lights-per-view)",
                limits::MAX_CAMERAS,
                limits::MAX_LIGHTS,
                limits::MAX_IMAGES
            ));
        }
        if options.scene == SceneKind::Displaced {
            let r = options.relief();
            if !(r.amplitude.is_finite() && (0.0..=0.05).contains(&r.amplitude)) {
                return bad("relief-amplitude must be in [0, 0.05] scene units");
            }
            if !(r.wavelength.is_finite() && (0.02..=2.0).contains(&r.wavelength)) {
                return bad("relief-wavelength must be in [0.02, 2] scene units");
            }
        }
        let mesh = match options.scene {
            SceneKind::Bumpy | SceneKind::Engraved | SceneKind::Displaced => {
                scenes::bumpy_sphere(160, 80)
            }
            SceneKind::Torus => scenes::torus(192, 72),
            SceneKind::Lumpy => scenes::lumpy_sphere(160, 80),
        };
        let layout = MaterialLayout::for_scene(options.scene);
        let radius = mesh
            .positions
            .iter()
            .map(|p| p.length())
            .fold(0.0, f32::max);
        let camera_distance = 3.0 * radius;
        let light_distance = 3.8 * radius;
        let half_fov = (radius / camera_distance).asin() * 1.1;
        let f = 0.5 * options.width.min(options.height) as f64 / (half_fov as f64).tan();
        let mut cameras = BTreeMap::new();
        let cam_dirs = scenes::fibonacci_sphere(options.views, options.camera_turn);
        for (v, d) in cam_dirs.iter().enumerate() {
            cameras.insert(
                format!("cam{v:02}"),
                CameraFile {
                    width: options.width,
                    height: options.height,
                    fx: f * 1.01,
                    fy: f,
                    // Slightly off-centre principal points, as in real cameras.
                    cx: options.width as f64 / 2.0 + 2.5,
                    cy: options.height as f64 / 2.0 - 1.5,
                    world_to_camera: look_at(*d * camera_distance),
                    distortion: None,
                },
            );
        }
        let light_dirs = scenes::fibonacci_sphere(options.lights, 0.61);
        let mut lights = BTreeMap::new();
        for (l, d) in light_dirs.iter().enumerate() {
            let p = *d * light_distance;
            let tint = [
                1.0,
                0.96 + 0.02 * (l % 3) as f64,
                0.92 + 0.03 * (l % 2) as f64,
            ];
            let power = (light_distance * light_distance) as f64;
            lights.insert(
                format!("light{l:02}"),
                LightFile {
                    position: [p.x as f64, p.y as f64, p.z as f64],
                    intensity: tint.map(|t| t * power),
                },
            );
        }
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(options.seed);
        let mut images = Vec::new();
        for (v, d) in cam_dirs.iter().enumerate() {
            // The nearest light gives highlights where the camera looks; the others are
            // drawn from the lights on the camera's side.
            let mut order: Vec<usize> = (0..options.lights).collect();
            order.sort_by(|a, b| light_dirs[*b].dot(*d).total_cmp(&light_dirs[*a].dot(*d)));
            let mut chosen = vec![order[0]];
            let mut same_side: Vec<usize> = order[1..]
                .iter()
                .copied()
                .filter(|l| light_dirs[*l].dot(*d) > 0.0)
                .collect();
            if same_side.len() < options.lights_per_view - 1 {
                same_side = order[1..].to_vec();
            }
            same_side.shuffle(&mut rng);
            chosen.extend(same_side.into_iter().take(options.lights_per_view - 1));
            for l in chosen {
                images.push(ImageFile {
                    file: format!("images/cam{v:02}_light{l:02}.exr"),
                    camera: format!("cam{v:02}"),
                    light: format!("light{l:02}"),
                    mask: None,
                });
            }
        }
        let scan = ScanFile {
            format: SCAN_FORMAT.to_string(),
            mesh: "mesh.obj".to_string(),
            texture_size: Some([options.atlas, options.atlas]),
            cameras,
            lights,
            images,
        };
        Ok(SynthScene { mesh, layout, scan })
    }
}

impl SynthScene {
    /// Give every camera the lens `d` (photographs are then rendered through it).
    pub fn with_distortion(mut self, d: &Distortion) -> SynthScene {
        for camera in self.scan.cameras.values_mut() {
            camera.distortion = (!d.is_zero()).then(|| DistortionFile::opencv(d));
        }
        self
    }
}

/// Generate a scan into `dir`. `on_image(done, total)` reports rendering progress.
pub fn generate(
    options: &SynthOptions,
    dir: &Path,
    on_image: impl FnMut(usize, usize),
) -> Result<SynthSummary, SynthError> {
    generate_with_lens(options, &Distortion::default(), dir, on_image)
}

/// [`generate`] with every camera carrying the lens `lens` (SPEC's `distortion`): the
/// photographs are distorted as that lens would, and scan.json says so.
pub fn generate_with_lens(
    options: &SynthOptions,
    lens: &Distortion,
    dir: &Path,
    mut on_image: impl FnMut(usize, usize),
) -> Result<SynthSummary, SynthError> {
    let start = std::time::Instant::now();
    let scene = SynthScene::build(options)?.with_distortion(lens);
    scene.mesh.write_obj(&dir.join("mesh.obj"))?;
    // The `displaced` scene is photographed on its fine displaced mesh; scan.json keeps
    // the smooth base (what a scanner's mesh of a relief gives).
    let photographed = (options.scene == SceneKind::Displaced)
        .then(|| scenes::displaced_sphere(&options.relief()));
    let surface = photographed.as_ref().unwrap_or(&scene.mesh);
    let bvh = MeshBvh::build(surface);
    // Cameras and lights through the same validation a loaded scan gets.
    let (cameras, lights) = validated(&scene.scan);
    let renderer = Renderer {
        mesh: surface,
        bvh: &bvh,
        appearance: &scene.layout,
    };
    let render_start = std::time::Instant::now();
    let total = scene.scan.images.len();
    for (k, img) in scene.scan.images.iter().enumerate() {
        let camera = &cameras[&img.camera];
        let light = &lights[&img.light];
        let seed = options.seed.wrapping_mul(1_000_003).wrapping_add(k as u64);
        let pixels = renderer.render(
            camera,
            light,
            options.spp,
            PixelSampling::Jittered { seed },
            options.noise,
        );
        crate::io::exr::write_exr_rgb(
            &dir.join(&img.file),
            camera.width as usize,
            camera.height as usize,
            &pixels,
        )?;
        on_image(k + 1, total);
    }
    let render_seconds = render_start.elapsed().as_secs_f64();
    let atlas = Atlas::build(
        &scene.mesh,
        options.atlas,
        options.atlas,
        AtlasOptions::default(),
    );
    let relief = photographed.as_ref().map(|m| (m, &bvh));
    write_ground_truth(&dir.join("ground_truth"), &scene, &atlas, relief, options)?;
    // scan.json last: a folder with a scan.json is a complete scan.
    crate::io::atomic::write_json(&dir.join("scan.json"), &scene.scan)?;
    Ok(SynthSummary {
        dir: dir.to_path_buf(),
        images: total,
        triangles: scene.mesh.triangles.len(),
        covered_texels: atlas.texels.len(),
        render_seconds,
        total_seconds: start.elapsed().as_secs_f64(),
    })
}

/// Cameras and lights of a generated scan.json, as the loader would build them.
fn validated(
    scan: &ScanFile,
) -> (
    BTreeMap<String, crate::model::camera::Camera>,
    BTreeMap<String, crate::model::camera::Light>,
) {
    let json = serde_json::to_string(scan).expect("serialisable");
    let reparsed: ScanFile = serde_json::from_str(&json).expect("round trip");
    let cameras = reparsed
        .cameras
        .iter()
        .map(|(id, c)| {
            (
                id.clone(),
                crate::io::scan::camera_from_file(id, c).expect("synth cameras are rigid"),
            )
        })
        .collect();
    let lights = reparsed
        .lights
        .iter()
        .map(|(id, l)| {
            (
                id.clone(),
                crate::model::camera::Light {
                    id: id.clone(),
                    position: Vec3::from_array(l.position.map(|v| v as f32)),
                    intensity: l.intensity.map(|v| v as f32),
                },
            )
        })
        .collect();
    (cameras, lights)
}

fn write_ground_truth(
    dir: &Path,
    scene: &SynthScene,
    atlas: &Atlas,
    relief: Option<(&Mesh, &MeshBvh)>,
    options: &SynthOptions,
) -> Result<(), SynthError> {
    let (w, h) = (atlas.width as usize, atlas.height as usize);
    let k = scene.layout.materials.len();
    let mut weights = vec![vec![0.0f32; w * h]; k];
    let mut normals = vec![vec![0.0f32; w * h]; 3];
    let mut heights = vec![0.0f32; w * h];
    // Farther than any relief this generator allows (50 times the largest amplitude).
    let reach = 0.5;
    for texel in &atlas.texels {
        let cell = atlas.cell(texel);
        for (c, wc) in scene.layout.weights(texel.position).into_iter().enumerate() {
            weights[c][cell] = wc;
        }
        let n = match relief {
            Some((mesh, bvh)) => {
                match crate::stages::height::surface_along_normal(
                    mesh,
                    bvh,
                    texel.position,
                    texel.normal,
                    reach,
                ) {
                    Some((t, n)) => {
                        heights[cell] = t;
                        n
                    }
                    None => texel.normal,
                }
            }
            None => scene.layout.shading_normal(texel.position, texel.normal),
        };
        for a in 0..3 {
            normals[a][cell] = n[a];
        }
    }
    if relief.is_some() {
        crate::io::exr::write_exr_channels(&dir.join("height.exr"), w, h, &[("H", &heights)])?;
    }
    let names: Vec<String> = (0..k).map(|c| format!("w{c}")).collect();
    let channels: Vec<(&str, &[f32])> = names
        .iter()
        .zip(&weights)
        .map(|(n, v)| (n.as_str(), v.as_slice()))
        .collect();
    crate::io::exr::write_exr_channels(&dir.join("weights.exr"), w, h, &channels)?;
    crate::io::exr::write_exr_channels(
        &dir.join("normals.exr"),
        w,
        h,
        &[("X", &normals[0]), ("Y", &normals[1]), ("Z", &normals[2])],
    )?;
    crate::io::atomic::write_json(
        &dir.join("materials.json"),
        &MaterialsFile::new(scene.layout.materials.clone()),
    )?;
    crate::io::atomic::write_json(
        &dir.join("layout.json"),
        &serde_json::json!({ "options": options, "layout": scene.layout }),
    )?;
    Ok(())
}

/// Write the scan of `options` into `out`, its progress shown by `progress`.
pub fn synthesise(
    options: &SynthOptions,
    out: &Path,
    progress: &dyn crate::progress::Progress,
) -> anyhow::Result<SynthSummary> {
    synthesise_with_lens(options, &Distortion::default(), out, progress)
}

/// [`synthesise`] through the lens `lens` ([`generate_with_lens`]).
pub fn synthesise_with_lens(
    options: &SynthOptions,
    lens: &Distortion,
    out: &Path,
    progress: &dyn crate::progress::Progress,
) -> anyhow::Result<SynthSummary> {
    use anyhow::Context;
    let scene = SynthScene::build(options)?;
    let bar = progress.bar(scene.scan.images.len() as u64, "rendering");
    let summary = generate_with_lens(options, lens, out, |done, _| bar.set_position(done as u64))
        .with_context(|| format!("writing the synthetic scan to {}", out.display()))?;
    bar.finish_and_clear();
    Ok(summary)
}
