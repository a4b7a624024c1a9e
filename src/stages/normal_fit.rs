//! Normal fitting, the stage's pieces: tilted normals and their angles, the texel frames
//! of the atlas, what a round reports, and the normal map a fit writes. The rounds
//! themselves (fit, relight, refit the basis, project) are in [`crate::fit::normal_rounds`];
//! one texel's problem is [`crate::backend::normal_problems`].

use glam::{DVec3, Vec3};

use crate::model::atlas::Atlas;

/// The unit normal of tilt (a, b) in the frame (T, B, N).
pub fn tilted_normal(frame: [Vec3; 3], x: [f32; 2]) -> Vec3 {
    (frame[0] * x[0] + frame[1] * x[1] + frame[2]).normalize()
}

/// Angle between two unit vectors in degrees (robust near 0).
pub fn angle_degrees(a: Vec3, b: Vec3) -> f64 {
    let (a, b) = (a.as_dvec3(), b.as_dvec3());
    a.cross(b).length().atan2(a.dot(b)).to_degrees()
}

/// What one round did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RoundReport {
    pub texels_fitted: usize,
    /// Highlight samples left out of the normal fit (see
    /// [`crate::backend::normal_problems::NormalProblems::drop_highlights`]).
    pub highlight_samples_left_out: usize,
    /// Summed texel cost (data term and prior) before and after the normal fit.
    pub cost_before: f64,
    pub cost_after: f64,
    /// Summed projected error of all lumitexels after the round's projection (those
    /// with a finite error).
    pub projected_error: f64,
    /// Lumitexels whose projected error is not finite (a basis lobe overflows on their
    /// relit samples); left out of `projected_error`.
    pub texels_non_finite_error: usize,
    /// Mean tilt of the fitted normals from the mesh normals, degrees.
    pub mean_tilt_degrees: f64,
    pub iterations: u64,
    /// Texels per stop reason.
    pub stops: std::collections::BTreeMap<String, usize>,
    pub seconds: f64,
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct NormalFitReport {
    pub rounds: Vec<RoundReport>,
    /// Texels that kept the mesh normal: fewer than `min_samples` samples.
    pub texels_too_few_samples: usize,
    /// Fitted texels that went back to the mesh normal after the last round (see
    /// [`crate::backend::normal_problems::NormalFitOptions::min_gain`]).
    pub texels_back_to_mesh_normal: usize,
    pub seconds: f64,
}

/// The texel frames of an atlas, as the normal fit takes them.
pub fn frame_of(atlas: &Atlas, t: u32) -> [Vec3; 3] {
    let texel = &atlas.texels[t as usize];
    [texel.tangent, texel.bitangent, texel.normal]
}

