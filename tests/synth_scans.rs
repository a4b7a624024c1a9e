//! Synthetic scans: the SPEC format, the ground truth, and resampling and visibility
//! checked against them.

mod common;

use common::{tiny_options, write_scan};
use lumifit::io::exr::exr_channel_names;
use lumifit::io::exr::read_exr_rgb;
use lumifit::io::scan::{Scan, ScanLoadOptions};
use lumifit::lab::synth::check::{resampling_accuracy, visibility_agreement, GroundTruth};
use lumifit::lab::synth::{SceneKind, SynthOptions};
use lumifit::model::visibility::VisibilityOptions;

#[test]
fn synth_writes_exactly_the_spec_format() {
    let dir = tempfile::tempdir().unwrap();
    let options = tiny_options();
    write_scan(&options, dir.path());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("scan.json")).unwrap())
            .unwrap();
    assert_eq!(json["format"], "lumifit-scan/1");
    assert_eq!(json["mesh"], "mesh.obj");
    assert_eq!(json["texture_size"], serde_json::json!([16, 16]));
    let cam = &json["cameras"]["cam00"];
    for key in ["width", "height", "fx", "fy", "cx", "cy", "world_to_camera"] {
        assert!(!cam[key].is_null(), "camera lacks {key}");
    }
    assert_eq!(cam["world_to_camera"].as_array().unwrap().len(), 4);
    let light = &json["lights"]["light00"];
    assert_eq!(light["position"].as_array().unwrap().len(), 3);
    assert_eq!(light["intensity"].as_array().unwrap().len(), 3);
    let images = json["images"].as_array().unwrap();
    assert_eq!(images.len(), options.views * options.lights_per_view);
    for img in images {
        let file = dir.path().join(img["file"].as_str().unwrap());
        let photo = read_exr_rgb(&file).unwrap();
        assert_eq!((photo.width, photo.height), (48, 36));
        assert!(photo.rgb.iter().flatten().any(|v| *v > 0.0));
    }

    let gt = dir.path().join("ground_truth");
    let materials: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(gt.join("materials.json")).unwrap()).unwrap();
    assert_eq!(materials["model"], "lafortune");
    let clusters = materials["clusters"].as_array().unwrap();
    assert_eq!(clusters.len(), 3);
    for c in clusters {
        assert_eq!(c["rho_d"].as_array().unwrap().len(), 3);
        for lobe in c["lobes"].as_array().unwrap() {
            for key in ["cxy", "cz", "n"] {
                assert_eq!(lobe[key].as_array().unwrap().len(), 3, "lobe {key}");
            }
        }
    }
    assert_eq!(
        exr_channel_names(&gt.join("weights.exr")).unwrap(),
        ["w0", "w1", "w2"]
    );
    assert_eq!(
        exr_channel_names(&gt.join("normals.exr")).unwrap(),
        ["X", "Y", "Z"]
    );
    let truth = GroundTruth::load(&gt).unwrap();
    assert_eq!((truth.width, truth.height), (16, 16));
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    let p = common::prepare_cpu(&scan);
    for cell in 0..16 * 16 {
        let w: f32 = truth.weights_at(cell).iter().sum();
        let n = (0..3)
            .map(|a| truth.normals[a][cell].powi(2))
            .sum::<f32>()
            .sqrt();
        if p.atlas.index[cell] == lumifit::model::atlas::NO_TEXEL {
            assert_eq!((w, n), (0.0, 0.0), "no surface: zero");
        } else {
            assert!(
                (w - 1.0).abs() < 1e-5 && (n - 1.0).abs() < 1e-5,
                "cell {cell}: w {w}, |n| {n}"
            );
            // The ground-truth normal is the loaded scan's atlas normal.
            let texel = &p.atlas.texels[p.atlas.index[cell] as usize];
            let gt_n = glam::Vec3::new(
                truth.normals[0][cell],
                truth.normals[1][cell],
                truth.normals[2][cell],
            );
            assert!(texel.normal.dot(gt_n) > 1.0 - 1e-5);
        }
    }
}

