//! Scan loading and validation (SPEC section 1): `scan.json`, the mesh, the photographs.

use glam::{Mat3, Mat4, Vec2, Vec3, Vec4};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::mesh::{Mesh, MeshLoadOptions};

pub const SCAN_FORMAT: &str = "lumifit-scan/1";
pub const DEFAULT_TEXTURE_SIZE: [u32; 2] = [256, 256];

/// Everything that can be wrong with a scan. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ScanError {
    #[error("{path}: missing {what} file", path = .path.display())]
    MissingFile { path: PathBuf, what: String },
    #[error("{path}: cannot read: {source}", path = .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: malformed scan.json: {source}", path = .path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: {problem}", path = .path.display())]
    Invalid { path: PathBuf, problem: String },
    #[error("{path}: image {image} refers to unknown camera id \"{id}\"", path = .path.display())]
    UnknownCamera {
        path: PathBuf,
        image: String,
        id: String,
    },
    #[error("{path}: image {image} refers to unknown light id \"{id}\"", path = .path.display())]
    UnknownLight {
        path: PathBuf,
        image: String,
        id: String,
    },
    #[error("{path}: image is {found_w}x{found_h} but camera \"{camera}\" is {want_w}x{want_h}", path = .path.display())]
    ImageSize {
        path: PathBuf,
        camera: String,
        found_w: usize,
        found_h: usize,
        want_w: u32,
        want_h: u32,
    },
    #[error("{path}: camera \"{camera}\": world_to_camera is not a rigid transform ({problem})", path = .path.display())]
    NonRigid {
        path: PathBuf,
        camera: String,
        problem: String,
    },
    #[error("{path}: object \"{object}\" has no texture coordinates (vt); lumifit needs a UV atlas", path = .path.display())]
    NoUvs { path: PathBuf, object: String },
    #[error("{path}: degenerate triangle (face {face}, 0-based after triangulation): {problem}; pass --skip-degenerate to drop such faces", path = .path.display())]
    DegenerateTriangle {
        path: PathBuf,
        face: usize,
        problem: String,
    },
    #[error("{path}: texture coordinate of vertex {vertex} (0-based) is ({u}, {v}), outside [0,1]", path = .path.display(), u = .uv[0], v = .uv[1])]
    UvOutOfRange {
        path: PathBuf,
        vertex: usize,
        uv: [f32; 2],
    },
    #[error("{path}: cannot read EXR: {source}", path = .path.display())]
    Exr {
        path: PathBuf,
        #[source]
        source: exr::error::Error,
    },
    #[error("{path}: cannot read PNG mask: {source}", path = .path.display())]
    Png {
        path: PathBuf,
        #[source]
        source: png::DecodingError,
    },
}

