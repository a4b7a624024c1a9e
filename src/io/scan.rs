//! Scan loading and validation (SPEC section 1): `scan.json`, the mesh, the photographs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::{DVec2, Mat3, Mat4, Vec3, Vec4};
use serde::{Deserialize, Serialize};

use crate::io::error::{Error, ScanError};
use crate::io::exr::read_exr_rgb;
use crate::io::limits;
use crate::io::paths::{self, PathPolicy};
use crate::io::png::{read_mask, read_png_size};
use crate::model::camera::{Camera, Distortion, Intrinsics, Lens, Light};
use crate::model::mesh::{Mesh, MeshLoadOptions};
use crate::model::photo::{Photo, PixelStatus};

pub const SCAN_FORMAT: &str = "lumifit-scan/1";

pub const DEFAULT_TEXTURE_SIZE: [u32; 2] = [256, 256];

// ---------------------------------------------------------------------------------------
// scan.json as written on disk

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ScanFile {
    pub format: String,
    pub mesh: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture_size: Option<[u32; 2]>,
    #[serde(deserialize_with = "strict_cameras")]
    pub cameras: BTreeMap<String, CameraFile>,
    #[serde(deserialize_with = "strict_lights")]
    pub lights: BTreeMap<String, LightFile>,
    #[serde(deserialize_with = "strict_images")]
    pub images: Vec<ImageFile>,
}

// Duplicate ids are errors and entry counts are bounded while parsing (io/unique.rs).
fn strict_cameras<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<BTreeMap<String, CameraFile>, D::Error> {
    crate::io::unique::map(d, "camera id", limits::MAX_CAMERAS)
}
fn strict_lights<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<BTreeMap<String, LightFile>, D::Error> {
    crate::io::unique::map(d, "light id", limits::MAX_LIGHTS)
}
fn strict_images<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<ImageFile>, D::Error> {
    crate::io::unique::list(d, "image entrie", limits::MAX_IMAGES)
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
    /// Lens distortion (SPEC section 1); absent: a pinhole.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<DistortionFile>,
}

/// `"distortion"` of a camera: OpenCV's model, missing coefficients 0. Unknown keys (a
/// `k4`, a misspelt name) are refused rather than ignored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistortionFile {
    pub model: String,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

/// The only distortion model of the format.
pub const DISTORTION_MODEL: &str = "opencv";

impl DistortionFile {
    pub fn opencv(d: &Distortion) -> DistortionFile {
        DistortionFile {
            model: DISTORTION_MODEL.into(),
            k1: d.k1,
            k2: d.k2,
            p1: d.p1,
            p2: d.p2,
            k3: d.k3,
        }
    }

    pub fn coefficients(&self) -> Distortion {
        Distortion {
            k1: self.k1,
            k2: self.k2,
            p1: self.p1,
            p2: self.p2,
            k3: self.k3,
        }
    }
}

impl CameraFile {
    /// The camera's distortion, zero for a pinhole.
    pub fn lens(&self) -> Distortion {
        self.distortion
            .as_ref()
            .map(DistortionFile::coefficients)
            .unwrap_or_default()
    }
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
    /// Which paths scan.json may name (io/paths.rs).
    pub paths: PathPolicy,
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
pub(crate) const RIGID_TOLERANCE: f64 = 1e-4;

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
        let text = read_scan_json(&json_path)?;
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
        if texture_size[0] == 0 || texture_size[1] == 0 {
            return Err(invalid(format!(
                "texture_size {texture_size:?} must be at least 1 per side"
            )));
        }
        if let Some(why) = limits::atlas_too_large(texture_size[0] as u64, texture_size[1] as u64) {
            return Err(invalid(format!("texture_size {texture_size:?}: {why}")));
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
        check_unique_files(json_path, &file.images)?;
        let policy = options.paths;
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
            let path = paths::scan_file(dir, &img.file, "image", json_path, policy)?;
            let mask = match &img.mask {
                Some(m) => Some(paths::scan_file(dir, m, "mask", json_path, policy)?),
                None => None,
            };
            let entry = ImageEntry {
                name: img.file.clone(),
                path,
                camera,
                light,
                mask,
            };
            check_image_header(&entry, &cameras[camera])?;
            images.push(entry);
        }
        let mesh_path = paths::scan_file(dir, &file.mesh, "mesh", json_path, policy)?;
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

