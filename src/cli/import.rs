//! `lumifit import colmap|metashape`: cameras from other tools into a scan's scan.json.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Args, Subcommand};

use crate::io::import::{import_cameras, read_alignment, ImportReport, ImportedCamera};
use crate::io::metashape::MetashapeFrame;

#[derive(Subcommand)]
pub enum ImportCommand {
    /// A COLMAP sparse model folder (cameras.txt + images.txt, or cameras.bin +
    /// images.bin): one scan camera per COLMAP image, matched to the scan's image entries
    /// by file stem.
    Colmap(ColmapArgs),
    /// A Metashape camera export (XML): one scan camera per aligned camera, matched by
    /// its label's stem.
    Metashape(MetashapeArgs),
}

#[derive(Args)]
pub struct Common {
    /// The scan (folder or scan.json) whose cameras are replaced; the old scan.json is
    /// kept as scan.json.bak (or .bak2, ...).
    #[arg(long)]
    scan: PathBuf,
    /// Marker points measured in both frames (JSON: {"markers": [{"name": .., "model":
    /// [x,y,z], "mesh": [x,y,z]}, ...]}, at least 3): the cameras are carried onto the
    /// mesh by the similarity that fits them.
    #[arg(
        long,
        value_name = "MARKERS.json",
        conflicts_with = "align_silhouettes"
    )]
    align: Option<PathBuf>,
    /// Without markers: find the similarity from the object's silhouettes (the mesh's
    /// against object masks, as `register --method silhouette` does, with the imported
    /// relative poses kept).
    #[arg(long)]
    align_silhouettes: bool,
    /// Object masks for --align-silhouettes: CAMERA_ID.png (camera ids are the
    /// photographs' stems after import); default SCAN/silhouettes, else thresholded from
    /// the photographs.
    #[arg(long, value_name = "DIR")]
    masks: Option<PathBuf>,
    /// Photograph threshold (relative to its brightest pixel) for masks not given.
    #[arg(long, default_value_t = 0.01)]
    threshold: f32,
}

#[derive(Args)]
pub struct ColmapArgs {
    model: PathBuf,
    #[command(flatten)]
    common: Common,
}

#[derive(Args)]
pub struct MetashapeArgs {
    cameras: PathBuf,
    /// Poses in the chunk's internal frame (for a mesh exported in local coordinates)
    /// instead of its world frame (chunk transform applied).
    #[arg(long)]
    chunk_frame: bool,
    #[command(flatten)]
    common: Common,
}

impl ImportCommand {
    pub fn run(self) -> Result<()> {
        match self {
            ImportCommand::Colmap(a) => {
                let cameras = crate::io::colmap::import_colmap(&a.model)?;
                println!(
                    "read {} registered images from {}",
                    cameras.len(),
                    a.model.display()
                );
                write(&a.common, &a.model, &cameras)
            }
            ImportCommand::Metashape(a) => {
                let frame = if a.chunk_frame {
                    MetashapeFrame::Chunk
                } else {
                    MetashapeFrame::World
                };
                let read = crate::io::metashape::import_metashape(&a.cameras, frame)?;
                println!(
                    "read {} aligned cameras from {}",
                    read.cameras.len(),
                    a.cameras.display()
                );
                if !read.unaligned.is_empty() {
                    println!(
                        "skipped {} cameras without a pose: {}",
                        read.unaligned.len(),
                        read.unaligned.join(", ")
                    );
                }
                write(&a.common, &a.cameras, &read.cameras)
            }
        }
    }
}

fn write(common: &Common, source: &Path, cameras: &[ImportedCamera]) -> Result<()> {
    let align = match &common.align {
        None if common.align_silhouettes => Some(align_by_silhouettes(common, source, cameras)?),
        None => None,
        Some(path) => {
            let (sim, residuals) = read_alignment(path)?;
            println!(
                "aligned by {} markers: scale {:.6}",
                residuals.len(),
                sim.scale
            );
            for (name, r) in &residuals {
                println!("  marker {name:<12} residual {r:.3e}");
            }
            Some(sim)
        }
    };
    let report = import_cameras(&common.scan, source, cameras, align.as_ref())?;
    print_report(&report);
    Ok(())
}

