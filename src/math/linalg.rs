//! Small dense linear algebra the stages share: Lawson–Hanson NNLS (the projection's
//! solver), the symmetric eigen decomposition and the nearest rotation (registration).
//!
//! [`nnls`] solves `min |A w - b|², w ≥ 0` from its normal equations exactly with the
//! active-set method: it terminates after finitely many steps at the point satisfying the
//! KKT conditions, each step an exact Cholesky solve on the passive set.

use glam::DMat3;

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

/// Lawson–Hanson NNLS on normal equations: minimise `wᵀ G w - 2 hᵀ w` subject to
/// `w ≥ 0` (`G = AᵀA` is k×k row-major). Columns that are linearly dependent on the
/// passive set (a singular sub-system) are left at zero.
pub fn nnls(gram: &[f64], h: &[f64], k: usize) -> Vec<f64> {
    let tol = 1e-12
        * (0..k)
            .map(|i| gram[i * k + i])
            .fold(0.0f64, f64::max)
            .max(f64::MIN_POSITIVE);
    let mut w = vec![0.0; k];
    let mut passive = vec![false; k];
    let mut excluded = vec![false; k];
    let gradient = |w: &[f64]| -> Vec<f64> {
        (0..k)
            .map(|i| h[i] - (0..k).map(|j| gram[i * k + j] * w[j]).sum::<f64>())
            .collect()
    };
    for _outer in 0..3 * k + 3 {
        let g = gradient(&w);
        let candidate = (0..k)
            .filter(|&j| !passive[j] && !excluded[j] && g[j] > tol)
            .max_by(|&a, &b| g[a].total_cmp(&g[b]));
        let Some(t) = candidate else {
            break;
        };
        passive[t] = true;
        for _inner in 0..3 * k + 3 {
            let idx: Vec<usize> = (0..k).filter(|&j| passive[j]).collect();
            let Some(z_p) = solve_spd(gram, h, k, &idx) else {
                // The new column is dependent on the passive set: it cannot lower the error.
                passive[t] = false;
                excluded[t] = true;
                break;
            };
            let mut z = vec![0.0; k];
            for (a, &j) in idx.iter().enumerate() {
                z[j] = z_p[a];
            }
            if idx.iter().all(|&j| z[j] > 0.0) {
                w = z;
                break;
            }
            // Step from w towards z until the first passive variable hits zero.
            let alpha = idx
                .iter()
                .filter(|&&j| z[j] <= 0.0)
                .map(|&j| w[j] / (w[j] - z[j]))
                .fold(f64::INFINITY, f64::min);
            for j in 0..k {
                w[j] += alpha * (z[j] - w[j]);
                if passive[j] && w[j] <= 1e-15 {
                    w[j] = 0.0;
                    passive[j] = false;
                }
            }
        }
    }
    w
}

/// Cholesky solve of the sub-system on `idx`; None when it is not positive definite.
pub(crate) fn solve_spd(gram: &[f64], h: &[f64], k: usize, idx: &[usize]) -> Option<Vec<f64>> {
    let n = idx.len();
    let scale = idx.iter().map(|&i| gram[i * k + i]).fold(0.0f64, f64::max);
    let mut l = vec![0.0; n * n];
    for a in 0..n {
        for b in 0..=a {
            let mut sum = gram[idx[a] * k + idx[b]];
            for c in 0..b {
                sum -= l[a * n + c] * l[b * n + c];
            }
            if a == b {
                if sum.is_nan() || sum <= 1e-12 * scale {
                    return None;
                }
                l[a * n + a] = sum.sqrt();
            } else {
                l[a * n + b] = sum / l[b * n + b];
            }
        }
    }
    let mut y = vec![0.0; n];
    for a in 0..n {
        let mut sum = h[idx[a]];
        for c in 0..a {
            sum -= l[a * n + c] * y[c];
        }
        y[a] = sum / l[a * n + a];
    }
    let mut x = vec![0.0; n];
    for a in (0..n).rev() {
        let mut sum = y[a];
        for c in a + 1..n {
            sum -= l[c * n + a] * x[c];
        }
        x[a] = sum / l[a * n + a];
    }
    Some(x)
}