// ---------------------------------------------------------------------------------------
// scan.json as written on disk

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ScanFile {
    pub format: String,
    pub mesh: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture_size: Option<[u32; 2]>,
    pub cameras: BTreeMap<String, CameraFile>,
    pub lights: BTreeMap<String, LightFile>,
    pub images: Vec<ImageFile>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraFile {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Row-major 4x4 rigid transform.
    pub world_to_camera: [[f64; 4]; 4],
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LightFile {
    pub position: [f64; 3],
    pub intensity: [f64; 3],
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ImageFile {
    pub file: String,
    pub camera: String,
    pub light: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<String>,
}

// ---------------------------------------------------------------------------------------
// The validated scan

/// A pinhole camera in OpenCV's frame (+x right, +y down, +z forward).
#[derive(Clone, Debug)]
pub struct Camera {
    pub id: String,
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub world_to_camera: Mat4,
    /// Camera centre in world coordinates.
    pub centre: Vec3,
}

impl Camera {
    pub fn rotation(&self) -> Mat3 {
        Mat3::from_mat4(self.world_to_camera)
    }

    /// World point → camera frame.
    #[inline]
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        self.world_to_camera.transform_point3(p)
    }

    /// Continuous pixel coordinates of a camera-frame point with Z > 0 (SPEC: the top-left
    /// pixel covers [0,1]x[0,1]).
    #[inline]
    pub fn project_camera(&self, pc: Vec3) -> Vec2 {
        Vec2::new(
            self.fx * pc.x / pc.z + self.cx,
            self.fy * pc.y / pc.z + self.cy,
        )
    }

    /// Continuous pixel coordinates of a world point, or None behind the camera.
    #[inline]
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        let pc = self.to_camera(p);
        (pc.z > 0.0).then(|| self.project_camera(pc))
    }

    /// Unit world-space direction of the ray through continuous pixel coordinates.
    pub fn ray_direction(&self, pixel: Vec2) -> Vec3 {
        let d = Vec3::new(
            (pixel.x - self.cx) / self.fx,
            (pixel.y - self.cy) / self.fy,
            1.0,
        );
        (self.rotation().transpose() * d).normalize()
    }

    /// Whether continuous pixel coordinates fall inside the image.
    #[inline]
    pub fn inside(&self, pixel: Vec2) -> bool {
        pixel.x >= 0.0
            && pixel.y >= 0.0
            && pixel.x < self.width as f32
            && pixel.y < self.height as f32
    }
}

/// An isotropic point light.
#[derive(Clone, Debug)]
pub struct Light {
    pub id: String,
    pub position: Vec3,
    /// Radiant intensity per channel, all > 0.
    pub intensity: [f32; 3],
}

/// One photograph: which camera, which light, where on disk.
#[derive(Clone, Debug)]
pub struct ImageEntry {
    /// As written in scan.json (used for names of outputs).
    pub name: String,
    pub path: PathBuf,
    pub camera: usize,
    pub light: usize,
    pub mask: Option<PathBuf>,
}

/// Options that change how a scan loads.
#[derive(Clone, Copy, Debug, Default)]
pub struct ScanLoadOptions {
    pub mesh: MeshLoadOptions,
}

/// A validated scan: the mesh is loaded, images are checked (size, channels) but read
/// only when needed, one at a time.
#[derive(Clone, Debug)]
pub struct Scan {
    pub dir: PathBuf,
    pub json_path: PathBuf,
    pub mesh_path: PathBuf,
    pub texture_size: [u32; 2],
    pub mesh: Mesh,
    pub cameras: Vec<Camera>,
    pub lights: Vec<Light>,
    pub images: Vec<ImageEntry>,
}

/// Largest deviation of R·Rᵀ from identity accepted as rigid (f32 exporters round).
const RIGID_TOLERANCE: f64 = 1e-4;

impl Scan {
    /// Load `scan.json` from a folder (or the file itself) and validate everything.
    pub fn load(path: &Path, options: ScanLoadOptions) -> Result<Scan, ScanError> {
        let json_path = if path.is_dir() {
            path.join("scan.json")
        } else {
            path.to_path_buf()
        };
        let dir = json_path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        if !json_path.is_file() {
            return Err(ScanError::MissingFile {
                path: json_path,
                what: "scan.json".into(),
            });
        }
        let text = std::fs::read_to_string(&json_path).map_err(|source| ScanError::Io {
            path: json_path.clone(),
            source,
        })?;
        let file: ScanFile = serde_json::from_str(&text).map_err(|source| ScanError::Json {
            path: json_path.clone(),
            source,
        })?;
        Self::from_file(file, &dir, &json_path, options)
    }

    fn from_file(
        file: ScanFile,
        dir: &Path,
        json_path: &Path,
        options: ScanLoadOptions,
    ) -> Result<Scan, ScanError> {
        let invalid = |problem: String| ScanError::Invalid {
            path: json_path.to_path_buf(),
            problem,
        };
        if file.format != SCAN_FORMAT {
            return Err(invalid(format!(
                "format is \"{}\", expected \"{SCAN_FORMAT}\"",
                file.format
            )));
        }
        let texture_size = file.texture_size.unwrap_or(DEFAULT_TEXTURE_SIZE);
        if texture_size[0] == 0
            || texture_size[1] == 0
            || texture_size[0] > 16384
            || texture_size[1] > 16384
        {
            return Err(invalid(format!(
                "texture_size {texture_size:?} must be between 1 and 16384 per side"
            )));
        }
        let mut cameras = Vec::with_capacity(file.cameras.len());
        for (id, c) in &file.cameras {
            cameras.push(validate_camera(json_path, id, c)?);
        }
        let mut lights = Vec::with_capacity(file.lights.len());
        for (id, l) in &file.lights {
            if !l.position.iter().all(|v| v.is_finite()) {
                return Err(invalid(format!("light \"{id}\": position is not finite")));
            }
            if !l.intensity.iter().all(|v| v.is_finite() && *v > 0.0) {
                return Err(invalid(format!(
                    "light \"{id}\": intensity {:?} must be finite and > 0 per channel",
                    l.intensity
                )));
            }
            lights.push(Light {
                id: id.clone(),
                position: Vec3::from_array(l.position.map(|v| v as f32)),
                intensity: l.intensity.map(|v| v as f32),
            });
        }
        if file.images.is_empty() {
            return Err(invalid("no images listed".into()));
        }
        let mut images = Vec::with_capacity(file.images.len());
        for img in &file.images {
            let camera = file
                .cameras
                .keys()
                .position(|k| *k == img.camera)
                .ok_or_else(|| ScanError::UnknownCamera {
                    path: json_path.to_path_buf(),
                    image: img.file.clone(),
                    id: img.camera.clone(),
                })?;
            let light = file
                .lights
                .keys()
                .position(|k| *k == img.light)
                .ok_or_else(|| ScanError::UnknownLight {
                    path: json_path.to_path_buf(),
                    image: img.file.clone(),
                    id: img.light.clone(),
                })?;
            let entry = ImageEntry {
                name: img.file.clone(),
                path: dir.join(&img.file),
                camera,
                light,
                mask: img.mask.as_ref().map(|m| dir.join(m)),
            };
            check_image_header(&entry, &cameras[camera])?;
            images.push(entry);
        }
        let mesh_path = dir.join(&file.mesh);
        let mesh = Mesh::load_obj(&mesh_path, options.mesh)?;
        Ok(Scan {
            dir: dir.to_path_buf(),
            json_path: json_path.to_path_buf(),
            mesh_path,
            texture_size,
            mesh,
            cameras,
            lights,
            images,
        })
    }

    /// Read photograph `index` (and its mask), marking unusable pixels.
    pub fn load_photo(&self, index: usize) -> Result<Photo, ScanError> {
        let entry = &self.images[index];
        let camera = &self.cameras[entry.camera];
        let mut photo = read_exr_rgb(&entry.path)?;
        if photo.width != camera.width as usize || photo.height != camera.height as usize {
            return Err(ScanError::ImageSize {
                path: entry.path.clone(),
                camera: camera.id.clone(),
                found_w: photo.width,
                found_h: photo.height,
                want_w: camera.width,
                want_h: camera.height,
            });
        }
        if let Some(mask_path) = &entry.mask {
            let mask = read_mask(mask_path)?;
            if mask.0 != photo.width || mask.1 != photo.height {
                return Err(ScanError::ImageSize {
                    path: mask_path.clone(),
                    camera: camera.id.clone(),
                    found_w: mask.0,
                    found_h: mask.1,
                    want_w: camera.width,
                    want_h: camera.height,
                });
            }
            for (status, &usable) in photo.status.iter_mut().zip(&mask.2) {
                if !usable && *status == PixelStatus::Ok {
                    *status = PixelStatus::Masked;
                    photo.masked_pixels += 1;
                }
            }
        }
        Ok(photo)
    }
}

/// Validate one camera of a scan.json (as [`Scan::load`] does).
pub fn camera_from_file(id: &str, c: &CameraFile) -> Result<Camera, ScanError> {
    validate_camera(Path::new("scan.json"), id, c)
}

fn validate_camera(json_path: &Path, id: &str, c: &CameraFile) -> Result<Camera, ScanError> {
    let invalid = |problem: String| ScanError::Invalid {
        path: json_path.to_path_buf(),
        problem: format!("camera \"{id}\": {problem}"),
    };
    if c.width == 0 || c.height == 0 {
        return Err(invalid(format!("size {}x{} is empty", c.width, c.height)));
    }
    if !(c.fx.is_finite() && c.fy.is_finite() && c.fx > 0.0 && c.fy > 0.0) {
        return Err(invalid(format!(
            "focal lengths fx={} fy={} must be > 0",
            c.fx, c.fy
        )));
    }
    if !(c.cx.is_finite() && c.cy.is_finite()) {
        return Err(invalid("principal point is not finite".into()));
    }
    let m = &c.world_to_camera;
    let non_rigid = |problem: String| ScanError::NonRigid {
        path: json_path.to_path_buf(),
        camera: id.to_string(),
        problem,
    };
    if !m.iter().flatten().all(|v| v.is_finite()) {
        return Err(non_rigid("it has non-finite entries".into()));
    }
    let last = m[3];
    if last[0].abs() > 1e-9
        || last[1].abs() > 1e-9
        || last[2].abs() > 1e-9
        || (last[3] - 1.0).abs() > 1e-9
    {
        return Err(non_rigid(format!(
            "last row is {last:?}, expected [0, 0, 0, 1]"
        )));
    }
    let mut worst = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[i][k] * m[j][k]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            worst = worst.max((dot - want).abs());
        }
    }
    if worst > RIGID_TOLERANCE {
        return Err(non_rigid(format!(
            "rotation part is not orthonormal: R·Rᵀ deviates from identity by {worst:.3e}"
        )));
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if det < 0.0 {
        return Err(non_rigid(
            "rotation part is a reflection (determinant -1)".into(),
        ));
    }
    let row = |r: usize| Vec4::from_array(m[r].map(|v| v as f32));
    // glam is column-major: build from rows by transposing.
    let world_to_camera = Mat4::from_cols(row(0), row(1), row(2), row(3)).transpose();
    let rot = Mat3::from_mat4(world_to_camera);
    let t = world_to_camera.w_axis.truncate();
    let centre = -(rot.transpose() * t);
    Ok(Camera {
        id: id.to_string(),
        width: c.width,
        height: c.height,
        fx: c.fx as f32,
        fy: c.fy as f32,
        cx: c.cx as f32,
        cy: c.cy as f32,
        world_to_camera,
        centre,
    })
}

