//! `lumifit export`: a fit as a glTF 2.0 binary (metallic-roughness material converted
//! per texel by [`crate::stages::metal_rough`]) and as a texture set for other tools.

use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::{Vec3, Vec4};
use rayon::prelude::*;
use serde::Serialize;

use crate::fit::{FitError, FitMaps};
use crate::io::error::ExportError;
use crate::io::scan::Scan;
use crate::io::textures::{png16, png8, srgb_decode, srgb_encode, write_png_bytes, Channels};
use crate::model::atlas::{Atlas, AtlasOptions, NO_TEXEL};
use crate::model::lafortune::Lafortune;
use crate::model::metal_rough::{Brdf, MetalRough, GLTF_DIELECTRIC_F0};
use crate::model::tangents::{interpolated_frame, mikktspace_tangents, to_tangent_space};
use crate::stages::metal_rough::{Conversion, ConversionOptions, Converter};

/// Whether the glTF material uses `KHR_materials_specular`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SpecularChoice {
    /// Where it lowers the mean conversion error (measured on this fit).
    Auto,
    On,
    Off,
}

/// Per-texel conversions on the atlas grid, for core glTF and with a free dielectric F0.
pub struct ConvertedMaps {
    pub width: usize,
    pub height: usize,
    /// Cells with surface (a nonzero normal in `normals.exr`).
    pub surface: Vec<bool>,
    pub core: Vec<Conversion>,
    pub specular: Vec<Conversion>,
    /// The one exported (`KHR_materials_specular` or not).
    pub use_specular: bool,
    /// The specular colour factor (grey): the texture holds `f0 / (0.04 · factor)`.
    pub specular_factor: f32,
}

/// Error statistics over texels (relative RMS over the hemisphere).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct ErrorStats {
    pub texels: usize,
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

impl ErrorStats {
    pub fn of(mut values: Vec<f64>) -> ErrorStats {
        if values.is_empty() {
            return ErrorStats::default();
        }
        values.sort_by(f64::total_cmp);
        let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
        ErrorStats {
            texels: values.len(),
            mean: values.iter().sum::<f64>() / values.len() as f64,
            median: at(0.5),
            p95: at(0.95),
            max: values[values.len() - 1],
        }
    }
}

/// The glTF parameters of one material and their error.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct MaterialConversion {
    pub base_color: [f64; 3],
    pub metallic: f64,
    pub roughness: f64,
    pub dielectric_f0: f64,
    pub specular_weight: f64,
    pub rel_error: f64,
}

impl From<Conversion> for MaterialConversion {
    fn from(c: Conversion) -> Self {
        MaterialConversion {
            base_color: c.material.base_color,
            metallic: c.material.metallic,
            roughness: c.material.roughness,
            dielectric_f0: c.material.dielectric_f0,
            specular_weight: c.material.specular_weight,
            rel_error: c.rel_error,
        }
    }
}

/// Per basis BRDF: its own conversion, and the errors of the texels it dominates.
#[derive(Clone, Debug, Serialize)]
pub struct BasisSummary {
    pub basis: usize,
    pub core: MaterialConversion,
    pub specular: MaterialConversion,
    /// Texels whose largest weight is this basis BRDF's.
    pub texels_core: ErrorStats,
    pub texels_specular: ErrorStats,
}

/// What `export` measured (written as `OUT.conversion.json`, printed by the CLI).
#[derive(Clone, Debug, Serialize)]
pub struct ConversionSummary {
    /// The fit's basis model (`materials.json`'s `model`).
    pub converted_from: &'static str,
    pub options: ConversionOptions,
    /// Errors of the exported values (8-bit textures), over texels with weights.
    pub core: ErrorStats,
    pub specular: ErrorStats,
    pub used_specular: bool,
    pub specular_color_factor: f32,
    pub per_basis: Vec<BasisSummary>,
    pub seconds: f64,
}

