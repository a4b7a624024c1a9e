//! The scan's triangle mesh: positions, shading normals and the UV atlas coordinates
//! (read from OBJ by [`crate::io::mesh`]).

use std::collections::HashMap;

use glam::{Vec2, Vec3};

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

impl Mesh {}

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
