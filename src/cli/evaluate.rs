//! `lumifit evaluate`: how good a fit folder is against a ground truth and on novel views
//! (the lab's measures, for scans made by any renderer; see docs/measurements.md).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use crate::cli::args::LoadArgs;
use crate::cli::device::Global;
use crate::cli::progress::Bars;
use crate::io::scan::Scan;
use crate::lab::fidelity::{brdf_error, novel_views};

#[derive(Args)]
pub struct EvaluateCommand {
    /// The fit folder (materials.json, weights.exr, normals.exr).
    fit: PathBuf,
    /// Ground truth in the fit format: per-texel BRDF error against it.
    #[arg(long)]
    truth: Option<PathBuf>,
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
    /// With --truth: write the per-texel BRDF error as a one-channel EXR (`E`) here.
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
