//! `lumifit demo`: synthesise the default scan, fit it, and print how close the fit is to
//! the truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;
use clap::Args;

use crate::cli::device::{choose, synth_work, BackendChoice, Global};
use crate::cli::progress::Bars;
use crate::io::atomic::write_set;
use crate::io::scan::{Scan, ScanLoadOptions};
use crate::lab::bench::commands::fit_and_write;
use crate::lab::evaluate::against_ground_truth;
use crate::lab::fidelity::novel_views;
use crate::lab::synth::check::{resampling_accuracy, GroundTruth};
use crate::lab::synth::{synthesise, SynthOptions};
use crate::progress::Progress;

#[derive(Args)]
pub struct DemoCommand {
    #[arg(long, default_value = "lumifit-demo")]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendChoice,
}

impl DemoCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        demo(&self.out, self.backend, global)
    }
}

fn demo(out: &Path, choice: BackendChoice, global: &Global) -> Result<()> {
    let bars = Bars::new(global.quiet);
    let progress: &dyn Progress = &bars;
    let total = Instant::now();
    let options = SynthOptions::default();
    let chosen = choose(choice, None, synth_work(&options), global)?;
    let backend = chosen.backend();
    let scan_dir = out.join("scan");
    println!(
        "1. synthesising the default scan ({} scene, {} views x {} lights) into {}",
        options.scene.name(),
        options.views,
        options.lights_per_view,
        scan_dir.display()
    );
    let s = write_set(&scan_dir, "synth", &[], |d| {
        synthesise(&options, d, progress)
    })?;
    // Held-out views: the same object from other viewpoints, not fitted.
    let held_out = options.held_out();
    let held_dir = out.join("heldout");
    write_set(&held_dir, "synth", &[], |d| {
        synthesise(&held_out, d, progress)
    })?;
    println!(
        "   {} images in {:.1} s (+ {} held-out views)",
        s.images, s.total_seconds, held_out.views
    );

    println!("2. fitting on {}", backend.name());
    let fit_dir = out.join("fit");
    let (scan, outcome, prepared) = fit_and_write(
        &scan_dir,
        chosen.device(),
        &fit_dir,
        progress,
        &mut std::io::stdout().lock(),
    )?;

    println!("3. against the ground truth");
    let truth = GroundTruth::load(&scan_dir.join("ground_truth"))?;
    let e = against_ground_truth(&outcome, &prepared, &truth);
    let names = ["diffuse", "shiny", "metal"];
    for (m, name) in names.iter().enumerate().take(truth.materials.len()) {
        println!(
            "   {name:<8} basis BRDF error {:>7}   per-texel BRDF error in its region {:.3}%",
            e.per_basis[m].map_or("unmatched".to_string(), |v| format!("{:.3}%", 100.0 * v)),
            100.0 * e.per_region[m]
        );
    }
    println!(
        "   overall per-texel BRDF error {:.3}% over {} texels",
        100.0 * e.overall,
        e.texels
    );
    println!(
        "   cluster assignment accuracy {:.2}% of {} texels outside the blend bands",
        100.0 * e.assignment_accuracy,
        e.pure_texels
    );
    let accuracy = resampling_accuracy(
        &scan,
        &prepared.atlas,
        &prepared.lumitexels,
        &truth,
        &prepared.bvh,
    );
    println!(
        "   resampled samples vs f_gt cos_i: median {:.3}%, 99th percentile {:.3}% ({} samples at silhouettes/shadow edges aside)",
        100.0 * accuracy.clean.median,
        100.0 * accuracy.clean.p99,
        accuracy.edge.count
    );

    println!("4. re-rendering the held-out views");
    let held = Scan::load(&held_dir, ScanLoadOptions::default())?;
    let render_dir = out.join("heldout_render");
    let views = novel_views(&fit_dir, &held, &render_dir, 4, progress)?;
    println!(
        "   relative RMS error over {} held-out images: {:.3}%",
        views.images,
        100.0 * views.rel_rmse
    );
    println!(
        "done in {:.1} s; pictures in {}",
        total.elapsed().as_secs_f64(),
        fit_dir.join("previews").display()
    );
    Ok(())
}
