//! CPU reference of `shaders/relit.wgsl`: the lumitexels' cosines taken against
//! per-texel shading normals.

use glam::Vec3;

use crate::model::lumitexels::Lumitexels;

/// The lumitexels with `cos_i`, `cos_o` taken against per-texel shading normals
/// (`cos_io` does not depend on the normal). A sample the normal turns away from the
/// light or the camera gets `cos_i = 0`: every model then predicts zero radiance for it,
/// as the renderer does. The copy shares every other column with `data` ([`Lumitexels`]'s
/// clone), so it holds 8 new bytes a sample.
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
