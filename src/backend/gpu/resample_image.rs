//! Visibility and resampling on the GPU: depth maps instead of ray casts.
//!
//! The CPU reference is [`crate::backend::cpu::resample_image::resample`] with [`crate::model::visibility::classify`]
//! (obvhs ray casting); this stage applies the same rules in the same order
//! (`shaders/resample_image.wgsl`, mirroring `resample_image`, `classify`,
//! `footprint_check`, `bilinear_taps`, `tap_status` and `bilinear`), but asks "is the
//! segment clear" of depth maps rendered by `shaders/depth.wgsl`:
//!
//! - per photograph, the mesh's depth from its camera at the image's resolution;
//! - per photograph, a shadow map from its light: a frustum fitted to the object's bounding
//!   sphere (a light inside that sphere is an error: use `--visibility cpu`), of
//!   [`shadow_map_size`] texels a side;
//! - both with slope-scaled depth bias ([`GpuVisibilityOptions`]), so that a surface does
//!   not shadow itself where a depth texel's centre lies nearer than the point tested.
//!
//! Photographs are streamed in batches of [`GpuVisibilityOptions::images_per_batch`]: GPU
//! memory holds one batch's photographs and maps, never all of them. A count pass decides
//! every (texel, image) pair and counts each texel's samples; the counts' prefix sum gives
//! the CSR offsets; a write pass (the same entry point and decisions, streamed again)
//! writes every accepted sample at its place, in the 32-byte `Sample` records the GPU
//! backend's kernels read, and the records are copied into the backend's sample textures
//! on the GPU and attached to the data set as its device copy, so a GPU backend on the same
//! context does not upload them again.
//! The samples are also read back once into [`Lumitexels`]: the CPU stages of the fit
//! (clustering's LM jobs, starting values, previews) read them there.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use rayon::prelude::*;
use wgpu::util::DeviceExt;

use crate::backend::gpu::device::GpuContext;
use crate::backend::gpu::resident::{Chunk, DeviceSamples, SampleTexture};
use crate::backend::layout::{DepthView, GpuLens};
use crate::backend::layout::{GpuSample, SAMPLES_PER_ROW};
use crate::backend::ResampleStats;
use crate::io::error::ScanError;
use crate::io::scan::Scan;
use crate::model::atlas::Atlas;
use crate::model::lumitexels::Lumitexels;
use crate::model::photo::PixelStatus;
use crate::model::visibility::{MeshBvh, Rejection, VisibilityOptions, VisibilityPath};

pub const DEPTH_VIEW: &str = include_str!("../../../shaders/shared/depth_view.wgsl");

pub const DEPTH: &str = include_str!("../../../shaders/depth.wgsl");

pub const RESAMPLE_IMAGE: &str = include_str!("../../../shaders/resample_image.wgsl");

pub const LENS: &str = include_str!("../../../shaders/shared/lens.wgsl");

/// The visibility stages as compiled: (name, full source), `depth_view.wgsl` and (for
/// `resample_image`, which reads photographs and writes samples) `lens.wgsl` and
/// `sample.wgsl` prepended.
pub fn stages() -> Vec<(&'static str, String)> {
    vec![
        ("depth", format!("{DEPTH_VIEW}\n{DEPTH}")),
        (
            "resample_image",
            format!(
                "{DEPTH_VIEW}\n{LENS}\n{}\n{RESAMPLE_IMAGE}",
                super::shaders::SAMPLE
            ),
        ),
    ]
}

/// The code a decision gets in the count pass: a [`Rejection`] as its discriminant, or
/// this for an accepted pair.
pub const ACCEPTED: u8 = 10;

/// One photograph of a batch (`Image` in shaders/resample_image.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuImage {
    pub camera: DepthView,
    pub light: DepthView,
    pub centre: [f32; 4],
    pub light_position: [f32; 4],
    pub intensity: [f32; 4],
    pub lens: GpuLens,
}

/// An atlas texel's surface point and normal (`Texel`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuTexel {
    pub position: [f32; 4],
    pub normal: [f32; 4],
}

/// The sample columns the kernels do not read (`SampleExtra`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuSampleExtra {
    pub w_i: [f32; 3],
    pub image: u32,
    pub w_o: [f32; 3],
    pub pad: f32,
}

/// `Uniforms` of shaders/resample_image.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuResampleUniforms {
    pub texels: u32,
    pub images: u32,
    /// 0: count, 1: write.
    pub mode: u32,
    pub first_image: u32,
    pub window_start: u32,
    pub window_len: u32,
    /// [`GpuVisibilityOptions::slope_scale`], for the camera test's tolerance.
    pub slope_scale: f32,
    pub pad1: u32,
    pub min_cos_view: f32,
    pub min_cos_light: f32,
    pub eps: f32,
    pub edge_guard: f32,
}

/// Most photographs a batch holds: the length of `resample_image`'s uniform array of
/// images (MAX_BATCH_IMAGES in shaders/resample_image.wgsl).
pub const MAX_BATCH_IMAGES: usize = 32;

