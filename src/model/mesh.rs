//! The scan's triangle mesh: positions, shading normals and the UV atlas coordinates.

use std::collections::HashMap;
use std::path::Path;

use glam::{Vec2, Vec3};

use crate::io::error::ScanError;

/// A triangle mesh with one UV and one shading normal per vertex.
#[derive(Clone, Debug)]
pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub triangles: Vec<[u32; 3]>,
    /// Triangles dropped on load because they were degenerate (only with `skip_degenerate`).
    pub skipped_degenerate: usize,
    /// Whether the file carried vertex normals (otherwise they are area-weighted).
    pub normals_from_file: bool,
}

/// How to treat degenerate triangles when loading.
#[derive(Clone, Copy, Debug, Default)]
pub struct MeshLoadOptions {
    /// Drop (and count) triangles with zero area in 3D or in UV instead of failing.
    pub skip_degenerate: bool,
}

/// A triangle is degenerate when its area is below this fraction of the squared
/// bounding-box diagonal (3D) or of the unit UV square.
pub(crate) const DEGENERATE_AREA_REL: f32 = 1e-12;

/// UVs may exceed [0, 1] by this much (rounding in exporters).
pub(crate) const UV_TOLERANCE: f32 = 1e-5;

impl Mesh {
    pub(crate) fn validate(
        &mut self,
        path: &Path,
        options: MeshLoadOptions,
    ) -> Result<(), ScanError> {
        let invalid = |problem: String| ScanError::Invalid {
            path: path.to_path_buf(),
            problem,
        };
        for (i, p) in self.positions.iter().enumerate() {
            if !p.is_finite() {
                return Err(invalid(format!(
                    "vertex {} has a non-finite position {p}",
                    i + 1
                )));
            }
        }
        for (i, uv) in self.uvs.iter().enumerate() {
            let outside =
                |x: f32| !x.is_finite() || !(-UV_TOLERANCE..=1.0 + UV_TOLERANCE).contains(&x);
            if outside(uv.x) || outside(uv.y) {
                return Err(ScanError::UvOutOfRange {
                    path: path.to_path_buf(),
                    vertex: i,
                    uv: [uv.x, uv.y],
                });
            }
        }
        let diag = self.bounds_diagonal();
        let min_area3 = DEGENERATE_AREA_REL * diag * diag;
        let mut kept = Vec::with_capacity(self.triangles.len());
        for (face, tri) in self.triangles.iter().enumerate() {
            let [a, b, c] = tri.map(|i| self.positions[i as usize]);
            let area3 = 0.5 * (b - a).cross(c - a).length();
            let [ta, tb, tc] = tri.map(|i| self.uvs[i as usize]);
            let area_uv = 0.5 * (tb - ta).perp_dot(tc - ta).abs();
            let problem = if area3 <= min_area3 {
                Some("zero area in 3D")
            } else if area_uv <= DEGENERATE_AREA_REL {
                Some("zero area in UV (it would own no texels)")
            } else {
                None
            };
            match problem {
                Some(_) if options.skip_degenerate => self.skipped_degenerate += 1,
                Some(problem) => {
                    return Err(ScanError::DegenerateTriangle {
                        path: path.to_path_buf(),
                        face,
                        problem: problem.into(),
                    })
                }
                None => kept.push(*tri),
            }
        }
        if kept.is_empty() {
            return Err(invalid("every triangle is degenerate".into()));
        }
        self.triangles = kept;
        Ok(())
    }
}

impl Mesh {
    /// Diagonal of the axis-aligned bounding box.
    pub fn bounds_diagonal(&self) -> f32 {
        let (lo, hi) = self.bounds();
        (hi - lo).length()
    }
}

impl Mesh {
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.positions.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), p| (lo.min(*p), hi.max(*p)),
        )
    }
}

impl Mesh {
    /// Smooth area-weighted vertex normals. Vertices at the same position (split at UV
    /// seams) share one normal, so seams do not show in the shading.
    pub fn area_weighted_normals(&self) -> Vec<Vec3> {
        let mut welded: HashMap<[u32; 3], usize> = HashMap::new();
        let weld_id: Vec<usize> = self
            .positions
            .iter()
            .map(|p| {
                let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
                let next = welded.len();
                *welded.entry(key).or_insert(next)
            })
            .collect();
        let mut sums = vec![Vec3::ZERO; welded.len()];
        for tri in &self.triangles {
            let [a, b, c] = tri.map(|i| self.positions[i as usize]);
            // The cross product's length is twice the area: area weighting for free.
            let n = (b - a).cross(c - a);
            for &i in tri {
                sums[weld_id[i as usize]] += n;
            }
        }
        weld_id
            .iter()
            .map(|&w| sums[w].try_normalize().unwrap_or(Vec3::Z))
            .collect()
    }
}

impl Mesh {
    /// The triangle's three corners.
    #[inline]
    pub fn corners(&self, tri: usize) -> [Vec3; 3] {
        self.triangles[tri].map(|i| self.positions[i as usize])
    }
}