/// Check an image exists, has R, G, B and the camera's size, reading only its header.
fn check_image_header(entry: &ImageEntry, camera: &Camera) -> Result<(), ScanError> {
    if !entry.path.is_file() {
        return Err(ScanError::MissingFile {
            path: entry.path.clone(),
            what: "image".into(),
        });
    }
    let meta = exr::meta::MetaData::read_from_file(&entry.path, false).map_err(|source| {
        ScanError::Exr {
            path: entry.path.clone(),
            source,
        }
    })?;
    let header = meta.headers.first().ok_or_else(|| ScanError::Invalid {
        path: entry.path.clone(),
        problem: "EXR has no layers".into(),
    })?;
    for name in ["R", "G", "B"] {
        if !header.channels.list.iter().any(|c| c.name.eq(name)) {
            return Err(ScanError::Invalid {
                path: entry.path.clone(),
                problem: format!("EXR has no channel {name} (it needs R, G, B)"),
            });
        }
    }
    let size = header.layer_size;
    if size.0 != camera.width as usize || size.1 != camera.height as usize {
        return Err(ScanError::ImageSize {
            path: entry.path.clone(),
            camera: camera.id.clone(),
            found_w: size.0,
            found_h: size.1,
            want_w: camera.width,
            want_h: camera.height,
        });
    }
    if let Some(mask) = &entry.mask {
        if !mask.is_file() {
            return Err(ScanError::MissingFile {
                path: mask.clone(),
                what: "mask".into(),
            });
        }
    }
    Ok(())
}

