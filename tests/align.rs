//! `import ... --align-silhouettes` (issue 18): a camera frame moved by a known
//! similarity is carried back onto the mesh from the silhouettes alone.

mod common;

use glam::DVec3;
use lumifit::backend::cpu::silhouette::CpuSilhouette;
use lumifit::backend::SilhouetteRenderer;
use lumifit::io::import::Similarity;
use lumifit::lab::synth::{SynthOptions, SynthScene};
use lumifit::model::camera::{rotation_exp, Intrinsics, Pose};
use lumifit::stages::align::{align_by_silhouettes, AlignOptions, AlignView};
use lumifit::stages::register::points::mean_reprojection_error;

/// The lumpy scene's 6 cameras carried into a frame `x_mesh = truth(x_model)`, aligned
/// back from their silhouettes: the worst camera's mean vertex reprojection error, px.
fn aligned_back(truth: Similarity) -> f64 {
    let options = SynthOptions {
        scene: lumifit::lab::synth::SceneKind::Lumpy,
        views: 6,
        width: 160,
        height: 120,
        ..common::tiny_options()
    };
    let scene = SynthScene::build(&options).unwrap();
    let renderer = CpuSilhouette(&scene.mesh);
    let inverse = Similarity {
        scale: 1.0 / truth.scale,
        rotation: truth.rotation.transpose(),
        translation: -(truth.rotation.transpose() * truth.translation) / truth.scale,
    };
    let mut true_poses = Vec::new();
    let views: Vec<AlignView> = scene
        .scan
        .cameras
        .values()
        .map(|c| {
            let k = Intrinsics::from_camera(c);
            let pose = Pose::from_rows(&c.world_to_camera);
            true_poses.push((k, pose));
            AlignView {
                k,
                pose: inverse.carry(&pose),
                mask: renderer.coverage(&k, &pose, 4),
            }
        })
        .collect();
    let found =
        align_by_silhouettes(&renderer, &scene.mesh, &views, &AlignOptions::default()).unwrap();
    let vertices: Vec<DVec3> = scene.mesh.positions.iter().map(|p| p.as_dvec3()).collect();
    let mut worst = 0.0f64;
    for ((k, t), v) in true_poses.iter().zip(&views) {
        let (e, _) = mean_reprojection_error(k, t, &found.similarity.carry(&v.pose), &vertices);
        worst = worst.max(e);
    }
    eprintln!(
        "aligned: scale {:.5} (truth {}), worst camera's mean reprojection error {worst:.4} px, mismatch {:.4}% from {:.3}% ({} evaluations)",
        found.scale,
        truth.scale,
        100.0 * found.final_mismatch_fraction,
        100.0 * found.initial_mismatch_fraction,
        found.evaluations
    );
    assert!((found.scale / truth.scale - 1.0).abs() < 1e-3, "{found:?}");
    worst
}

#[test]
fn a_frame_moved_by_a_similarity_is_aligned_back_from_silhouettes() {
    // x_mesh = 2.5 R x_model + t, R a 40° turn.
    let worst = aligned_back(Similarity {
        scale: 2.5,
        rotation: rotation_exp(DVec3::new(1.0, 2.0, 3.0).normalize() * 40f64.to_radians()),
        translation: DVec3::new(0.3, -0.2, 0.5),
    });
    assert!(worst < 0.05, "worst mean reprojection error {worst} px");
}

#[test]
fn a_frame_turned_far_and_shrunk_is_aligned_back_from_silhouettes() {
    // Far from every axis-aligned start: a 150° turn, scale 0.3, a large offset.
    let worst = aligned_back(Similarity {
        scale: 0.3,
        rotation: rotation_exp(DVec3::new(-1.0, 0.5, 0.2).normalize() * 150f64.to_radians()),
        translation: DVec3::new(1.0, 2.0, -3.0),
    });
    assert!(worst < 0.05, "worst mean reprojection error {worst} px");
}

#[test]
fn alignment_refuses_what_cannot_be_aligned() {
    let scene = SynthScene::build(&common::tiny_options()).unwrap();
    let renderer = CpuSilhouette(&scene.mesh);
    let c = scene.scan.cameras.values().next().unwrap();
    let k = Intrinsics::from_camera(c);
    let pose = Pose::from_rows(&c.world_to_camera);
    let one = vec![AlignView {
        k,
        pose,
        mask: renderer.coverage(&k, &pose, 4),
    }];
    let e =
        align_by_silhouettes(&renderer, &scene.mesh, &one, &AlignOptions::default()).unwrap_err();
    assert!(e.contains("at least 2"), "{e}");
    // Two cameras looking the same way from the same place do not fix an object centre.
    let two = vec![
        AlignView {
            k,
            pose,
            mask: renderer.coverage(&k, &pose, 4),
        },
        AlignView {
            k,
            pose,
            mask: renderer.coverage(&k, &pose, 4),
        },
    ];
    let e =
        align_by_silhouettes(&renderer, &scene.mesh, &two, &AlignOptions::default()).unwrap_err();
    assert!(e.contains("parallel"), "{e}");
}
