//! CPU reference of `shaders/silhouette.wgsl`: the mesh's silhouette from a pose,
//! rasterised on the host.

use glam::DVec3;

use crate::backend::SilhouetteRenderer;
use crate::model::camera::{Intrinsics, Pose};
use crate::model::mask::Mask;
use crate::model::mesh::Mesh;

/// Clip-space position of a camera-frame point (`silhouette_vertex` in
/// shaders/silhouette.wgsl): pixel x maps to NDC `2x/W - 1`, pixel y (down) to
/// `1 - 2y/H`; depth is a constant half of w, so only `w = Z > 0` clips.
pub fn silhouette_vertex(q: DVec3, k: &Intrinsics) -> [f64; 4] {
    let (w, h) = (k.width as f64, k.height as f64);
    [
        (2.0 * k.fx * q.x + (2.0 * k.cx - w) * q.z) / w,
        -(2.0 * k.fy * q.y + (2.0 * k.cy - h) * q.z) / h,
        0.5 * q.z,
        q.z,
    ]
}

/// The mesh's silhouette at `pose`, CPU reference of the GPU render pass: a pixel is
/// inside when its centre is inside some projected triangle (edge functions, either
/// winding). Triangles with a corner behind the camera are dropped (the GPU clips
/// them; a registered object lies in front of its camera). A camera with a lens goes
/// to [`silhouette_through_lens`].
pub fn silhouette(mesh: &Mesh, k: &Intrinsics, pose: &Pose) -> Mask {
    if k.lens.is_some() {
        return silhouette_through_lens(mesh, k, pose);
    }
    let (w, h) = (k.width as usize, k.height as usize);
    let mut inside = vec![false; w * h];
    let projected: Vec<Option<[f64; 2]>> = mesh
        .positions
        .iter()
        .map(|p| {
            let q = pose.apply(p.as_dvec3());
            let clip = silhouette_vertex(q, k);
            (clip[3] > 0.0).then(|| {
                // NDC back to pixels, as the rasteriser's viewport transform does.
                let (nx, ny) = (clip[0] / clip[3], clip[1] / clip[3]);
                [(nx + 1.0) * 0.5 * w as f64, (1.0 - ny) * 0.5 * h as f64]
            })
        })
        .collect();
    for tri in &mesh.triangles {
        let [Some(a), Some(b), Some(c)] = tri.map(|i| projected[i as usize]) else {
            continue;
        };
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if area == 0.0 || area.is_nan() {
            continue;
        }
        let x0 = a[0].min(b[0]).min(c[0]).floor().max(0.0) as usize;
        let x1 = (a[0].max(b[0]).max(c[0]).ceil().max(0.0) as usize).min(w);
        let y0 = a[1].min(b[1]).min(c[1]).floor().max(0.0) as usize;
        let y1 = (a[1].max(b[1]).max(c[1]).ceil().max(0.0) as usize).min(h);
        let edge = |p: [f64; 2], q: [f64; 2], x: f64, y: f64| {
            (q[0] - p[0]) * (y - p[1]) - (q[1] - p[1]) * (x - p[0])
        };
        for y in y0..y1 {
            let py = y as f64 + 0.5;
            for x in x0..x1 {
                let px = x as f64 + 0.5;
                let e0 = edge(a, b, px, py) * area.signum();
                let e1 = edge(b, c, px, py) * area.signum();
                let e2 = edge(c, a, px, py) * area.signum();
                if e0 >= 0.0 && e1 >= 0.0 && e2 >= 0.0 {
                    inside[y * w + x] = true;
                }
            }
        }
    }
    Mask {
        width: w,
        height: h,
        inside,
    }
}

/// The silhouette through a lens, exactly: a pixel is inside when the ray through its
/// centre (the lens's inverse, [`Intrinsics::unproject`]) meets some triangle, i.e. its
/// undistorted normalised coordinates fall inside the triangle's pinhole projection
/// (the same edge rule as [`silhouette`]). Straight edges curve through a lens, so a
/// triangle's pixels are searched in the box of its edges' distorted images (8 points
/// an edge, one pixel of margin); a triangle reaching beyond the lens's valid field is
/// searched over the whole image.
pub fn silhouette_through_lens(mesh: &Mesh, k: &Intrinsics, pose: &Pose) -> Mask {
    use glam::DVec2;
    use rayon::prelude::*;
    let (w, h) = (k.width as usize, k.height as usize);
    let centres: Vec<DVec2> = (0..w * h)
        .into_par_iter()
        .map(|i| k.unproject(DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5)))
        .collect();
    let normalised: Vec<Option<DVec2>> = mesh
        .positions
        .iter()
        .map(|p| {
            let q = pose.apply(p.as_dvec3());
            (q.z > 0.0).then(|| DVec2::new(q.x / q.z, q.y / q.z))
        })
        .collect();
    let mut inside = vec![false; w * h];
    for tri in &mesh.triangles {
        let [Some(a), Some(b), Some(c)] = tri.map(|i| normalised[i as usize]) else {
            continue;
        };
        let area = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
        if area == 0.0 || area.is_nan() {
            continue;
        }
        let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
        let mut whole = false;
        for (p, q) in [(a, b), (b, c), (c, a)] {
            for s in 0..8 {
                match k.pixel_of(p.lerp(q, s as f64 / 8.0)) {
                    Some(px) => {
                        lo = lo.min(px);
                        hi = hi.max(px);
                    }
                    None => whole = true,
                }
            }
        }
        if whole {
            lo = DVec2::ZERO;
            hi = DVec2::new(w as f64, h as f64);
        }
        let x0 = (lo.x - 1.0).floor().max(0.0) as usize;
        let x1 = ((hi.x + 1.0).ceil().max(0.0) as usize).min(w);
        let y0 = (lo.y - 1.0).floor().max(0.0) as usize;
        let y1 = ((hi.y + 1.0).ceil().max(0.0) as usize).min(h);
        let edge =
            |p: DVec2, q: DVec2, r: DVec2| (q.x - p.x) * (r.y - p.y) - (q.y - p.y) * (r.x - p.x);
        for y in y0..y1 {
            for x in x0..x1 {
                let r = centres[y * w + x];
                let e0 = edge(a, b, r) * area.signum();
                let e1 = edge(b, c, r) * area.signum();
                let e2 = edge(c, a, r) * area.signum();
                if e0 >= 0.0 && e1 >= 0.0 && e2 >= 0.0 {
                    inside[y * w + x] = true;
                }
            }
        }
    }
    Mask {
        width: w,
        height: h,
        inside,
    }
}

/// [`silhouette`] as a renderer.
pub struct CpuSilhouette<'a>(pub &'a Mesh);

impl SilhouetteRenderer for CpuSilhouette<'_> {
    fn name(&self) -> String {
        "cpu".into()
    }
    fn silhouette(&self, k: &Intrinsics, pose: &Pose) -> Mask {
        silhouette(self.0, k, pose)
    }
}
