//! `lumifit compare`: a scan fitted on the CPU and on the GPU, stage by stage.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use crate::cli::args::{fit_options, LoadArgs, VisibilityArgs};
use crate::cli::device::{choose, BackendChoice, Global, VisibilityChoice, Work};
use crate::cli::progress::Bars;
use crate::io::scan::Scan;

#[derive(Args)]
pub struct CompareCommand {
    scan: PathBuf,
    /// Number of basis BRDFs; by default chosen by the projected-error criterion.
    #[arg(long)]
    clusters: Option<usize>,
    /// Lobes per basis BRDF (1-3).
    #[arg(long, default_value_t = 1)]
    lobes: usize,
    /// Timed calls per kernel (the best is reported).
    #[arg(long, default_value_t = 3, value_parser = crate::cli::args::at_least_one)]
    repeat: usize,
    #[command(flatten)]
    load: LoadArgs,
    #[command(flatten)]
    visibility: VisibilityArgs,
}

impl CompareCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        let options = fit_options(self.clusters, self.lobes, true, &self.visibility)?;
        // Each fit resamples on its own backend's path; both paths are compared below.
        let cpu = crate::cli::device::cpu();
        let gpu = choose(
            BackendChoice::Gpu,
            Some(VisibilityChoice::Gpu),
            Work::Unknown,
            global,
        )?;
        let gpu_backend = gpu.kernels.gpu().expect("chosen as the GPU");
        let scan = Scan::load(&self.scan, self.load.options()).context("loading the scan")?;
        let rows = crate::lab::compare::compare(
            &scan,
            cpu.device(),
            gpu.device(),
            &options,
            self.repeat,
            &Bars::new(global.quiet),
        )
        .context("comparing the backends")?;
        println!(
            "{} against cpu ({} threads)",
            gpu.backend().name(),
            rayon::current_num_threads()
        );
        println!(
            "{:<22} {:<42} {:>11} {:>11}  {:>9} {:>9} {:>7}  worst at",
            "stage", "difference of", "max", "mean", "cpu s", "gpu s", "speedup"
        );
        for r in &rows {
            println!(
                "{:<22} {:<42} {:>11.3e} {:>11.3e}  {:>9.4} {:>9.4} {:>6.2}x  {}",
                r.stage,
                r.measure,
                r.max_difference,
                r.mean_difference,
                r.reference_seconds,
                r.other_seconds,
                r.speedup(),
                r.worst
            );
        }
        let cmp = crate::lab::compare_visibility::compare_visibility(
            &scan,
            &gpu_backend.ctx,
            &self.visibility.options(),
            &Default::default(),
        )
        .context("comparing visibility and resampling")?;
        crate::lab::compare_visibility::print_comparison(&cmp, &mut std::io::stdout().lock())?;
        Ok(())
    }
}
