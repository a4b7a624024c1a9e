//! Maths that knows no BRDF and no scan: the Levenberg–Marquardt solver, small dense
//! linear algebra, downhill simplex.

pub mod linalg;
pub mod lm;
pub mod simplex;