    /// Read photographs `range` (and their masks) in parallel, each as
    /// [`Scan::load_photo`] reads it: its header checked before it is decoded, so memory
    /// is bounded by the headers times the range's length, which the caller chooses. The
    /// first failing photograph in order is the error.
    pub fn load_photos(&self, range: std::ops::Range<usize>) -> Result<Vec<Photo>, ScanError> {
        use rayon::prelude::*;
        let loaded: Vec<Result<Photo, ScanError>> =
            range.into_par_iter().map(|k| self.load_photo(k)).collect();
        loaded.into_iter().collect()
    }

    /// Read photograph `index` (and its mask), marking unusable pixels.
    pub fn load_photo(&self, index: usize) -> Result<Photo, ScanError> {
        let entry = &self.images[index];
        let camera = &self.cameras[entry.camera];
        // Sizes from the headers before anything is decoded: the files may have changed
        // since the scan loaded.
        check_image_header(entry, camera)?;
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

pub(crate) fn validate_camera(
    json_path: &Path,
    id: &str,
    c: &CameraFile,
) -> Result<Camera, ScanError> {
    let invalid = |problem: String| ScanError::Invalid {
        path: json_path.to_path_buf(),
        problem: format!("camera \"{id}\": {problem}"),
    };
    check_intrinsics(c).map_err(invalid)?;
    let lens = match &c.distortion {
        None => None,
        Some(d) => {
            if d.model != DISTORTION_MODEL {
                return Err(invalid(format!(
                    "distortion model \"{}\" is not supported (only \"{DISTORTION_MODEL}\")",
                    d.model
                )));
            }
            let k = d.coefficients();
            if ![k.k1, k.k2, k.p1, k.p2, k.k3].iter().all(|v| v.is_finite()) {
                return Err(invalid("distortion coefficients are not finite".into()));
            }
            let lens = Lens::new(k);
            if let Some(lens) = &lens {
                // The image's corners must lie inside the lens's valid field, else some
                // pixels have no ray.
                let corner = |x: f64, y: f64| {
                    DVec2::new((x - c.cx) / c.fx, (y - c.cy) / c.fy).length_squared()
                };
                let (w, h) = (c.width as f64, c.height as f64);
                let worst = [corner(0., 0.), corner(w, 0.), corner(0., h), corner(w, h)]
                    .into_iter()
                    .fold(0.0, f64::max);
                // max_r2 bounds undistorted radii; a distorted corner radius r' < r for a
                // barrel lens, so compare the distorted radius the fold reaches.
                let fold = lens.max_r2.sqrt();
                let reach =
                    fold * (1.0 + lens.max_r2 * (k.k1 + lens.max_r2 * (k.k2 + lens.max_r2 * k.k3)));
                if lens.max_r2.is_finite() && worst.sqrt() >= reach {
                    return Err(invalid(format!(
                        "distortion folds back inside the image (its radial map stops growing at normalised radius {fold:.3}, the image corners reach {:.3})",
                        worst.sqrt()
                    )));
                }
            }
            lens
        }
    };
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
        lens,
    })
}

/// Focal lengths within this range of the larger image side, in pixels: from a 168°
/// field of view (0.05) to a 0.6° one (100); outside it, a number is a typo or a unit
/// mistake (millimetres, metres) and every projection would be meaningless.
pub const FOCAL_RANGE: (f64, f64) = (0.05, 100.0);

