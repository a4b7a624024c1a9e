//! `lumifit fit`: basis BRDFs and per-texel weights of a scan (SPEC section 3 outputs).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use crate::cli::args::{FitArgs, LoadArgs, VisibilityArgs};
use crate::cli::device::{choose_probed, explain_in_report, scan_work, Global, Probe};
use crate::cli::progress::Bars;
use crate::fit::outputs::write_fit_set;
use crate::fit::validate::fit_validated;
use crate::io::atomic::OutputSet;
use crate::io::scan::Scan;

#[derive(Args)]
pub struct FitCommand {
    scan: PathBuf,
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    fit: FitArgs,
    #[command(flatten)]
    load: LoadArgs,
    #[command(flatten)]
    visibility: VisibilityArgs,
}

impl FitCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        let FitCommand {
            scan,
            out,
            fit,
            load,
            visibility,
        } = self;
        let options = fit.options(&visibility)?;
        let probe = Probe::start(fit.backend, global);
        let t = Instant::now();
        let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
        let load_seconds = t.elapsed().as_secs_f64();
        let validation = fit.validation()?;
        // After loading: `auto` decides by the scan's size and the fits to make.
        let chosen = choose_probed(
            fit.backend,
            visibility.visibility,
            scan_work(&scan, &validation, options.cluster.lobes),
            probe,
            global,
        )?;
        // Before the work: --out must be writable and must not hold any input.
        let set = OutputSet::begin(&out, "fit", &scan.input_paths())?;
        let (mut outcome, prepared) = fit_validated(
            &scan,
            chosen.device(),
            &options,
            &validation,
            load_seconds,
            &Bars::new(global.quiet),
        )
        .context("fitting")?;
        if let Some(auto) = &chosen.auto {
            explain_in_report(
                auto,
                &mut outcome.report.backend,
                &mut outcome.report.adapter,
            );
        }
        let written = write_fit_set(
            set,
            &scan,
            &prepared,
            &mut outcome,
            &options,
            &Bars::new(global.quiet),
        )
        .with_context(|| format!("writing the fit to {}", out.display()))?;
        print!("{}", outcome.summary());
        println!("wrote {} files into {}", written.len(), out.display());
        Ok(())
    }
}
