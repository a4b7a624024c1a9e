//! Cameras from other tools: COLMAP models written by COLMAP's own library (pycolmap 4.2.1,
//! `scripts/colmap_from_scan.py`, committed under tests/data/colmap), Metashape XML written
//! here and by `scripts/metashape_from_scan.py` (committed under tests/data/metashape) in
//! its documented layout, and every bad input named with its file and problem.

mod common;

use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3};
use lumifit::io::colmap::import_colmap;
use lumifit::io::import::{import_cameras, ImportedCamera, Similarity};
use lumifit::io::metashape::{import_metashape, MetashapeFrame};
use lumifit::io::scan::{CameraFile, Scan, ScanFile};
use lumifit::model::camera::{Distortion, Pose};

fn data(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(path)
}

/// Largest relative difference of two cameras' numbers (intrinsics, pose, lens), each
/// relative to the larger magnitude of its kind (a rotation entry of 1e-17 is compared
/// at the scale of the rotation).
fn camera_difference(a: &CameraFile, b: &CameraFile) -> f64 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let rel = |x: f64, y: f64, scale: f64| (x - y).abs() / scale.max(1e-300);
    let f = a.fx.abs().max(a.fy.abs());
    let mut worst = [
        rel(a.fx, b.fx, f),
        rel(a.fy, b.fy, f),
        rel(a.cx, b.cx, f),
        rel(a.cy, b.cy, f),
    ]
    .into_iter()
    .fold(0.0, f64::max);
    let t = (0..3)
        .map(|i| a.world_to_camera[i][3].abs())
        .fold(0.0, f64::max);
    for i in 0..3 {
        for j in 0..3 {
            worst = worst.max(rel(a.world_to_camera[i][j], b.world_to_camera[i][j], 1.0));
        }
        worst = worst.max(rel(a.world_to_camera[i][3], b.world_to_camera[i][3], t));
    }
    let (la, lb) = (a.lens(), b.lens());
    for (x, y) in [
        (la.k1, lb.k1),
        (la.k2, lb.k2),
        (la.p1, lb.p1),
        (la.p2, lb.p2),
        (la.k3, lb.k3),
    ] {
        worst = worst.max(rel(x, y, la.k1.abs().max(1e-3)));
    }
    worst
}

/// Every image entry of the scan in `dir` has the camera `truth` gave its file, within
/// `tolerance` relative.
fn assert_true_cameras(dir: &Path, truth: &ScanFile, tolerance: f64, label: &str) -> ScanFile {
    let file: ScanFile =
        serde_json::from_str(&std::fs::read_to_string(dir.join("scan.json")).unwrap()).unwrap();
    for img in &file.images {
        let old = &truth
            .images
            .iter()
            .find(|i| i.file == img.file)
            .unwrap()
            .camera;
        let diff = camera_difference(&file.cameras[&img.camera], &truth.cameras[old]);
        assert!(
            diff < tolerance,
            "{label} {}: differs by {diff:.2e} relative",
            img.file
        );
    }
    file
}

fn truth_of(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap()
}

