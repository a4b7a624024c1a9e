//! What a fit checks so that it never exits with a silently wrong result: its options
//! (out-of-range values are errors, not clamps), its photographs (black or saturated
//! where the object projects), and whether its data is too thin to trust (a warning with
//! what to do, in the summary and in report.json).

use serde::Serialize;

use crate::fit::pipeline::Prepared;
use crate::fit::{FitError, FitOptions};
use crate::io::scan::Scan;

/// Most basis BRDFs a fit may ask for (`--clusters`); beyond it a blend of basis BRDFs per
/// texel is no longer determined by a scan's few dozen samples per texel.
pub const MAX_CLUSTERS: usize = 64;
/// Most previews (photograph beside its re-rendering) a fit writes.
pub const MAX_PREVIEWS: usize = 1000;

/// A photograph is black where the object projects when at least this share of its
/// samples is zero in every channel...
pub const BLACK_SHARE: f64 = 0.95;
/// ...and saturated when at least this share reads the photograph's largest value in
/// every channel (a clipped exposure).
pub const SATURATED_SHARE: f64 = 0.9;
/// Photographs with fewer samples than this are not judged (the object barely shows).
pub const MIN_SAMPLES_TO_JUDGE: usize = 20;

/// Thin data: fewer than this share of the covered texels have enough samples to fit...
pub const THIN_FITTED_SHARE: f64 = 0.25;
/// ...or fewer than this many texels are fitted at all.
pub const THIN_FITTED_TEXELS: usize = 64;

impl FitOptions {
    /// Every option in its documented range.
    pub fn validate(&self) -> Result<(), String> {
        let c = &self.cluster;
        if !(1..=crate::model::lafortune::MAX_LOBES).contains(&c.lobes) {
            return Err(format!("--lobes is {}; it must be 1, 2 or 3", c.lobes));
        }
        if let Some(k) = c.clusters {
            if !(1..=MAX_CLUSTERS).contains(&k) {
                return Err(format!(
                    "--clusters is {k}; it must be between 1 and {MAX_CLUSTERS}"
                ));
            }
        }
        if !(1..=MAX_CLUSTERS).contains(&c.max_clusters) {
            return Err(format!(
                "max_clusters is {}; it must be between 1 and {MAX_CLUSTERS}",
                c.max_clusters
            ));
        }
        if !(1..=3).contains(&c.starts) {
            return Err(format!("--starts is {}; it must be 1, 2 or 3", c.starts));
        }
        self.resample.visibility.validate()?;
        if self.min_fit_samples == 0 || self.min_projection_samples == 0 {
            return Err("min_fit_samples and min_projection_samples must be at least 1".into());
        }
        if self.previews > MAX_PREVIEWS {
            return Err(format!(
                "previews is {}; at most {MAX_PREVIEWS}",
                self.previews
            ));
        }
        if self.relief.passes > 4 {
            return Err(format!(
                "--relief-passes is {}; at most 4",
                self.relief.passes
            ));
        }
        let h = &self.relief.heights;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(h.screening) || !positive(h.tolerance) || h.max_iterations == 0 {
            return Err("relief height options: screening and tolerance must be finite and > 0, max_iterations at least 1".into());
        }
        Ok(())
    }
}

/// Refuse photographs that are black or saturated where the object projects: a fit
/// would turn them into an albedo of 0 or of the clipping level, and exit 0.
pub fn check_photographs(scan: &Scan, prepared: &Prepared) -> Result<(), FitError> {
    let lt = &prepared.lumitexels;
    let n = scan.images.len();
    let (mut samples, mut black, mut saturated) =
        (vec![0usize; n], vec![0usize; n], vec![0usize; n]);
    let max = &prepared.stats.photo_max;
    for t in 0..lt.texel_count() {
        let position = prepared.atlas.texels[t].position;
        for s in lt.range(t) {
            let k = lt.image[s] as usize;
            samples[k] += 1;
            let r = lt.r[s];
            if r.iter().all(|&v| v == 0.0) {
                black[k] += 1;
                continue;
            }
            let Some(top) = max.get(k) else { continue };
            let light = &scan.lights[scan.images[k].light];
            let d2 = (light.position - position).length_squared();
            // The pixel value the sample was read from (r = L d² / I).
            let clipped = (0..3).all(|c| {
                let pixel = r[c] * light.intensity[c] / d2;
                top[c] > 0.0 && pixel >= 0.999 * top[c]
            });
            if clipped {
                saturated[k] += 1;
            }
        }
    }
    let mut bad = Vec::new();
    for k in 0..n {
        if samples[k] < MIN_SAMPLES_TO_JUDGE {
            continue;
        }
        let share = |c: usize| c as f64 / samples[k] as f64;
        if share(black[k]) >= BLACK_SHARE {
            bad.push(format!(
                "{} is black where the object projects ({:.0}% of {} samples are 0)",
                scan.images[k].path.display(),
                100.0 * share(black[k]),
                samples[k]
            ));
        } else if share(saturated[k]) >= SATURATED_SHARE {
            bad.push(format!(
                "{} is saturated where the object projects ({:.0}% of {} samples at its largest value {:?})",
                scan.images[k].path.display(),
                100.0 * share(saturated[k]),
                samples[k],
                max[k]
            ));
        }
    }
    if bad.is_empty() {
        Ok(())
    } else {
        Err(FitError::BadPhotographs {
            path: scan.json_path.clone(),
            list: bad.join("; "),
        })
    }
}

/// A warning a fit writes into its summary and report.json.
#[derive(Clone, Debug, Serialize)]
pub struct FitWarning {
    pub kind: &'static str,
    pub message: String,
    /// What to do about it.
    pub advice: String,
}

/// The advice when few texels have enough samples (also printed by `inspect`).
pub const THIN_DATA_ADVICE: &str = "photograph the object from more views (cameras) and under more lights, so that every texel is seen lit several times; check the masks, the camera registration and --min-cos-view/--min-cos-light (inspect shows the rejections)";

/// A warning when the basis and the blend rest on few texels: `fitted` of `covered`
/// covered texels had enough samples, `filled` were filled from neighbours, `empty` had none.
pub fn thin_data(covered: usize, fitted: usize, filled: usize, empty: usize) -> Option<FitWarning> {
    let share = fitted as f64 / covered.max(1) as f64;
    if share >= THIN_FITTED_SHARE && fitted >= THIN_FITTED_TEXELS {
        return None;
    }
    Some(FitWarning {
        kind: "thin_data",
        message: format!(
            "only {fitted} of {covered} covered texels ({:.1}%) have enough samples to be fitted; {filled} have too few to be projected and take their neighbours' weights, {empty} have no samples: most of the result is not measured",
            100.0 * share
        ),
        advice: THIN_DATA_ADVICE.into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn thin_data_warns_below_either_bound() {
        assert!(thin_data(4096, 53, 3000, 1043).is_some());
        assert!(thin_data(4096, 2000, 96, 0).is_none());
        assert!(thin_data(100, 60, 40, 0).is_some());
    }

    #[test]
    fn out_of_range_options_are_errors() {
        let ok = FitOptions::default();
        assert!(ok.validate().is_ok());
        let mut o = FitOptions::default();
        o.cluster.clusters = Some(100_000);
        assert!(o.validate().unwrap_err().contains("between 1 and 64"));
        let mut o = FitOptions::default();
        o.cluster.starts = 0;
        assert!(o.validate().is_err());
        let mut o = FitOptions::default();
        o.resample.visibility.min_cos_view = f32::NAN;
        assert!(o.validate().unwrap_err().contains("min-cos-view is NaN"));
    }
}
