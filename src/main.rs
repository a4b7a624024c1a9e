//! The `lumifit` command line.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::time::Instant;

use lumifit::inspect::inspect;
use lumifit::pipeline::prepare;
use lumifit::resample::ResampleOptions;
use lumifit::scan::{Scan, ScanLoadOptions};
use lumifit::synth::check::{resampling_accuracy, GroundTruth};
use lumifit::synth::{self, SynthOptions};
use lumifit::visibility::VisibilityOptions;

#[derive(Parser)]
#[command(
    name = "lumifit",
    version,
    about = "Spatially varying BRDFs (Lafortune) from HDR photographs of a scanned object"
)]
struct Cli {
    /// No progress bars.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a synthetic scan (SPEC format) with ground truth.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        options: SynthOptions,
    },
    /// Summarise a scan before fitting, and draw registration and coverage pictures.
    Inspect {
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
    },
    /// Synthesise the default scan, resample it, and compare with the ground truth.
    Demo {
        #[arg(long, default_value = "lumifit-demo")]
        out: PathBuf,
    },
    /// Time synthesis and resampling on a synthetic scan and print throughput.
    Bench {
        #[command(flatten)]
        options: SynthOptions,
        /// Resampling repetitions (the best is reported).
        #[arg(long, default_value_t = 3)]
        repeat: usize,
    },
}

#[derive(Args)]
struct LoadArgs {
    /// Drop degenerate triangles (zero area in 3D or UV) instead of failing; they are counted.
    #[arg(long)]
    skip_degenerate: bool,
}

impl LoadArgs {
    fn options(&self) -> ScanLoadOptions {
        ScanLoadOptions {
            mesh: lumifit::mesh::MeshLoadOptions {
                skip_degenerate: self.skip_degenerate,
            },
        }
    }
}

#[derive(Args)]
struct VisibilityArgs {
    /// Minimum cosine between normal and view direction for a sample.
    #[arg(long, default_value_t = VisibilityOptions::default().min_cos_view)]
    min_cos_view: f32,
    /// Minimum cosine between normal and light direction for a sample.
    #[arg(long, default_value_t = VisibilityOptions::default().min_cos_light)]
    min_cos_light: f32,
}

impl VisibilityArgs {
    fn options(&self) -> ResampleOptions {
        ResampleOptions {
            visibility: VisibilityOptions {
                min_cos_view: self.min_cos_view,
                min_cos_light: self.min_cos_light,
                ..VisibilityOptions::default()
            },
        }
    }
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth { out, options } => {
            let summary = synthesise(&options, &out, cli.quiet)?;
            println!(
                "wrote {} ({} images, {} triangles, {} covered texels) in {:.1} s ({:.1} s rendering)",
                out.display(),
                summary.images,
                summary.triangles,
                summary.covered_texels,
                summary.total_seconds,
                summary.render_seconds
            );
        }
        Command::Inspect {
            scan,
            out,
            image,
            load,
            visibility,
        } => {
            let scan = Scan::load(&scan, load.options()).context("loading the scan")?;
            let out = out.unwrap_or_else(|| scan.dir.join("inspect"));
            let summary = inspect(&scan, &visibility.options(), &out, image, cli.quiet)
                .context("inspecting the scan")?;
            print!("{summary}");
        }
        Command::Demo { out } => demo(&out, cli.quiet)?,
        Command::Bench { options, repeat } => bench(&options, repeat, cli.quiet)?,
    }
    Ok(())
}

fn synthesise(options: &SynthOptions, out: &Path, quiet: bool) -> Result<synth::SynthSummary> {
    let scene = synth::SynthScene::build(options)?;
    let bar = lumifit::progress::bar(quiet, scene.scan.images.len() as u64, "rendering");
    let summary = synth::generate(options, out, |done, _| bar.set_position(done as u64))
        .with_context(|| format!("writing the synthetic scan to {}", out.display()))?;
    bar.finish_and_clear();
    Ok(summary)
}

fn demo(out: &Path, quiet: bool) -> Result<()> {
    let options = SynthOptions::default();
    println!(
        "1. synthesising the default scan ({} scene) into {}",
        options.scene.name(),
        out.display()
    );
    let s = synthesise(&options, out, quiet)?;
    println!("   {} images in {:.1} s", s.images, s.total_seconds);
    let scan = Scan::load(out, ScanLoadOptions::default()).context("loading the synthetic scan")?;
    println!("2. resampling into lumitexels and inspecting");
    let summary = inspect(
        &scan,
        &ResampleOptions::default(),
        &out.join("inspect"),
        0,
        quiet,
    )?;
    print!("{summary}");
    println!("3. resampled values against the ground truth f_gt cos_i");
    let prepared = prepare(&scan, &ResampleOptions::default(), true)?;
    let truth = GroundTruth::load(&out.join("ground_truth"))?;
    let acc = resampling_accuracy(
        &scan,
        &prepared.atlas,
        &prepared.lumitexels,
        &truth,
        &prepared.bvh,
    );
    println!(
        "   away from edges: {} samples, median relative error {:.3}%, 99th percentile {:.3}%",
        acc.clean.count,
        100.0 * acc.clean.median,
        100.0 * acc.clean.p99
    );
    println!(
        "   at silhouettes and shadow edges: {} samples, median {:.3}%, 99th percentile {:.3}%",
        acc.edge.count,
        100.0 * acc.edge.median,
        100.0 * acc.edge.p99
    );
    println!("(fitting lands with the next issue; the demo stops after resampling)");
    Ok(())
}

fn bench(options: &SynthOptions, repeat: usize, quiet: bool) -> Result<()> {
    let dir = tempfile::tempdir().context("creating a temporary folder")?;
    let t = Instant::now();
    let s = synthesise(options, dir.path(), quiet)?;
    let synth_seconds = t.elapsed().as_secs_f64();
    println!(
        "synth     {} scene, {} images of {}x{}, {} spp, atlas {}: {:.2} s total ({:.2} s rendering, {:.2} Mray/s camera rays)",
        options.scene.name(),
        s.images,
        options.width,
        options.height,
        options.spp,
        options.atlas,
        synth_seconds,
        s.render_seconds,
        (s.images as f64 * options.width as f64 * options.height as f64 * options.spp as f64) / s.render_seconds / 1e6
    );
    let t = Instant::now();
    let scan = Scan::load(dir.path(), ScanLoadOptions::default())?;
    println!(
        "load      {:.3} s (scan.json, mesh, image headers)",
        t.elapsed().as_secs_f64()
    );
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let p = prepare(&scan, &ResampleOptions::default(), quiet)?;
        best = best.min(p.stats.seconds);
        last = Some(p);
    }
    let p = last.expect("at least one repetition");
    println!(
        "atlas     {} texels in {:.3} s; BVH {} triangles in {:.3} s",
        p.atlas.texels.len(),
        p.atlas_seconds,
        scan.mesh.triangles.len(),
        p.bvh_seconds
    );
    println!(
        "resample  {} pairs -> {} samples in {:.3} s (best of {}): {:.2} M samples/s, {:.2} M pairs/s, {} threads",
        p.stats.pairs,
        p.stats.samples,
        best,
        repeat.max(1),
        p.stats.samples as f64 / best / 1e6,
        p.stats.pairs as f64 / best / 1e6,
        rayon::current_num_threads()
    );
    Ok(())
}