/// Settings of the GPU path (the acceptance thresholds are the shared
/// [`VisibilityOptions`]).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct GpuVisibilityOptions {
    /// Photographs per batch (at most [`MAX_BATCH_IMAGES`]); default 4. GPU memory for a batch is about
    /// `images × (16 + 4) × W × H` bytes (photograph as RGBA32F with its pixel status, and
    /// the camera's depth) plus `images × 4 × S²` (shadow maps).
    pub images_per_batch: usize,
    /// Shadow map side in texels; None: [`shadow_map_size`].
    pub shadow_map_size: Option<u32>,
    /// Slope-scaled depth bias, in units of a depth texel's depth change: 1 covers the
    /// half-texel offset between a point and the centre of the texel that holds it (in
    /// both axes) on a plane; default 1.5 adds room for curvature.
    pub slope_scale: f32,
    /// Constant depth bias (units of the depth format's resolution); default 8.
    pub constant_bias: i32,
    /// Samples per write window (rounded up to whole texture rows of 4096); None: as many
    /// as one storage binding holds. Each window streams the photographs once more.
    pub window_samples: Option<usize>,
    /// Samples read back to the host at a time (each piece's staging copy is freed
    /// before the next); default 2^21, 64 MiB of each of the two sample buffers.
    pub read_back_samples: usize,
}

impl Default for GpuVisibilityOptions {
    fn default() -> Self {
        GpuVisibilityOptions {
            images_per_batch: 4,
            shadow_map_size: None,
            slope_scale: 1.5,
            constant_bias: 8,
            window_samples: None,
            read_back_samples: 1 << 21,
        }
    }
}

/// The object's bounding sphere: the centre of its bounding box and half its diagonal.
pub fn bounding_sphere(scan: &Scan) -> (Vec3, f32) {
    let (lo, hi) = scan.mesh.bounds();
    (0.5 * (lo + hi), 0.5 * (hi - lo).length())
}

/// The shadow map side chosen for a scan: a shadow texel at most half an atlas texel's
/// size on the surface (`sqrt(area / covered texels)`), rounded up to a power of two in
/// [1024, 4096] (and the adapter's limit; below 1024 the depth bias, a texel's worth,
/// would grow to the scale of relief that shadows itself). A texel's lit test is made at
/// its centre, so a boundary placed within a quarter texel is placed within what its
/// samples can tell; finer maps only cost rendering (they were half of lavapipe's
/// resampling). The camera's pixel footprint once set the size too: on the default
/// synthetic scan that gave 2048² where this gives 1024², and the GPU fits' per-texel BRDF
/// errors were 0.910% and 0.909% (512²: 0.909%; the CPU's ray casts: 0.908%).
pub fn shadow_map_size(scan: &Scan, atlas: &Atlas, max_dimension: u32) -> u32 {
    let (_, radius) = bounding_sphere(scan);
    let area: f32 = scan
        .mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| scan.mesh.positions[i as usize]);
            0.5 * (b - a).cross(c - a).length()
        })
        .sum();
    let texel = (area / atlas.texels.len().max(1) as f32).sqrt();
    let wanted = (2.0 * 2.0 * radius / texel).ceil().max(1.0) as u32;
    wanted
        .next_power_of_two()
        .clamp(1024, 4096)
        .min(max_dimension)
}

/// What the GPU path produced.
pub struct GpuResampled {
    pub lumitexels: Lumitexels,
    pub stats: ResampleStats,
    pub shadow_map_size: u32,
}

pub(crate) const WORKGROUP: u32 = 64;

/// Decoded photographs the count pass keeps for the write pass and its windows (16 bytes a
/// pixel); past this the rest are decoded again for each window. 256 MiB holds 54
/// photographs of 640×480, or 218 of 320×240 (the big synthetic scan has 150).
const PHOTO_CACHE_BYTES: usize = 256 << 20;

/// One photograph as the resampling shader reads it: RGB and the pixel status.
struct UploadPhoto {
    width: u32,
    height: u32,
    pixels: Vec<[f32; 4]>,
}

pub(crate) const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// The two pipelines of this stage, built once per context.
pub struct GpuResampler {
    pub(crate) ctx: std::sync::Arc<GpuContext>,
    /// The settings every resampling of this resampler uses.
    pub options: GpuVisibilityOptions,
    pub(crate) shadow_pipeline: wgpu::RenderPipeline,
    pub(crate) camera_pipeline: wgpu::RenderPipeline,
    pub(crate) depth_layout: wgpu::BindGroupLayout,
    pub(crate) resample_pipeline: wgpu::ComputePipeline,
    pub(crate) resample_layout: wgpu::BindGroupLayout,
}

pub(crate) fn layout_entry(
    binding: u32,
    visibility: wgpu::ShaderStages,
    ty: wgpu::BindingType,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty,
        count: None,
    }
}

pub(crate) fn storage_ty(read_only: bool) -> wgpu::BindingType {
    wgpu::BindingType::Buffer {
        ty: wgpu::BufferBindingType::Storage { read_only },
        has_dynamic_offset: false,
        min_binding_size: None,
    }
}

pub(crate) fn uniform_ty() -> wgpu::BindingType {
    wgpu::BindingType::Buffer {
        ty: wgpu::BufferBindingType::Uniform,
        has_dynamic_offset: false,
        min_binding_size: None,
    }
}

pub(crate) fn texture_ty(sample_type: wgpu::TextureSampleType) -> wgpu::BindingType {
    wgpu::BindingType::Texture {
        sample_type,
        view_dimension: wgpu::TextureViewDimension::D2Array,
        multisampled: false,
    }
}

/// Resources of one batch, allocated once and reused.
pub(crate) struct BatchResources {
    pub(crate) photos: wgpu::Texture,
    pub(crate) camera_depth: wgpu::Texture,
    pub(crate) shadow_depth: wgpu::Texture,
}