/// The intrinsics of a camera: size within the documented maxima (io/limits.rs), the
/// principal point within the image, focal lengths in [`FOCAL_RANGE`].
pub fn check_intrinsics(c: &CameraFile) -> Result<(), String> {
    if c.width == 0 || c.height == 0 {
        return Err(format!("size {}x{} is empty", c.width, c.height));
    }
    if let Some(why) = limits::image_too_large(c.width as u64, c.height as u64) {
        return Err(format!("size: {why}"));
    }
    let side = c.width.max(c.height) as f64;
    let (lo, hi) = (FOCAL_RANGE.0 * side, FOCAL_RANGE.1 * side);
    for (name, f) in [("fx", c.fx), ("fy", c.fy)] {
        if !(f.is_finite() && f >= lo && f <= hi) {
            return Err(format!(
                "focal length {name}={f:?} must be between {lo:.1} and {hi:.0} pixels ({} to {} times the larger image side)",
                FOCAL_RANGE.0, FOCAL_RANGE.1
            ));
        }
    }
    if !(c.cx.is_finite() && c.cy.is_finite()) {
        return Err("principal point is not finite".into());
    }
    if !(0.0..=c.width as f64).contains(&c.cx) || !(0.0..=c.height as f64).contains(&c.cy) {
        return Err(format!(
            "principal point ({:?}, {:?}) lies outside the {}x{} image",
            c.cx, c.cy, c.width, c.height
        ));
    }
    Ok(())
}

