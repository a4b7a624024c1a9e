//! `lumifit hdr`: exposure brackets merged into a scan's linear EXR photographs.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::cli::device::Global;
use crate::cli::progress::Bars;
use crate::progress::Progress;
use crate::stages::hdr::{merge_brackets, MergeOptions, ResponseChoice};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ResponseArg {
    /// The sidecar's "response", else recover for 8-bit and linear for 16-bit brackets.
    Auto,
    /// Debevec–Malik recovery of the response curve (8-bit brackets).
    Recover,
    /// A linear response (16-bit images developed from RAW).
    Linear,
}

#[derive(Args)]
pub struct HdrCommand {
    /// The brackets sidecar (lumifit-brackets/1 JSON: each photograph's bracket files and
    /// exposure times; see docs/format.md).
    brackets: PathBuf,
    /// The scan folder the merged EXRs (each photograph's "out") and masks/ go into.
    #[arg(long)]
    scan: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    response: ResponseArg,
    /// Levels at or below this fraction of full scale are underexposed.
    #[arg(long, default_value_t = MergeOptions::default().low)]
    low: f64,
    /// Levels at or above this fraction of full scale are saturated.
    #[arg(long, default_value_t = MergeOptions::default().high)]
    high: f64,
    /// Where the per-photograph report goes as JSON.
    #[arg(long)]
    report: Option<PathBuf>,
}

impl HdrCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        if !(0.0 <= self.low && self.low < self.high && self.high <= 1.0) {
            anyhow::bail!(
                "--low {} and --high {} must satisfy 0 <= low < high <= 1",
                self.low,
                self.high
            );
        }
        let options = MergeOptions {
            low: self.low,
            high: self.high,
            ..Default::default()
        };
        let choice = match self.response {
            ResponseArg::Auto => ResponseChoice::Auto,
            ResponseArg::Recover => ResponseChoice::Recover,
            ResponseArg::Linear => ResponseChoice::Linear,
        };
        let bars = Bars::new(global.quiet);
        let (sidecar, _) = crate::io::brackets::read_brackets_file(&self.brackets)?;
        let bar = bars.bar(sidecar.photographs.len() as u64, "merging brackets");
        let report = merge_brackets(&self.brackets, &self.scan, choice, &options, |done, _| {
            bar.set_position(done as u64)
        })?;
        bar.finish_and_clear();
        let saturated: usize = report.photographs.iter().map(|p| p.saturated_pixels).sum();
        let masks = report
            .photographs
            .iter()
            .filter(|p| p.mask.is_some())
            .count();
        let exif: usize = report
            .photographs
            .iter()
            .map(|p| p.exposures_from_exif)
            .sum();
        println!(
            "merged {} photographs ({} response, levels up to {}) into {} in {:.1} s; {} pixels saturated in every bracket, masked in {} masks; {exif} exposure times from EXIF",
            report.photographs.len(),
            report.response,
            report.max_level,
            self.scan.display(),
            report.seconds,
            saturated,
            masks
        );
        if let Some(path) = &self.report {
            crate::io::atomic::write_json(path, &report)?;
        }
        Ok(())
    }
}