/// Quantise a material to what the GLB's 8-bit textures hold.
fn quantised(m: &MetalRough, specular_factor: f32) -> MetalRough {
    let q = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() / 255.0;
    let srgb8 = |v: f64| srgb_decode((srgb_encode(v as f32) * 255.0).round() / 255.0) as f64;
    let scale = GLTF_DIELECTRIC_F0 * specular_factor as f64;
    MetalRough {
        base_color: m.base_color.map(srgb8),
        metallic: q(m.metallic),
        roughness: q(m.roughness),
        dielectric_f0: if m.dielectric_f0 == GLTF_DIELECTRIC_F0 {
            GLTF_DIELECTRIC_F0
        } else {
            (srgb8(m.dielectric_f0 / scale) * scale).min(1.0)
        },
        specular_weight: q(m.specular_weight),
    }
}

/// Convert every surface texel of a fit (both variants), and choose the exported one.
pub fn convert_fit(
    materials: &[Lafortune],
    maps: &FitMaps,
    options: ConversionOptions,
    choice: SpecularChoice,
) -> (ConvertedMaps, ConversionSummary) {
    let t = Instant::now();
    let basis: Vec<&dyn Brdf> = materials.iter().map(|m| m as &dyn Brdf).collect();
    let core_conv = Converter::new(
        &basis,
        ConversionOptions {
            specular: false,
            ..options
        },
    );
    let spec_conv = Converter::new(
        &basis,
        ConversionOptions {
            specular: true,
            ..options
        },
    );
    let cells = maps.width * maps.height;
    let surface: Vec<bool> = (0..cells).map(|c| maps.normals[c] != [0.0; 3]).collect();
    let fits: Vec<(Conversion, Conversion)> = (0..cells)
        .into_par_iter()
        .map(|c| {
            if !surface[c] {
                let none = core_conv.fit(&vec![0.0; maps.clusters]);
                return (none, none);
            }
            let w = maps.weights_at(c);
            (core_conv.fit(w), spec_conv.fit(w))
        })
        .collect();
    let (mut core, mut specular): (Vec<Conversion>, Vec<Conversion>) = fits.into_iter().unzip();
    let max_f0 = specular
        .iter()
        .map(|c| c.material.dielectric_f0)
        .fold(GLTF_DIELECTRIC_F0, f64::max);
    let specular_factor = (max_f0 / GLTF_DIELECTRIC_F0) as f32;
    // The errors of what the file holds: quantised values, measured by the same quadrature.
    let measure = |conv: &Converter, list: &mut [Conversion]| {
        list.par_iter_mut().enumerate().for_each(|(c, x)| {
            if surface[c] {
                x.material = quantised(&x.material, specular_factor);
                x.rel_error = conv.error_of(maps.weights_at(c), &x.material);
            }
        });
    };
    measure(&core_conv, &mut core);
    measure(&spec_conv, &mut specular);
    let weighted: Vec<usize> = (0..cells)
        .filter(|&c| surface[c] && maps.weights_at(c).iter().any(|&w| w != 0.0))
        .collect();
    let stats = |list: &[Conversion], cells: &[usize]| {
        ErrorStats::of(cells.iter().map(|&c| list[c].rel_error).collect())
    };
    let core_stats = stats(&core, &weighted);
    let spec_stats = stats(&specular, &weighted);
    let use_specular = match choice {
        SpecularChoice::On => true,
        SpecularChoice::Off => false,
        SpecularChoice::Auto => spec_stats.mean < core_stats.mean,
    };
    let k = maps.clusters;
    let dominant = |c: usize| {
        let w = maps.weights_at(c);
        (0..k).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap_or(0)
    };
    let per_basis = (0..k)
        .map(|b| {
            let mut unit = vec![0.0f32; k];
            unit[b] = 1.0;
            let mine: Vec<usize> = weighted
                .iter()
                .copied()
                .filter(|&c| dominant(c) == b)
                .collect();
            BasisSummary {
                basis: b,
                core: core_conv.fit(&unit).into(),
                specular: spec_conv.fit(&unit).into(),
                texels_core: stats(&core, &mine),
                texels_specular: stats(&specular, &mine),
            }
        })
        .collect();
    let summary = ConversionSummary {
        converted_from: crate::model::lafortune::model_name(materials),
        options,
        core: core_stats,
        specular: spec_stats,
        used_specular: use_specular,
        specular_color_factor: specular_factor,
        per_basis,
        seconds: t.elapsed().as_secs_f64(),
    };
    (
        ConvertedMaps {
            width: maps.width,
            height: maps.height,
            surface,
            core,
            specular,
            use_specular,
            specular_factor,
        },
        summary,
    )
}

