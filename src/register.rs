//! `lumifit register`: where the cameras were relative to the object, the seed's three
//! ways. (a) `gantry`: the poses are given (a calibrated gantry); they are validated and
//! their silhouette mismatch reported. (b) `points`: from 2D–3D correspondences, a
//! linear pose (DLT on normalised coordinates) refined by LM ([`crate::lm`]) on the
//! reprojection error, optionally with the focal length free. (c) `silhouette`: the
//! mesh's silhouette is rendered ([`silhouette`] on the CPU, `gpu::silhouette` on the
//! GPU) at 4x the resolution and box-filtered into coverage ([`Coverage`]), its L1
//! distance to the photograph's object coverage (the anti-aliased XOR area) is minimised
//! over the six pose parameters by downhill simplex, coarse to fine.
//!
//! Poses are `world_to_camera` = `[R | t]` in f64; SPEC camera conventions.

use glam::{DMat3, DQuat, DVec2, DVec3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::backend::NormalEquations;
use crate::lafortune::MAX_PARAMS;
use crate::lm::{self, LmOptions, LmParameters};
use crate::mesh::Mesh;
use crate::scan::{CameraFile, ScanError};

/// A rigid world → camera transform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Pose {
    /// From a scan.json row-major 4x4.
    pub fn from_rows(m: &[[f64; 4]; 4]) -> Pose {
        Pose {
            rotation: DMat3::from_cols(
                DVec3::new(m[0][0], m[1][0], m[2][0]),
                DVec3::new(m[0][1], m[1][1], m[2][1]),
                DVec3::new(m[0][2], m[1][2], m[2][2]),
            ),
            translation: DVec3::new(m[0][3], m[1][3], m[2][3]),
        }
    }

    /// As a scan.json row-major 4x4.
    pub fn to_rows(&self) -> [[f64; 4]; 4] {
        let r = self.rotation;
        let t = self.translation;
        [
            [r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x],
            [r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y],
            [r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    #[inline]
    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }

    /// Camera centre in world coordinates.
    pub fn centre(&self) -> DVec3 {
        -(self.rotation.transpose() * self.translation)
    }

    /// The camera turned by `angle` radians about `axis` (through its centre) and its
    /// centre moved by `shift` (world units).
    pub fn perturbed(&self, axis: DVec3, angle: f64, shift: DVec3) -> Pose {
        let rotation = rotation_exp(axis.normalize() * angle) * self.rotation;
        let centre = self.centre() + shift;
        Pose {
            rotation,
            translation: -(rotation * centre),
        }
    }
}

/// Pinhole intrinsics (SPEC: `x = fx X/Z + cx`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    pub fn from_camera(c: &CameraFile) -> Intrinsics {
        Intrinsics {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
        }
    }

    /// Continuous pixel coordinates of a world point, None behind the camera.
    pub fn project(&self, pose: &Pose, p: DVec3) -> Option<DVec2> {
        let q = pose.apply(p);
        (q.z > 0.0)
            .then(|| DVec2::new(self.fx * q.x / q.z + self.cx, self.fy * q.y / q.z + self.cy))
    }

    /// The same camera at `factor` times the resolution: pixel `(x, y)` of `self` is
    /// covered by the `factor`×`factor` pixels from `(factor x, factor y)`, whose centres
    /// are a stratified grid over it.
    pub fn supersampled(&self, factor: u32) -> Intrinsics {
        let s = factor as f64;
        Intrinsics {
            width: self.width * factor,
            height: self.height * factor,
            fx: self.fx * s,
            fy: self.fy * s,
            cx: self.cx * s,
            cy: self.cy * s,
        }
    }

    /// The same camera at `1/factor` of the resolution (coarse levels of the search).
    pub fn scaled(&self, factor: u32) -> Intrinsics {
        let s = 1.0 / factor as f64;
        Intrinsics {
            width: self.width.div_ceil(factor),
            height: self.height.div_ceil(factor),
            fx: self.fx * s,
            fy: self.fy * s,
            cx: self.cx * s,
            cy: self.cy * s,
        }
    }
}

/// `exp([w]×)`: rotation by |w| radians about w.
pub fn rotation_exp(w: DVec3) -> DMat3 {
    DMat3::from_quat(DQuat::from_scaled_axis(w))
}

fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    )
}

/// Left Jacobian of SO(3): `exp(w + δ) ≈ exp(J_l(w) δ) exp(w)`.
fn left_jacobian(w: DVec3) -> DMat3 {
    let theta = w.length();
    let k = skew(w);
    if theta < 1e-6 {
        return DMat3::IDENTITY + 0.5 * k + (1.0 / 6.0) * k * k;
    }
    let t2 = theta * theta;
    DMat3::IDENTITY
        + ((1.0 - theta.cos()) / t2) * k
        + ((theta - theta.sin()) / (t2 * theta)) * (k * k)
}

/// Mean distance in pixels between the projections of `points` under two poses (points
/// behind either camera are left out), and how many entered.
pub fn mean_reprojection_error(
    k: &Intrinsics,
    truth: &Pose,
    estimate: &Pose,
    points: &[DVec3],
) -> (f64, usize) {
    let mut sum = 0.0;
    let mut n = 0;
    for p in points {
        if let (Some(a), Some(b)) = (k.project(truth, *p), k.project(estimate, *p)) {
            sum += a.distance(b);
            n += 1;
        }
    }
    (if n > 0 { sum / n as f64 } else { f64::NAN }, n)
}