fn print_report(r: &ImportReport) {
    println!(
        "wrote {} cameras for {} image entries (backup {})",
        r.cameras,
        r.matched.len(),
        r.backup.display()
    );
    if !r.unmatched_scan.is_empty() {
        println!(
            "{} scan image entries matched no imported photograph (their cameras are unchanged): {}",
            r.unmatched_scan.len(),
            r.unmatched_scan.join(", ")
        );
    }
    if !r.unmatched_model.is_empty() {
        println!(
            "{} imported photographs matched no scan image entry: {}",
            r.unmatched_model.len(),
            r.unmatched_model.join(", ")
        );
    }
    if !r.dropped_cameras.is_empty() {
        println!(
            "dropped {} old cameras no image entry uses any more: {}",
            r.dropped_cameras.len(),
            r.dropped_cameras.join(", ")
        );
    }
}

/// `--align-silhouettes`: the cameras are imported as they are into a temporary copy of
/// scan.json beside it (so that its relative paths hold), the similarity is searched
/// with that scan's mesh and masks, and the copy is removed.
fn align_by_silhouettes(
    common: &Common,
    source: &Path,
    cameras: &[ImportedCamera],
) -> Result<crate::io::import::Similarity> {
    use crate::stages::align::{align_by_silhouettes, AlignOptions, AlignView};
    use crate::stages::register::silhouette::{object_mask, MaskSource};
    let json = if common.scan.is_dir() {
        common.scan.join("scan.json")
    } else {
        common.scan.clone()
    };
    let tmp = json.with_file_name(".lumifit-align.scan.json");
    struct Cleanup(Vec<PathBuf>);
    impl Drop for Cleanup {
        fn drop(&mut self) {
            for p in &self.0 {
                // A leftover temporary copy is harmless; nothing to report.
                let _ = std::fs::remove_file(p);
            }
        }
    }
    let _cleanup = Cleanup(vec![
        tmp.clone(),
        tmp.with_file_name(".lumifit-align.scan.json.bak"),
    ]);
    std::fs::copy(&json, &tmp)
        .map_err(|e| anyhow::anyhow!("{}: cannot copy: {e}", json.display()))?;
    import_cameras(&tmp, source, cameras, None)?;
    let scan = crate::io::scan::Scan::load(&tmp, Default::default())?;
    let file: crate::io::scan::ScanFile = serde_json::from_str(&std::fs::read_to_string(&tmp)?)?;
    let masks = MaskSource {
        dir: common
            .masks
            .clone()
            .or_else(|| Some(scan.dir.join("silhouettes"))),
        threshold: common.threshold,
    };
    let mut views = Vec::new();
    for (i, cam) in scan.cameras.iter().enumerate() {
        let cf = &file.cameras[&cam.id];
        let (mask, _) = object_mask(&scan, i, &masks)?;
        views.push(AlignView {
            k: crate::model::camera::Intrinsics::from_camera(cf),
            pose: crate::model::camera::Pose::from_rows(&cf.world_to_camera),
            mask,
        });
    }
    let renderer = crate::backend::cpu::silhouette::CpuSilhouette(&scan.mesh);
    let found = align_by_silhouettes(&renderer, &scan.mesh, &views, &AlignOptions::default())
        .map_err(|p| anyhow::anyhow!("{}: cannot align by silhouettes: {p}", source.display()))?;
    println!(
        "aligned by the silhouettes of {} cameras: scale {:.6}, mismatch {:.2}% of the masks' area (best start: {:.2}%), {} silhouette evaluations",
        found.cameras,
        found.scale,
        100.0 * found.final_mismatch_fraction,
        100.0 * found.initial_mismatch_fraction,
        found.evaluations
    );
    Ok(found.similarity)
}