impl ConvertedMaps {
    /// The exported conversions.
    pub fn chosen(&self) -> &[Conversion] {
        if self.use_specular {
            &self.specular
        } else {
            &self.core
        }
    }
}

/// Fill cells without surface from their neighbours (`passes` rings), so bilinear
/// filtering and mipmaps at chart borders do not pull in the background.
fn dilate<const N: usize>(
    width: usize,
    height: usize,
    values: &mut [[f32; N]],
    known: &[bool],
    passes: usize,
) {
    let mut known = known.to_vec();
    for _ in 0..passes {
        let mut next = known.clone();
        let mut updates = Vec::new();
        for y in 0..height {
            for x in 0..width {
                let c = y * width + x;
                if known[c] {
                    continue;
                }
                let mut sum = [0.0f32; N];
                let mut n = 0;
                for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
                        continue;
                    }
                    let nc = ny as usize * width + nx as usize;
                    if known[nc] {
                        for (s, v) in sum.iter_mut().zip(values[nc]) {
                            *s += v;
                        }
                        n += 1;
                    }
                }
                if n > 0 {
                    updates.push((c, sum.map(|s| s / n as f32)));
                    next[c] = true;
                }
            }
        }
        for (c, v) in updates {
            values[c] = v;
        }
        known = next;
    }
}

/// The exported maps on the atlas grid, linear values (not yet encoded), dilated.
pub struct MaterialMaps {
    pub width: usize,
    pub height: usize,
    pub base_color: Vec<[f32; 3]>,
    pub roughness: Vec<[f32; 1]>,
    pub metallic: Vec<[f32; 1]>,
    /// Tangent-space normals (glTF convention, +Y up), components in [-1, 1].
    pub normal: Vec<[f32; 3]>,
    /// Dielectric F0 and specular weight (only meaningful with `KHR_materials_specular`).
    pub f0: Vec<[f32; 1]>,
    pub specular_weight: Vec<[f32; 1]>,
}

/// Dilation rings around the charts.
const DILATE_PASSES: usize = 8;