#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    #[error("{path}: {problem}", path = .path.display())]
    Invalid { path: PathBuf, problem: String },
    #[error(transparent)]
    Scan(#[from] ScanError),
    #[error(transparent)]
    Export(#[from] crate::export::ExportError),
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
}

// ---------------------------------------------------------------------------------------
// Small dense linear algebra

/// Eigen-decomposition of a symmetric n×n matrix (row-major) by cyclic Jacobi rotations:
/// eigenvalues ascending, eigenvectors as the matching columns (returned as rows).
pub fn symmetric_eigen(a: &[f64], n: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let mut m = a.to_vec();
    let mut v = vec![0.0; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i * n + j] * m[i * n + j])
            .sum();
        let scale: f64 = m.iter().map(|x| x * x).sum::<f64>().max(f64::MIN_POSITIVE);
        if off <= 1e-30 * scale {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = m[p * n + q];
                if apq.abs() < 1e-300 {
                    continue;
                }
                let theta = (m[q * n + q] - m[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let mkp = m[k * n + p];
                    let mkq = m[k * n + q];
                    m[k * n + p] = c * mkp - s * mkq;
                    m[k * n + q] = s * mkp + c * mkq;
                }
                for k in 0..n {
                    let mpk = m[p * n + k];
                    let mqk = m[q * n + k];
                    m[p * n + k] = c * mpk - s * mqk;
                    m[q * n + k] = s * mpk + c * mqk;
                }
                for k in 0..n {
                    let vkp = v[k * n + p];
                    let vkq = v[k * n + q];
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| m[a * n + a].total_cmp(&m[b * n + b]));
    let values = order.iter().map(|&i| m[i * n + i]).collect();
    let vectors = order
        .iter()
        .map(|&j| (0..n).map(|i| v[i * n + j]).collect())
        .collect();
    (values, vectors)
}

/// The rotation nearest to `m` (polar decomposition by Higham's iteration).
pub fn nearest_rotation(m: DMat3) -> DMat3 {
    let mut r = m;
    for _ in 0..50 {
        let next = 0.5 * (r + r.inverse().transpose());
        let done = (next - r)
            .to_cols_array()
            .iter()
            .map(|x| x.abs())
            .fold(0.0, f64::max)
            < 1e-15;
        r = next;
        if done {
            break;
        }
    }
    r
}

// ---------------------------------------------------------------------------------------
// (b) Corresponding points: DLT, then LM

/// A photographed point of known position: pixel (continuous, SPEC) and world point.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct Correspondence {
    pub pixel: [f64; 2],
    pub point: [f64; 3],
}

/// The linear pose from at least six non-coplanar correspondences: DLT of the 3x4
/// matrix in normalised image coordinates (the intrinsics are known) with Hartley's
/// conditioning of the world points, its 3x3 part projected onto the rotations.
pub fn dlt_pose(k: &Intrinsics, points: &[Correspondence]) -> Result<Pose, String> {
    if points.len() < 6 {
        return Err(format!(
            "{} correspondences; the linear pose needs at least 6",
            points.len()
        ));
    }
    let world: Vec<DVec3> = points.iter().map(|c| DVec3::from_array(c.point)).collect();
    let centroid = world.iter().copied().sum::<DVec3>() / world.len() as f64;
    let spread = world.iter().map(|p| p.distance(centroid)).sum::<f64>() / world.len() as f64;
    if spread.is_nan() || spread <= 0.0 {
        return Err("the world points coincide".into());
    }
    let s = 3f64.sqrt() / spread;
    let mut ata = [0.0f64; 144];
    for (c, w) in points.iter().zip(&world) {
        let x = (c.pixel[0] - k.cx) / k.fx;
        let y = (c.pixel[1] - k.cy) / k.fy;
        let p = (*w - centroid) * s;
        let rows = [
            [
                p.x,
                p.y,
                p.z,
                1.0,
                0.0,
                0.0,
                0.0,
                0.0,
                -x * p.x,
                -x * p.y,
                -x * p.z,
                -x,
            ],
            [
                0.0,
                0.0,
                0.0,
                0.0,
                p.x,
                p.y,
                p.z,
                1.0,
                -y * p.x,
                -y * p.y,
                -y * p.z,
                -y,
            ],
        ];
        for r in &rows {
            for i in 0..12 {
                for j in 0..12 {
                    ata[i * 12 + j] += r[i] * r[j];
                }
            }
        }
    }
    let (values, vectors) = symmetric_eigen(&ata, 12);
    // A unique solution has a one-dimensional null space; coplanar points give several.
    if values[1] <= 1e-9 * values[11] {
        return Err(
            "the points are (nearly) coplanar or collinear: the linear pose is not unique".into(),
        );
    }
    let h = &vectors[0];
    // P_normalised = [M | m]; undo the conditioning: P = P_n [sI, -s c; 0 1].
    let m = DMat3::from_cols(
        DVec3::new(h[0], h[4], h[8]),
        DVec3::new(h[1], h[5], h[9]),
        DVec3::new(h[2], h[6], h[10]),
    ) * s;
    let last = DVec3::new(h[3], h[7], h[11]) - m * centroid;
    let det = m.determinant();
    if det.is_nan() || det.abs() < 1e-300 {
        return Err("degenerate linear solution".into());
    }
    // The sign of the scale is fixed by det R = +1, which also puts the points in front.
    let lambda = det.signum() * det.abs().cbrt();
    let rotation = nearest_rotation(m / lambda);
    Ok(Pose {
        rotation,
        translation: last / lambda,
    })
}

/// The LM unknowns of a pose: rotation vector `w` (R = exp(w) R0), translation, and
/// optionally the focal length `fx` (fy keeps its ratio to fx).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseParams {
    pub focal_free: bool,
    pub p: [f64; MAX_PARAMS],
}

