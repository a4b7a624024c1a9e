//! How close a fit is to a synthetic scan's ground truth.
//!
//! BRDF error: for texel t, `f_fit = sum_c w_c f_c` against `f_gt` at a fixed set of 200
//! direction pairs over the upper hemisphere (including near-mirror pairs), both times
//! `cos_i`; relative RMS = `sqrt(sum (f_fit cos_i - f_gt cos_i)² / sum (f_gt cos_i)²)`,
//! summed over all covered texels with samples (and per ground-truth region, the
//! material of largest weight).

use crate::model::lafortune::{eval_blend, Lafortune, SampleGeometry};

/// 8 incidence angles × (19 outgoing directions spread over the hemisphere + 6 near the
/// mirror direction) = 200 pairs.
pub fn direction_pairs() -> Vec<SampleGeometry> {
    let mut pairs = Vec::with_capacity(200);
    // The upper half of a spiral (its axis is y), turned so the axis is the normal z.
    let outgoing: Vec<[f64; 3]> = crate::lab::synth::scenes::fibonacci_sphere(44, 0.21)
        .into_iter()
        .filter(|d| d.y > 0.05)
        .map(|d| [d.x as f64, d.z as f64, d.y as f64])
        .take(19)
        .collect();
    assert_eq!(outgoing.len(), 19);
    for a in 0..8 {
        let theta_i = (2.0 + 78.0 * a as f64 / 7.0).to_radians();
        let w_i = [theta_i.sin(), 0.0, theta_i.cos()];
        for d in &outgoing {
            pairs.push(SampleGeometry::from_local(w_i, *d));
        }
        let mirror_theta = theta_i;
        for (k, offset) in [0.0f64, 1.0, 2.5, 5.0, 8.0, 12.0].iter().enumerate() {
            // Alternate between offsets in and across the plane of incidence.
            let (t, phi) = if k % 2 == 0 {
                (
                    (mirror_theta + offset.to_radians()).min(88f64.to_radians()),
                    std::f64::consts::PI,
                )
            } else {
                (mirror_theta, std::f64::consts::PI + offset.to_radians())
            };
            pairs.push(SampleGeometry::from_local(
                w_i,
                [t.sin() * phi.cos(), t.sin() * phi.sin(), t.cos()],
            ));
        }
    }
    pairs
}

/// Sums of the relative RMS: numerator and denominator.
#[derive(Clone, Copy, Debug, Default)]
pub struct RelativeRms {
    pub num: f64,
    pub den: f64,
}

impl RelativeRms {
    pub fn add_blends(
        &mut self,
        pairs: &[SampleGeometry],
        fit: (&[Lafortune], &[f32]),
        truth: (&[Lafortune], &[f32]),
    ) {
        for g in pairs {
            let a = eval_blend(fit.0, fit.1, g);
            let b = eval_blend(truth.0, truth.1, g);
            for c in 0..3 {
                self.num += ((a[c] - b[c]) * g.cos_i).powi(2);
                self.den += (b[c] * g.cos_i).powi(2);
            }
        }
    }
    pub fn merge(&mut self, o: &RelativeRms) {
        self.num += o.num;
        self.den += o.den;
    }
    pub fn value(&self) -> f64 {
        (self.num / self.den.max(f64::MIN_POSITIVE)).sqrt()
    }
}

/// Relative RMS between two single BRDFs over [`direction_pairs`].
pub fn brdf_distance(a: &Lafortune, b: &Lafortune) -> f64 {
    let mut r = RelativeRms::default();
    r.add_blends(
        &direction_pairs(),
        (std::slice::from_ref(a), &[1.0]),
        (std::slice::from_ref(b), &[1.0]),
    );
    r.value()
}

