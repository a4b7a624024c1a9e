//! Checks of resampling and visibility against a synthetic scan's ground truth and the
//! renderer's own hit and shadow information.

use std::path::Path;

use glam::Vec2;
use rayon::prelude::*;

use crate::fit::render::Renderer;
use crate::io::error::ScanError;
use crate::io::exr::read_exr_channels;
use crate::io::scan::Scan;
use crate::lab::synth::scenes::MaterialLayout;
use crate::model::atlas::Atlas;
use crate::model::lafortune::{eval_blend, Lafortune, MaterialsFile, SampleGeometry};
use crate::model::lumitexels::Lumitexels;
use crate::model::visibility::{classify, MeshBvh, Rejection, VisibilityOptions};

/// `ground_truth/` of a synthetic scan, in the SPEC output format.
pub struct GroundTruth {
    pub width: usize,
    pub height: usize,
    pub materials: Vec<Lafortune>,
    /// Per material, W*H weights (row 0 at the top).
    pub weights: Vec<Vec<f32>>,
    /// X, Y, Z planes of the unit normals.
    pub normals: [Vec<f32>; 3],
    pub layout: MaterialLayout,
    /// W*H heights of the photographed surface along the mesh normal (`height.exr`, the
    /// `displaced` scene); None where the scene has no relief.
    pub heights: Option<Vec<f32>>,
}

impl GroundTruth {
    pub fn load(dir: &Path) -> Result<GroundTruth, ScanError> {
        let read_json = |name: &str| -> Result<serde_json::Value, ScanError> {
            let path = dir.join(name);
            let text = std::fs::read_to_string(&path).map_err(|source| ScanError::Io {
                path: path.clone(),
                source,
            })?;
            serde_json::from_str(&text).map_err(|source| ScanError::Json { path, source })
        };
        let materials: MaterialsFile = serde_json::from_value(read_json("materials.json")?)
            .map_err(|source| ScanError::Json {
                path: dir.join("materials.json"),
                source,
            })?;
        let layout: MaterialLayout = serde_json::from_value(
            read_json("layout.json")?["layout"].clone(),
        )
        .map_err(|source| ScanError::Json {
            path: dir.join("layout.json"),
            source,
        })?;
        let names: Vec<String> = (0..materials.clusters.len())
            .map(|c| format!("w{c}"))
            .collect();
        let name_refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let (width, height, weights) = read_exr_channels(&dir.join("weights.exr"), &name_refs)?;
        let (_, _, n) = read_exr_channels(&dir.join("normals.exr"), &["X", "Y", "Z"])?;
        let [x, y, z]: [Vec<f32>; 3] = n.try_into().expect("three channels asked");
        Ok(GroundTruth {
            width,
            height,
            materials: materials.clusters,
            weights,
            normals: [x, y, z],
            layout,
            heights: match dir.join("height.exr") {
                p if p.exists() => Some(read_exr_channels(&p, &["H"])?.2.remove(0)),
                _ => None,
            },
        })
    }

    pub fn weights_at(&self, cell: usize) -> Vec<f32> {
        self.weights.iter().map(|w| w[cell]).collect()
    }
}

/// Quantiles of a relative-error distribution.
#[derive(Clone, Copy, Debug, Default)]
pub struct ErrorSummary {
    pub count: usize,
    pub median: f64,
    pub p99: f64,
}

fn summarise(mut v: Vec<f64>) -> ErrorSummary {
    if v.is_empty() {
        return ErrorSummary::default();
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() as f64 * p) as usize).min(v.len() - 1)];
    ErrorSummary {
        count: v.len(),
        median: q(0.5),
        p99: q(0.99),
    }
}

/// Resampled values against `f_gt cos_i` at the texel, split into samples away from
/// silhouettes and shadow edges (`clean`) and those near one (`edge`).
#[derive(Clone, Copy, Debug, Default)]
pub struct ResamplingAccuracy {
    pub clean: ErrorSummary,
    pub edge: ErrorSummary,
}

/// Relative error of one sample: `|r - f_gt cos_i| / |f_gt cos_i|` over the RGB vector.
pub fn resampling_accuracy(
    scan: &Scan,
    atlas: &Atlas,
    lumitexels: &Lumitexels,
    truth: &GroundTruth,
    bvh: &MeshBvh,
) -> ResamplingAccuracy {
    let per_texel: Vec<(Vec<f64>, Vec<f64>)> = (0..atlas.texels.len())
        .into_par_iter()
        .map(|t| {
            let texel = &atlas.texels[t];
            let cell = atlas.cell(texel);
            let weights = truth.weights_at(cell);
            let mut clean = Vec::new();
            let mut edge = Vec::new();
            for s in lumitexels.range(t) {
                let g = SampleGeometry {
                    cos_i: lumitexels.cos_i[s] as f64,
                    cos_o: lumitexels.cos_o[s] as f64,
                    cos_io: lumitexels.cos_io[s] as f64,
                    spread: lumitexels.spread_of(s) as f64,
                };
                let f = eval_blend(&truth.materials, &weights, &g);
                let mut num = 0.0;
                let mut den = 0.0;
                for c in 0..3 {
                    let want = f[c] * g.cos_i;
                    num += (lumitexels.r[s][c] as f64 - want).powi(2);
                    den += want * want;
                }
                let rel = (num / den.max(1e-30)).sqrt();
                let entry = &scan.images[lumitexels.image[s] as usize];
                let camera = &scan.cameras[entry.camera];
                let light = &scan.lights[entry.light];
                if near_edge(bvh, camera, light, texel.position, lumitexels.cos_o[s]) {
                    edge.push(rel);
                } else {
                    clean.push(rel);
                }
            }
            (clean, edge)
        })
        .collect();
    let (mut clean, mut edge) = (Vec::new(), Vec::new());
    for (c, e) in per_texel {
        clean.extend(c);
        edge.extend(e);
    }
    ResamplingAccuracy {
        clean: summarise(clean),
        edge: summarise(edge),
    }
}

