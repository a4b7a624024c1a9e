//! `lumifit calibrate-lights`: light positions from photographs of mirror spheres.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;

use crate::cli::device::Global;
use crate::cli::progress::Bars;
use crate::progress::Progress;

#[derive(Args)]
pub struct CalibrateLightsCommand {
    calibration: PathBuf,
    /// scan.json (or its folder) whose lights get the positions.
    #[arg(long)]
    scan: Option<PathBuf>,
    /// Where the report (positions, rays, residuals, skips) goes as JSON.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Rounds of model-fitted highlights after the centroid solution (0: blob centroids
    /// only).
    #[arg(long, default_value_t = 2)]
    model_passes: usize,
    /// Model-fitted highlights whose specular point is more grazing than this (cosine of
    /// the view at the sphere) are left out (default 0.3, as for blob centroids).
    #[arg(long)]
    min_cos_view_model: Option<f64>,
    /// With spheres found from flash photographs: rounds of refining them with the
    /// lights' highlights, each followed by the calibration again (0: the flash centres
    /// and outline radii stand).
    #[arg(long, default_value_t = 1)]
    sphere_rounds: usize,
}

impl CalibrateLightsCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        calibrate_lights_command(
            &self.calibration,
            self.scan.as_deref(),
            self.report.as_deref(),
            &crate::stages::calibrate_lights::HighlightOptions {
                model_passes: self.model_passes,
                min_cos_view_model: self.min_cos_view_model.unwrap_or(
                    crate::stages::calibrate_lights::HighlightOptions::default().min_cos_view_model,
                ),
                ..Default::default()
            },
            self.sphere_rounds,
            &Bars::new(global.quiet),
        )
    }
}

fn calibrate_lights_command(
    calibration: &Path,
    scan: Option<&Path>,
    report: Option<&Path>,
    options: &crate::stages::calibrate_lights::HighlightOptions,
    sphere_rounds: usize,
    progress: &dyn Progress,
) -> Result<()> {
    let (mut file, dir) = crate::stages::calibrate_lights::load_calibration(calibration)?;
    // No spheres given: found from the flash photographs (and refined with the lights).
    let (found, rounds, cal) = if file.spheres.is_empty() {
        use crate::stages::calibrate_lights::spheres;
        let mut bar: Option<(usize, Box<dyn crate::progress::Bar>)> = None;
        let (found, cal, rounds) = spheres::calibrate_from_flash(
            &mut file,
            &dir,
            options,
            &spheres::SphereOptions {
                refine_rounds: sphere_rounds,
                ..Default::default()
            },
            |round, done, total| {
                if bar.as_ref().is_none_or(|(r, _)| *r != round) {
                    if let Some((_, b)) = bar.take() {
                        b.finish_and_clear();
                    }
                    let what = if round == 0 {
                        "finding highlights".to_string()
                    } else {
                        format!("finding highlights (refined spheres, round {round})")
                    };
                    bar = Some((round, progress.bar(total as u64, &what)));
                }
                if let Some((_, b)) = &bar {
                    b.set_position(done as u64);
                }
            },
        )?;
        if let Some((_, b)) = bar.take() {
            b.finish_and_clear();
        }
        let sd = |v: Option<f64>| v.map_or("?".to_string(), |v| format!("{v:.5}"));
        for (i, s) in found.iter().enumerate() {
            println!(
                "sphere {i}: flash centre [{:.5}, {:.5}, {:.5}] from {} flash highlights (residual RMS {:.5}), outline radius {:.5} (spread {:.5} over {} outlines)",
                s.flash_centre[0],
                s.flash_centre[1],
                s.flash_centre[2],
                s.views,
                s.residual_rms,
                s.outline_radius,
                s.radius_spread,
                s.radii.len()
            );
            if let Some(r) = &s.refined {
                println!(
                    "          refined with {} highlights of {} lights: centre [{:.5}, {:.5}, {:.5}] (±{}, moved {:.5}), radius {:.5} (±{})",
                    r.rays,
                    r.lights,
                    s.centre[0],
                    s.centre[1],
                    s.centre[2],
                    sd(r.centre_sd),
                    glam::DVec3::from_array(s.centre)
                        .distance(glam::DVec3::from_array(s.flash_centre)),
                    s.radius,
                    sd(r.radius_sd)
                );
            }
        }
        for (i, r) in rounds.iter().enumerate() {
            println!(
                "sphere refinement round {}: {} sweeps, residuals {:.4} px RMS -> {:.4} px",
                i + 1,
                r.sweeps,
                r.rms_px_before,
                r.rms_px_after
            );
        }
        (Some(found), Some(rounds), cal)
    } else {
        let bar = progress.bar(file.images.len() as u64, "finding highlights");
        let cal =
            crate::stages::calibrate_lights::calibrate_lights(&file, &dir, options, |done, _| {
                bar.set_position(done as u64)
            })?;
        bar.finish_and_clear();
        (None, None, cal)
    };
    for l in &cal.lights {
        println!(
            "{:<10} position [{:.5}, {:.5}, {:.5}] from {} rays, residual RMS {:.5}, max {:.5}{}; expected error ±{:.5} ({:.3}% of its distance)",
            l.light,
            l.position[0],
            l.position[1],
            l.position[2],
            l.rays,
            l.residual_rms,
            l.residual_max,
            l.reprojection_rms_px
                .map_or(String::new(), |px| format!(", highlights {px:.3} px RMS")),
            l.expected_error,
            l.expected_error_percent
        );
    }
    let s = &cal.skipped;
    println!(
        "skipped (photograph, sphere) pairs: {} sphere not visible, {} no highlight, {} grazing; {} outlier rays left out; {} highlight fits failed (centroid used)",
        s.sphere_not_visible, s.no_highlight, s.grazing, s.outliers, s.model_failed
    );
    let n = cal.lights.len().max(1) as f64;
    let mean = cal
        .lights
        .iter()
        .map(|l| l.expected_error_percent)
        .sum::<f64>()
        / n;
    let worst = cal.lights.iter().max_by(|a, b| {
        a.expected_error_percent
            .total_cmp(&b.expected_error_percent)
    });
    if let Some(w) = worst {
        println!(
            "expected position error: mean {mean:.3}%, worst {:.3}% ({}) of the lights' distances to the spheres",
            w.expected_error_percent, w.light
        );
        if let Some(advice) = &w.advice {
            println!("advice ({}): {advice}", w.light);
        }
    }
    if let Some(path) = report {
        #[derive(serde::Serialize)]
        struct Report<'a> {
            #[serde(skip_serializing_if = "Option::is_none")]
            spheres_found: Option<&'a [crate::stages::calibrate_lights::spheres::FoundSphere]>,
            #[serde(skip_serializing_if = "Option::is_none")]
            sphere_refinement:
                Option<&'a [crate::stages::calibrate_lights::spheres::RefineSummary]>,
            #[serde(flatten)]
            calibration: &'a crate::stages::calibrate_lights::Calibration,
        }
        crate::io::atomic::write_json(
            path,
            &Report {
                spheres_found: found.as_deref(),
                sphere_refinement: rounds.as_deref(),
                calibration: &cal,
            },
        )?;
    }
    if let Some(scan) = scan {
        let json = if scan.is_dir() {
            scan.join("scan.json")
        } else {
            scan.to_path_buf()
        };
        crate::stages::calibrate_lights::update_scan_lights(&json, &cal, &file.intensities)?;
        println!(
            "wrote {} light positions into {}",
            cal.lights.len(),
            json.display()
        );
    }
    Ok(())
}