/// Match ground-truth materials to clusters greedily by [`brdf_distance`] (the closest
/// pair first). `matching[m]` is the cluster of material m, or None when there are fewer
/// clusters than materials.
pub fn match_clusters(fit: &[Lafortune], truth: &[Lafortune]) -> Vec<Option<usize>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (m, t) in truth.iter().enumerate() {
        for (c, f) in fit.iter().enumerate() {
            pairs.push((brdf_distance(f, t), m, c));
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut matching = vec![None; truth.len()];
    let mut used = vec![false; fit.len()];
    for (_, m, c) in pairs {
        if matching[m].is_none() && !used[c] {
            matching[m] = Some(c);
            used[c] = true;
        }
    }
    matching
}

/// A fit compared with ground truth.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Evaluation {
    /// Per-texel BRDF error over all covered texels with samples.
    pub overall: f64,
    /// The same per ground-truth region (texels whose largest weight is that material).
    pub per_region: Vec<f64>,
    /// Each ground-truth material against its matched cluster.
    pub per_basis: Vec<Option<f64>>,
    pub matching: Vec<Option<usize>>,
    /// Share of texels outside the blend bands (largest ground-truth weight ≥ 0.999)
    /// whose largest fitted weight is on the matched cluster.
    pub assignment_accuracy: f64,
    pub texels: usize,
    pub pure_texels: usize,
    /// Per evaluated cell (in the order of `cells`): its own relative RMS error.
    #[serde(skip)]
    pub per_cell: Vec<f64>,
}

/// Compare per-cell weights of a fit (`fit_weights`, `k_fit` per cell) with the truth
/// (`truth_weights[m][cell]`) over the cells in `cells`.
pub fn evaluate(
    fit_materials: &[Lafortune],
    fit_weights: &[f32],
    truth_materials: &[Lafortune],
    truth_weights: &[Vec<f32>],
    cells: &[usize],
) -> Evaluation {
    use rayon::prelude::*;
    let pairs = direction_pairs();
    let k_fit = fit_materials.len();
    let k_gt = truth_materials.len();
    let matching = match_clusters(fit_materials, truth_materials);
    let per_cell: Vec<(usize, RelativeRms, bool, bool)> = cells
        .par_iter()
        .map(|&cell| {
            let fw = &fit_weights[cell * k_fit..(cell + 1) * k_fit];
            let tw: Vec<f32> = truth_weights.iter().map(|w| w[cell]).collect();
            let mut r = RelativeRms::default();
            r.add_blends(&pairs, (fit_materials, fw), (truth_materials, &tw));
            let region = (0..k_gt)
                .max_by(|&a, &b| tw[a].total_cmp(&tw[b]))
                .unwrap_or(0);
            let pure = tw[region] >= 0.999;
            let best = (0..k_fit)
                .max_by(|&a, &b| fw[a].total_cmp(&fw[b]))
                .unwrap_or(0);
            (region, r, pure, matching[region] == Some(best))
        })
        .collect();
    let mut overall = RelativeRms::default();
    let mut regions = vec![RelativeRms::default(); k_gt];
    let (mut pure, mut right) = (0, 0);
    for (region, r, is_pure, ok) in &per_cell {
        overall.merge(r);
        regions[*region].merge(r);
        if *is_pure {
            pure += 1;
            right += usize::from(*ok);
        }
    }
    Evaluation {
        overall: overall.value(),
        per_region: regions.iter().map(RelativeRms::value).collect(),
        per_basis: matching
            .iter()
            .enumerate()
            .map(|(m, c)| c.map(|c| brdf_distance(&fit_materials[c], &truth_materials[m])))
            .collect(),
        matching,
        assignment_accuracy: right as f64 / pure.max(1) as f64,
        texels: cells.len(),
        pure_texels: pure,
        per_cell: per_cell.iter().map(|(_, r, _, _)| r.value()).collect(),
    }
}

/// Evaluate a finished fit against a synthetic scan's ground truth, over the covered
/// texels that have samples.
pub fn against_ground_truth(
    outcome: &crate::fit::FitOutcome,
    prepared: &crate::fit::pipeline::Prepared,
    truth: &crate::lab::synth::check::GroundTruth,
) -> Evaluation {
    let cells: Vec<usize> = (0..prepared.atlas.texels.len())
        .filter(|&t| prepared.lumitexels.samples_of(t) > 0)
        .map(|t| prepared.atlas.cell(&prepared.atlas.texels[t]))
        .collect();
    evaluate(
        &outcome.materials,
        &outcome.maps.weights,
        &truth.materials,
        &truth.weights,
        &cells,
    )
}