#[test]
fn every_colmap_camera_model_reads_from_text_and_binary() {
    let truth = truth_of(&data("colmap/models"));
    for kind in ["txt", "bin"] {
        let cams = import_colmap(&data("colmap/models").join(kind)).unwrap();
        assert_eq!(cams.len(), 6, "{kind}");
        for c in &cams {
            let t = &truth[&c.name];
            let p: Vec<f64> = t["params"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let model = t["model"].as_str().unwrap();
            let (fx, fy, cx, cy, d) = match model {
                "SIMPLE_PINHOLE" => (p[0], p[0], p[1], p[2], Distortion::default()),
                "PINHOLE" => (p[0], p[1], p[2], p[3], Distortion::default()),
                "SIMPLE_RADIAL" => (
                    p[0],
                    p[0],
                    p[1],
                    p[2],
                    Distortion {
                        k1: p[3],
                        ..Default::default()
                    },
                ),
                "RADIAL" => (
                    p[0],
                    p[0],
                    p[1],
                    p[2],
                    Distortion {
                        k1: p[3],
                        k2: p[4],
                        ..Default::default()
                    },
                ),
                "OPENCV" => (
                    p[0],
                    p[1],
                    p[2],
                    p[3],
                    Distortion {
                        k1: p[4],
                        k2: p[5],
                        p1: p[6],
                        p2: p[7],
                        k3: 0.0,
                    },
                ),
                "FULL_OPENCV" => (
                    p[0],
                    p[1],
                    p[2],
                    p[3],
                    Distortion {
                        k1: p[4],
                        k2: p[5],
                        p1: p[6],
                        p2: p[7],
                        k3: p[8],
                    },
                ),
                m => panic!("unexpected model {m}"),
            };
            let rows: Vec<Vec<f64>> = serde_json::from_value(t["world_to_camera"].clone()).unwrap();
            let mut w2c = [[0.0; 4]; 4];
            for i in 0..4 {
                for j in 0..4 {
                    w2c[i][j] = rows[i][j];
                }
            }
            let want = CameraFile {
                width: 320,
                height: 240,
                fx,
                fy,
                cx,
                cy,
                world_to_camera: w2c,
                distortion: (!d.is_zero()).then(|| lumifit::io::scan::DistortionFile::opencv(&d)),
            };
            let diff = camera_difference(&c.camera, &want);
            assert!(
                diff < 1e-9,
                "{kind} {model}: differs by {diff:.2e} relative"
            );
        }
    }
}

#[test]
fn unsupported_colmap_models_are_refused_by_name() {
    for kind in ["txt", "bin"] {
        let dir = data("colmap/models/fisheye").join(kind);
        let e = import_colmap(&dir).unwrap_err().to_string();
        assert!(e.contains("OPENCV_FISHEYE is not supported"), "{e}");
        assert!(e.contains(&dir.display().to_string()), "{e}");
    }
}

/// A tiny synthetic scan whose cameras are then spoiled (moved, lens dropped), so that
/// only an import can give back the truth.
fn spoiled_scan(dir: &Path, lens: &Distortion) -> ScanFile {
    lumifit::lab::synth::generate_with_lens(&common::tiny_options(), lens, dir, |_, _| {}).unwrap();
    let file: ScanFile =
        serde_json::from_str(&std::fs::read_to_string(dir.join("scan.json")).unwrap()).unwrap();
    common::edit_json(dir, |v| {
        for (_, c) in v["cameras"].as_object_mut().unwrap() {
            c["world_to_camera"][0][3] =
                serde_json::json!(c["world_to_camera"][0][3].as_f64().unwrap() + 0.3);
            c.as_object_mut().unwrap().remove("distortion");
        }
        v["note"] = serde_json::json!("a field lumifit does not know, kept");
    });
    file
}

/// The synth lens the committed `scan_lens` fixture was written from.
fn fixture_lens() -> Distortion {
    Distortion {
        k1: -0.1,
        k2: 0.01,
        p1: 0.0008,
        p2: -0.0005,
        k3: 0.0,
    }
}

#[test]
fn colmap_import_gives_back_the_true_cameras_with_and_without_a_lens() {
    for (fixture, lens) in [
        ("colmap/scan", Distortion::default()),
        ("colmap/scan_lens", fixture_lens()),
    ] {
        for kind in ["txt", "bin"] {
            let dir = tempfile::tempdir().unwrap();
            let truth = spoiled_scan(dir.path(), &lens);
            let before = std::fs::read_to_string(dir.path().join("scan.json")).unwrap();
            let cams = import_colmap(&data(fixture).join(kind)).unwrap();
            let report = import_cameras(dir.path(), &data(fixture), &cams, None).unwrap();
            assert_eq!(report.matched.len(), truth.images.len(), "{fixture} {kind}");
            assert!(report.unmatched_scan.is_empty() && report.unmatched_model.is_empty());
            assert_eq!(std::fs::read_to_string(&report.backup).unwrap(), before);
            let after: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(dir.path().join("scan.json")).unwrap(),
            )
            .unwrap();
            assert_eq!(after["note"], "a field lumifit does not know, kept");
            assert_true_cameras(dir.path(), &truth, 1e-6, &format!("{fixture} {kind}"));
            Scan::load(dir.path(), Default::default()).unwrap();
        }
    }
}

