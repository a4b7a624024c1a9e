//! Lens distortion (SPEC section 1, OpenCV's model): the projection written out as the
//! SPEC states it, its inverse, and the scan loader refusing what it cannot apply.

mod common;

use glam::{DVec2, Vec2, Vec3};
use lumifit::io::scan::{camera_from_file, CameraFile, DistortionFile, Scan};
use lumifit::model::camera::Distortion;

fn lens() -> Distortion {
    Distortion {
        k1: -0.1,
        k2: 0.02,
        p1: 0.001,
        p2: -0.0015,
        k3: -0.003,
    }
}

fn camera(d: Option<Distortion>) -> CameraFile {
    CameraFile {
        width: 320,
        height: 240,
        fx: 400.0,
        fy: 380.0,
        cx: 161.0,
        cy: 118.5,
        world_to_camera: [
            [1., 0., 0., 0.1],
            [0., 1., 0., -0.05],
            [0., 0., 1., 2.5],
            [0., 0., 0., 1.],
        ],
        distortion: d.map(|d| DistortionFile::opencv(&d)),
    }
}

/// The SPEC's formula, term by term, independently of the crate's.
fn spec_pixel(c: &CameraFile, d: &Distortion, p: [f64; 3]) -> DVec2 {
    let m = &c.world_to_camera;
    let q: Vec<f64> = (0..3)
        .map(|i| m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3])
        .collect();
    let (a, b) = (q[0] / q[2], q[1] / q[2]);
    let r2 = a * a + b * b;
    let s = 1.0 + d.k1 * r2 + d.k2 * r2 * r2 + d.k3 * r2 * r2 * r2;
    let a2 = a * s + 2.0 * d.p1 * a * b + d.p2 * (r2 + 2.0 * a * a);
    let b2 = b * s + d.p1 * (r2 + 2.0 * b * b) + 2.0 * d.p2 * a * b;
    DVec2::new(c.fx * a2 + c.cx, c.fy * b2 + c.cy)
}

#[test]
fn projection_follows_the_spec_formula_and_unprojection_inverts_it() {
    let d = lens();
    let file = camera(Some(d));
    let cam = camera_from_file("c", &file).unwrap();
    assert!(cam.lens.is_some());
    let mut worst_px = 0.0f64;
    let mut worst_ray = 0.0f32;
    for i in 0..11 {
        for j in 0..11 {
            // Points across the whole field, up to the corners.
            let p = [-0.95 + 0.19 * i as f64, -0.7 + 0.14 * j as f64, 0.0];
            let want = spec_pixel(&file, &d, p);
            let got = cam
                .project(Vec3::new(p[0] as f32, p[1] as f32, 0.0))
                .unwrap();
            worst_px = worst_px.max((got.as_dvec2() - want).length());
            // The ray through that pixel passes through the point.
            let dir = cam.ray_direction(got);
            let to_p = (Vec3::new(p[0] as f32, p[1] as f32, 0.0) - cam.centre).normalize();
            worst_ray = worst_ray.max(dir.cross(to_p).length());
        }
    }
    // f32 camera-frame coordinates: a few 1e-5 px.
    assert!(
        worst_px < 2e-4,
        "projection differs from the SPEC by {worst_px} px"
    );
    assert!(worst_ray < 2e-6, "unprojected rays miss by {worst_ray} rad");
}

#[test]
fn undistort_inverts_distort_to_f64_precision_and_a_zero_lens_is_the_identity() {
    let d = lens();
    let mut worst = 0.0f64;
    for i in 0..41 {
        for j in 0..41 {
            let a = DVec2::new(-0.6 + 0.03 * i as f64, -0.45 + 0.0225 * j as f64);
            worst = worst.max((d.undistort(d.distort(a)) - a).length());
        }
    }
    assert!(worst < 1e-12, "round trip error {worst}");
    let zero = Distortion::default();
    let a = DVec2::new(0.123456789, -0.3);
    assert_eq!(zero.undistort(a), a);
    assert_eq!(zero.distort(a), a);
    // A zero lens leaves a camera a pinhole, bit for bit.
    let pinhole = camera_from_file("c", &camera(None)).unwrap();
    let zeroed = camera_from_file("c", &camera(Some(zero))).unwrap();
    assert!(zeroed.lens.is_none());
    let p = Vec3::new(0.3, -0.2, 0.1);
    assert_eq!(pinhole.project(p), zeroed.project(p));
    assert_eq!(
        pinhole.ray_direction(Vec2::new(10.5, 7.25)),
        zeroed.ray_direction(Vec2::new(10.5, 7.25))
    );
}

