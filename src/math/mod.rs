//! Maths that knows no BRDF and no scan: the Levenberg–Marquardt solver, small dense
//! linear algebra, downhill simplex, quadrature.

pub mod linalg;
pub mod lm;
pub mod quadrature;
pub mod simplex;