#[test]
fn an_imported_scan_resamples_as_the_true_one() {
    let lens = fixture_lens();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    lumifit::lab::synth::generate_with_lens(&common::tiny_options(), &lens, a.path(), |_, _| {})
        .unwrap();
    spoiled_scan(b.path(), &lens);
    let cams = import_colmap(&data("colmap/scan_lens/bin")).unwrap();
    import_cameras(b.path(), &data("colmap/scan_lens"), &cams, None).unwrap();
    let (sa, sb) = (
        Scan::load(a.path(), Default::default()).unwrap(),
        Scan::load(b.path(), Default::default()).unwrap(),
    );
    let (pa, pb) = (common::prepare_cpu(&sa), common::prepare_cpu(&sb));
    assert_eq!(pa.lumitexels.sample_count(), pb.lumitexels.sample_count());
    let worst = pa
        .lumitexels
        .r
        .iter()
        .zip(&pb.lumitexels.r)
        .flat_map(|(x, y)| (0..3).map(move |c| (x[c] - y[c]).abs() / x[c].abs().max(1e-3)))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "samples differ by {worst} relative");
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn malformed_colmap_models_name_the_file_and_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let images = "1 1 0 0 0 0 0 4 1 a.png\n\n";
    let cases = [
        (
            "1 PINHOLE 320 240 400 400 160\n",
            "camera model PINHOLE has 4 parameters, found 3",
        ),
        (
            "1 KANNALA 320 240 1 2 3\n",
            "line 1: unknown camera model \"KANNALA\"",
        ),
        (
            "1 PINHOLE 320 x 400 400 160 120\n",
            "line 1: height \"x\" is not a number",
        ),
        (
            "# only a comment\n1 PINHOLE\n",
            "line 2: expected CAMERA_ID MODEL WIDTH HEIGHT",
        ),
    ];
    for (cameras, want) in cases {
        let path = write(d, "cameras.txt", cameras);
        write(d, "images.txt", images);
        let e = import_colmap(d).unwrap_err().to_string();
        assert!(
            e.contains(want) && e.contains(&path.display().to_string()),
            "{e}"
        );
    }
    write(d, "cameras.txt", "2 PINHOLE 320 240 400 400 160 120\n");
    let e = import_colmap(d).unwrap_err().to_string();
    assert!(
        e.contains("refers to camera 1, which") && e.contains("images.txt"),
        "{e}"
    );
    write(d, "cameras.txt", "1 PINHOLE 320 240 400 400 160 120\n");
    write(d, "images.txt", "1 1 0 0 0 0 0 4 1\n");
    let e = import_colmap(d).unwrap_err().to_string();
    assert!(e.contains("line 1: expected IMAGE_ID QW"), "{e}");
    // Binary: a truncated file and an unknown model id.
    let bin = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(data("colmap/models/bin/cameras.bin")).unwrap();
    std::fs::copy(
        data("colmap/models/bin/images.bin"),
        bin.path().join("images.bin"),
    )
    .unwrap();
    std::fs::write(bin.path().join("cameras.bin"), &bytes[..bytes.len() - 5]).unwrap();
    let e = import_colmap(bin.path()).unwrap_err().to_string();
    assert!(e.contains("cameras.bin") && e.contains("truncated"), "{e}");
    bytes[12..16].copy_from_slice(&99i32.to_le_bytes());
    std::fs::write(bin.path().join("cameras.bin"), &bytes).unwrap();
    let e = import_colmap(bin.path()).unwrap_err().to_string();
    assert!(e.contains("unknown camera model id 99"), "{e}");
    let empty = tempfile::tempdir().unwrap();
    let e = import_colmap(empty.path()).unwrap_err().to_string();
    assert!(e.contains("neither cameras.txt nor cameras.bin"), "{e}");
}