impl GpuResampler {
    pub fn new(
        ctx: impl Into<std::sync::Arc<GpuContext>>,
        options: &GpuVisibilityOptions,
    ) -> GpuResampler {
        let ctx = ctx.into();
        let device = &ctx.device;
        let stages = stages();
        let module =
            |name: &str| crate::backend::gpu::dispatch::shader_module(device, &stages, name);
        let depth_module = module("depth");
        let resample_module = module("resample_image");
        let depth_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("depth"),
            entries: &[layout_entry(0, wgpu::ShaderStages::VERTEX, uniform_ty())],
        });
        let depth_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("depth"),
                bind_group_layouts: &[Some(&depth_layout)],
                immediate_size: 0,
            });
        let depth_pipeline = |label: &str, bias: wgpu::DepthBiasState| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&depth_pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &depth_module,
                    entry_point: Some("depth"),
                    compilation_options: Default::default(),
                    buffers: &[Some(wgpu::VertexBufferLayout {
                        array_stride: 12,
                        step_mode: wgpu::VertexStepMode::Vertex,
                        attributes: &[wgpu::VertexAttribute {
                            format: wgpu::VertexFormat::Float32x3,
                            offset: 0,
                            shader_location: 0,
                        }],
                    })],
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    // Both sides: the mesh need not be closed or consistently wound.
                    cull_mode: None,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias,
                }),
                multisample: Default::default(),
                fragment: None,
                multiview_mask: None,
                cache: None,
            })
        };
        // Shadow maps carry the slope-scaled bias; camera maps none (see
        // camera_tolerance in the shader: the point's own normal gives its slope there).
        let shadow_pipeline = depth_pipeline(
            "shadow map",
            wgpu::DepthBiasState {
                constant: options.constant_bias,
                slope_scale: options.slope_scale,
                clamp: 0.0,
            },
        );
        let camera_pipeline = depth_pipeline("camera depth", wgpu::DepthBiasState::default());
        use wgpu::ShaderStages as S;
        let c = S::COMPUTE;
        let resample_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("resample_image"),
            entries: &[
                layout_entry(0, c, uniform_ty()),
                layout_entry(1, c, storage_ty(true)),
                layout_entry(2, c, uniform_ty()),
                layout_entry(
                    3,
                    c,
                    texture_ty(wgpu::TextureSampleType::Float { filterable: false }),
                ),
                layout_entry(4, c, texture_ty(wgpu::TextureSampleType::Depth)),
                layout_entry(5, c, texture_ty(wgpu::TextureSampleType::Depth)),
                layout_entry(6, c, storage_ty(false)),
                layout_entry(7, c, storage_ty(true)),
                layout_entry(8, c, storage_ty(false)),
                layout_entry(9, c, storage_ty(false)),
                layout_entry(10, c, storage_ty(false)),
            ],
        });
        let resample_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("resample_image"),
                bind_group_layouts: &[Some(&resample_layout)],
                immediate_size: 0,
            });
        let resample_pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("resample_image"),
            layout: Some(&resample_pipeline_layout),
            module: &resample_module,
            entry_point: Some("resample_image"),
            compilation_options: Default::default(),
            cache: None,
        });
        GpuResampler {
            ctx,
            options: *options,
            shadow_pipeline,
            camera_pipeline,
            depth_layout,
            resample_pipeline,
            resample_layout,
        }
    }

    pub(crate) fn buffer(
        &self,
        label: &str,
        bytes: &[u8],
        usage: wgpu::BufferUsages,
    ) -> wgpu::Buffer {
        let padded = [0u8; 16];
        let contents = if bytes.is_empty() { &padded[..] } else { bytes };
        self.ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage,
            })
    }

    fn empty(&self, label: &str, bytes: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(16).next_multiple_of(4),
            usage,
            mapped_at_creation: false,
        })
    }

    fn texture(
        &self,
        label: &str,
        (width, height, layers): (u32, u32, u32),
        format: wgpu::TextureFormat,
        usage: wgpu::TextureUsages,
    ) -> wgpu::Texture {
        self.ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: layers,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage,
            view_formats: &[],
        })
    }

    /// Submit `encoder`, copy `buffer[..bytes]` back and return it.
    fn read_back(
        &self,
        encoder: wgpu::CommandEncoder,
        buffer: &wgpu::Buffer,
        bytes: u64,
    ) -> Vec<u8> {
        crate::backend::gpu::dispatch::read_back_bytes(&self.ctx, encoder, buffer, bytes)
    }

    fn encoder(&self) -> wgpu::CommandEncoder {
        self.ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }

    /// Visibility and resampling of every photograph of `scan` for every texel of
    /// `atlas`. `on_decisions(first_image, images, codes)` receives each batch's decisions
    /// (`codes[t * images + k]`: a [`Rejection`] discriminant or [`ACCEPTED`]);
    /// `on_image` is called once per photograph and pass (progress).
    pub fn resample(
        &self,
        scan: &Scan,
        atlas: &Atlas,
        visibility: &VisibilityOptions,
        options: &GpuVisibilityOptions,
        mut on_decisions: impl FnMut(usize, usize, &[u8]),
        mut on_image: impl FnMut(usize),
    ) -> Result<GpuResampled, ScanError> {
        let start = std::time::Instant::now();
        let device = &self.ctx.device;
        let limits = &self.ctx.limits;
        let sphere = bounding_sphere(scan);
        let shadow_size = options
            .shadow_map_size
            .unwrap_or_else(|| shadow_map_size(scan, atlas, limits.max_texture_dimension_2d))
            .min(limits.max_texture_dimension_2d);
        let views: Vec<GpuImage> = scan
            .images
            .iter()
            .map(|entry| {
                let camera = &scan.cameras[entry.camera];
                let light = &scan.lights[entry.light];
                let light_view = DepthView::light(light, sphere, shadow_size).ok_or_else(|| {
                    ScanError::Invalid {
                        path: scan.json_path.clone(),
                        problem: format!(
                            "light {} is inside the object's bounding sphere, which the GPU shadow maps must see from outside; use --visibility cpu",
                            light.id
                        ),
                    }
                })?;
                let c = camera.centre;
                let l = light.position;
                let i = light.intensity;
                Ok(GpuImage {
                    camera: DepthView::camera(camera, sphere),
                    light: light_view,
                    centre: [c.x, c.y, c.z, 0.0],
                    light_position: [l.x, l.y, l.z, 0.0],
                    intensity: [i[0], i[1], i[2], 0.0],
                    lens: GpuLens::of(camera),
                })
            })
            .collect::<Result<_, ScanError>>()?;
        let texel_count = atlas.texels.len();
        let batch = options.images_per_batch.clamp(
            1,
            (limits.max_texture_array_layers as usize).min(MAX_BATCH_IMAGES),
        );
        let max_w = scan.cameras.iter().map(|c| c.width).max().unwrap_or(1);
        let max_h = scan.cameras.iter().map(|c| c.height).max().unwrap_or(1);
        // A camera with a lens has a larger (pinhole) depth view than its photograph.
        let depth_w = views
            .iter()
            .map(|v| v.camera.range[0] as u32)
            .max()
            .unwrap_or(1);
        let depth_h = views
            .iter()
            .map(|v| v.camera.range[1] as u32)
            .max()
            .unwrap_or(1);
        if max_w.max(max_h).max(depth_w).max(depth_h) > limits.max_texture_dimension_2d {
            return Err(ScanError::Invalid {
                path: scan.json_path.clone(),
                problem: format!(
                    "images of {max_w}x{max_h} exceed the GPU's {} texels a side; use --visibility cpu",
                    limits.max_texture_dimension_2d
                ),
            });
        }

        use wgpu::BufferUsages as B;
        use wgpu::TextureUsages as T;
        let positions: Vec<[f32; 3]> = scan.mesh.positions.iter().map(|p| p.to_array()).collect();
        let indices: Vec<u32> = scan.mesh.triangles.iter().flatten().copied().collect();
        let mesh = (
            self.buffer("positions", bytemuck::cast_slice(&positions), B::VERTEX),
            self.buffer("indices", bytemuck::cast_slice(&indices), B::INDEX),
            indices.len() as u32,
        );
        let texels: Vec<GpuTexel> = atlas
            .texels
            .iter()
            .map(|t| GpuTexel {
                position: t.position.extend(1.0).to_array(),
                // w: the normal's curvature, for the footprint's spread.
                normal: t.normal.extend(t.curvature).to_array(),
            })
            .collect();
        let texel_buffer = self.buffer("texels", bytemuck::cast_slice(&texels), B::STORAGE);
        let offsets_buffer = self.empty(
            "offsets",
            4 * (texel_count as u64 + 1),
            B::STORAGE | B::COPY_DST,
        );
        let cursor = self.empty(
            "cursor",
            4 * texel_count as u64,
            B::STORAGE | B::COPY_SRC | B::COPY_DST,
        );
        let codes = self.empty(
            "codes",
            4 * (texel_count * batch) as u64,
            B::STORAGE | B::COPY_SRC | B::COPY_DST,
        );
        let resources = BatchResources {
            photos: self.texture(
                "photos",
                (max_w, max_h, batch as u32),
                wgpu::TextureFormat::Rgba32Float,
                T::TEXTURE_BINDING | T::COPY_DST,
            ),
            camera_depth: self.texture(
                "camera depth",
                (depth_w, depth_h, batch as u32),
                DEPTH_FORMAT,
                T::TEXTURE_BINDING | T::RENDER_ATTACHMENT,
            ),
            shadow_depth: self.texture(
                "shadow maps",
                (shadow_size, shadow_size, batch as u32),
                DEPTH_FORMAT,
                T::TEXTURE_BINDING | T::RENDER_ATTACHMENT,
            ),
        };
        let array_view = |t: &wgpu::Texture| {
            t.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2Array),
                ..Default::default()
            })
        };
        let photo_view = array_view(&resources.photos);
        let camera_view = array_view(&resources.camera_depth);
        let shadow_view = array_view(&resources.shadow_depth);

        let mut stats = ResampleStats {
            texels: texel_count,
            pairs: (texel_count * scan.images.len()) as u64,
            bad_pixels: vec![0; scan.images.len()],
            masked_pixels: vec![0; scan.images.len()],
            samples_per_image: vec![0; scan.images.len()],
            photo_max: vec![[0.0; 3]; scan.images.len()],
            ..Default::default()
        };
        let batches: Vec<std::ops::Range<usize>> = (0..scan.images.len())
            .step_by(batch)
            .map(|b| b..(b + batch).min(scan.images.len()))
            .collect();

        // A batch's photographs as the GPU reads them: RGB and the pixel status, with
        // their sizes; decoded once for the count pass and, within PHOTO_CACHE_BYTES,
        // kept for the write pass rather than decoded again.
        let load = |range: &std::ops::Range<usize>,
                    stats: Option<&mut ResampleStats>|
         -> Result<Vec<UploadPhoto>, ScanError> {
            let photos: Vec<crate::model::photo::Photo> = range
                .clone()
                .into_par_iter()
                .map(|k| scan.load_photo(k))
                .collect::<Result<_, _>>()?;
            if let Some(stats) = stats {
                for (k, photo) in range.clone().zip(&photos) {
                    stats.bad_pixels[k] = photo.bad_pixels;
                    stats.masked_pixels[k] = photo.masked_pixels;
                    stats.photo_max[k] = photo.max();
                }
            }
            Ok(photos
                .iter()
                .map(|photo| UploadPhoto {
                    width: photo.width as u32,
                    height: photo.height as u32,
                    pixels: photo
                        .rgb
                        .iter()
                        .zip(&photo.status)
                        .map(|(c, s)| {
                            let status = match s {
                                PixelStatus::Ok => 0.0,
                                PixelStatus::Masked => 1.0,
                                PixelStatus::Bad => 2.0,
                            };
                            [c[0], c[1], c[2], status]
                        })
                        .collect(),
                })
                .collect())
        };
        // One batch: upload its photographs, render its maps, run one mode.
        let run_batch = |range: &std::ops::Range<usize>,
                         photos: &[UploadPhoto],
                         uniforms: GpuResampleUniforms,
                         samples: &wgpu::Buffer,
                         extras: &wgpu::Buffer|
         -> wgpu::CommandEncoder {
            for (layer, photo) in photos.iter().enumerate() {
                self.ctx.queue.write_texture(
                    wgpu::TexelCopyTextureInfo {
                        texture: &resources.photos,
                        mip_level: 0,
                        origin: wgpu::Origin3d {
                            x: 0,
                            y: 0,
                            z: layer as u32,
                        },
                        aspect: wgpu::TextureAspect::All,
                    },
                    bytemuck::cast_slice(&photo.pixels),
                    wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(16 * photo.width),
                        rows_per_image: Some(photo.height),
                    },
                    wgpu::Extent3d {
                        width: photo.width,
                        height: photo.height,
                        depth_or_array_layers: 1,
                    },
                );
            }
            let mut encoder = self.encoder();
            // Only the count pass tests visibility (the write pass reads its codes).
            let decides = uniforms.mode == 0;
            for (layer, k) in range.clone().enumerate().filter(|_| decides) {
                self.render_depth(
                    &mut encoder,
                    &mesh,
                    &views[k].camera,
                    &self.camera_pipeline,
                    &resources.camera_depth,
                    layer as u32,
                );
                self.render_depth(
                    &mut encoder,
                    &mesh,
                    &views[k].light,
                    &self.shadow_pipeline,
                    &resources.shadow_depth,
                    layer as u32,
                );
            }
            // The uniform array is always whole: the batch's images, then zeros.
            let mut batch_images = views[range.clone()].to_vec();
            batch_images.resize(MAX_BATCH_IMAGES, bytemuck::Zeroable::zeroed());
            let images = self.buffer("images", bytemuck::cast_slice(&batch_images), B::UNIFORM);
            let uniform = self.buffer("uniforms", bytemuck::bytes_of(&uniforms), B::UNIFORM);
            let entries = [
                uniform.as_entire_binding(),
                texel_buffer.as_entire_binding(),
                images.as_entire_binding(),
                wgpu::BindingResource::TextureView(&photo_view),
                wgpu::BindingResource::TextureView(&camera_view),
                wgpu::BindingResource::TextureView(&shadow_view),
                codes.as_entire_binding(),
                offsets_buffer.as_entire_binding(),
                cursor.as_entire_binding(),
                samples.as_entire_binding(),
                extras.as_entire_binding(),
            ];
            let entries: Vec<wgpu::BindGroupEntry> = entries
                .into_iter()
                .enumerate()
                .map(|(binding, resource)| wgpu::BindGroupEntry {
                    binding: binding as u32,
                    resource,
                })
                .collect();
            let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("resample_image"),
                layout: &self.resample_layout,
                entries: &entries,
            });
            let groups = (texel_count as u32).div_ceil(WORKGROUP).max(1);
            let max = limits.max_compute_workgroups_per_dimension.min(65535);
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("resample_image"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&self.resample_pipeline);
                pass.set_bind_group(0, &group, &[]);
                pass.dispatch_workgroups(groups.min(max), groups.div_ceil(max), 1);
            }
            encoder
        };
        let uniforms = |mode: u32, range: &std::ops::Range<usize>, window: (usize, usize)| {
            GpuResampleUniforms {
                texels: texel_count as u32,
                images: range.len() as u32,
                mode,
                first_image: range.start as u32,
                window_start: window.0 as u32,
                window_len: window.1 as u32,
                slope_scale: options.slope_scale,
                pad1: 0,
                min_cos_view: visibility.min_cos_view,
                min_cos_light: visibility.min_cos_light,
                eps: visibility.ray_epsilon * scan.mesh.bounds_diagonal(),
                edge_guard: visibility.edge_guard,
            }
        };

        // Count pass: decisions and per-texel counts (in `cursor`). Which pairs it
        // accepted is kept, a bit a pair (texel-major within each batch, as `codes`), for
        // the write pass.
        let dummy = self.empty("unused", 64, B::STORAGE);
        let mut accepted: Vec<Vec<u64>> = Vec::with_capacity(batches.len());
        let mut kept: Vec<Option<Vec<UploadPhoto>>> = Vec::with_capacity(batches.len());
        let mut kept_bytes = 0;
        for range in &batches {
            let photos = load(range, Some(&mut stats))?;
            let encoder = run_batch(range, &photos, uniforms(0, range, (0, 0)), &dummy, &dummy);
            let bytes: usize = photos.iter().map(|p| 16 * p.pixels.len()).sum();
            if kept_bytes + bytes <= PHOTO_CACHE_BYTES {
                kept_bytes += bytes;
                kept.push(Some(photos));
            } else {
                kept.push(None);
            }
            let words = texel_count * range.len();
            let bytes = self.read_back(encoder, &codes, 4 * words as u64);
            let decided: Vec<u8> = bytemuck::cast_slice::<u8, u32>(&bytes)
                .iter()
                .map(|&c| c as u8)
                .collect();
            for row in decided.chunks(range.len()) {
                for (k, &code) in row.iter().enumerate() {
                    if code == ACCEPTED {
                        stats.samples_per_image[range.start + k] += 1;
                    } else {
                        stats.rejected.add(rejection_of(code));
                    }
                }
            }
            let mut bits = vec![0u64; decided.len().div_ceil(64)];
            for (i, _) in decided.iter().enumerate().filter(|(_, &c)| c == ACCEPTED) {
                bits[i / 64] |= 1 << (i % 64);
            }
            accepted.push(bits);
            on_decisions(range.start, range.len(), &decided);
            for k in range.clone() {
                on_image(k);
            }
        }
        let counts: Vec<u32> = bytemuck::cast_slice::<u8, u32>(&self.read_back(
            self.encoder(),
            &cursor,
            4 * texel_count as u64,
        ))
        .to_vec();
        let mut offsets = Vec::with_capacity(texel_count + 1);
        let mut total: u64 = 0;
        offsets.push(0u32);
        for &c in &counts {
            total += c as u64;
            if total > u32::MAX as u64 {
                return Err(ScanError::Invalid {
                    path: scan.json_path.clone(),
                    problem: format!("more than {} samples exceed the 2^32 a lumitexel buffer can index; use a smaller atlas", u32::MAX),
                });
            }
            offsets.push(total as u32);
        }
        let total = total as usize;
        stats.samples = total;
        self.ctx
            .queue
            .write_buffer(&offsets_buffer, 0, bytemuck::cast_slice(&offsets));

        // The backend's sample textures, chunked as GpuBackend::ensure_uploaded chunks.
        let chunk_rows = (limits.max_texture_dimension_2d as usize).min(8192);
        let per_chunk = chunk_rows * SAMPLES_PER_ROW;
        let textures: Vec<(usize, usize, wgpu::Texture)> = (0..total.max(1))
            .step_by(per_chunk)
            .map(|base| {
                let len = per_chunk.min(total - base.min(total));
                let rows = len.div_ceil(SAMPLES_PER_ROW).max(1) as u32;
                (
                    base,
                    len,
                    self.texture(
                        "samples",
                        (2 * SAMPLES_PER_ROW as u32, rows, 1),
                        wgpu::TextureFormat::Rgba32Float,
                        T::TEXTURE_BINDING | T::COPY_DST | T::COPY_SRC,
                    ),
                )
            })
            .collect();
        let extras: Vec<wgpu::Texture> = textures
            .iter()
            .map(|(_, len, _)| {
                let rows = len.div_ceil(SAMPLES_PER_ROW).max(1) as u32;
                self.texture(
                    "sample extras",
                    (2 * SAMPLES_PER_ROW as u32, rows, 1),
                    wgpu::TextureFormat::Rgba32Float,
                    T::TEXTURE_BINDING | T::COPY_DST,
                )
            })
            .collect();

        // Write pass, in windows of whole texture rows that fit one storage binding.
        let max_binding = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size) as usize;
        let row_bytes = SAMPLES_PER_ROW * std::mem::size_of::<GpuSample>();
        let window_rows = options
            .window_samples
            .map_or(max_binding / row_bytes, |w| w.div_ceil(SAMPLES_PER_ROW))
            .clamp(1, (max_binding / row_bytes).max(1));
        let window_len = window_rows * SAMPLES_PER_ROW;
        let window_samples =
            window_len.min(total.next_multiple_of(SAMPLES_PER_ROW).max(SAMPLES_PER_ROW));
        let samples_buffer = self.empty(
            "samples",
            (window_samples * 32) as u64,
            B::STORAGE | B::COPY_SRC | B::COPY_DST,
        );
        let extras_buffer = self.empty(
            "extras",
            (window_samples * 32) as u64,
            B::STORAGE | B::COPY_SRC | B::COPY_DST,
        );
        let mut lt = Lumitexels {
            offsets: offsets.clone(),
            image: Vec::with_capacity(total).into(),
            w_i: Vec::with_capacity(total).into(),
            w_o: Vec::with_capacity(total).into(),
            cos_i: Vec::with_capacity(total),
            cos_o: Vec::with_capacity(total),
            cos_io: Vec::with_capacity(total).into(),
            r: Vec::with_capacity(total).into(),
            spread: Vec::with_capacity(total).into(),
            device: Default::default(),
        };
        let mut window_start = 0;
        while window_start < total {
            let len = window_samples.min(total - window_start);
            let mut encoder = self.encoder();
            encoder.clear_buffer(&cursor, 0, None);
            encoder.clear_buffer(&samples_buffer, 0, None);
            self.ctx.queue.submit(Some(encoder.finish()));
            for ((range, bits), photos) in batches.iter().zip(&accepted).zip(&kept) {
                let codes_of_batch: Vec<u32> = (0..texel_count * range.len())
                    .map(|i| {
                        if bits[i / 64] >> (i % 64) & 1 == 1 {
                            ACCEPTED as u32
                        } else {
                            0
                        }
                    })
                    .collect();
                self.ctx
                    .queue
                    .write_buffer(&codes, 0, bytemuck::cast_slice(&codes_of_batch));
                let loaded;
                let photos = match photos {
                    Some(p) => p,
                    None => {
                        loaded = load(range, None)?;
                        &loaded
                    }
                };
                let encoder = run_batch(
                    range,
                    photos,
                    uniforms(1, range, (window_start, len)),
                    &samples_buffer,
                    &extras_buffer,
                );
                self.ctx.queue.submit(Some(encoder.finish()));
                for k in range.clone() {
                    on_image(k);
                }
            }
            // Into the backend's textures, row by row range within each chunk.
            let mut encoder = self.encoder();
            let first_row = window_start / SAMPLES_PER_ROW;
            let rows = len.div_ceil(SAMPLES_PER_ROW);
            let mut row = first_row;
            while row < first_row + rows {
                let chunk = row / chunk_rows;
                let in_chunk = (chunk_rows - row % chunk_rows).min(first_row + rows - row);
                for (buffer, texture) in [
                    (&samples_buffer, &textures[chunk].2),
                    (&extras_buffer, &extras[chunk]),
                ] {
                    encoder.copy_buffer_to_texture(
                        wgpu::TexelCopyBufferInfo {
                            buffer,
                            layout: wgpu::TexelCopyBufferLayout {
                                offset: ((row - first_row) * row_bytes) as u64,
                                bytes_per_row: Some(row_bytes as u32),
                                rows_per_image: Some(in_chunk as u32),
                            },
                        },
                        wgpu::TexelCopyTextureInfo {
                            texture,
                            mip_level: 0,
                            origin: wgpu::Origin3d {
                                x: 0,
                                y: (row % chunk_rows) as u32,
                                z: 0,
                            },
                            aspect: wgpu::TextureAspect::All,
                        },
                        wgpu::Extent3d {
                            width: 2 * SAMPLES_PER_ROW as u32,
                            height: in_chunk as u32,
                            depth_or_array_layers: 1,
                        },
                    );
                }
                row += in_chunk;
            }
            self.ctx.queue.submit(Some(encoder.finish()));
            // The host's copy, for what runs on the host (previews, the CPU references,
            // compare); the device's kernels read the textures written above.
            // Read back in pieces: a window is up to the largest storage binding (on
            // lavapipe every sample of a big scan), and reading it whole held each of its
            // buffers twice more on the host (staging and copy), 30M samples: 3.6 GB.
            let piece = options.read_back_samples.max(1);
            for first in (0..len).step_by(piece) {
                let count = piece.min(len - first);
                let (offset, bytes) = ((first * 32) as u64, (count * 32) as u64);
                let read = |buffer: &wgpu::Buffer| {
                    crate::backend::gpu::dispatch::read_back_range(
                        &self.ctx,
                        self.encoder(),
                        buffer,
                        offset,
                        bytes,
                    )
                };
                let samples = read(&samples_buffer);
                let extra_bytes = read(&extras_buffer);
                let (image, w_i, w_o, r, cos_io, spread) = (
                    &mut *lt.image,
                    &mut *lt.w_i,
                    &mut *lt.w_o,
                    &mut *lt.r,
                    &mut *lt.cos_io,
                    &mut *lt.spread,
                );
                for (s, e) in bytemuck::cast_slice::<u8, GpuSample>(&samples)
                    .iter()
                    .zip(bytemuck::cast_slice::<u8, GpuSampleExtra>(&extra_bytes))
                {
                    image.push(e.image);
                    w_i.push(e.w_i);
                    w_o.push(e.w_o);
                    lt.cos_i.push(s.cos_i);
                    lt.cos_o.push(s.cos_o);
                    cos_io.push(s.cos_io);
                    r.push([s.r, s.g, s.b]);
                    spread.push(s.spread);
                }
            }
            // Every texel must have written exactly what it counted: both passes run the
            // same compiled decisions on the same maps.
            let written: Vec<u32> = bytemuck::cast_slice::<u8, u32>(&self.read_back(
                self.encoder(),
                &cursor,
                4 * texel_count as u64,
            ))
            .to_vec();
            let differ = written.iter().zip(&counts).filter(|(a, b)| a != b).count();
            if differ > 0 {
                return Err(ScanError::Invalid {
                    path: scan.json_path.clone(),
                    problem: format!("GPU resampling decided {differ} texels differently in its count and write passes; use --visibility cpu"),
                });
            }
            window_start += len;
        }
        stats.seconds = start.elapsed().as_secs_f64();
        // The samples stay on the device as the data set's copy there, in the GPU backend's
        // layout, with their directions (`SampleExtra`: w_i and image, w_o), what
        // relighting and the normal fit read: a GPU backend on this context uploads nothing.
        let view = |texture: wgpu::Texture| SampleTexture {
            view: texture.create_view(&wgpu::TextureViewDescriptor::default()),
            _texture: texture,
        };
        let chunks = textures
            .into_iter()
            .zip(extras)
            .filter(|((_, len, _), _)| *len > 0)
            .map(|((base, len, texture), extras)| Chunk {
                base,
                len,
                samples: view(texture),
                extras: std::sync::Arc::new(view(extras)).into(),
            })
            .collect();
        lt.device.attach(std::sync::Arc::new(DeviceSamples {
            context: self.ctx.id,
            chunks,
        }));
        Ok(GpuResampled {
            lumitexels: lt,
            stats,
            shadow_map_size: shadow_size,
        })
    }
}