/// Whether the pixels a sample integrates (±1.5 px around its projection, probed on a
/// 5×5 grid) see a silhouette, an occlusion boundary or a shadow boundary.
pub fn near_edge(
    bvh: &MeshBvh,
    camera: &crate::model::camera::Camera,
    light: &crate::model::camera::Light,
    p: glam::Vec3,
    cos_o: f32,
) -> bool {
    let Some(pixel) = camera.project(p) else {
        return true;
    };
    const OFFSETS: [f32; 5] = [-1.5, -0.75, 0.0, 0.75, 1.5];
    let probes: Vec<Vec2> = OFFSETS
        .iter()
        .flat_map(|&y| OFFSETS.iter().map(move |&x| Vec2::new(x, y)))
        .collect();
    let eps = crate::fit::render::RENDER_EPSILON * bvh.diagonal;
    crate::model::visibility::footprint_check(
        bvh,
        eps,
        camera,
        light,
        p,
        pixel,
        cos_o.max(0.1),
        &probes,
    )
    .is_err()
}

/// How visibility decisions compare with the renderer's for pairs that reach the ray tests.
#[derive(Clone, Copy, Debug, Default)]
pub struct VisibilityAgreement {
    /// (texel, image) pairs that passed the cheap tests (view, frustum, light angle).
    pub pairs: u64,
    pub agree: u64,
    /// Pairs visibility calls occluded / shadowed.
    pub occluded: u64,
    pub shadowed: u64,
    /// Disagreements where one side says occluded and the other not, and likewise shadowed.
    pub occlusion_disagreements: u64,
    pub shadow_disagreements: u64,
}

impl VisibilityAgreement {
    pub fn share(&self) -> f64 {
        self.agree as f64 / self.pairs.max(1) as f64
    }
}

/// Compare [`classify`]'s occlusion and shadow decisions with what the renderer's camera
/// ray through the projected point hits, and whether the renderer shades it as shadowed.
pub fn visibility_agreement(
    scan: &Scan,
    atlas: &Atlas,
    bvh: &MeshBvh,
    options: &VisibilityOptions,
    layout: &MaterialLayout,
) -> VisibilityAgreement {
    let renderer = Renderer {
        mesh: &scan.mesh,
        bvh,
        appearance: layout,
    };
    let tol = 1e-3 * bvh.diagonal;
    scan.images
        .par_iter()
        .map(|entry| {
            let camera = &scan.cameras[entry.camera];
            let light = &scan.lights[entry.light];
            let mut a = VisibilityAgreement::default();
            for texel in &atlas.texels {
                let ours = match classify(bvh, options, texel, camera, light, |_| false) {
                    // The edge guard runs after both ray tests: those pairs were visible and lit.
                    Ok(_) | Err(Rejection::DepthEdge | Rejection::ShadowEdge) => None,
                    Err(r @ (Rejection::Occluded | Rejection::Shadowed)) => Some(r),
                    Err(_) => continue,
                };
                let pixel = camera
                    .project(texel.position)
                    .expect("in front: passed classify");
                let theirs = match renderer.trace(camera, light, pixel) {
                    None => Some(Rejection::Occluded),
                    Some(hit) if hit.t < camera.centre.distance(texel.position) - tol => {
                        Some(Rejection::Occluded)
                    }
                    Some(hit) if hit.shadowed => Some(Rejection::Shadowed),
                    Some(_) => None,
                };
                a.pairs += 1;
                a.occluded += (ours == Some(Rejection::Occluded)) as u64;
                a.shadowed += (ours == Some(Rejection::Shadowed)) as u64;
                if ours == theirs {
                    a.agree += 1;
                } else if ours == Some(Rejection::Occluded) || theirs == Some(Rejection::Occluded) {
                    a.occlusion_disagreements += 1;
                } else {
                    a.shadow_disagreements += 1;
                }
            }
            a
        })
        .reduce(VisibilityAgreement::default, |x, y| VisibilityAgreement {
            pairs: x.pairs + y.pairs,
            agree: x.agree + y.agree,
            occluded: x.occluded + y.occluded,
            shadowed: x.shadowed + y.shadowed,
            occlusion_disagreements: x.occlusion_disagreements + y.occlusion_disagreements,
            shadow_disagreements: x.shadow_disagreements + y.shadow_disagreements,
        })
}