#[test]
fn unmatched_photographs_are_listed_and_no_match_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let truth = spoiled_scan(dir.path(), &Distortion::default());
    let mut cams = import_colmap(&data("colmap/scan/txt")).unwrap();
    let first = truth.images[0].file.clone();
    cams.retain(|c| lumifit::io::import::stem(&c.name) != lumifit::io::import::stem(&first));
    let mut extra = cams[0].clone();
    extra.name = "not_in_the_scan.jpg".into();
    cams.push(extra);
    let report = import_cameras(dir.path(), Path::new("model"), &cams, None).unwrap();
    assert_eq!(report.unmatched_scan, vec![first]);
    assert_eq!(
        report.unmatched_model,
        vec!["not_in_the_scan.jpg".to_string()]
    );
    // The unmatched entry keeps its (spoiled) camera; the scan still loads.
    Scan::load(dir.path(), Default::default()).unwrap();

    let other: Vec<ImportedCamera> = cams
        .iter()
        .map(|c| ImportedCamera {
            name: format!("x_{}", c.name),
            camera: c.camera.clone(),
        })
        .collect();
    let e = import_cameras(dir.path(), Path::new("model.xml"), &other, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("model.xml") && e.contains("matches an image entry"),
        "{e}"
    );
    let mut twice = cams.clone();
    twice.push(ImportedCamera {
        name: format!("sub/{}", cams[0].name),
        camera: cams[0].camera.clone(),
    });
    let e = import_cameras(dir.path(), Path::new("model"), &twice, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("same file stem"), "{e}");
    // An imported camera of the wrong size is caught by the loader before anything is
    // replaced.
    let mut wrong = cams.clone();
    for c in &mut wrong {
        c.camera.width += 1;
    }
    let before = std::fs::read_to_string(dir.path().join("scan.json")).unwrap();
    let e = import_cameras(dir.path(), Path::new("model"), &wrong, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("would not load"), "{e}");
    assert_eq!(
        std::fs::read_to_string(dir.path().join("scan.json")).unwrap(),
        before
    );
}