#[test]
fn synth_is_deterministic_and_noise_is_multiplicative() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let c = tempfile::tempdir().unwrap();
    let mut options = tiny_options();
    write_scan(&options, a.path());
    write_scan(&options, b.path());
    options.noise = 0.02;
    write_scan(&options, c.path());
    let scan = Scan::load(a.path(), ScanLoadOptions::default()).unwrap();
    let file = &scan.images[0].name;
    let (pa, pb, pc) = (
        read_exr_rgb(&a.path().join(file)).unwrap(),
        read_exr_rgb(&b.path().join(file)).unwrap(),
        read_exr_rgb(&c.path().join(file)).unwrap(),
    );
    assert_eq!(pa.rgb, pb.rgb);
    let ratios: Vec<f64> = pa
        .rgb
        .iter()
        .zip(&pc.rgb)
        .flat_map(|(x, y)| {
            (0..3)
                .filter(move |&k| x[k] > 1e-4)
                .map(move |k| (y[k] / x[k]) as f64)
        })
        .collect();
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    let sd = (ratios.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / ratios.len() as f64).sqrt();
    assert!(
        ratios.len() > 500 && (mean - 1.0).abs() < 0.005 && (sd - 0.02).abs() < 0.004,
        "mean {mean} sd {sd}"
    );
}

/// Default image and atlas sizes, fewer views (a quarter of the default scan's photographs).
fn test_scene(scene: SceneKind) -> SynthOptions {
    SynthOptions {
        scene,
        views: 12,
        ..SynthOptions::default()
    }
}

#[test]
fn atlas_of_the_bumpy_and_lumpy_scenes_has_no_cracks() {
    for scene in [SceneKind::Bumpy, SceneKind::Lumpy] {
        let dir = tempfile::tempdir().unwrap();
        write_scan(
            &SynthOptions {
                scene,
                views: 2,
                lights_per_view: 1,
                width: 64,
                height: 48,
                ..SynthOptions::default()
            },
            dir.path(),
        );
        let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
        let atlas = lumifit::model::atlas::Atlas::build(&scan.mesh, 256, 256, Default::default());
        // The latitude-longitude atlas fills the square; the gaps between pole-fan
        // triangles and the seam at u = 0/1 are closed by border texels.
        assert_eq!(atlas.texels.len(), 256 * 256, "{scene:?}");
        assert!(atlas.border_texels() > 0);
        let strict = lumifit::model::atlas::Atlas::build(
            &scan.mesh,
            256,
            256,
            lumifit::model::atlas::AtlasOptions { border_reach: 0.0 },
        );
        assert!(
            strict.texels.len() < atlas.texels.len(),
            "{scene:?}: the border rule does work here"
        );
    }
}

#[test]
fn resampling_matches_the_ground_truth_on_the_bumpy_scene() {
    let dir = tempfile::tempdir().unwrap();
    write_scan(&test_scene(SceneKind::Bumpy), dir.path());
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    let p = common::prepare_cpu(&scan);
    let truth = GroundTruth::load(&dir.path().join("ground_truth")).unwrap();
    let acc = resampling_accuracy(&scan, &p.atlas, &p.lumitexels, &truth, &p.bvh);
    println!(
        "clean: {} samples, median {:.4}%, p99 {:.4}%; at silhouettes/shadow edges: {} samples, median {:.4}%, p99 {:.4}%",
        acc.clean.count,
        100.0 * acc.clean.median,
        100.0 * acc.clean.p99,
        acc.edge.count,
        100.0 * acc.edge.median,
        100.0 * acc.edge.p99
    );
    assert!(acc.clean.count > 200_000, "enough samples to judge");
    assert!(
        acc.edge.count < acc.clean.count / 10,
        "edges are the exception"
    );
    assert!(acc.clean.median < 0.005, "median {}", acc.clean.median);
    assert!(acc.clean.p99 < 0.05, "p99 {}", acc.clean.p99);
}

#[test]
fn shadow_and_occlusion_decisions_agree_with_the_renderer_on_the_torus() {
    let dir = tempfile::tempdir().unwrap();
    write_scan(&test_scene(SceneKind::Torus), dir.path());
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    let p = common::prepare_cpu(&scan);
    let truth = GroundTruth::load(&dir.path().join("ground_truth")).unwrap();
    let a = visibility_agreement(
        &scan,
        &p.atlas,
        &p.bvh,
        &VisibilityOptions::default(),
        &truth.layout,
    );
    println!("{a:?}; agreement {:.4}%", 100.0 * a.share());
    // The scene really self-shadows and self-occludes.
    assert!(a.occluded as f64 > 0.05 * a.pairs as f64, "{a:?}");
    assert!(a.shadowed as f64 > 0.02 * a.pairs as f64, "{a:?}");
    assert!(a.share() >= 0.995, "{a:?}");
}