/// Why a pixel cannot be used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum PixelStatus {
    Ok = 0,
    /// The mask says no.
    Masked = 1,
    /// NaN, infinite or negative in some channel.
    Bad = 2,
}

/// A photograph in linear radiance, row 0 at the top.
#[derive(Clone, Debug)]
pub struct Photo {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[f32; 3]>,
    pub status: Vec<PixelStatus>,
    /// Pixels excluded for non-finite or negative values.
    pub bad_pixels: usize,
    /// Pixels excluded by the mask.
    pub masked_pixels: usize,
}

/// Read R, G, B of the first layer (half or float), flagging bad values.
pub fn read_exr_rgb(path: &Path) -> Result<Photo, ScanError> {
    let (width, height, channels) = crate::export::read_exr_channels(path, &["R", "G", "B"])?;
    let (r, g, b) = (&channels[0], &channels[1], &channels[2]);
    let mut rgb = Vec::with_capacity(width * height);
    let mut status = Vec::with_capacity(width * height);
    let mut bad_pixels = 0;
    for i in 0..width * height {
        let px = [r[i], g[i], b[i]];
        let ok = px.iter().all(|v| v.is_finite() && *v >= 0.0);
        if !ok {
            bad_pixels += 1;
        }
        rgb.push(if ok { px } else { [0.0; 3] });
        status.push(if ok {
            PixelStatus::Ok
        } else {
            PixelStatus::Bad
        });
    }
    Ok(Photo {
        width,
        height,
        rgb,
        status,
        bad_pixels,
        masked_pixels: 0,
    })
}

/// Read an 8-bit PNG mask: (width, height, usable per pixel). Nonzero colour = usable.
pub fn read_mask(path: &Path) -> Result<(usize, usize, Vec<bool>), ScanError> {
    let (w, h, levels) = read_mask_levels(path)?;
    Ok((w, h, levels.into_iter().map(|v| v != 0).collect()))
}

/// An 8-bit (or 16-bit, stripped to 8) PNG as one level per pixel: its largest colour
/// channel (alpha ignored).
pub fn read_mask_levels(path: &Path) -> Result<(usize, usize, Vec<u8>), ScanError> {
    let png_error = |source| ScanError::Png {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(|source| ScanError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(png_error)?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(png_error)?;
    let (channels, colour) = match info.color_type {
        png::ColorType::Grayscale => (1, 1),
        png::ColorType::GrayscaleAlpha => (2, 1),
        png::ColorType::Rgb => (3, 3),
        png::ColorType::Rgba => (4, 3),
        png::ColorType::Indexed => {
            return Err(ScanError::Invalid {
                path: path.to_path_buf(),
                problem: "indexed PNG masks are not supported after expansion".into(),
            })
        }
    };
    let levels = buf[..info.buffer_size()]
        .chunks_exact(channels)
        .map(|px| px[..colour].iter().copied().max().unwrap_or(0))
        .collect();
    Ok((info.width as usize, info.height as usize, levels))
}