impl LmParameters for PoseParams {
    fn count(&self) -> usize {
        if self.focal_free {
            7
        } else {
            6
        }
    }
    fn values(&self) -> &[f64; MAX_PARAMS] {
        &self.p
    }
    fn values_mut(&mut self) -> &mut [f64; MAX_PARAMS] {
        &mut self.p
    }
    fn bounds(&self, i: usize) -> (f64, f64) {
        match i {
            // A focal length is positive.
            6 => (1e-6, f64::INFINITY),
            _ => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }
}

/// Reprojection residuals `(u - u_obs, v - v_obs)` of every correspondence at `params`
/// and, when `jacobian` is given, their derivatives (rows of `count` values).
pub fn reprojection_residuals(
    k: &Intrinsics,
    r0: DMat3,
    params: &PoseParams,
    points: &[Correspondence],
    mut jacobian: Option<&mut Vec<[f64; MAX_PARAMS]>>,
) -> Vec<f64> {
    let w = DVec3::new(params.p[0], params.p[1], params.p[2]);
    let t = DVec3::new(params.p[3], params.p[4], params.p[5]);
    let (fx, fy) = if params.focal_free {
        (params.p[6], params.p[6] * k.fy / k.fx)
    } else {
        (k.fx, k.fy)
    };
    let rw = rotation_exp(w);
    let jl = left_jacobian(w);
    let mut out = Vec::with_capacity(2 * points.len());
    if let Some(j) = jacobian.as_deref_mut() {
        j.clear();
    }
    for c in points {
        let b = rw * (r0 * DVec3::from_array(c.point));
        let q = b + t;
        let (iz, x, y) = (1.0 / q.z, q.x / q.z, q.y / q.z);
        out.push(fx * x + k.cx - c.pixel[0]);
        out.push(fy * y + k.cy - c.pixel[1]);
        if let Some(j) = jacobian.as_deref_mut() {
            // dq/dw = -[b]x J_l(w), dq/dt = I.
            let dq_dw = -skew(b) * jl;
            let du_dq = DVec3::new(fx * iz, 0.0, -fx * x * iz);
            let dv_dq = DVec3::new(0.0, fy * iz, -fy * y * iz);
            // d/dfx of u is X/Z, of v (fy = fx * fy0 / fx0) is (fy0 / fx0) Y/Z.
            for (row, focal) in [(du_dq, x), (dv_dq, y * k.fy / k.fx)] {
                let mut r = [0.0; MAX_PARAMS];
                let g = dq_dw.transpose() * row;
                r[..3].copy_from_slice(&g.to_array());
                r[3..6].copy_from_slice(&row.to_array());
                if params.focal_free {
                    r[6] = focal;
                }
                j.push(r);
            }
        }
    }
    out
}

/// Result of a correspondence-based pose.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PointsPose {
    #[serde(skip)]
    pub pose: Pose,
    pub world_to_camera: [[f64; 4]; 4],
    /// fx after the refinement (unchanged unless the focal length was free).
    pub fx: f64,
    pub fy: f64,
    pub points: usize,
    /// RMS reprojection error in pixels of the linear pose and after LM.
    pub linear_rms_px: f64,
    pub refined_rms_px: f64,
    pub lm: lm::Summary,
}

fn rms(residuals: &[f64]) -> f64 {
    (residuals.iter().map(|e| e * e).sum::<f64>() / (residuals.len() / 2).max(1) as f64).sqrt()
}

/// DLT, then LM on the reprojection error (focal length free if asked).
pub fn pose_from_points(
    k: &Intrinsics,
    points: &[Correspondence],
    focal_free: bool,
) -> Result<PointsPose, String> {
    if focal_free && points.len() < 7 {
        return Err("a free focal length needs at least 7 correspondences".into());
    }
    let linear = dlt_pose(k, points)?;
    Ok(refine_pose(k, &linear, points, focal_free))
}

/// LM on the reprojection error from the pose `linear` (`linear_rms_px` is its error).
pub fn refine_pose(
    k: &Intrinsics,
    linear: &Pose,
    points: &[Correspondence],
    focal_free: bool,
) -> PointsPose {
    let mut start = PoseParams {
        focal_free,
        p: [0.0; MAX_PARAMS],
    };
    start.p[3..6].copy_from_slice(&linear.translation.to_array());
    start.p[6] = k.fx;
    let linear_rms = rms(&reprojection_residuals(
        k,
        linear.rotation,
        &start,
        points,
        None,
    ));
    let options = LmOptions {
        parameter_tolerance: 1e-12,
        function_tolerance: 1e-14,
        ..LmOptions::default()
    };
    let (found, summaries) = lm::solve(&options, &[start], |ps, _| {
        ps.iter()
            .map(|p| {
                let mut jac = Vec::new();
                let e = reprojection_residuals(k, linear.rotation, p, points, Some(&mut jac));
                let mut ne = NormalEquations::default();
                let n = p.count();
                for (ei, row) in e.iter().zip(&jac) {
                    ne.cost += ei * ei;
                    for a in 0..n {
                        ne.jtr[a] += row[a] * ei;
                        for b in 0..n {
                            ne.jtj[a][b] += row[a] * row[b];
                        }
                    }
                }
                ne.samples = e.len() as u64;
                ne
            })
            .collect()
    });
    let p = found[0];
    let pose = Pose {
        rotation: rotation_exp(DVec3::new(p.p[0], p.p[1], p.p[2])) * linear.rotation,
        translation: DVec3::new(p.p[3], p.p[4], p.p[5]),
    };
    let refined_rms = rms(&reprojection_residuals(
        k,
        linear.rotation,
        &p,
        points,
        None,
    ));
    let (fx, fy) = if focal_free {
        (p.p[6], p.p[6] * k.fy / k.fx)
    } else {
        (k.fx, k.fy)
    };
    PointsPose {
        pose,
        world_to_camera: pose.to_rows(),
        fx,
        fy,
        points: points.len(),
        linear_rms_px: linear_rms,
        refined_rms_px: refined_rms,
        lm: summaries[0],
    }
}

// ---------------------------------------------------------------------------------------
// (c) Silhouettes

/// A binary image, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub inside: Vec<bool>,
}

impl Mask {
    pub fn count(&self) -> usize {
        self.inside.iter().filter(|&&b| b).count()
    }

    /// Pixels set in one and not the other.
    pub fn xor_area(&self, other: &Mask) -> usize {
        self.inside
            .iter()
            .zip(&other.inside)
            .filter(|(a, b)| a != b)
            .count()
    }
}

/// The fraction of each pixel's area the object covers, in [0, 1], row 0 at the top: an
/// anti-aliased silhouette. The XOR area of binary masks is piecewise constant in the
/// pose (it changes only when an edge crosses a pixel centre), so a search on it stops
/// anywhere within about a pixel; the L1 distance of coverages changes with every
/// sub-pixel move of the outline.
#[derive(Clone, Debug, PartialEq)]
pub struct Coverage {
    pub width: usize,
    pub height: usize,
    pub values: Vec<f32>,
}

impl Coverage {
    /// A binary mask as coverage 0 or 1.
    pub fn from_mask(m: &Mask) -> Coverage {
        Coverage {
            width: m.width,
            height: m.height,
            values: m.inside.iter().map(|&b| f32::from(u8::from(b))).collect(),
        }
    }

    /// The mean of every `factor`×`factor` block (partial blocks at the right and bottom
    /// edges: of the pixels they have) of a binary mask rendered at `factor` times the
    /// resolution, or of a finer coverage.
    pub fn box_filtered(fine: &Coverage, factor: usize) -> Coverage {
        if factor == 1 {
            return fine.clone();
        }
        let (w, h) = (fine.width.div_ceil(factor), fine.height.div_ceil(factor));
        let mut sum = vec![0.0f32; w * h];
        let mut count = vec![0u32; w * h];
        for y in 0..fine.height {
            let row = &fine.values[y * fine.width..(y + 1) * fine.width];
            let out = (y / factor) * w;
            for (x, v) in row.iter().enumerate() {
                sum[out + x / factor] += v;
                count[out + x / factor] += 1;
            }
        }
        Coverage {
            width: w,
            height: h,
            values: sum.iter().zip(&count).map(|(s, &n)| s / n as f32).collect(),
        }
    }

