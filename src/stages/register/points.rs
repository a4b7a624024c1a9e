//! Registration from 2D–3D correspondences: a linear pose (DLT on normalised coordinates)
//! refined by LM ([`crate::math::lm`]) on the reprojection error, optionally with the
//! focal length free.

use glam::{DMat3, DVec3};

use crate::math::linalg::{nearest_rotation, symmetric_eigen};
use crate::math::lm::{LmOptions, LmParameters, NormalEquations};
use crate::model::camera::{left_jacobian, rotation_exp, skew, Intrinsics, Pose};
use crate::model::lafortune::MAX_PARAMS;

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
        // Through the lens's inverse: the DLT is linear in pinhole coordinates.
        let a = k.unproject(glam::DVec2::from_array(c.pixel));
        let (x, y) = (a.x, a.y);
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
    fn values(&self) -> &[f64] {
        &self.p
    }
    fn values_mut(&mut self) -> &mut [f64] {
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
        // Through the lens (SPEC section 1) when the camera has one: u = fx d(a) + cx.
        let a = glam::DVec2::new(x, y);
        let (d, dd) = match &k.lens {
            None => (a, glam::DMat2::IDENTITY),
            Some(lens) => (lens.distortion.distort(a), lens.distortion.jacobian(a)),
        };
        out.push(fx * d.x + k.cx - c.pixel[0]);
        out.push(fy * d.y + k.cy - c.pixel[1]);
        if let Some(j) = jacobian.as_deref_mut() {
            // dq/dw = -[b]x J_l(w), dq/dt = I; da/dq = [1/Z, 0, -x/Z; 0, 1/Z, -y/Z].
            let dq_dw = -skew(b) * jl;
            let da_dq = [DVec3::new(iz, 0.0, -x * iz), DVec3::new(0.0, iz, -y * iz)];
            // dd/dq = J_lens da/dq (J_lens columns: by a.x, by a.y).
            let dd_dq = [
                da_dq[0] * dd.x_axis.x + da_dq[1] * dd.y_axis.x,
                da_dq[0] * dd.x_axis.y + da_dq[1] * dd.y_axis.y,
            ];
            let du_dq = dd_dq[0] * fx;
            let dv_dq = dd_dq[1] * fy;
            // d/dfx of u is d.x, of v (fy = fx * fy0 / fx0) is (fy0 / fx0) d.y.
            for (row, focal) in [(du_dq, d.x), (dv_dq, d.y * k.fy / k.fx)] {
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
    pub lm: crate::math::lm::Summary,
}

pub(crate) fn rms(residuals: &[f64]) -> f64 {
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
    let (found, summaries) = crate::math::lm::solve(&options, &[start], |ps, _| {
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