impl crate::backend::Resampler for GpuResampler {
    fn name(&self) -> String {
        format!("gpu ({})", self.ctx.adapter.name)
    }

    fn path(&self) -> VisibilityPath {
        VisibilityPath::Gpu
    }

    fn steps(&self, images: usize) -> u64 {
        // The count pass and (at least) one write pass each stream every photograph.
        2 * images as u64
    }

    fn resample(
        &self,
        scan: &Scan,
        atlas: &Atlas,
        _bvh: &MeshBvh,
        visibility: &VisibilityOptions,
        on_step: &mut dyn FnMut(),
    ) -> Result<crate::backend::Resampled, ScanError> {
        let out = GpuResampler::resample(
            self,
            scan,
            atlas,
            visibility,
            &self.options,
            |_, _, _| {},
            |_| on_step(),
        )?;
        Ok(crate::backend::Resampled {
            lumitexels: out.lumitexels,
            stats: out.stats,
            shadow_map_size: Some(out.shadow_map_size),
        })
    }
}

/// The rejection a decision code stands for.
pub fn rejection_of(code: u8) -> Rejection {
    match code {
        0 => Rejection::GrazingView,
        1 => Rejection::BehindCamera,
        2 => Rejection::OutsideImage,
        3 => Rejection::Masked,
        4 => Rejection::GrazingLight,
        5 => Rejection::Occluded,
        6 => Rejection::Shadowed,
        7 => Rejection::BadPixel,
        8 => Rejection::DepthEdge,
        _ => Rejection::ShadowEdge,
    }
}