#[test]
fn align_carries_a_model_frame_onto_the_mesh_by_marker_points() {
    let dir = tempfile::tempdir().unwrap();
    let truth = spoiled_scan(dir.path(), &Distortion::default());
    // The model's frame: the mesh's scaled by 2.5, turned and moved (mesh = s R model + t).
    let rotation = DMat3::from_axis_angle(DVec3::new(0.3, -0.5, 0.8).normalize(), 0.7);
    let sim = Similarity {
        scale: 0.4,
        rotation,
        translation: DVec3::new(0.2, -1.0, 3.0),
    };
    let cams: Vec<ImportedCamera> = truth
        .images
        .iter()
        .map(|img| {
            let c = &truth.cameras[&img.camera];
            let p = Pose::from_rows(&c.world_to_camera);
            // x_cam = R (s R_s x_model + t_s) + t; scaled by 1/s it projects the same.
            let model = Pose {
                rotation: p.rotation * sim.rotation,
                translation: (p.rotation * sim.translation + p.translation) / sim.scale,
            };
            ImportedCamera {
                name: format!("{}.jpg", lumifit::io::import::stem(&img.file)),
                camera: CameraFile {
                    world_to_camera: model.to_rows(),
                    ..c.clone()
                },
            }
        })
        .collect();
    let mesh_points = [
        DVec3::new(0.1, 0.2, 0.3),
        DVec3::new(-0.4, 0.1, 0.0),
        DVec3::new(0.3, -0.5, 0.2),
        DVec3::new(0.0, 0.4, -0.6),
    ];
    let inverse = |m: DVec3| sim.rotation.transpose() * ((m - sim.translation) / sim.scale);
    let markers = serde_json::json!({"markers": mesh_points.iter().enumerate().map(|(i, m)| {
        let q = inverse(*m);
        serde_json::json!({"name": format!("m{i}"), "model": [q.x, q.y, q.z], "mesh": [m.x, m.y, m.z]})
    }).collect::<Vec<_>>()});
    let markers_path = write(dir.path(), "markers.json", &markers.to_string());
    let (fitted, residuals) = lumifit::io::import::read_alignment(&markers_path).unwrap();
    assert!((fitted.scale - sim.scale).abs() < 1e-12, "{fitted:?}");
    assert!(residuals.iter().all(|(_, r)| *r < 1e-12), "{residuals:?}");
    import_cameras(dir.path(), Path::new("model"), &cams, Some(&fitted)).unwrap();
    assert_true_cameras(dir.path(), &truth, 1e-9, "aligned");
    let collinear = serde_json::json!({"markers": [
        {"model": [0, 0, 0], "mesh": [0, 0, 0]},
        {"model": [1, 0, 0], "mesh": [1, 0, 0]},
        {"model": [2, 0, 0], "mesh": [2, 0, 0]}]});
    let path = write(dir.path(), "bad.json", &collinear.to_string());
    let e = lumifit::io::import::read_alignment(&path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.json") && e.contains("on one line"), "{e}");
}

/// Metashape's XML for the scan's true cameras, in its documented conventions: camera
/// transforms camera-to-chunk, a chunk transform to the world (here a similarity), the
/// principal point as an offset from the image centre, f = fy and b1 = fx - fy, and
/// Metashape's P1/P2 the OpenCV p2/p1.
fn metashape_xml(truth: &ScanFile, chunk: &Similarity, extra: &str) -> String {
    let mut sensors = String::new();
    let mut cameras = String::new();
    for (s, (id, c)) in truth.cameras.iter().enumerate() {
        let d = c.lens();
        sensors += &format!(
            r#"      <sensor id="{s}" label="{id}" type="frame">
        <resolution width="{w}" height="{h}"/>
        <property name="fixed" value="false"/>
        <calibration type="frame" class="initial"><resolution width="{w}" height="{h}"/><f>1</f></calibration>
        <calibration type="frame" class="adjusted">
          <resolution width="{w}" height="{h}"/>
          <f>{f}</f><cx>{cx}</cx><cy>{cy}</cy><b1>{b1}</b1>
          <k1>{k1}</k1><k2>{k2}</k2><k3>{k3}</k3><p1>{mp1}</p1><p2>{mp2}</p2>{extra}
        </calibration>
      </sensor>
"#,
            w = c.width,
            h = c.height,
            f = c.fy,
            cx = c.cx - 0.5 * c.width as f64,
            cy = c.cy - 0.5 * c.height as f64,
            b1 = c.fx - c.fy,
            k1 = d.k1,
            k2 = d.k2,
            k3 = d.k3,
            mp1 = d.p2,
            mp2 = d.p1,
        );
        for img in truth.images.iter().filter(|i| &i.camera == id) {
            let p = Pose::from_rows(&c.world_to_camera);
            // camera-to-world, then into the chunk: chunk = chunk_T⁻¹(world).
            let r_c2w = p.rotation.transpose();
            let centre = p.centre();
            let r = chunk.rotation.transpose() * r_c2w;
            let t = chunk.rotation.transpose() * (centre - chunk.translation) / chunk.scale;
            let m = [
                r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x, r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y,
                r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z, 0.0, 0.0, 0.0, 1.0,
            ];
            let stem = lumifit::io::import::stem(&img.file);
            cameras += &format!(
                "      <camera id=\"{}\" sensor_id=\"{s}\" component_id=\"0\" label=\"{stem}\">\n        <transform>{}</transform>\n      </camera>\n",
                cameras.len(),
                m.iter().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(" ")
            );
        }
    }
    let r = chunk.rotation;
    let rot = [
        r.x_axis.x, r.y_axis.x, r.z_axis.x, r.x_axis.y, r.y_axis.y, r.z_axis.y, r.x_axis.z,
        r.y_axis.z, r.z_axis.z,
    ];
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<document version="1.5.0">
  <chunk label="Chunk 1" enabled="true">
    <sensors next_id="{n}">
{sensors}    </sensors>
    <components next_id="1" active_id="0">
      <component id="0" label="Component 1"/>
    </components>
    <cameras next_id="99" next_group_id="0">
{cameras}      <camera id="98" sensor_id="0" component_id="0" label="never_aligned"/>
    </cameras>
    <transform>
      <rotation locked="true">{rot}</rotation>
      <translation locked="true">{tx:e} {ty:e} {tz:e}</translation>
      <scale locked="true">{s:e}</scale>
    </transform>
  </chunk>
</document>
"#,
        n = truth.cameras.len(),
        rot = rot
            .iter()
            .map(|v| format!("{v:e}"))
            .collect::<Vec<_>>()
            .join(" "),
        tx = chunk.translation.x,
        ty = chunk.translation.y,
        tz = chunk.translation.z,
        s = chunk.scale,
    )
}

fn chunk_transform() -> Similarity {
    Similarity {
        scale: 1.7,
        rotation: DMat3::from_axis_angle(DVec3::new(-0.2, 0.9, 0.4).normalize(), 1.1),
        translation: DVec3::new(10.0, -3.0, 0.5),
    }
}

#[test]
fn metashape_import_gives_back_the_true_cameras() {
    for lens in [
        Distortion::default(),
        fixture_lens(),
        Distortion {
            k3: 0.004,
            ..fixture_lens()
        },
    ] {
        let dir = tempfile::tempdir().unwrap();
        let truth = spoiled_scan(dir.path(), &lens);
        let xml = write(
            dir.path(),
            "cameras.xml",
            &metashape_xml(&truth, &chunk_transform(), ""),
        );
        let read = import_metashape(&xml, MetashapeFrame::World).unwrap();
        assert_eq!(read.unaligned, vec!["never_aligned".to_string()]);
        let report = import_cameras(dir.path(), &xml, &read.cameras, None).unwrap();
        assert_eq!(report.matched.len(), truth.images.len());
        assert_true_cameras(dir.path(), &truth, 1e-6, &format!("{lens:?}"));
    }
}