/// Mean, median and 90th percentile of angles (degrees).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct AngleSummary {
    pub count: usize,
    pub mean: f64,
    pub median: f64,
    pub p90: f64,
}

pub fn summarise_angles(mut v: Vec<f64>) -> AngleSummary {
    if v.is_empty() {
        return AngleSummary::default();
    }
    v.sort_by(f64::total_cmp);
    AngleSummary {
        count: v.len(),
        mean: v.iter().sum::<f64>() / v.len() as f64,
        median: v[v.len() / 2],
        p90: v[(v.len() * 9 / 10).min(v.len() - 1)],
    }
}

/// Angles (degrees) between a fit's per-cell normals and the truth's X, Y, Z planes over
/// `cells` (row-major atlas indices).
pub fn normal_errors(fit: &[[f32; 3]], truth: &[Vec<f32>; 3], cells: &[usize]) -> AngleSummary {
    use crate::stages::normal_fit::angle_degrees;
    summarise_angles(
        cells
            .iter()
            .map(|&c| {
                let gt = glam::Vec3::new(truth[0][c], truth[1][c], truth[2][c]);
                angle_degrees(glam::Vec3::from_array(fit[c]), gt)
            })
            .collect(),
    )
}

/// Heights against the truth's: the rms error, the truth's own rms and their ratio.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct HeightErrors {
    pub count: usize,
    /// `sqrt(mean (h_fit - h_truth)²)`, scene units.
    pub rms_error: f64,
    /// `sqrt(mean h_truth²)` over the same cells.
    pub rms_truth: f64,
    /// `rms_error / rms_truth` (0 where the truth is flat).
    pub relative: f64,
    /// `mean (h_fit - h_truth)`: the part of the error no normal field can see.
    pub offset: f64,
    /// `relative` with `offset` taken out of the error.
    pub relative_without_offset: f64,
}

/// [`HeightErrors`] of per-cell heights `fit` against `truth` over `cells`.
pub fn height_errors(fit: &[f32], truth: &[f32], cells: &[usize]) -> HeightErrors {
    let (mut err, mut size) = (0.0f64, 0.0f64);
    for &c in cells {
        err += ((fit[c] - truth[c]) as f64).powi(2);
        size += (truth[c] as f64).powi(2);
    }
    let n = cells.len().max(1) as f64;
    // Normals fix heights up to a constant: the mean difference, and what is left without it.
    let offset = cells
        .iter()
        .map(|&c| (fit[c] - truth[c]) as f64)
        .sum::<f64>()
        / n;
    let without_offset = (err / n - offset * offset).max(0.0).sqrt();
    HeightErrors {
        count: cells.len(),
        rms_error: (err / n).sqrt(),
        rms_truth: (size / n).sqrt(),
        relative: if size > 0.0 { (err / size).sqrt() } else { 0.0 },
        offset,
        relative_without_offset: if size > 0.0 {
            without_offset / (size / n).sqrt()
        } else {
            0.0
        },
    }
}