#[test]
fn points_beyond_the_lens_field_do_not_fold_into_the_image() {
    // A strong barrel lens: r s(r) peaks at r = 1/sqrt(3 * 0.5) = 0.816.
    let d = Distortion {
        k1: -0.5,
        ..Default::default()
    };
    let mut file = camera(Some(d));
    file.fx = 900.0;
    file.fy = 900.0;
    let cam = camera_from_file("c", &file).unwrap();
    // Far off axis (r = 1.35, 53° off axis): the polynomial alone would put it inside the
    // image (s = 0.089), but no ray of the image goes there.
    let pc = Vec3::new(1.35, 0.0, 1.0);
    let naive = file.fx * d.distort(DVec2::new(1.35, 0.0)).x + file.cx;
    assert!((0.0..320.0).contains(&naive), "{naive}");
    assert!(!cam.inside(cam.project_camera(pc)));
    // Within the field it projects as the formula says.
    let near = Vec3::new(0.1, 0.05, 1.0);
    let want = file.fx * d.distort(DVec2::new(0.1, 0.05)).x + file.cx;
    assert!((cam.project_camera(near).x as f64 - want).abs() < 1e-3);
}

fn write_scan_with(dir: &std::path::Path, distortion: serde_json::Value) -> std::path::PathBuf {
    common::write_scan(&common::tiny_options(), dir);
    common::edit_json(dir, |v| {
        for (_, c) in v["cameras"].as_object_mut().unwrap() {
            c["distortion"] = distortion.clone();
        }
    });
    dir.join("scan.json")
}

#[test]
fn the_loader_refuses_distortion_it_cannot_apply_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let json = write_scan_with(
        dir.path(),
        serde_json::json!({"model": "fisheye", "k1": 0.1}),
    );
    let e = Scan::load(dir.path(), Default::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains(&json.display().to_string()), "{e}");
    assert!(
        e.contains("distortion model \"fisheye\" is not supported"),
        "{e}"
    );

    write_scan_with(
        dir.path(),
        serde_json::json!({"model": "opencv", "k1": 0.1, "k4": 0.01}),
    );
    let e = Scan::load(dir.path(), Default::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown field `k4`"), "{e}");

    write_scan_with(
        dir.path(),
        serde_json::json!({"model": "opencv", "k1": -3.0}),
    );
    let e = Scan::load(dir.path(), Default::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("folds back inside the image"), "{e}");

    // Missing coefficients are 0.
    write_scan_with(
        dir.path(),
        serde_json::json!({"model": "opencv", "k1": -0.05}),
    );
    let scan = Scan::load(dir.path(), Default::default()).unwrap();
    let lens = scan.cameras[0].lens.unwrap().distortion;
    assert_eq!(
        lens,
        Distortion {
            k1: -0.05,
            ..Default::default()
        }
    );
}

#[test]
fn register_accepts_a_lens_it_now_models() {
    // Registration and light calibration apply the lens (tests/lens_calibration.rs); a
    // scan with one is registered like any other.
    let dir = tempfile::tempdir().unwrap();
    write_scan_with(
        dir.path(),
        serde_json::json!({"model": "opencv", "k1": -0.05}),
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lumifit"))
        .args([
            "register",
            dir.path().to_str().unwrap(),
            "--method",
            "gantry",
            "--dry-run",
            "--quiet",
        ])
        .env("XDG_RUNTIME_DIR", "/tmp")
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!e.contains("lens distortion"), "{e}");
    let file = camera(Some(lens()));
    assert!(lumifit::model::camera::Intrinsics::from_camera(&file)
        .lens
        .is_some());
    assert!(
        lumifit::model::camera::Intrinsics::from_camera(&camera(None))
            .lens
            .is_none()
    );
}