/// The maps of the exported conversion, with the fitted normals in MikkTSpace tangent
/// space (`tangents` per triangle corner of `scan.mesh`).
pub fn material_maps(
    scan: &Scan,
    maps: &FitMaps,
    converted: &ConvertedMaps,
    tangents: &[Vec4],
) -> MaterialMaps {
    let (w, h) = (maps.width, maps.height);
    let atlas = Atlas::build(&scan.mesh, w as u32, h as u32, AtlasOptions::default());
    let chosen = converted.chosen();
    let cells = w * h;
    let mut base_color = vec![[0.0f32; 3]; cells];
    let mut roughness = vec![[1.0f32]; cells];
    let mut metallic = vec![[0.0f32]; cells];
    let mut f0 = vec![[GLTF_DIELECTRIC_F0 as f32]; cells];
    let mut specular_weight = vec![[1.0f32]; cells];
    let mut normal = vec![[0.0f32, 0.0, 1.0]; cells];
    for c in 0..cells {
        if !converted.surface[c] {
            continue;
        }
        let m = &chosen[c].material;
        base_color[c] = m.base_color.map(|v| v as f32);
        roughness[c] = [m.roughness as f32];
        metallic[c] = [m.metallic as f32];
        f0[c] = [m.dielectric_f0 as f32];
        specular_weight[c] = [m.specular_weight as f32];
        let t = atlas.index[c];
        if t != NO_TEXEL {
            let texel = &atlas.texels[t as usize];
            let frame = interpolated_frame(
                &scan.mesh,
                tangents,
                texel.triangle as usize,
                texel.barycentric,
            );
            normal[c] = to_tangent_space(Vec3::from_array(maps.normals[c]), frame).to_array();
        }
    }
    let known = &converted.surface;
    dilate(w, h, &mut base_color, known, DILATE_PASSES);
    dilate(w, h, &mut roughness, known, DILATE_PASSES);
    dilate(w, h, &mut metallic, known, DILATE_PASSES);
    dilate(w, h, &mut f0, known, DILATE_PASSES);
    dilate(w, h, &mut specular_weight, known, DILATE_PASSES);
    dilate(w, h, &mut normal, known, DILATE_PASSES);
    for n in &mut normal {
        *n = Vec3::from_array(*n)
            .try_normalize()
            .unwrap_or(Vec3::Z)
            .to_array();
    }
    MaterialMaps {
        width: w,
        height: h,
        base_color,
        roughness,
        metallic,
        normal,
        f0,
        specular_weight,
    }
}

fn flat<const N: usize>(v: &[[f32; N]]) -> Vec<f32> {
    v.iter().flat_map(|p| p.iter().copied()).collect()
}

/// The mesh unwelded where MikkTSpace gave a vertex different tangents in different
/// triangles: (positions, normals, tangents, glTF uvs, indices).
#[allow(clippy::type_complexity)]
fn gltf_vertices(
    scan: &Scan,
    tangents: &[Vec4],
) -> (
    Vec<[f32; 3]>,
    Vec<[f32; 3]>,
    Vec<[f32; 4]>,
    Vec<[f32; 2]>,
    Vec<u32>,
) {
    let mesh = &scan.mesh;
    let mut map = std::collections::HashMap::new();
    let (mut p, mut n, mut t, mut uv, mut idx) = (vec![], vec![], vec![], vec![], vec![]);
    for (tri, corners) in mesh.triangles.iter().enumerate() {
        for (c, &v) in corners.iter().enumerate() {
            let tan = tangents[tri * 3 + c];
            let key = (v, tan.to_array().map(f32::to_bits));
            let next = p.len() as u32;
            let i = *map.entry(key).or_insert_with(|| {
                let vu = v as usize;
                p.push(mesh.positions[vu].to_array());
                n.push(
                    mesh.normals[vu]
                        .try_normalize()
                        .unwrap_or(Vec3::Z)
                        .to_array(),
                );
                t.push(tan.to_array());
                let u = mesh.uvs[vu];
                uv.push([u.x, 1.0 - u.y]);
                next
            });
            idx.push(i);
        }
    }
    (p, n, t, uv, idx)
}