    /// Sum over pixels of |self - other|: the anti-aliased XOR area, in pixels.
    pub fn mismatch(&self, other: &Coverage) -> f64 {
        self.values
            .iter()
            .zip(&other.values)
            .map(|(a, b)| (a - b).abs() as f64)
            .sum()
    }

    /// The pixels more than half covered.
    pub fn thresholded(&self) -> Mask {
        Mask {
            width: self.width,
            height: self.height,
            inside: self.values.iter().map(|&v| v > 0.5).collect(),
        }
    }

    /// Covered area in pixels.
    pub fn area(&self) -> f64 {
        self.values.iter().map(|&v| v as f64).sum()
    }
}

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
/// them; a registered object lies in front of its camera).
pub fn silhouette(mesh: &Mesh, k: &Intrinsics, pose: &Pose) -> Mask {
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

/// Renders the silhouettes of one mesh: the CPU reference or the GPU render pass.
pub trait SilhouetteRenderer {
    fn name(&self) -> String;
    fn silhouette(&self, k: &Intrinsics, pose: &Pose) -> Mask;

    /// The anti-aliased silhouette: the binary silhouette at `supersample` times the
    /// resolution, box-filtered (`supersample`² stratified samples a pixel). Both
    /// renderers share this, so GPU and CPU coverage differ exactly where their binary
    /// silhouettes do.
    fn coverage(&self, k: &Intrinsics, pose: &Pose, supersample: u32) -> Coverage {
        let fine = self.silhouette(&k.supersampled(supersample.max(1)), pose);
        Coverage::box_filtered(&Coverage::from_mask(&fine), supersample.max(1) as usize)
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

/// Downhill simplex (Nelder–Mead, standard coefficients) from `start` with initial steps
/// `step` per coordinate; stops after `max_evaluations` or when the simplex's values
/// and extent have collapsed. Returns the best point and value, and the evaluations.
pub fn downhill_simplex(
    mut f: impl FnMut(&[f64]) -> f64,
    start: &[f64],
    step: &[f64],
    max_evaluations: usize,
    min_extent: f64,
) -> (Vec<f64>, f64, usize) {
    let n = start.len();
    let mut simplex: Vec<Vec<f64>> = vec![start.to_vec()];
    for i in 0..n {
        let mut p = start.to_vec();
        p[i] += step[i];
        simplex.push(p);
    }
    let mut values: Vec<f64> = simplex.iter().map(|p| f(p)).collect();
    let mut evaluations = n + 1;
    while evaluations < max_evaluations {
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
        simplex = order.iter().map(|&i| simplex[i].clone()).collect();
        values = order.iter().map(|&i| values[i]).collect();
        let extent = simplex[1..]
            .iter()
            .flat_map(|p| p.iter().zip(&simplex[0]).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max);
        if extent < min_extent {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|i| simplex[..n].iter().map(|p| p[i]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            (0..n)
                .map(|i| centroid[i] + t * (simplex[n][i] - centroid[i]))
                .collect()
        };
        let reflected = along(-1.0);
        let fr = f(&reflected);
        evaluations += 1;
        if fr < values[0] {
            let expanded = along(-2.0);
            let fe = f(&expanded);
            evaluations += 1;
            if fe < fr {
                simplex[n] = expanded;
                values[n] = fe;
            } else {
                simplex[n] = reflected;
                values[n] = fr;
            }
        } else if fr < values[n - 1] {
            simplex[n] = reflected;
            values[n] = fr;
        } else {
            let (contracted, fc) = if fr < values[n] {
                let c = along(-0.5);
                let v = f(&c);
                (c, v)
            } else {
                let c = along(0.5);
                let v = f(&c);
                (c, v)
            };
            evaluations += 1;
            if fc < values[n].min(fr) {
                simplex[n] = contracted;
                values[n] = fc;
            } else {
                // Shrink towards the best vertex.
                for i in 1..=n {
                    for d in 0..n {
                        simplex[i][d] = simplex[0][d] + 0.5 * (simplex[i][d] - simplex[0][d]);
                    }
                    values[i] = f(&simplex[i]);
                }
                evaluations += n;
            }
        }
    }
    let best = (0..=n)
        .min_by(|&a, &b| values[a].total_cmp(&values[b]))
        .expect("simplex has vertices");
    (simplex[best].clone(), values[best], evaluations)
}

/// How the silhouette search runs.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SilhouetteOptions {
    /// Resolution divisors from coarse to fine. Default 4, 2, 1.
    pub levels: Vec<u32>,
    /// Initial simplex step at the coarsest level, in pixels of the full image (each
    /// parameter is scaled so that one unit moves the silhouette by about a pixel).
    /// Default 6; each finer level starts at half the previous level's step.
    pub initial_step_px: f64,
    /// Most mismatch evaluations per level and restart. Default 400.
    pub max_evaluations: usize,
    /// Simplex runs at the finest level (a restart escapes a collapsed simplex). Default 3.
    pub restarts: usize,
    /// Samples per pixel side of the anti-aliased silhouettes (see [`Coverage`]); 1 is
    /// the binary XOR. Default 4 (16 samples a pixel).
    pub supersample: u32,
}

impl Default for SilhouetteOptions {
    fn default() -> Self {
        SilhouetteOptions {
            levels: vec![4, 2, 1],
            initial_step_px: 6.0,
            max_evaluations: 400,
            restarts: 3,
            supersample: 4,
        }
    }
}

/// Result of silhouette registration of one camera.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SilhouetteFit {
    #[serde(skip)]
    pub pose: Pose,
    /// The minimised mismatch (anti-aliased XOR area, pixels) at the start and the end,
    /// and the end's as a fraction of the object's area.
    pub initial_mismatch: f64,
    pub final_mismatch: f64,
    pub final_mismatch_fraction: f64,
    pub mask_area: f64,
    pub evaluations: usize,
}

/// The pose with parameters `x` relative to `start`, chosen so that they move the
/// silhouette in nearly independent ways and each unit moves it (or, for the orbit, the
/// object's front) by about one pixel: `x[0..2]` pan and tilt the camera about its centre
/// (the image shifts), `x[2]` rolls it about its axis, `x[3..5]` orbit it about the
/// object's centre `o` keeping `o` in place in the image (only the outline's shape
/// changes), `x[5]` moves it towards `o` (the silhouette scales). `depth`: distance to
/// `o`, `radius`: the object's.
fn pose_at(start: &Pose, k: &Intrinsics, o: DVec3, depth: f64, radius: f64, x: &[f64]) -> Pose {
    let f = 0.5 * (k.fx + k.fy);
    let rim_px = f * radius / depth;
    let front_px = f * radius / (depth - radius).max(0.1 * depth);
    let r0 = start.rotation;
    // Orbit: a rotation about o by angles about the camera's x and y axes.
    let orbit_cam = rotation_exp(DVec3::new(x[3] / front_px, x[4] / front_px, 0.0));
    let orbit = r0.transpose() * orbit_cam * r0;
    let c1 = o + orbit * (start.centre() - o);
    let r1 = r0 * orbit.transpose();
    let away = (c1 - o).normalize();
    let c2 = c1 + away * (x[5] * depth * depth / (f * radius));
    let rotation = rotation_exp(DVec3::new(-x[1] / f, x[0] / f, x[2] / rim_px)) * r1;
    Pose {
        rotation,
        translation: -(rotation * c2),
    }
}

/// Minimise the mismatch of the mesh's anti-aliased silhouette and the object coverage
/// `mask` over the pose, coarse to fine.
pub fn register_silhouette(
    renderer: &dyn SilhouetteRenderer,
    mesh: &Mesh,
    k: &Intrinsics,
    start: &Pose,
    mask: &Coverage,
    options: &SilhouetteOptions,
) -> SilhouetteFit {
    let (lo, hi) = mesh.bounds();
    let centre = ((lo + hi) * 0.5).as_dvec3();
    let radius = (0.5 * (hi - lo).length() as f64).max(1e-9);
    let depth = start.apply(centre).z.max(radius);
    let ss = options.supersample.max(1);
    let initial_mismatch = renderer.coverage(k, start, ss).mismatch(mask);
    let mut x = vec![0.0; 6];
    let mut step = options.initial_step_px;
    let mut evaluations = 1;
    let finest = *options.levels.last().unwrap_or(&1);
    for &level in &options.levels {
        let kl = k.scaled(level);
        let ml = Coverage::box_filtered(mask, level as usize);
        let runs = if level == finest {
            options.restarts.max(1)
        } else {
            1
        };
        for _ in 0..runs {
            // Parameters in full-resolution pixels; the coarse image's steps are `level` px.
            let (best, _, used) = downhill_simplex(
                |p| {
                    let pose = pose_at(start, k, centre, depth, radius, p);
                    renderer.coverage(&kl, &pose, ss).mismatch(&ml)
                },
                &x,
                &[step; 6],
                options.max_evaluations,
                0.01 * level as f64,
            );
            evaluations += used;
            x = best;
            step = (step * 0.5).max(0.1 * level as f64);
        }
    }
    let pose = pose_at(start, k, centre, depth, radius, &x);
    let final_mismatch = renderer.coverage(k, &pose, ss).mismatch(mask);
    let mask_area = mask.area();
    SilhouetteFit {
        pose,
        initial_mismatch,
        final_mismatch,
        final_mismatch_fraction: final_mismatch / mask_area.max(1.0),
        mask_area,
        evaluations: evaluations + 1,
    }
}

// ---------------------------------------------------------------------------------------
// Object masks

/// How the object mask of a camera is found: an 8-bit PNG whose value / 255 (the largest
/// colour channel) is the fraction of the pixel the object covers (a 0/255 mask is
/// binary; partial values at the outline, as a matting or an anti-aliased segmentation
/// gives, let the search place the outline to a fraction of a pixel), or where no PNG
/// exists, the pixels where the brightest of the camera's photographs (luminance, max
/// over the images of that camera) exceeds `threshold` times its 99.9th percentile
/// (coverage 0 or 1).
#[derive(Clone, Debug)]
pub struct MaskSource {
    /// Folder with `CAMERA_ID.png`; default `SCAN/silhouettes`.
    pub dir: Option<PathBuf>,
    /// Default 0.01.
    pub threshold: f32,
}

impl Default for MaskSource {
    fn default() -> Self {
        MaskSource {
            dir: None,
            threshold: 0.01,
        }
    }
}

/// An 8-bit (or 16-bit, stripped to 8) PNG as coverage: the largest colour channel / 255.
pub fn read_coverage(path: &Path) -> Result<Coverage, ScanError> {
    let (width, height, levels) = crate::scan::read_mask_levels(path)?;
    Ok(Coverage {
        width,
        height,
        values: levels.into_iter().map(|v| v as f32 / 255.0).collect(),
    })
}

/// The object coverage of camera `camera` of `scan`, and where it came from.
pub fn object_mask(
    scan: &crate::scan::Scan,
    camera: usize,
    source: &MaskSource,
) -> Result<(Coverage, String), RegisterError> {
    let cam = &scan.cameras[camera];
    let dir = source
        .dir
        .clone()
        .unwrap_or_else(|| scan.dir.join("silhouettes"));
    let png = dir.join(format!("{}.png", cam.id));
    if png.is_file() {
        let coverage = read_coverage(&png)?;
        let (w, h) = (coverage.width, coverage.height);
        if w != cam.width as usize || h != cam.height as usize {
            return Err(RegisterError::Invalid {
                path: png,
                problem: format!(
                    "mask is {w}x{h} but camera \"{}\" is {}x{}",
                    cam.id, cam.width, cam.height
                ),
            });
        }
        return Ok((coverage, png.display().to_string()));
    }
    let images: Vec<usize> = (0..scan.images.len())
        .filter(|&i| scan.images[i].camera == camera)
        .collect();
    if images.is_empty() {
        return Err(RegisterError::Invalid {
            path: png,
            problem: format!(
                "no object mask and no photograph of camera \"{}\" to threshold",
                cam.id
            ),
        });
    }
    let n = (cam.width * cam.height) as usize;
    let mut brightest = vec![0.0f32; n];
    for &i in &images {
        let photo = scan.load_photo(i)?;
        for (b, (px, st)) in brightest
            .iter_mut()
            .zip(photo.rgb.iter().zip(&photo.status))
        {
            if *st == crate::scan::PixelStatus::Ok {
                *b = b.max(0.2126 * px[0] + 0.7152 * px[1] + 0.0722 * px[2]);
            }
        }
    }
    let mut sorted = brightest.clone();
    sorted.sort_by(f32::total_cmp);
    let p999 = sorted[((n as f64 * 0.999) as usize).min(n - 1)];
    let cut = source.threshold * p999;
    Ok((
        Coverage {
            width: cam.width as usize,
            height: cam.height as usize,
            values: brightest
                .iter()
                .map(|&b| f32::from(u8::from(b > cut && cut > 0.0)))
                .collect(),
        },
        format!(
            "threshold {} x 99.9th percentile of {} photograph(s)",
            source.threshold,
            images.len()
        ),
    ))
}

// ---------------------------------------------------------------------------------------
// Writing poses back

/// Per camera id: its `world_to_camera` and, where refined, `(fx, fy)`.
pub type CameraUpdates = BTreeMap<String, ([[f64; 4]; 4], Option<(f64, f64)>)>;

/// Replace `world_to_camera` (and fx, fy where given) of the named cameras in
/// `scan.json`, keeping every other field as the user wrote it; the new file is written
/// beside the old one, loaded with the scan loader, and only then renamed over it.
pub fn update_scan_cameras(json_path: &Path, poses: &CameraUpdates) -> Result<(), RegisterError> {
    crate::calibrate::update_scan_json(json_path, |value| {
        let cameras = value
            .get_mut("cameras")
            .and_then(|c| c.as_object_mut())
            .ok_or_else(|| "has no \"cameras\" object".to_string())?;
        for (id, (m, focal)) in poses {
            let cam = cameras
                .get_mut(id)
                .and_then(|c| c.as_object_mut())
                .ok_or_else(|| format!("has no camera \"{id}\""))?;
            cam.insert("world_to_camera".into(), serde_json::json!(m));
            if let Some((fx, fy)) = focal {
                cam.insert("fx".into(), serde_json::json!(fx));
                cam.insert("fy".into(), serde_json::json!(fy));
            }
        }
        Ok(())
    })
    .map_err(|e| match e {
        crate::calibrate::CalibrateError::Scan(s) => RegisterError::Scan(s),
        crate::calibrate::CalibrateError::Export(x) => RegisterError::Export(x),
        other => RegisterError::Invalid {
            path: json_path.to_path_buf(),
            problem: other.to_string(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn camera() -> Intrinsics {
        Intrinsics {
            width: 320,
            height: 240,
            fx: 404.0,
            fy: 400.0,
            cx: 162.5,
            cy: 118.5,
        }
    }

    fn pose() -> Pose {
        Pose {
            rotation: rotation_exp(DVec3::new(0.3, -0.5, 0.2)),
            translation: DVec3::new(0.1, -0.2, 3.2),
        }
    }

    fn correspondences(
        k: &Intrinsics,
        pose: &Pose,
        n: usize,
        noise: f64,
        seed: u64,
    ) -> Vec<Correspondence> {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let normal = rand_distr::Normal::new(0.0, noise.max(1e-300)).unwrap();
        (0..n)
            .map(|_| {
                let p = DVec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                let px = k.project(pose, p).unwrap();
                let e: (f64, f64) = if noise > 0.0 {
                    (rng.sample(normal), rng.sample(normal))
                } else {
                    (0.0, 0.0)
                };
                Correspondence {
                    pixel: [px.x + e.0, px.y + e.1],
                    point: p.to_array(),
                }
            })
            .collect()
    }

    #[test]
    fn dlt_recovers_an_exact_pose() {
        let k = camera();
        let truth = pose();
        let pts = correspondences(&k, &truth, 8, 0.0, 1);
        let found = dlt_pose(&k, &pts).unwrap();
        let dr = (found.rotation - truth.rotation)
            .to_cols_array()
            .iter()
            .map(|v| v.abs())
            .fold(0.0, f64::max);
        assert!(dr < 1e-9, "rotation off by {dr}");
        assert!(
            found.translation.distance(truth.translation) < 1e-9,
            "{found:?}"
        );
    }

    #[test]
    fn coplanar_points_are_refused() {
        let k = camera();
        let truth = pose();
        let mut pts = correspondences(&k, &truth, 10, 0.0, 2);
        for c in &mut pts {
            c.point[2] = 0.0;
            let px = k.project(&truth, DVec3::from_array(c.point)).unwrap();
            c.pixel = [px.x, px.y];
        }
        let e = dlt_pose(&k, &pts).unwrap_err();
        assert!(e.contains("coplanar"), "{e}");
    }

    #[test]
    fn reprojection_jacobian_matches_finite_differences() {
        let k = camera();
        let truth = pose();
        let pts = correspondences(&k, &truth, 5, 0.3, 3);
        for focal_free in [false, true] {
            let mut p = PoseParams {
                focal_free,
                p: [0.0; MAX_PARAMS],
            };
            p.p[..7].copy_from_slice(&[0.05, -0.3, 0.2, 0.1, 0.05, 0.2, 410.0]);
            p.p[3..6].copy_from_slice(&(truth.translation + DVec3::new(0.1, 0.05, 0.2)).to_array());
            let mut jac = Vec::new();
            let e0 = reprojection_residuals(&k, truth.rotation, &p, &pts, Some(&mut jac));
            for i in 0..p.count() {
                let h = 1e-6 * p.p[i].abs().max(1.0);
                let (mut a, mut b) = (p, p);
                a.p[i] += h;
                b.p[i] -= h;
                let ea = reprojection_residuals(&k, truth.rotation, &a, &pts, None);
                let eb = reprojection_residuals(&k, truth.rotation, &b, &pts, None);
                for r in 0..e0.len() {
                    let fd = (ea[r] - eb[r]) / (2.0 * h);
                    let an = jac[r][i];
                    assert!(
                        (fd - an).abs() <= 1e-5 * fd.abs().max(1.0),
                        "focal_free {focal_free}: d residual {r} / d p{i}: analytic {an}, finite difference {fd}"
                    );
                }
            }
        }
    }

    #[test]
    fn points_pose_refines_to_sub_pixel_with_noise_and_free_focal() {
        let k = camera();
        let truth = pose();
        let pts = correspondences(&k, &truth, 12, 0.5, 4);
        let grid: Vec<DVec3> = correspondences(&k, &truth, 200, 0.0, 5)
            .iter()
            .map(|c| DVec3::from_array(c.point))
            .collect();
        let fit = pose_from_points(&k, &pts, false).unwrap();
        let (err, _) = mean_reprojection_error(&k, &truth, &fit.pose, &grid);
        assert!(err < 0.5, "mean reprojection error {err} px: {fit:?}");
        assert!(fit.refined_rms_px <= fit.linear_rms_px + 1e-12);
        // A wrong focal length given: with the focal length free, LM recovers it.
        let wrong = Intrinsics {
            fx: 380.0,
            fy: 380.0 * 400.0 / 404.0,
            ..k
        };
        let exact = correspondences(&k, &truth, 12, 0.0, 6);
        let fit = pose_from_points(&wrong, &exact, true).unwrap();
        assert!((fit.fx - 404.0).abs() < 1e-3, "{fit:?}");
        assert!(fit.refined_rms_px < 1e-6, "{fit:?}");
    }

    #[test]
    fn simplex_finds_a_quadratic_minimum() {
        let (x, v, _) = downhill_simplex(
            |p| (p[0] - 1.0).powi(2) + 10.0 * (p[1] + 2.0).powi(2) + (p[0] * p[1] + 2.0).powi(2),
            &[0.0, 0.0],
            &[0.5, 0.5],
            2000,
            1e-9,
        );
        assert!(
            (x[0] - 1.0).abs() < 1e-5 && (x[1] + 2.0).abs() < 1e-5,
            "{x:?} {v}"
        );
    }

    /// A unit sphere's silhouette from 4 units away, panned by `px` pixels.
    fn sphere_view(px: f64) -> (Mesh, Intrinsics, Pose) {
        let mesh = crate::synth::scenes::bumpy_sphere(96, 48);
        let k = Intrinsics {
            width: 80,
            height: 60,
            fx: 120.0,
            fy: 120.0,
            cx: 40.3,
            cy: 29.8,
        };
        // Moved sideways by px / fx of its depth: the image shifts by px.
        let pose = Pose {
            rotation: DMat3::IDENTITY,
            translation: DVec3::new(px * 4.0 / k.fx, 0.0, 4.0),
        };
        (mesh, k, pose)
    }

    #[test]
    fn coverage_is_the_box_filter_of_the_supersampled_silhouette() {
        let (mesh, k, pose) = sphere_view(0.0);
        let cpu = CpuSilhouette(&mesh);
        let fine = silhouette(&mesh, &k.supersampled(4), &pose);
        let c = cpu.coverage(&k, &pose, 4);
        assert_eq!((c.width, c.height), (80, 60));
        // Area is kept: the coverage sums to the fine pixel count / 16.
        assert!((c.area() - fine.count() as f64 / 16.0).abs() < 1e-3);
        // Inside pixels are 1, far pixels 0, outline pixels in between.
        assert_eq!(c.values[30 * 80 + 40], 1.0);
        assert_eq!(c.values[0], 0.0);
        let partial = c.values.iter().filter(|v| **v > 0.0 && **v < 1.0).count();
        assert!(partial > 50, "{partial} outline pixels");
        // At 1 sample a pixel it is the binary silhouette.
        assert_eq!(
            cpu.coverage(&k, &pose, 1).thresholded(),
            silhouette(&mesh, &k, &pose)
        );
        // Box filtering a coverage again averages blocks, partial blocks of what they have.
        let coarse = Coverage::box_filtered(&c, 3);
        assert_eq!((coarse.width, coarse.height), (27, 20));
        let block: f32 = (0..3)
            .flat_map(|y| (0..3).map(move |x| (x, y)))
            .map(|(x, y)| c.values[(27 + y) * 80 + 54 + x])
            .sum();
        assert!((coarse.values[9 * 27 + 18] - block / 9.0).abs() < 1e-6);
        assert_eq!(coarse.values[26], c.values[78] * 0.5 + c.values[79] * 0.5);
    }

    #[test]
    fn anti_aliased_mismatch_grows_with_every_sub_pixel_shift() {
        // The binary XOR moves in steps (an edge must cross a pixel centre); the coverage
        // mismatch against the unshifted view rises with each twentieth of a pixel, in
        // proportion to the shift.
        let (mesh, k, pose) = sphere_view(0.0);
        let cpu = CpuSilhouette(&mesh);
        let reference = cpu.coverage(&k, &pose, 4);
        let mut last = -1.0;
        let mut first = 0.0;
        for i in 1..=10 {
            let (_, _, shifted) = sphere_view(0.05 * i as f64);
            let m = cpu.coverage(&k, &shifted, 4).mismatch(&reference);
            assert!(
                m > last,
                "shift {} px: mismatch {m} after {last}",
                0.05 * i as f64
            );
            last = m;
            if i == 1 {
                first = m;
            }
        }
        // A disc of radius r shifted by s differs in about 4 r s: r is 31 px here.
        assert!((40.0..85.0).contains(&last), "{last}");
        assert!(
            (last / first - 10.0).abs() < 3.0,
            "{first} at 0.05 px, {last} at 0.5 px"
        );
    }

    #[test]
    fn eigen_and_polar_decompositions() {
        let a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 1.0];
        let (values, vectors) = symmetric_eigen(&a, 3);
        for (l, v) in values.iter().zip(&vectors) {
            for i in 0..3 {
                let av: f64 = (0..3).map(|j| a[i * 3 + j] * v[j]).sum();
                assert!((av - l * v[i]).abs() < 1e-12);
            }
        }
        assert!(values[0] <= values[1] && values[1] <= values[2]);
        let r = rotation_exp(DVec3::new(0.4, 0.1, -0.7));
        let noisy =
            r * 1.0 + DMat3::from_cols_array(&[1e-3, 0.0, 2e-3, 0.0, -1e-3, 0.0, 1e-3, 0.0, 0.0]);
        let fixed = nearest_rotation(noisy);
        let rrt = fixed * fixed.transpose() - DMat3::IDENTITY;
        assert!(rrt.to_cols_array().iter().all(|v| v.abs() < 1e-12));
        assert!((fixed.determinant() - 1.0).abs() < 1e-12);
    }
}

// ---------------------------------------------------------------------------------------
// The command

/// Which of the seed's three ways places the cameras.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Poses given by a calibrated gantry: validate them, report the mismatch.
    Gantry,
    /// 2D–3D correspondences: DLT, then LM on the reprojection error.
    Points,
    /// Silhouette XOR minimised by downhill simplex, coarse to fine.
    Silhouette,
}

/// Correspondences per camera id (the `--points` file).
#[derive(Clone, Debug, serde::Deserialize)]
pub struct PointsFile {
    pub cameras: BTreeMap<String, Vec<Correspondence>>,
}

/// What happened to one camera.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CameraReport {
    pub camera: String,
    /// The photographs taken with it.
    pub images: Vec<String>,
    pub method: Method,
    /// Silhouette mismatch (XOR area, pixels, of the binary silhouette and the mask at
    /// half coverage) before and after, where a mask exists.
    pub xor_before: Option<usize>,
    pub xor_after: Option<usize>,
    pub mask_pixels: Option<usize>,
    /// The same with anti-aliased silhouettes against the mask's coverage (the quantity
    /// `silhouette` minimises; [`SilhouetteOptions::supersample`]), in pixels.
    pub mismatch_before: Option<f64>,
    pub mismatch_after: Option<f64>,
    pub mask_source: Option<String>,
    pub points: Option<PointsPose>,
    pub silhouette_evaluations: Option<usize>,
    #[serde(skip)]
    pub pose: Pose,
    #[serde(skip)]
    pub focal: Option<(f64, f64)>,
}

/// Register every camera of a scan; `renderer` renders the scan's mesh (needed for
/// `silhouette`, and for the mismatch report of the others where masks exist).
#[allow(clippy::too_many_arguments)]
pub fn register_scan(
    scan: &crate::scan::Scan,
    method: Method,
    points: Option<&Path>,
    focal_free: bool,
    masks: &MaskSource,
    renderer: &dyn SilhouetteRenderer,
    options: &SilhouetteOptions,
    mut on_camera: impl FnMut(usize, usize),
) -> Result<Vec<CameraReport>, RegisterError> {
    let text = std::fs::read_to_string(&scan.json_path).map_err(|source| ScanError::Io {
        path: scan.json_path.clone(),
        source,
    })?;
    let file: crate::scan::ScanFile =
        serde_json::from_str(&text).map_err(|source| ScanError::Json {
            path: scan.json_path.clone(),
            source,
        })?;
    let correspondences = match (method, points) {
        (Method::Points, None) => {
            return Err(RegisterError::Invalid {
                path: scan.json_path.clone(),
                problem: "--method points needs --points FILE.json".into(),
            })
        }
        (Method::Points, Some(p)) => {
            let text = std::fs::read_to_string(p).map_err(|source| ScanError::Io {
                path: p.to_path_buf(),
                source,
            })?;
            let f: PointsFile = serde_json::from_str(&text).map_err(|source| ScanError::Json {
                path: p.to_path_buf(),
                source,
            })?;
            for id in f.cameras.keys() {
                if !file.cameras.contains_key(id) {
                    return Err(RegisterError::Invalid {
                        path: p.to_path_buf(),
                        problem: format!("camera \"{id}\" is not in the scan"),
                    });
                }
            }
            Some((p.to_path_buf(), f))
        }
        _ => None,
    };
    let mut reports = Vec::new();
    for (index, cam) in scan.cameras.iter().enumerate() {
        let cf = &file.cameras[&cam.id];
        let k = Intrinsics::from_camera(cf);
        let start = Pose::from_rows(&cf.world_to_camera);
        let images: Vec<String> = scan
            .images
            .iter()
            .filter(|e| e.camera == index)
            .map(|e| e.name.clone())
            .collect();
        let mask = match object_mask(scan, index, masks) {
            Ok(m) => Some(m),
            Err(e) if method == Method::Silhouette => return Err(e),
            Err(_) => None,
        };
        let mut report = CameraReport {
            camera: cam.id.clone(),
            images,
            method,
            xor_before: None,
            xor_after: None,
            mask_pixels: mask.as_ref().map(|(m, _)| m.thresholded().count()),
            mismatch_before: None,
            mismatch_after: None,
            mask_source: mask.as_ref().map(|(_, s)| s.clone()),
            points: None,
            silhouette_evaluations: None,
            pose: start,
            focal: None,
        };
        match method {
            Method::Gantry => {}
            Method::Points => {
                let (path, f) = correspondences.as_ref().expect("read above");
                if let Some(list) = f.cameras.get(&cam.id) {
                    let fit = pose_from_points(&k, list, focal_free).map_err(|problem| {
                        RegisterError::Invalid {
                            path: path.clone(),
                            problem: format!("camera \"{}\": {problem}", cam.id),
                        }
                    })?;
                    report.pose = fit.pose;
                    if focal_free {
                        report.focal = Some((fit.fx, fit.fy));
                    }
                    report.points = Some(fit);
                }
            }
            Method::Silhouette => {
                let (m, _) = mask.as_ref().expect("required above");
                let fit = register_silhouette(renderer, &scan.mesh, &k, &start, m, options);
                report.pose = fit.pose;
                report.silhouette_evaluations = Some(fit.evaluations);
            }
        }
        if let Some((m, _)) = &mask {
            let k_after = match report.focal {
                Some((fx, fy)) => Intrinsics { fx, fy, ..k },
                None => k,
            };
            let binary = m.thresholded();
            report.xor_before = Some(renderer.silhouette(&k, &start).xor_area(&binary));
            report.xor_after = Some(
                renderer
                    .silhouette(&k_after, &report.pose)
                    .xor_area(&binary),
            );
            let ss = options.supersample;
            report.mismatch_before = Some(renderer.coverage(&k, &start, ss).mismatch(m));
            report.mismatch_after = Some(renderer.coverage(&k_after, &report.pose, ss).mismatch(m));
        }
        reports.push(report);
        on_camera(index + 1, scan.cameras.len());
    }
    Ok(reports)
}

/// Write the registered poses (and free focal lengths) of `reports` into scan.json.
pub fn write_registration(json_path: &Path, reports: &[CameraReport]) -> Result<(), RegisterError> {
    let poses = reports
        .iter()
        .map(|r| (r.camera.clone(), (r.pose.to_rows(), r.focal)))
        .collect();
    update_scan_cameras(json_path, &poses)
}
