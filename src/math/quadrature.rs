//! Gauss–Legendre quadrature on [0, 1].

/// The `n` nodes and weights of Gauss–Legendre quadrature on [0, 1] (Newton on `P_n`
/// from the Chebyshev-like guess; exact for polynomials of degree `2n − 1`).
pub fn gauss_legendre_unit(n: usize) -> Vec<(f64, f64)> {
    use std::f64::consts::PI;
    (0..n)
        .map(|i| {
            let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 1.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                    p0 = p1;
                    p1 = p2;
                }
                dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
                let dx = p1 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            (0.5 * (1.0 - x), 1.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn integrates_polynomials_of_degree_2n_minus_1_exactly() {
        for n in [4, 16, 48] {
            let q = super::gauss_legendre_unit(n);
            for d in 0..2 * n {
                let got: f64 = q.iter().map(|&(x, w)| w * x.powi(d as i32)).sum();
                assert!(
                    (got - 1.0 / (d as f64 + 1.0)).abs() < 1e-13,
                    "n {n} degree {d}: {got}"
                );
            }
        }
    }
}