/// Write `path` (GLB), `path.conversion.json` and `path.conversion_error.exr`.
pub fn write_gltf(
    path: &Path,
    scan: &Scan,
    converted: &ConvertedMaps,
    summary: &ConversionSummary,
    tangents: &[Vec4],
    material: &MaterialMaps,
) -> Result<Vec<PathBuf>, FitError> {
    let (w, h) = (material.width, material.height);
    let enc = |r: Result<Vec<u8>, png::EncodingError>| {
        r.map_err(|source| ExportError::Png {
            path: path.to_path_buf(),
            source,
        })
    };
    let base = enc(png8(
        w,
        h,
        Channels::Rgb,
        &flat(&material.base_color)
            .into_iter()
            .map(srgb_encode)
            .collect::<Vec<f32>>(),
    ))?;
    let mr: Vec<f32> = (0..w * h)
        .flat_map(|c| [1.0, material.roughness[c][0], material.metallic[c][0]])
        .collect();
    let mr = enc(png8(w, h, Channels::Rgb, &mr))?;
    let normal: Vec<f32> = flat(&material.normal)
        .into_iter()
        .map(|v| v * 0.5 + 0.5)
        .collect();
    let normal = enc(png8(w, h, Channels::Rgb, &normal))?;
    let scale = (GLTF_DIELECTRIC_F0 * converted.specular_factor as f64) as f32;
    let specular_png = if converted.use_specular {
        // One RGBA image for both textures of the extension: RGB the grey specular
        // colour (sRGB), A the specular weight (linear).
        let rgba: Vec<f32> = (0..w * h)
            .flat_map(|c| {
                let k = srgb_encode(material.f0[c][0] / scale);
                [k, k, k, material.specular_weight[c][0]]
            })
            .collect();
        Some(enc(png8(w, h, Channels::Rgba, &rgba))?)
    } else {
        None
    };
    let (positions, normals, tangents4, uvs, indices) = gltf_vertices(scan, tangents);
    let scene = crate::io::gltf::GltfScene {
        positions: &positions,
        normals: &normals,
        tangents: &tangents4,
        uvs: &uvs,
        indices: &indices,
        base_color_png: &base,
        metallic_roughness_png: &mr,
        normal_png: &normal,
        specular: specular_png
            .as_deref()
            .map(|png| (png, [converted.specular_factor; 3])),
        extras: serde_json::json!({
            "lumifit": {
                "converted_from": summary.converted_from,
                "conversion_error_rel_rms_mean": if converted.use_specular { summary.specular.mean } else { summary.core.mean },
                "conversion_error_rel_rms_p95": if converted.use_specular { summary.specular.p95 } else { summary.core.p95 },
            }
        }),
    };
    crate::io::gltf::write_glb(path, &scene)?;
    let json_path = sidecar(path, "conversion.json");
    crate::io::atomic::write_json(&json_path, summary)?;
    let exr_path = sidecar(path, "conversion_error.exr");
    write_error_exr(&exr_path, converted)?;
    Ok(vec![path.to_path_buf(), json_path, exr_path])
}

/// `OUT.glb` → `OUT.<suffix>`.
pub fn sidecar(path: &Path, suffix: &str) -> PathBuf {
    path.with_extension(suffix)
}

fn write_error_exr(path: &Path, converted: &ConvertedMaps) -> Result<(), ExportError> {
    let core: Vec<f32> = converted.core.iter().map(|c| c.rel_error as f32).collect();
    let spec: Vec<f32> = converted
        .specular
        .iter()
        .map(|c| c.rel_error as f32)
        .collect();
    let chosen: Vec<f32> = converted
        .chosen()
        .iter()
        .map(|c| c.rel_error as f32)
        .collect();
    crate::io::exr::write_exr_channels(
        path,
        converted.width,
        converted.height,
        &[("core", &core), ("specular", &spec), ("exported", &chosen)],
    )
}

/// What `--textures DIR` writes, for `textures.json`.
#[derive(Serialize)]
struct TextureManifest<'a> {
    size: [usize; 2],
    conventions: &'a str,
    files: Vec<(&'a str, &'a str)>,
    height: String,
    height_range: [f32; 2],
    used_specular: bool,
    conversion: &'a ConversionSummary,
}