/// Relative RMS between a rendering and a photograph over all pixels.
pub fn image_error(rendered: &[[f32; 3]], photo: &[[f32; 3]]) -> RelativeRms {
    let mut r = RelativeRms::default();
    for (a, b) in rendered.iter().zip(photo) {
        for c in 0..3 {
            r.num += ((a[c] - b[c]) as f64).powi(2);
            r.den += (b[c] as f64).powi(2);
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_hundred_pairs_in_the_upper_hemisphere_with_mirror_pairs() {
        let p = direction_pairs();
        assert_eq!(p.len(), 200);
        assert!(p.iter().all(|g| g.cos_i > 0.0 && g.cos_o > 0.0));
        // Exact mirror pairs: cos_io = 2 cos_i cos_o - 1 when w_o = reflect(w_i).
        let mirrors = p
            .iter()
            .filter(|g| (g.cos_io - (2.0 * g.cos_i * g.cos_o - 1.0)).abs() < 1e-9)
            .count();
        assert!(mirrors >= 8, "{mirrors}");
    }

    #[test]
    fn normals_tilted_by_a_known_angle_score_that_angle() {
        // Truth: normals spread over the hemisphere; fit: each turned by 3° about an axis
        // perpendicular to it (texel 0) or by 10° (texel 1), texel 2 exact, texel 3 left out.
        let truth_n: Vec<glam::Vec3> = [
            [0.0, 0.0, 1.0],
            [0.6, 0.0, 0.8],
            [0.0, -0.28, 0.96],
            [1.0, 0.0, 0.0],
        ]
        .iter()
        .map(|&v| glam::Vec3::from_array(v).normalize())
        .collect();
        let truth = [0, 1, 2].map(|k| truth_n.iter().map(|n| n[k]).collect::<Vec<f32>>());
        let turn = |n: glam::Vec3, deg: f32| {
            let axis = n.any_orthonormal_vector();
            glam::Quat::from_axis_angle(axis, deg.to_radians()) * n
        };
        let fit: Vec<[f32; 3]> = vec![
            turn(truth_n[0], 3.0).to_array(),
            turn(truth_n[1], 10.0).to_array(),
            truth_n[2].to_array(),
            turn(truth_n[3], 40.0).to_array(),
        ];
        let e = normal_errors(&fit, &truth, &[0, 1, 2]);
        assert_eq!(e.count, 3);
        assert!((e.mean - 13.0 / 3.0).abs() < 1e-3, "{e:?}");
        assert!((e.median - 3.0).abs() < 1e-3, "{e:?}");
        assert!((e.p90 - 10.0).abs() < 1e-3, "{e:?}");
        let all = normal_errors(&fit, &truth, &[0, 1, 2, 3]);
        assert!((all.mean - 53.0 / 4.0).abs() < 1e-3, "{all:?}");
    }

    #[test]
    fn heights_off_by_a_known_amount_score_it_against_the_truth_rms() {
        let truth = [0.003f32, -0.004, 0.0, 9.0];
        let fit = [0.004f32, -0.004, -0.001, 0.0];
        let e = height_errors(&fit, &truth, &[0, 1, 2]);
        // Errors 1, 0, 1 mm: rms sqrt(2/3) mm; truth rms sqrt(25/3) mm.
        assert!(
            (e.rms_error - (2.0f64 / 3.0).sqrt() * 1e-3).abs() < 1e-7,
            "{e:?}"
        );
        assert!(
            (e.rms_truth - (25.0f64 / 3.0).sqrt() * 1e-3).abs() < 1e-7,
            "{e:?}"
        );
        assert!((e.relative - (2.0f64 / 25.0).sqrt()).abs() < 1e-5, "{e:?}");
        assert_eq!(height_errors(&fit, &[0.0; 4], &[0, 1]).relative, 0.0);
        assert!(e.offset.abs() < 1e-9, "{e:?}");
        // The truth raised 2 mm everywhere: all of the error is the offset.
        let raised = truth.map(|h| h + 0.002);
        let e = height_errors(&raised, &truth, &[0, 1, 2]);
        assert!((e.offset - 0.002).abs() < 1e-7, "{e:?}");
        assert!(
            e.relative > 0.5 && e.relative_without_offset < 1e-3,
            "{e:?}"
        );
    }

    #[test]
    fn distance_is_zero_to_itself_and_grows_with_the_exponent_error() {
        let m = crate::lab::synth::scenes::basis_materials();
        assert_eq!(brdf_distance(&m[1], &m[1]), 0.0);
        let mut off = m[1].clone();
        off.lobes[0].n = [66.0; 3];
        let mut far = m[1].clone();
        far.lobes[0].n = [90.0; 3];
        assert!(
            brdf_distance(&off, &m[1]) > 0.0
                && brdf_distance(&far, &m[1]) > brdf_distance(&off, &m[1])
        );
        assert_eq!(
            match_clusters(&[m[2].clone(), m[0].clone()], &m),
            vec![Some(1), None, Some(0)]
        );
    }
}