/// Encode a unit normal for a tangent-space normal map in the OpenGL convention (+Y up,
/// as glTF and Blender read it): `(n·T, n·B, n·N) * 0.5 + 0.5` with `T` along +u and `B`
/// along +v of the texture, `N` the mesh normal. `flip` is true where the atlas's
/// bitangent `N × T` points along -v (a mirrored chart).
pub fn tangent_space_rgb(n: Vec3, frame: [Vec3; 3], flip: bool) -> [u8; 3] {
    let b = if flip { -frame[1] } else { frame[1] };
    let v = DVec3::new(
        n.dot(frame[0]) as f64,
        n.dot(b) as f64,
        n.dot(frame[2]) as f64,
    );
    [v.x, v.y, v.z].map(|c| ((c * 0.5 + 0.5).clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Whether the atlas's bitangent `N × T` at a texel points along -v of its triangle
/// (a mirrored chart), so the OpenGL normal map must flip its green channel there.
pub fn bitangent_flipped(mesh: &crate::model::mesh::Mesh, triangle: u32, bitangent: Vec3) -> bool {
    let tri = mesh.triangles[triangle as usize];
    let [p0, p1, p2] = tri.map(|i| mesh.positions[i as usize]);
    let [t0, t1, t2] = tri.map(|i| mesh.uvs[i as usize]);
    let (e1, e2) = (p1 - p0, p2 - p0);
    let (d1, d2) = (t1 - t0, t2 - t0);
    let det = d1.x * d2.y - d2.x * d1.y;
    // dP/dv of the triangle.
    let dpdv = (e2 * d1.x - e1 * d2.x) / det;
    det != 0.0 && dpdv.dot(bitangent) < 0.0
}

/// The tangent-space normal map (OpenGL convention, see [`tangent_space_rgb`]) of
/// per-cell object-space normals; cells without surface get the flat (128, 128, 255).
pub fn normal_map(
    mesh: &crate::model::mesh::Mesh,
    atlas: &Atlas,
    normals: &[[f32; 3]],
) -> crate::io::png::RgbImage {
    let mut img =
        crate::io::png::RgbImage::new(atlas.width as usize, atlas.height as usize, [128, 128, 255]);
    for (t, texel) in atlas.texels.iter().enumerate() {
        let cell = atlas.cell(texel);
        let n = Vec3::from_array(normals[cell]);
        if n == Vec3::ZERO {
            continue;
        }
        let flip = bitangent_flipped(mesh, texel.triangle, texel.bitangent);
        img.pixels[cell] = tangent_space_rgb(n, frame_of(atlas, t as u32), flip);
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::cpu::normal_fit::texel_cost;
    use crate::backend::cpu::normal_fit::texel_sums;
    use crate::backend::cpu::normal_fit::{normal_fit, normal_model};
    use crate::backend::cpu::relit::relit;
    use crate::backend::normal_problems::NormalFitOptions;
    use crate::backend::normal_problems::NormalProblems;
    use crate::backend::normal_problems::NormalSample;
    use crate::backend::normal_problems::NormalTexel;
    use crate::backend::normal_problems::ProblemSource;
    use crate::math::lm::StopReason;
    use crate::model::lafortune::ClusterParams;
    use crate::model::lafortune::Lafortune;
    use crate::model::lumitexels::Lumitexels;
    use rand::{Rng, SeedableRng};

    fn basis() -> Vec<ClusterParams> {
        crate::lab::synth::scenes::basis_materials()
            .iter()
            .map(|m: &Lafortune| [m.channel(0), m.channel(1), m.channel(2)])
            .collect()
    }

    fn unit(rng: &mut impl Rng, min_z: f64) -> [f64; 3] {
        loop {
            let v = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(0.0..1.0f64),
            ];
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if l > 0.2 && l <= 1.0 && v[2] / l > min_z {
                break v.map(|x| x / l);
            }
        }
    }

    fn sample(wi: [f64; 3], wo: [f64; 3], r: [f64; 3]) -> NormalSample {
        NormalSample {
            wi_x: wi[0] as f32,
            wi_y: wi[1] as f32,
            wo_x: wo[0] as f32,
            wo_y: wo[1] as f32,
            r: r[0] as f32,
            g: r[1] as f32,
            b: r[2] as f32,
            spread: 0.0,
        }
    }

    /// The analytic (a, b) gradient against central differences.
    #[test]
    fn normal_jacobian_matches_finite_differences() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let basis = basis();
        let mut checked = 0;
        for _ in 0..400 {
            let mut s = sample(unit(&mut rng, 0.15), unit(&mut rng, 0.15), [0.0; 3]);
            // Half of the samples seen through a footprint (the blurred lobes' derivatives).
            if rng.random_bool(0.5) {
                s.spread = rng.random_range(0.0..0.01);
            }
            let weights: Vec<f32> = (0..3).map(|_| rng.random_range(0.0..1.0)).collect();
            let x = [rng.random_range(-0.4..0.4), rng.random_range(-0.4..0.4)];
            let (v, grad) = normal_model(x, &s, &weights, &basis);
            for p in 0..2 {
                let h = 1e-6;
                let (mut up, mut down) = (x, x);
                up[p] += h;
                down[p] -= h;
                let (vu, _) = normal_model(up, &s, &weights, &basis);
                let (vd, _) = normal_model(down, &s, &weights, &basis);
                // Skip where the step crosses the horizon clamp or a lobe's kink.
                if vu.contains(&0.0) || vd.contains(&0.0) || v.contains(&0.0) {
                    continue;
                }
                for c in 0..3 {
                    let numeric = (vu[c] - vd[c]) / (2.0 * h);
                    let scale = numeric.abs().max(grad[c][p].abs()).max(1e-6);
                    assert!(
                        (numeric - grad[c][p]).abs() <= 1e-5 * scale,
                        "channel {c} parameter {p}: analytic {} numeric {numeric} at {x:?} {s:?}",
                        grad[c][p]
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 1500, "{checked}");
    }

    /// Samples of a blend under a tilted normal; the fit from the mesh normal finds it.
    fn tilted_problem(truth: [f64; 2], count: usize, seed: u64) -> NormalProblems {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let basis = basis();
        let weights = vec![0.2f32, 0.8, 0.0];
        let mut samples = Vec::new();
        while samples.len() < count {
            let wi = unit(&mut rng, 0.15);
            // Views near the mirror direction of the true normal, so highlights show.
            let len = (truth[0] * truth[0] + truth[1] * truth[1] + 1.0).sqrt();
            let n = [truth[0] / len, truth[1] / len, 1.0 / len];
            let d = wi[0] * n[0] + wi[1] * n[1] + wi[2] * n[2];
            let m = [0, 1, 2].map(|c| 2.0 * d * n[c] - wi[c]);
            let j = unit(&mut rng, 0.0);
            let wo = [0, 1, 2].map(|c| m[c] + 0.3 * j[c]);
            let l = (wo[0] * wo[0] + wo[1] * wo[1] + wo[2] * wo[2]).sqrt();
            let wo = wo.map(|v| v / l);
            if wo[2] < 0.15 {
                continue;
            }
            let probe = sample(wi, wo, [0.0; 3]);
            let (v, _) = normal_model(truth, &probe, &weights, &basis);
            samples.push(sample(wi, wo, v));
        }
        NormalProblems {
            k: 3,
            texels: vec![0],
            entries: vec![NormalTexel {
                start: 0,
                count: count as u32,
                start_a: 0.0,
                start_b: 0.0,
                prior: 0.0,
                pad: [0; 3],
            }],
            weights,
            samples,
            source: None,
        }
    }

    /// The search's cost is the cost of the full sums, to the last bit (the same f64
    /// operations in the same order), on- and off-highlight tilts alike.
    #[test]
    fn texel_cost_is_the_cost_of_texel_sums() {
        let problems = tilted_problem([0.1, -0.05], 30, 5);
        let b = basis();
        for x in [[0.0, 0.0], [0.1, -0.05], [0.3, 0.2], [-0.4, 0.1]] {
            let sums = texel_sums(x, &problems, 0, &b);
            assert_eq!(texel_cost(x, &problems, 0, &b), sums.cost, "at {x:?}");
        }
    }

    #[test]
    fn recovers_a_tilted_normal_and_says_why_it_stopped() {
        let truth = [0.21, -0.13];
        let problems = tilted_problem(truth, 24, 5);
        let r = normal_fit(&problems, &basis(), &NormalFitOptions::default())[0];
        assert!(
            (r.a as f64 - truth[0]).abs() < 1e-4 && (r.b as f64 - truth[1]).abs() < 1e-4,
            "{r:?}"
        );
        assert!(r.final_cost < 1e-6 * r.initial_cost, "{r:?}");
        assert_ne!(r.stop_reason(), StopReason::MaxIterationsReached, "{r:?}");
        assert!(r.accepted_steps >= 2);
    }

    #[test]
    fn the_prior_holds_an_undetermined_normal_and_the_tilt_stays_bounded() {
        // No samples worth fitting: all values zero under a black BRDF; the prior keeps
        // the start (here off the mesh normal) moving back to it.
        let mut problems = tilted_problem([0.0, 0.0], 8, 6);
        for s in &mut problems.samples {
            s.r = 0.0;
            s.g = 0.0;
            s.b = 0.0;
        }
        problems.weights = vec![0.0; 3];
        problems.entries[0].start_a = 0.3;
        problems.entries[0].prior = 1e-3;
        let r = normal_fit(&problems, &basis(), &NormalFitOptions::default())[0];
        assert!(r.a.abs() < 1e-3 && r.b.abs() < 1e-3, "{r:?}");
        // A truth beyond the tilt bound ends on the bound.
        let problems = tilted_problem([1.2, 0.0], 24, 7);
        let options = NormalFitOptions {
            max_tilt_degrees: 30.0,
            ..Default::default()
        };
        let r = normal_fit(&problems, &basis(), &options)[0];
        let tilt = (r.a as f64).hypot(r.b as f64);
        assert!(tilt <= 30f64.to_radians().tan() + 1e-6, "{r:?}");
        assert!(tilt > 0.5, "{r:?}");
        // No samples: NoData, unchanged.
        let mut empty = tilted_problem([0.0, 0.0], 1, 8);
        empty.entries[0].count = 0;
        let r = normal_fit(&empty, &basis(), &NormalFitOptions::default())[0];
        assert_eq!(r.stop_reason(), StopReason::NoData);
    }

    #[test]
    fn highlights_are_left_out_only_where_the_blend_is_sharp() {
        // Two texels with the same samples (eight dim, one bright): one of the shiny
        // plastic (n = 60), one of the rough metal (n = 18).
        let values = [0.05, 0.06, 0.04, 0.05, 0.07, 0.05, 0.06, 0.05, 0.5];
        let mut samples = Vec::new();
        for _ in 0..2 {
            for v in values {
                samples.push(sample([0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [v; 3]));
            }
        }
        let entry = |start: u32| NormalTexel {
            start,
            count: 9,
            start_a: 0.0,
            start_b: 0.0,
            prior: 0.0,
            pad: [0; 3],
        };
        let problems = NormalProblems {
            k: 3,
            texels: vec![0, 1],
            entries: vec![entry(0), entry(9)],
            weights: vec![0.1, 0.9, 0.0, 0.1, 0.0, 0.9],
            samples,
            // Where the samples sit in a data set, as the GPU reads them.
            source: Some(ProblemSource {
                device: Vec::new(),
                run_offsets: vec![0, 1, 2],
                runs: vec![[100, 9], [500, 9]],
                frames: vec![[[0.0; 4]; 3]; 2],
            }),
        };
        let mut trimmed = problems.clone();
        assert_eq!(trimmed.drop_highlights(3.0, 6, &basis(), 30.0), 1);
        assert_eq!(trimmed.entries[0].count, 8);
        assert!(trimmed.samples[..8].iter().all(|s| s.r < 0.1));
        assert_eq!((trimmed.entries[1].start, trimmed.entries[1].count), (8, 9));
        assert_eq!(&trimmed.samples[8..], &problems.samples[9..]);
        // The runs follow: texel 0's skip the left-out sample, texel 1's are whole.
        let src = trimmed.source.as_ref().unwrap();
        let dropped_at = (0..9)
            .find(|&j| problems.samples[j].r >= 0.1)
            .expect("one bright sample") as u32;
        let mut want = Vec::new();
        if dropped_at > 0 {
            want.push([100, dropped_at]);
        }
        if dropped_at < 8 {
            want.push([101 + dropped_at, 8 - dropped_at]);
        }
        let texel0 = &src.runs[..src.run_offsets[1] as usize];
        assert_eq!(texel0, &want[..]);
        assert_eq!(
            &src.runs[src.run_offsets[1] as usize..src.run_offsets[2] as usize],
            &[[500, 9]]
        );
        // Too few would remain: the texel keeps every sample.
        let mut kept = problems.clone();
        assert_eq!(kept.drop_highlights(3.0, 9, &basis(), 30.0), 0);
        assert_eq!(kept.samples, problems.samples);
    }

    #[test]
    fn relit_samples_follow_the_new_normal_and_turned_away_ones_go_dark() {
        let lt = Lumitexels {
            offsets: vec![0, 2],
            image: vec![0, 0].into(),
            w_i: vec![[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]].into(),
            w_o: vec![[0.0, 0.6, 0.8], [-0.6, 0.0, 0.8]].into(),
            cos_i: vec![1.0, 0.8],
            cos_o: vec![0.8, 0.8],
            cos_io: vec![0.8, 0.28].into(),
            r: vec![[0.1; 3]; 2].into(),
            spread: vec![0.001, 0.0].into(),
            device: Default::default(),
        };
        let n = Vec3::new(-0.8, 0.0, 0.6);
        let out = relit(&lt, &[n]);
        assert!((out.cos_i[0] - 0.6).abs() < 1e-6);
        assert_eq!(out.cos_i[1], 0.0, "w_i is below the tilted horizon");
        assert_eq!(out.cos_io, lt.cos_io);
        assert_eq!(
            out.spread, lt.spread,
            "the footprint does not depend on the normal"
        );
        // What does not depend on the normal is shared, not copied: a relit copy of a
        // big scan's samples holds 8 new bytes a sample, not 56.
        assert!(out.w_i.shares(&lt.w_i) && out.w_o.shares(&lt.w_o) && out.r.shares(&lt.r));
        assert!(out.image.shares(&lt.image) && out.cos_io.shares(&lt.cos_io));
        assert!(out.spread.shares(&lt.spread));
    }

    #[test]
    fn tangent_space_encoding_is_opengl() {
        let frame = [Vec3::X, Vec3::Y, Vec3::Z];
        assert_eq!(tangent_space_rgb(Vec3::Z, frame, false), [128, 128, 255]);
        // Tilted towards +v: green above half (OpenGL, +Y up).
        let n = Vec3::new(0.0, 0.5, 1.0).normalize();
        assert!(tangent_space_rgb(n, frame, false)[1] > 128);
        assert!(tangent_space_rgb(n, frame, true)[1] < 128);
    }
}
