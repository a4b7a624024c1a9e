//! `lumifit evaluate`: how good a fit folder is against a ground truth and on novel views
//! (the lab's measures, for scans made by any renderer; see docs/measurements.md).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use crate::cli::args::LoadArgs;
use crate::cli::device::Global;
use crate::cli::progress::Bars;
use crate::io::scan::Scan;
use crate::lab::fidelity::{brdf_error, novel_views, relief_error};

#[derive(Args)]
pub struct EvaluateCommand {
    /// The fit folder (materials.json, weights.exr, normals.exr).
    fit: PathBuf,
    /// Ground truth in the fit format: each part it has is scored, the rest skipped
    /// (materials.json + weights.exr: per-texel BRDF error; normals.exr: normal angles;
    /// height.exr: height error, where the fit has one).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// With --truth: normals and heights are scored over the texels with at least this
    /// many samples (the fit's confidence.exr; all texels covered in both without it).
    #[arg(long, default_value_t = 8)]
    min_samples: usize,
    /// A scan of the same mesh with other cameras and lights: re-rendering error on it.
    #[arg(long)]
    novel: Option<PathBuf>,
    /// Where the novel views' renderings go (default: FIT/novel_render).
    #[arg(long)]
    render_out: Option<PathBuf>,
    /// Samples per pixel of the renderings (a square grid at cell centres).
    #[arg(long, default_value_t = 4)]
    spp: usize,
    /// Also write the figures as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// With --truth (with materials.json): write the per-texel BRDF error as a one-channel EXR (`E`) here.
    #[arg(long)]
    error_map: Option<PathBuf>,
    #[command(flatten)]
    load: LoadArgs,
}

impl EvaluateCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        anyhow::ensure!(
            self.truth.is_some() || self.novel.is_some(),
            "nothing to evaluate: give --truth and/or --novel"
        );
        anyhow::ensure!(
            self.error_map.is_none() || self.truth.is_some(),
            "--error-map needs --truth"
        );
        let mut figures = serde_json::Map::new();
        if let Some(truth) = &self.truth {
            anyhow::ensure!(
                truth.is_dir(),
                "{}: the ground truth folder does not exist",
                truth.display()
            );
            let mut skipped = Vec::new();
            if truth.join("materials.json").exists() {
                let found = brdf_error(&self.fit, truth).context("per-texel BRDF error")?;
                if let Some(path) = &self.error_map {
                    let (w, h) = found.size;
                    crate::io::exr::write_exr_channels(path, w, h, &[("E", &found.error_plane())])?;
                }
                let e = found.evaluation;
                println!(
                    "per-texel BRDF error {:.3}% over {} texels; per region {}",
                    100.0 * e.overall,
                    e.texels,
                    e.per_region
                        .iter()
                        .map(|v| format!("{:.3}%", 100.0 * v))
                        .collect::<Vec<_>>()
                        .join(" / ")
                );
                figures.insert("brdf_error".into(), e.overall.into());
                figures.insert("brdf_error_per_region".into(), e.per_region.clone().into());
            } else {
                anyhow::ensure!(
                    self.error_map.is_none(),
                    "--error-map needs a per-texel BRDF truth: {} does not exist",
                    truth.join("materials.json").display()
                );
                skipped.push(format!(
                    "per-texel BRDF error: {} does not exist (materials not in lumifit's models)",
                    truth.join("materials.json").display()
                ));
            }
            let relief = relief_error(&self.fit, truth, self.min_samples)
                .context("normals and heights against the truth")?;
            if let Some(n) = &relief.normals {
                println!(
                    "normals vs truth over {} texels with {}: mean {:.3} deg, median {:.3} deg, p90 {:.3} deg",
                    n.count, relief.texels, n.mean, n.median, n.p90
                );
            }
            if let Some(h) = &relief.heights {
                println!(
                    "heights vs truth over the same {} texels: rms error {:.5} of the truth's rms {:.5} ({:.1}%; {:.1}% without the mean offset {:.5}, which normals cannot see)",
                    h.count,
                    h.rms_error,
                    h.rms_truth,
                    100.0 * h.relative,
                    100.0 * h.relative_without_offset,
                    h.offset
                );
            }
            anyhow::ensure!(
                figures.contains_key("brdf_error") || relief.normals.is_some(),
                "{}: nothing to score against: it has none of materials.json, normals.exr",
                truth.display()
            );
            skipped.extend(relief.skipped.iter().cloned());
            for s in &skipped {
                println!("skipped {s}");
            }
            if relief.normals.is_some() {
                figures.insert("normals".into(), serde_json::to_value(relief.normals)?);
                figures.insert("relief_texels".into(), relief.texels.clone().into());
                figures.insert("min_samples".into(), relief.min_samples.into());
            }
            if relief.heights.is_some() {
                figures.insert("heights".into(), serde_json::to_value(relief.heights)?);
            }
            figures.insert("skipped".into(), skipped.into());
        }
        if let Some(novel) = &self.novel {
            let scan = Scan::load(novel, self.load.options()).context("loading the novel views")?;
            let out = self
                .render_out
                .clone()
                .unwrap_or_else(|| self.fit.join("novel_render"));
            let v = novel_views(&self.fit, &scan, &out, self.spp, &Bars::new(global.quiet))
                .context("rendering the novel views")?;
            for (name, e, energy) in &v.per_image {
                println!("   {name}: {:.2}% (energy x{energy:.3})", 100.0 * e);
            }
            println!(
                "novel-view re-rendering error {:.3}% over {} images; brightest rendered pixel {:.2}x the brightest photographed; false-highlight energy {:.3}%",
                100.0 * v.rel_rmse,
                v.images,
                v.peak_ratio,
                100.0 * v.false_highlight_energy
            );
            figures.insert("novel".into(), serde_json::to_value(&v)?);
        }
        if let Some(path) = &self.json {
            crate::io::atomic::write_json(path, &serde_json::Value::Object(figures))?;
        }
        Ok(())
    }
}