/// Read scan.json, refusing special files and files over the documented size before
/// reading them (and reading at most that much, for files whose size lies, e.g. in /proc).
fn read_scan_json(json_path: &Path) -> Result<String, ScanError> {
    use std::io::Read;
    paths::regular_file(json_path, "scan.json")?;
    let io = |source| ScanError::Io {
        path: json_path.to_path_buf(),
        source,
    };
    let too_big = || ScanError::Invalid {
        path: json_path.to_path_buf(),
        problem: format!(
            "is larger than {} MB, the documented maximum for scan.json",
            limits::MAX_SCAN_JSON_BYTES >> 20
        ),
    };
    let file = std::fs::File::open(json_path).map_err(io)?;
    if file.metadata().map_err(io)?.len() > limits::MAX_SCAN_JSON_BYTES {
        return Err(too_big());
    }
    let mut text = String::new();
    file.take(limits::MAX_SCAN_JSON_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(io)?;
    if text.len() as u64 > limits::MAX_SCAN_JSON_BYTES {
        return Err(too_big());
    }
    Ok(text)
}

/// A photograph listed twice would count its samples twice.
fn check_unique_files(json_path: &Path, images: &[ImageFile]) -> Result<(), ScanError> {
    let mut seen = std::collections::HashMap::with_capacity(images.len());
    for (i, img) in images.iter().enumerate() {
        let key = Path::new(&img.file).components().collect::<PathBuf>();
        if let Some(first) = seen.insert(key, i) {
            return Err(ScanError::Invalid {
                path: json_path.to_path_buf(),
                problem: format!(
                    "images[{i}] lists \"{}\" again (first as images[{first}]); each photograph may appear once",
                    img.file
                ),
            });
        }
    }
    Ok(())
}

/// Check an image exists, has R, G, B and the camera's size, and that its mask has the
/// camera's size, reading only their headers.
pub(crate) fn check_image_header(entry: &ImageEntry, camera: &Camera) -> Result<(), ScanError> {
    paths::regular_file(&entry.path, "image")?;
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
    for h in &meta.headers {
        if let Some(why) = limits::image_too_large(h.layer_size.0 as u64, h.layer_size.1 as u64) {
            return Err(ScanError::Invalid {
                path: entry.path.clone(),
                problem: format!("an EXR layer of {why}"),
            });
        }
    }
    if let Some(mask) = &entry.mask {
        paths::regular_file(mask, "mask")?;
        let (w, h) = read_png_size(mask)?;
        if w != camera.width as usize || h != camera.height as usize {
            return Err(ScanError::ImageSize {
                path: mask.clone(),
                camera: camera.id.clone(),
                found_w: w,
                found_h: h,
                want_w: camera.width,
                want_h: camera.height,
            });
        }
    }
    Ok(())
}

impl Scan {
    /// Every file this scan reads: scan.json, the mesh, the photographs and masks. An
    /// output set may not replace any of them ([`crate::io::atomic::OutputSet::begin`]).
    pub fn input_paths(&self) -> Vec<PathBuf> {
        let mut out = vec![self.json_path.clone(), self.mesh_path.clone()];
        for e in &self.images {
            out.push(e.path.clone());
            out.extend(e.mask.clone());
        }
        out
    }
}

// ---------------------------------------------------------------------------------------
// Writing poses back

impl Intrinsics {
    pub fn from_camera(c: &CameraFile) -> Intrinsics {
        Intrinsics {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            lens: Lens::new(c.lens()),
        }
    }
}

/// Edit `scan.json` as JSON (every field the user wrote stays), write the result beside
/// it, validate it with the scan loader, and only then rename it over the original.
pub fn update_scan_json(
    json_path: &Path,
    edit: impl FnOnce(&mut serde_json::Value) -> Result<(), String>,
) -> Result<(), Error> {
    let invalid = |problem: String| ScanError::Invalid {
        path: json_path.to_path_buf(),
        problem,
    };
    let text = std::fs::read_to_string(json_path).map_err(|source| ScanError::Io {
        path: json_path.to_path_buf(),
        source,
    })?;
    let mut value: serde_json::Value =
        serde_json::from_str(&text).map_err(|source| ScanError::Json {
            path: json_path.to_path_buf(),
            source,
        })?;
    edit(&mut value).map_err(invalid)?;
    let dir = match json_path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut bytes = serde_json::to_vec_pretty(&value).map_err(|source| {
        crate::io::error::ExportError::Json {
            path: json_path.to_path_buf(),
            source,
        }
    })?;
    bytes.push(b'\n');
    // The umask's mode (io/atomic.rs), then the original file's own: a rewrite keeps
    // who may read scan.json.
    let tmp = crate::io::atomic::temp_file_in(&dir).map_err(|source| {
        crate::io::error::ExportError::Io {
            path: json_path.to_path_buf(),
            source,
        }
    })?;
    if let Ok(meta) = std::fs::metadata(json_path) {
        let _ = std::fs::set_permissions(tmp.path(), meta.permissions());
    }
    std::fs::write(tmp.path(), &bytes).map_err(|source| crate::io::error::ExportError::Io {
        path: json_path.to_path_buf(),
        source,
    })?;
    // The same folder, so relative paths resolve as they will after the rename.
    crate::io::scan::Scan::load(tmp.path(), Default::default()).map_err(|e| {
        invalid(format!(
            "the updated scan would not load ({e}); scan.json left unchanged"
        ))
    })?;
    backup_scan_json(json_path, &text)?;
    tmp.persist(json_path)
        .map_err(|e| crate::io::error::ExportError::Io {
            path: json_path.to_path_buf(),
            source: e.error,
        })?;
    Ok(())
}

/// Keep `text`, the scan.json about to be replaced, as `scan.json.YYYYMMDDTHHMMSSZ.bak`
/// beside it (UTC; `-1`, `-2`, ... appended when that name exists): every edit leaves
/// the file it replaced.
pub fn backup_scan_json(json_path: &Path, text: &str) -> Result<PathBuf, Error> {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let (days, rem) = (secs.div_euclid(86400), secs.rem_euclid(86400));
    let z = days + 719468;
    let era = z.div_euclid(146097);
    let doe = z - era * 146097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    let stamp = format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    );
    let name = json_path
        .file_name()
        .map_or_else(|| "scan.json".into(), |n| n.to_string_lossy().into_owned());
    let mut path = json_path.with_file_name(format!("{name}.{stamp}.bak"));
    let mut n = 0;
    while path.exists() {
        n += 1;
        path = json_path.with_file_name(format!("{name}.{stamp}-{n}.bak"));
    }
    crate::io::atomic::write_atomic(&path, text.as_bytes())?;
    Ok(path)
}
