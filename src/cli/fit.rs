//! `lumifit fit`: basis BRDFs and per-texel weights of a scan (SPEC section 3 outputs).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use crate::backend::Device;
use crate::cli::args::{FitArgs, LoadArgs, VisibilityArgs};
use crate::cli::device::{choose, Global};
use crate::fit::outputs::write_fit;
use crate::fit::{fit_scan, FitOptions};
use crate::io::scan::{Scan, ScanLoadOptions};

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
        let chosen = choose(fit.backend, visibility.visibility, global)?;
        let t = Instant::now();
        let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
        let load_seconds = t.elapsed().as_secs_f64();
        let (mut outcome, prepared) =
            fit_scan(&scan, chosen.device(), &options, load_seconds, global.quiet)
                .context("fitting")?;
        let written = write_fit(&out, &scan, &prepared, &mut outcome, &options, global.quiet)
            .with_context(|| format!("writing the fit to {}", out.display()))?;
        print_fit(&outcome);
        println!("wrote {} files into {}", written.len(), out.display());
        Ok(())
    }
}

pub fn print_fit(outcome: &crate::fit::FitOutcome) {
    let r = &outcome.report;
    println!(
        "{} clusters from {} lumitexels ({} samples) on {}",
        r.counts.clusters, r.counts.texels_fitted, r.counts.samples, r.backend
    );
    for t in &r.cluster_counts_tried {
        println!(
            "  {} clusters: error {:.4e}, projected {:.4e}{}",
            t.clusters,
            t.total_error,
            t.projected_error,
            if t.kept { "" } else { " (split not kept)" }
        );
    }
    let s = &r.seconds;
    println!(
        "seconds: load {:.2}, atlas {:.2}, visibility+resampling {:.2}, clustering {:.2}, projection {:.2}, export {:.2}",
        s.load, s.atlas, s.visibility_and_resampling, s.clustering, s.projection, s.export
    );
}

/// Load a scan, fit it with the default options, write the fit and print its summary.
pub fn fit_and_write(
    scan_dir: &Path,
    device: Device<'_>,
    out: &Path,
    quiet: bool,
) -> Result<(Scan, crate::fit::FitOutcome, crate::fit::pipeline::Prepared)> {
    let t = Instant::now();
    let scan = Scan::load(scan_dir, ScanLoadOptions::default()).context("loading the scan")?;
    let options = FitOptions::default();
    let (mut outcome, prepared) =
        fit_scan(&scan, device, &options, t.elapsed().as_secs_f64(), quiet)?;
    write_fit(out, &scan, &prepared, &mut outcome, &options, quiet)?;
    print_fit(&outcome);
    Ok((scan, outcome, prepared))
}