#[test]
fn metashape_inputs_it_cannot_represent_or_parse_are_refused_by_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let truth = spoiled_scan(dir.path(), &Distortion::default());
    let xml = write(
        dir.path(),
        "k4.xml",
        &metashape_xml(&truth, &chunk_transform(), "<k4>0.001</k4>"),
    );
    let e = import_metashape(&xml, MetashapeFrame::World)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("k4.xml") && e.contains("k4 = 0.001 cannot be written"),
        "{e}"
    );
    let xml = write(
        dir.path(),
        "b2.xml",
        &metashape_xml(&truth, &chunk_transform(), "<b2>0.5</b2>"),
    );
    let e = import_metashape(&xml, MetashapeFrame::World)
        .unwrap_err()
        .to_string();
    assert!(e.contains("b2 = 0.5"), "{e}");
    // k4 = 0 is the pinhole-compatible default Metashape writes: accepted.
    let xml = write(
        dir.path(),
        "k4zero.xml",
        &metashape_xml(&truth, &chunk_transform(), "<k4>0</k4>"),
    );
    import_metashape(&xml, MetashapeFrame::World).unwrap();
    let good = metashape_xml(&truth, &chunk_transform(), "");
    let broken = good.replacen("</sensors>", "</sensor>", 1);
    let xml = write(dir.path(), "broken.xml", &broken);
    let e = import_metashape(&xml, MetashapeFrame::World)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("broken.xml") && e.contains("line") && e.contains("closes <sensors>"),
        "{e}"
    );
    let xml = write(
        dir.path(),
        "sensor.xml",
        &good.replace("sensor_id=\"0\"", "sensor_id=\"7\""),
    );
    let e = import_metashape(&xml, MetashapeFrame::World)
        .unwrap_err()
        .to_string();
    assert!(e.contains("refers to sensor \"7\""), "{e}");
    let xml = write(
        dir.path(),
        "fisheye.xml",
        &good.replace("type=\"frame\">", "type=\"fisheye\">"),
    );
    let e = import_metashape(&xml, MetashapeFrame::World)
        .unwrap_err()
        .to_string();
    assert!(e.contains("only frame cameras"), "{e}");
    let xml = write(dir.path(), "other.xml", "<document><nothing/></document>");
    let e = import_metashape(&xml, MetashapeFrame::World)
        .unwrap_err()
        .to_string();
    assert!(e.contains("has no <chunk>"), "{e}");
}

/// An export written by `scripts/metashape_from_scan.py` (plain Python, not this file's
/// writer) from the `scan_lens` fixture's scan, its cameras in a chunk that a similarity of
/// scale 1.7 takes to the mesh: `python3 scripts/metashape_from_scan.py SCAN
/// tests/data/metashape/scan_lens_similarity.xml --chunk similarity`, SCAN from `lumifit
/// synth` with `common::tiny_options()` and the fixture lens. Read in the world frame the
/// cameras are the truth; in the chunk's frame they are not.
#[test]
fn a_metashape_export_from_the_python_writer_gives_back_the_true_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let truth = spoiled_scan(dir.path(), &fixture_lens());
    let xml = data("metashape/scan_lens_similarity.xml");
    let read = import_metashape(&xml, MetashapeFrame::World).unwrap();
    assert_eq!(read.unaligned, vec!["never_aligned".to_string()]);
    let report = import_cameras(dir.path(), &xml, &read.cameras, None).unwrap();
    assert_eq!(report.matched.len(), truth.images.len());
    assert_true_cameras(dir.path(), &truth, 1e-6, "world frame");
    let local = import_metashape(&xml, MetashapeFrame::Chunk).unwrap();
    for c in &local.cameras {
        let img = truth
            .images
            .iter()
            .find(|i| lumifit::io::import::stem(&i.file) == c.name)
            .unwrap();
        let diff = camera_difference(&c.camera, &truth.cameras[&img.camera]);
        assert!(diff > 0.1, "{}: chunk frame within {diff:.2e}", c.name);
    }
}
