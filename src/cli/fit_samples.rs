//! `lumifit fit-samples`: one BRDF from samples of a homogeneous material (SPEC section 4).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::cli::args::SamplesModel;
use crate::cli::device::{explain_in_report, kernels_probed, BackendChoice, Global, Probe, Work};
use crate::fit::samples::fit_samples_model;
use crate::io::atomic::OutputSet;
use crate::io::samples_csv::read_samples_csv;
use crate::model::lafortune::BasisModel;

#[derive(Args)]
pub struct FitSamplesCommand {
    csv: PathBuf,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 1)]
    lobes: usize,
    /// The BRDF's form: Lafortune lobes (`--lobes`) or one GGX lobe with Fresnel.
    #[arg(long, value_enum, default_value = "lafortune")]
    model: SamplesModel,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendChoice,
    /// Exponent starts (1-3); the best per channel is kept.
    #[arg(long, default_value_t = 3)]
    starts: usize,
}

impl FitSamplesCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        let FitSamplesCommand {
            csv,
            out,
            lobes,
            model,
            backend: choice,
            starts,
        } = self;
        let model = model.basis();
        if !(1..=crate::model::lafortune::MAX_LOBES).contains(&lobes) {
            anyhow::bail!("--lobes is {lobes}; it must be 1, 2 or 3");
        }
        if !(1..=3).contains(&starts) {
            anyhow::bail!("--starts is {starts}; it must be 1, 2 or 3");
        }
        // Before the work: --out writable and not the CSV.
        let output = OutputSet::begin(&out, "fit-samples", std::slice::from_ref(&csv))?;
        let probe = Probe::start(choice, global);
        let t = std::time::Instant::now();
        let set = read_samples_csv(&csv)?;
        let read_seconds = t.elapsed().as_secs_f64();
        // After reading: `auto` decides by the number of samples.
        let (kernels, auto) =
            kernels_probed(choice, Work::Samples { samples: set.rows }, probe, global)?;
        let backend = kernels.backend();
        if set.skipped_non_finite + set.skipped_below_horizon + set.skipped_degenerate > 0 {
            eprintln!(
                "warning: {}: skipped {} rows with NaN/inf values, {} with a direction at or below the horizon and {} degenerate (cos_i·cos_o < {}, or r < 0 or > {:e})",
                csv.display(),
                set.skipped_non_finite,
                set.skipped_below_horizon,
                set.skipped_degenerate,
                crate::io::samples_csv::MIN_COS_PRODUCT,
                crate::io::samples_csv::MAX_R
            );
        }
        let fit = fit_samples_model(backend, &set, model, lobes, starts, &Default::default());
        let (mut backend_name, mut adapter) = (backend.name(), backend.adapter());
        if let Some(auto) = &auto {
            explain_in_report(auto, &mut backend_name, &mut adapter);
        }
        let dir = output.dir();
        crate::io::atomic::write_json(
            &dir.join("materials.json"),
            &crate::model::lafortune::MaterialsFile::new(vec![fit.material.clone()]),
        )?;
        crate::io::atomic::write_json(
            &dir.join("report.json"),
            &serde_json::json!({
                "lumifit": env!("CARGO_PKG_VERSION"),
                "samples": set.rows,
                "skipped_non_finite": set.skipped_non_finite,
                "skipped_below_horizon": set.skipped_below_horizon,
                "skipped_degenerate": set.skipped_degenerate,
                "renormalised_directions": set.renormalised,
                "backend": backend_name,
                "adapter": adapter,
                "model": model.name(),
                "lobes": if model == BasisModel::Ggx { 1 } else { lobes },
                "final_error": fit.cost,
                "iterations": fit.lm.map(|s| s.iterations),
                "lm": fit.lm,
                "evaluations": fit.evaluations,
                "start_samples": fit.start_samples,
                "start_evaluations": fit.start_evaluations,
                "seconds": fit.seconds,
                "read_seconds": read_seconds,
            }),
        )?;
        output.commit()?;
        println!("{}", serde_json::to_string(&fit.material)?);
        println!(
            "samples={} seconds={:.3} cost={:.6e}",
            set.rows, fit.seconds, fit.cost
        );
        Ok(())
    }
}
