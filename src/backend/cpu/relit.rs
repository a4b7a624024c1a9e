//! Per-texel normal refinement: the fine geometric detail a scanned mesh lacks, fitted
//! from the photographs (Lensch et al. 2003, section 7).
//!
//! Every texel keeps its projected BRDF `f = sum_c w_c f_c` fixed and Levenberg–Marquardt
//! fits its shading normal over two degrees of freedom: the normal is
//! `normalize(a T + b B + N)` in the texel's mesh frame (tangent, bitangent, mesh normal),
//! a rotation of the mesh normal in the tangent plane by `atan |(a, b)|`. The cost is the
//! seed's error of the texel (mean over its samples of the channel-summed squared error of
//! `f cos_i` under the new normal) plus a prior `λ (a² + b²)` that holds the normal near
//! the mesh normal where the samples cannot place it (no highlight, few lights):
//! `λ = prior · median_s |r_s|²`, so it is weak against any sample that sees a highlight
//! or a shading gradient, and decides only ties. Texels with fewer than `min_samples` samples
//! keep the mesh normal (counted). Tilts are kept within `max_tilt_degrees`.
//!
//! One texel is one small problem (Gpufit's layout: one fit per GPU thread);
//! [`normal_fit`] is the CPU reference of `shaders/normal_fit.wgsl`, written with the same
//! names, and both run the step control of [`crate::math::lm`] (trust-region LM, the same
//! options, stop reasons and non-finite guard) inside the texel's loop.
//!
//! A sample the new normal turns away from the light or the camera (`cos_i ≤ 0` or
//! `cos_o ≤ 0`) predicts zero radiance, as the renderer does.
//!
//! [`refine`] alternates normal fitting with the rest of the fit for `rounds` rounds:
//! fit the normals, recompute every sample's `cos_i`, `cos_o` against them, refit each
//! basis BRDF on its pure texels (the mesh normals blurred the highlights, so the first
//! basis is too rough), and project again. Texels of a sharp material fit their normal
//! without their highlight samples ([`NormalProblems::drop_highlights`]): against the
//! first basis's too-broad lobe, one highlight sample would set the normal wrong by
//! degrees, and those samples are the ones the basis refit learns the lobe from.
//! After the last round a fitted normal must earn its place: projected on the final
//! basis it has to explain the texel's samples clearly better than the mesh normal
//! ([`NormalFitOptions::min_gain`]), or the texel goes back to the mesh normal. On a
//! smooth surface the tilts otherwise absorb the resampling's own small errors, which
//! the held-out views do not share.

use glam::Vec3;

use crate::model::lumitexels::Lumitexels;

/// The lumitexels with `cos_i`, `cos_o` taken against per-texel shading normals
/// (`cos_io` does not depend on the normal). A sample the normal turns away from the
/// light or the camera gets `cos_i = 0`: every model then predicts zero radiance for it,
/// as the renderer does.
pub fn relit(data: &Lumitexels, normals: &[Vec3]) -> Lumitexels {
    let mut out = data.clone();
    for t in 0..data.texel_count() {
        let n = normals[t];
        for s in data.range(t) {
            let ci = n.dot(Vec3::from_array(data.w_i[s]));
            let co = n.dot(Vec3::from_array(data.w_o[s]));
            let turned_away = ci <= 0.0 || co <= 0.0;
            out.cos_i[s] = if turned_away { 0.0 } else { ci };
            out.cos_o[s] = co.max(0.0);
        }
    }
    out
}
