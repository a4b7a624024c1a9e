//! `lumifit synth`: a synthetic scan with ground truth.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;

use crate::cli::args::{CalibrationSynthArgs, LensArgs, SynthArgs};
use crate::cli::device::Global;
use crate::cli::progress::Bars;
use crate::io::atomic::OutputSet;
use crate::lab::synth::{synthesise_with_lens, SynthOptions};

#[derive(Args)]
pub struct SynthCommand {
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    options: SynthArgs,
    #[command(flatten)]
    calibration: CalibrationSynthArgs,
    #[command(flatten)]
    lens: LensArgs,
    /// Also write 5 exposure brackets of every photograph (BITS = 8: gamma 1/2.2; 16:
    /// linear), 4x apart, into OUT/brackets with the sidecar OUT/brackets/brackets.json.
    #[arg(long, value_name = "BITS", value_parser = clap::builder::PossibleValuesParser::new(["8", "16"]))]
    brackets: Option<String>,
    /// The brackets' file format (jpeg: 8-bit only, quality 95, exposure times in EXIF
    /// and not in the sidecar).
    #[arg(long, value_name = "FORMAT", default_value = "png", value_parser = clap::builder::PossibleValuesParser::new(["png", "tiff", "jpeg"]))]
    bracket_format: String,
    /// Quality (1–100) of JPEG brackets.
    #[arg(long, default_value_t = crate::lab::synth::brackets::JPEG_QUALITY, value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg_quality: u8,
}

impl SynthCommand {
    pub fn run(self, global: &Global) -> Result<()> {
        let (out, options) = (self.out, self.options.options());
        let lens = self.lens.distortion();
        // Sizes are refused before anything is written; the scan appears whole or not at all.
        crate::lab::synth::SynthScene::build(&options)?;
        let set = OutputSet::begin(&out, "synth", &[])?;
        let summary = synthesise_with_lens(&options, &lens, set.dir(), &Bars::new(global.quiet))?;
        synth_calibration(&options, &self.calibration, &lens, set.dir())?;
        if let Some(bits) = &self.brackets {
            let bits: u32 = bits.parse()?;
            let mut format =
                crate::lab::synth::brackets::BracketFormat::parse(&self.bracket_format)
                    .expect("clap checked the format");
            if let crate::lab::synth::brackets::BracketFormat::Jpeg(q) = &mut format {
                *q = self.jpeg_quality;
            }
            if matches!(format, crate::lab::synth::brackets::BracketFormat::Jpeg(_)) && bits != 8 {
                anyhow::bail!("--bracket-format jpeg needs --brackets 8 (JPEG is 8-bit)");
            }
            let sidecar = crate::lab::synth::brackets::write_brackets(
                set.dir(),
                &set.dir().join("brackets"),
                bits,
                5,
                4.0,
                format,
            )?;
            println!("wrote {bits}-bit brackets, sidecar {}", sidecar.display());
        }
        set.commit()?;
        println!(
            "wrote {} ({} images, {} triangles, {} covered texels) in {:.1} s ({:.1} s rendering)",
            out.display(),
            summary.images,
            summary.triangles,
            summary.covered_texels,
            summary.total_seconds,
            summary.render_seconds
        );
        Ok(())
    }
}

/// `synth --mirror-spheres` and `--perturb-poses`, after the scan is written.
pub fn synth_calibration(
    options: &SynthOptions,
    args: &CalibrationSynthArgs,
    lens: &crate::model::camera::Distortion,
    out: &Path,
) -> Result<()> {
    if !args.mirror_spheres && args.perturb_poses.is_none() {
        return Ok(());
    }
    let scene = crate::lab::synth::SynthScene::build(options)?;
    if args.mirror_spheres {
        let radius = scene
            .mesh
            .positions
            .iter()
            .map(|p| p.length())
            .fold(0.0, f32::max);
        let rig = crate::lab::synth::calibration::MirrorRig {
            noise: options.noise,
            seed: options.seed,
            lens: *lens,
            ..Default::default()
        };
        let dir = out.join("calibration");
        let file = crate::lab::synth::calibration::write_mirror_spheres(
            &dir,
            &scene.scan,
            radius as f64,
            &rig,
        )?;
        println!(
            "wrote {} mirror-sphere photographs and {}",
            file.images.len(),
            dir.join("calibration.json").display()
        );
        if args.ring_flash {
            let flash = crate::lab::synth::ring_flash::write_flash_photographs(
                &dir,
                &file,
                radius as f64,
                &rig,
            )?;
            let json = dir.join("calibration_flash.json");
            crate::io::atomic::write_json(&json, &flash)?;
            println!(
                "wrote {} ring-flash photographs and {} (no spheres: found from the flash)",
                flash.flash_images.len(),
                json.display()
            );
        }
    }
    if let Some((degrees, fraction)) = args.perturb_poses {
        crate::lab::synth::calibration::perturb_scan(
            out,
            &scene.mesh,
            degrees,
            fraction,
            options.seed,
        )?;
        println!(
            "perturbed the camera poses by {degrees}° and {fraction} of their distance (true poses in ground_truth/cameras.json, object masks in silhouettes/)"
        );
    }
    Ok(())
}