#[cfg(test)]
mod tests {
    use crate::model::camera::Camera;
    use crate::model::camera::Light;
    use glam::{Mat4, Vec2, Vec3};

    use crate::backend::layout::DepthView;

    fn camera() -> Camera {
        let world_to_camera =
            Mat4::from_rotation_y(0.3) * Mat4::from_translation(Vec3::new(0.1, -0.2, 3.0));
        Camera {
            id: "c".into(),
            width: 64,
            height: 48,
            fx: 70.0,
            fy: 72.0,
            cx: 31.0,
            cy: 25.0,
            world_to_camera,
            centre: world_to_camera.inverse().transform_point3(Vec3::ZERO),
            lens: None,
        }
    }

    /// The depth view projects like the camera, its clip coordinates land on the same
    /// pixel (NDC y up, row 0 at the top), and linear_depth inverts the stored depth.
    #[test]
    fn depth_view_projects_like_the_camera_and_inverts_its_depth() {
        let cam = camera();
        let view = DepthView::camera(&cam, (Vec3::ZERO, 1.0));
        for p in [
            Vec3::new(0.2, 0.1, -0.3),
            Vec3::new(-0.5, 0.4, 0.6),
            Vec3::ZERO,
        ] {
            let want = cam.project(p).unwrap();
            let got = view.project_view(view.to_view(p));
            assert!((want - got).length() < 1e-4, "{want} vs {got}");
            let [x, y, z, w] = view.clip_of_view(view.to_view(p));
            let pixel = Vec2::new((x / w + 1.0) * 0.5 * 64.0, (1.0 - y / w) * 0.5 * 48.0);
            assert!((pixel - want).length() < 1e-3, "clip {pixel} vs {want}");
            let depth = z / w;
            assert!((0.0..=1.0).contains(&depth), "depth {depth} outside [0, 1]");
            let back = view.linear_depth(depth);
            let pz = cam.to_camera(p).z;
            assert!((back - pz).abs() < 1e-5 * pz, "{back} vs {pz}");
        }
    }

    /// A light's frustum covers the whole bounding sphere and looks at its centre.
    #[test]
    fn light_frustum_covers_the_bounding_sphere() {
        let light = Light {
            id: "l".into(),
            position: Vec3::new(1.0, 2.5, -2.0),
            intensity: [1.0; 3],
        };
        let sphere = (Vec3::new(0.1, 0.0, 0.2), 0.8);
        let view = DepthView::light(&light, sphere, 1024).unwrap();
        let c = view.project_view(view.to_view(sphere.0));
        assert!((c - Vec2::splat(512.0)).length() < 1e-3);
        for d in [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z] {
            let pc = view.to_view(sphere.0 + d * sphere.1);
            let px = view.project_view(pc);
            assert!(
                px.x >= 0.0 && px.y >= 0.0 && px.x < 1024.0 && px.y < 1024.0,
                "{px}"
            );
            assert!(pc.z > view.range[2] && pc.z < view.range[3]);
        }
        let inside = Light {
            position: sphere.0,
            ..light
        };
        assert!(DepthView::light(&inside, sphere, 1024).is_none());
    }
}