/// Write the texture set into `dir` (16-bit PNG and EXR of every map, the exact
/// Lafortune maps, `textures.json`).
#[allow(clippy::too_many_arguments)]
pub fn write_textures(
    dir: &Path,
    fit_dir: &Path,
    materials: &[Lafortune],
    maps: &FitMaps,
    converted: &ConvertedMaps,
    summary: &ConversionSummary,
    material: &MaterialMaps,
) -> Result<Vec<PathBuf>, FitError> {
    let (w, h) = (material.width, material.height);
    let mut written = Vec::new();
    let mut pair = |name: &str,
                    channels: Channels,
                    png_values: Vec<f32>,
                    exr: &[(&str, Vec<f32>)]|
     -> Result<(), FitError> {
        let p = dir.join(format!("{name}.png"));
        write_png_bytes(&p, png16(w, h, channels, &png_values))?;
        written.push(p);
        let e = dir.join(format!("{name}.exr"));
        let refs: Vec<(&str, &[f32])> = exr.iter().map(|(n, v)| (*n, v.as_slice())).collect();
        crate::io::exr::write_exr_channels(&e, w, h, &refs)?;
        written.push(e);
        Ok(())
    };
    let split = |v: &[[f32; 3]], a: usize| v.iter().map(|p| p[a]).collect::<Vec<f32>>();
    pair(
        "basecolor",
        Channels::Rgb,
        flat(&material.base_color)
            .into_iter()
            .map(srgb_encode)
            .collect(),
        &[
            ("R", split(&material.base_color, 0)),
            ("G", split(&material.base_color, 1)),
            ("B", split(&material.base_color, 2)),
        ],
    )?;
    pair(
        "roughness",
        Channels::Grey,
        flat(&material.roughness),
        &[("Y", flat(&material.roughness))],
    )?;
    pair(
        "metallic",
        Channels::Grey,
        flat(&material.metallic),
        &[("Y", flat(&material.metallic))],
    )?;
    let gl = &material.normal;
    let dx: Vec<[f32; 3]> = gl.iter().map(|n| [n[0], -n[1], n[2]]).collect();
    for (name, n) in [("normal_gl", gl), ("normal_dx", &dx)] {
        pair(
            name,
            Channels::Rgb,
            flat(n).into_iter().map(|v| v * 0.5 + 0.5).collect(),
            &[("X", split(n, 0)), ("Y", split(n, 1)), ("Z", split(n, 2))],
        )?;
    }
    if converted.use_specular {
        pair(
            "specular_f0",
            Channels::Grey,
            flat(&material.f0),
            &[("Y", flat(&material.f0))],
        )?;
        pair(
            "specular_weight",
            Channels::Grey,
            flat(&material.specular_weight),
            &[("Y", flat(&material.specular_weight))],
        )?;
    }
    // Height: the fit's displacement if it wrote one, else flat zero (said in the manifest).
    let height_path = fit_dir.join("height.exr");
    let (height, height_note) = if height_path.exists() {
        let (hw, hh, mut ch) = crate::io::exr::read_exr_channels(&height_path, &["H"])?;
        if (hw, hh) != (w, h) {
            return Err(crate::io::error::ScanError::Invalid {
                path: height_path,
                problem: format!("is {hw}x{hh} but weights.exr is {w}x{h}"),
            }
            .into());
        }
        (ch.remove(0), format!("from {}", height_path.display()))
    } else {
        (
            vec![0.0; w * h],
            "flat 0: the fit has no height.exr (fitted without normal fitting or with --relief-passes 0)"
                .to_string(),
        )
    };
    let (lo, hi) = height
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let span = (hi - lo).max(0.0);
    let height_png: Vec<f32> = height
        .iter()
        .map(|&v| if span > 0.0 { (v - lo) / span } else { 0.0 })
        .collect();
    pair(
        "height",
        Channels::Grey,
        height_png,
        &[("H", height.clone())],
    )?;
    // The exact Lafortune maps.
    for b in 0..maps.clusters {
        let wb: Vec<f32> = (0..w * h).map(|c| maps.weights_at(c)[b]).collect();
        let p = dir.join(format!("lafortune_weight_{b}.png"));
        write_png_bytes(&p, png16(w, h, Channels::Grey, &wb))?;
        written.push(p);
    }
    maps.write_weights(&dir.join("lafortune_weights.exr"))?;
    written.push(dir.join("lafortune_weights.exr"));
    let basis = dir.join("lafortune_basis.json");
    crate::io::atomic::write_json(
        &basis,
        &serde_json::json!({
            "model": crate::model::lafortune::model_name(materials),
            "formula": if crate::model::lafortune::model_name(materials) == "ggx" {
                "f_r = (1 - F) rho_d / pi + F V D per RGB channel with F = f0 + (1 - f0)(1 - |V.H|)^5 and glTF 2.0 Appendix B's D and V for alpha (= roughness^2), in the frame of the shading normal (normals.exr / normal_gl); a texel's BRDF is sum_c w_c f_c with w_c from lafortune_weights.exr channel w<c>"
            } else {
                "f_r = rho_d / pi + sum_k max(0, cxy_k (wi.x wo.x + wi.y wo.y) + cz_k wi.z wo.z)^n_k per RGB channel, in the frame of the shading normal (normals.exr / normal_gl); a texel's BRDF is sum_c w_c f_c with w_c from lafortune_weights.exr channel w<c>"
            },
            "clusters": materials,
        }),
    )?;
    written.push(basis);
    let errors = dir.join("conversion_error.exr");
    write_error_exr(&errors, converted)?;
    written.push(errors);
    let manifest = dir.join("textures.json");
    crate::io::atomic::write_json(
        &manifest,
        &TextureManifest {
            size: [w, h],
            conventions: "row 0 is the top (v = 1); PNGs 16-bit; basecolor PNG sRGB, EXR linear; roughness = glTF perceptual roughness (alpha = roughness^2); normal_gl: tangent space, +Y up (OpenGL, glTF, Blender), MikkTSpace tangents; normal_dx: the same with Y flipped (DirectX, Unreal); normal PNG = n * 0.5 + 0.5, EXR = n; height PNG normalised to height_range, EXR in scene units",
            files: vec![
                ("basecolor", "glTF base colour"),
                ("roughness", "glTF roughness"),
                ("metallic", "glTF metallic"),
                ("normal_gl", "tangent-space normal map, OpenGL convention"),
                ("normal_dx", "tangent-space normal map, DirectX convention"),
                ("height", "displacement along the mesh normal"),
                ("specular_f0", "dielectric F0 (KHR_materials_specular colour x 0.04), when used"),
                ("specular_weight", "dielectric specular weight (KHR_materials_specular specularFactor), when used"),
                ("lafortune_weights.exr", "exact blend weights w0, w1, ... of the basis BRDFs"),
                ("lafortune_weight_K.png", "weight of basis BRDF K, 16-bit"),
                ("lafortune_basis.json", "the basis BRDFs (Lafortune) and the formula"),
                ("conversion_error.exr", "per texel relative RMS error over the hemisphere: core, specular, exported"),
            ],
            height: height_note,
            height_range: [lo.min(hi), hi.max(lo)],
            used_specular: converted.use_specular,
            conversion: summary,
        },
    )?;
    written.push(manifest);
    Ok(written)
}

/// Everything `lumifit export` does.
pub struct ExportRequest<'a> {
    pub fit_dir: &'a Path,
    pub gltf: Option<&'a Path>,
    pub textures: Option<&'a Path>,
    pub options: ConversionOptions,
    pub specular: SpecularChoice,
}

pub fn export(
    scan: &Scan,
    request: &ExportRequest<'_>,
) -> Result<(ConversionSummary, Vec<PathBuf>), FitError> {
    let (materials, maps) = crate::fit::render::load_fit_for(request.fit_dir, scan)?;
    let (converted, summary) = convert_fit(&materials, &maps, request.options, request.specular);
    let tangents = mikktspace_tangents(&scan.mesh);
    let material = material_maps(scan, &maps, &converted, &tangents);
    let mut written = Vec::new();
    if let Some(path) = request.gltf {
        written.extend(write_gltf(
            path, scan, &converted, &summary, &tangents, &material,
        )?);
    }
    if let Some(dir) = request.textures {
        written.extend(write_textures(
            dir,
            request.fit_dir,
            &materials,
            &maps,
            &converted,
            &summary,
            &material,
        )?);
    }
    Ok((summary, written))
}
