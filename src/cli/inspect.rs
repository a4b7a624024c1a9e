//! `lumifit inspect`: summarise a scan before fitting, with registration and coverage
//! pictures.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use crate::cli::args::{LoadArgs, VisibilityArgs};
use crate::cli::device::{choose, BackendChoice, Global, Work};
use crate::cli::progress::Bars;
use crate::io::scan::Scan;

#[derive(Args)]
pub struct InspectCommand {
    scan: PathBuf,
    /// Where the pictures go (default SCAN/inspect).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Which photograph to draw the registration check on (index in scan.json).
    #[arg(long, default_value_t = 0)]
    image: usize,
    #[command(flatten)]
    load: LoadArgs,
    #[command(flatten)]
    visibility: VisibilityArgs,
}

impl InspectCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        // Resampling on the CPU unless --visibility gpu asks otherwise.
        let chosen = choose(
            BackendChoice::Cpu,
            self.visibility.visibility,
            Work::Unknown,
            global,
        )?;
        self.visibility
            .options()
            .visibility
            .validate()
            .map_err(anyhow::Error::msg)?;
        let scan = Scan::load(&self.scan, self.load.options()).context("loading the scan")?;
        if self.image >= scan.images.len() {
            anyhow::bail!(
                "--image is {}; the scan has {} images (0 to {})",
                self.image,
                scan.images.len(),
                scan.images.len() - 1
            );
        }
        let out = self.out.unwrap_or_else(|| scan.dir.join("inspect"));
        let summary = crate::fit::inspect::inspect(
            &scan,
            chosen.resampler(),
            &self.visibility.options(),
            &out,
            self.image,
            &Bars::new(global.quiet),
        )
        .context("inspecting the scan")?;
        print!("{summary}");
        Ok(())
    }
}
