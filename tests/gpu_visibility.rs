//! GPU visibility and resampling (depth and shadow maps) against the CPU reference (obvhs
//! ray casting), on lavapipe or a real GPU. Not skipped: without an adapter these tests
//! fail and say how to install one.

mod common;

use lumifit::backend::cpu::resample_image::CpuResampler;
use lumifit::backend::cpu::CpuBackend;
use lumifit::backend::gpu::device::GpuContext;
use lumifit::backend::gpu::resample_image::{GpuResampler, GpuVisibilityOptions, ACCEPTED};
use lumifit::backend::gpu::GpuBackend;
use lumifit::backend::Backend;
use lumifit::backend::Device;
use lumifit::fit::pipeline::prepare;
use lumifit::io::scan::{Scan, ScanLoadOptions};
use lumifit::lab::compare_visibility::{compare_visibility, print_comparison};
use lumifit::lab::synth::{SceneKind, SynthOptions};
use lumifit::model::atlas::{Atlas, AtlasOptions};
use lumifit::model::lumitexels::Lumitexels;
use lumifit::model::visibility::{Rejection, VisibilityPath};
use lumifit::stages::resample::ResampleOptions;
use std::sync::OnceLock;

fn gpu() -> &'static GpuBackend {
    static GPU: OnceLock<GpuBackend> = OnceLock::new();
    GPU.get_or_init(|| {
        let ctx = GpuContext::new(None).unwrap_or_else(|e| {
            panic!("GPU tests need a Vulkan adapter: {e}. On Debian: apt-get install mesa-vulkan-drivers (lavapipe)")
        });
        GpuBackend::new(ctx)
    })
}

/// GPU resampling on the context of [`gpu`], so the backend reads what it leaves there.
fn resampler() -> &'static GpuResampler {
    static RESAMPLER: OnceLock<GpuResampler> = OnceLock::new();
    RESAMPLER.get_or_init(|| GpuResampler::new(gpu().ctx.clone(), &GpuVisibilityOptions::default()))
}

/// A small self-shadowing scan: the torus, 6 photographs of 320x240, 64x64 atlas.
fn torus_scan(dir: &std::path::Path) -> Scan {
    torus_scan_with_atlas(dir, 64)
}

fn torus_scan_with_atlas(dir: &std::path::Path, atlas: u32) -> Scan {
    common::write_scan(&torus_options(atlas), dir);
    Scan::load(dir, ScanLoadOptions::default()).expect("synth scan loads")
}

fn torus_options(atlas: u32) -> SynthOptions {
    SynthOptions {
        scene: SceneKind::Torus,
        views: 3,
        lights: 4,
        lights_per_view: 2,
        width: 320,
        height: 240,
        atlas,
        spp: 1,
        noise: 0.0,
        seed: 3,
        camera_turn: 0.13,
        ..SynthOptions::default()
    }
}

fn atlas_of(scan: &Scan) -> Atlas {
    Atlas::build(
        &scan.mesh,
        scan.texture_size[0],
        scan.texture_size[1],
        AtlasOptions::default(),
    )
}

/// Decisions agree with the ray-cast reference (disagreements sit at shadow and occlusion
/// boundaries), and where both accept a sample its values agree within f32 rounding.
#[test]
fn gpu_visibility_agrees_with_the_ray_cast_reference_on_the_torus() {
    let dir = tempfile::tempdir().unwrap();
    assert_agrees_with_the_reference(&torus_scan(dir.path()));
}

/// The comparison of both visibility paths on `scan`, printed, and its bounds.
fn assert_agrees_with_the_reference(scan: &Scan) {
    let cmp = compare_visibility(
        scan,
        &gpu().ctx,
        &ResampleOptions::default(),
        &Default::default(),
    )
    .unwrap();
    print_comparison(&cmp, &mut std::io::stdout().lock()).unwrap();
    assert!(cmp.pairs > 20_000, "{} pairs", cmp.pairs);
    assert!(
        cmp.agreement() >= 0.99,
        "decisions agree on only {:.3}% of pairs",
        100.0 * cmp.agreement()
    );
    assert!(
        cmp.near_boundary_share() >= 0.9,
        "only {:.1}% of {} disagreements lie within two texels of a shadow or occlusion boundary",
        100.0 * cmp.near_boundary_share(),
        cmp.disagreements()
    );
    assert!(
        cmp.both_accepted > 3000,
        "{} common samples",
        cmp.both_accepted
    );
    // The same f32 arithmetic (bilinear weights, r = L d² / I): a few ulps at most.
    assert!(
        cmp.max_r_difference <= 1e-5,
        "r differs by {:.3e} (relative) at {}",
        cmp.max_r_difference,
        cmp.worst_r
    );
    assert!(
        cmp.max_cos_difference <= 1e-5,
        "cosines differ by {:.3e}",
        cmp.max_cos_difference
    );
    // The footprint's spread: the same formula in f32 (CPU) and f32 (shader).
    assert!(
        cmp.max_spread_difference <= 1e-4,
        "footprint spreads differ by {:.3e} (relative)",
        cmp.max_spread_difference
    );
}

/// Shadow acne check: a texel whose tangent plane supports the whole mesh (a convex part:
/// nothing can lie between it and a light above that plane) and that is lit head-on is
/// never rejected as shadowed.
#[test]
fn no_texel_on_a_convex_part_lit_head_on_is_shadowed() {
    let dir = tempfile::tempdir().unwrap();
    let scan = torus_scan(dir.path());
    let atlas = atlas_of(&scan);
    let diag = scan.mesh.bounds_diagonal();
    let convex: Vec<bool> = atlas
        .texels
        .iter()
        .map(|t| {
            scan.mesh
                .positions
                .iter()
                .all(|&v| (v - t.position).dot(t.normal) <= 1e-4 * diag)
        })
        .collect();
    let texels = atlas.texels.len();
    let mut codes = vec![0u8; texels * scan.images.len()];
    let options = ResampleOptions::default();
    let resampler = resampler();
    resampler
        .resample(
            &scan,
            &atlas,
            &options.visibility,
            &GpuVisibilityOptions::default(),
            |first, count, c| {
                for (t, row) in c.chunks(count).enumerate() {
                    for (k, &code) in row.iter().enumerate() {
                        codes[(first + k) * texels + t] = code;
                    }
                }
            },
            |_| {},
        )
        .unwrap();
    let (mut tested, mut shadowed, mut accepted) = (0, Vec::new(), 0);
    for (k, entry) in scan.images.iter().enumerate() {
        let light = &scan.lights[entry.light];
        for (t, texel) in atlas.texels.iter().enumerate() {
            let cos_i = (light.position - texel.position)
                .normalize()
                .dot(texel.normal);
            if !convex[t] || cos_i < 0.7 {
                continue;
            }
            let code = codes[k * texels + t];
            // Only pairs that reach the shadow test.
            if code <= Rejection::Occluded as u8 {
                continue;
            }
            tested += 1;
            accepted += (code == ACCEPTED) as usize;
            if code == Rejection::Shadowed as u8 {
                shadowed.push((t, k));
            }
        }
    }
    println!("{tested} convex pairs lit head-on reach the shadow test, {accepted} accepted");
    assert!(tested > 500, "only {tested} pairs tested");
    assert!(
        shadowed.is_empty(),
        "{} of {tested} convex texels lit head-on rejected as shadowed (shadow acne), e.g. (texel, image) {:?}",
        shadowed.len(),
        &shadowed[..shadowed.len().min(10)]
    );
}

fn assert_same_lumitexels(a: &Lumitexels, b: &Lumitexels, what: &str) {
    assert_eq!(a.offsets, b.offsets, "{what}: offsets differ");
    assert_eq!(a.image, b.image, "{what}: images differ");
    for s in 0..a.sample_count() {
        assert_eq!(a.r[s], b.r[s], "{what}: r of sample {s}");
        assert_eq!(a.cos_i[s], b.cos_i[s], "{what}: cos_i of sample {s}");
        assert_eq!(a.w_o[s], b.w_o[s], "{what}: w_o of sample {s}");
        assert_eq!(
            a.spread_of(s),
            b.spread_of(s),
            "{what}: spread of sample {s}"
        );
    }
}

/// Streaming: batches of one photograph and small write windows give exactly the
/// lumitexels of the default batches and windows.
#[test]
fn batches_and_windows_do_not_change_the_lumitexels() {
    let dir = tempfile::tempdir().unwrap();
    let scan = torus_scan_with_atlas(dir.path(), 128);
    let atlas = atlas_of(&scan);
    let options = ResampleOptions::default();
    let resampler = resampler();
    let run = |gpu_options: GpuVisibilityOptions| {
        resampler
            .resample(
                &scan,
                &atlas,
                &options.visibility,
                &gpu_options,
                |_, _, _| {},
                |_| {},
            )
            .unwrap()
            .lumitexels
    };
    let reference = run(GpuVisibilityOptions::default());
    assert!(
        reference.sample_count() > 3 * 4096,
        "{} samples",
        reference.sample_count()
    );
    let streamed = run(GpuVisibilityOptions {
        images_per_batch: 1,
        window_samples: Some(4096),
        // Pieces that end inside a window and inside a texel.
        read_back_samples: 1000,
        ..Default::default()
    });
    assert_same_lumitexels(
        &reference,
        &streamed,
        "one image per batch, 4096-sample windows read back in 1000-sample pieces",
    );
}

/// With the GPU backend, resampling runs on the GPU by default and the backend reads the
/// samples the GPU wrote (no upload): its texel errors on them match the CPU reference's
/// on the same lumitexels.
#[test]
fn the_gpu_backend_reads_the_samples_resampling_left_on_the_device() {
    let dir = tempfile::tempdir().unwrap();
    let scan = torus_scan(dir.path());
    let prepared = prepare(
        &scan,
        resampler(),
        &ResampleOptions::default(),
        &lumifit::progress::Quiet,
    )
    .unwrap();
    assert_eq!(prepared.visibility_path, VisibilityPath::Gpu);
    let lt = &prepared.lumitexels;
    let texels: Vec<u32> = (0..lt.texel_count() as u32).collect();
    let params =
        lumifit::lab::bench::perturbed(&lumifit::lab::synth::samples::peers_variants(1, 2));
    let ours = gpu().texel_errors(lt, &texels, &params);
    let reference = CpuBackend.texel_errors(lt, &texels, &params);
    let mut worst = (0, 0.0f64);
    for (i, (a, b)) in ours.iter().zip(&reference).enumerate() {
        let d = (a - b).abs() / b.abs().max(1e-12);
        if d > worst.1 {
            worst = (i, d);
        }
    }
    assert!(
        worst.1 < 1e-4,
        "texel_errors on GPU-resampled samples differ by {:.3e} (relative) at texel {}, candidate {}",
        worst.1,
        worst.0 / params.len(),
        worst.0 % params.len()
    );
    // The CPU path on request.
    let prepared = prepare(
        &scan,
        &CpuResampler,
        &ResampleOptions::default(),
        &lumifit::progress::Quiet,
    )
    .unwrap();
    assert_eq!(prepared.visibility_path, VisibilityPath::Cpu);
}

/// A light inside the object's bounding sphere cannot have a fitted shadow frustum: a
/// clear error naming scan.json, not a wrong answer.
#[test]
fn a_light_inside_the_bounds_is_an_error_naming_the_scan() {
    let dir = tempfile::tempdir().unwrap();
    torus_scan(dir.path());
    common::edit_json(dir.path(), |v| {
        for (_, light) in v["lights"].as_object_mut().unwrap() {
            light["position"] = serde_json::json!([0.0, 0.0, 0.0]);
        }
    });
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    let err = prepare(
        &scan,
        resampler(),
        &ResampleOptions::default(),
        &lumifit::progress::Quiet,
    )
    .err()
    .expect("an error");
    let msg = err.to_string();
    assert!(
        msg.contains("scan.json") && msg.contains("bounding sphere"),
        "{msg}"
    );
}

/// A GPU fit on GPU visibility, normal fitting included, uploads no sample from the host:
/// resampling leaves the samples and their directions on the device, and the member
/// uploads, the relit samples and the normal fit's samples are made there. The same fit
/// with those made on the host and uploaded (the CPU references) gives the same result.
#[test]
fn a_gpu_fit_on_gpu_visibility_uploads_no_samples_from_the_host() {
    use lumifit::fit::{fit_scan, FitOptions};
    let dir = tempfile::tempdir().unwrap();
    let options = SynthOptions {
        views: 8,
        width: 320,
        height: 240,
        atlas: 96,
        ..Default::default()
    };
    common::write_scan(&options, dir.path());
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    let backend = |on_device: bool| {
        let mut g = GpuBackend::new(GpuContext::new(None).expect("adapter (see gpu())"));
        g.samples_on_device = on_device;
        g
    };
    let (device, host) = (backend(true), backend(false));
    let on =
        |g: &'static GpuBackend| GpuResampler::new(g.ctx.clone(), &GpuVisibilityOptions::default());
    let (device, host): (&'static GpuBackend, &'static GpuBackend) =
        (Box::leak(Box::new(device)), Box::leak(Box::new(host)));
    let (device_resampler, host_resampler) = (on(device), on(host));
    let fit = FitOptions::default();
    assert!(fit.normal_fit, "normal fitting is part of the default fit");
    let (on_device, prepared) = fit_scan(
        &scan,
        Device {
            backend: device,
            resampler: &device_resampler,
        },
        &fit,
        0.0,
        &lumifit::progress::Quiet,
    )
    .unwrap();
    assert_eq!(prepared.visibility_path, VisibilityPath::Gpu);
    assert_eq!(
        device.host_sample_bytes(),
        0,
        "a GPU fit on GPU visibility uploaded samples from the host"
    );
    let (on_host, _) = fit_scan(
        &scan,
        Device {
            backend: host,
            resampler: &host_resampler,
        },
        &fit,
        0.0,
        &lumifit::progress::Quiet,
    )
    .unwrap();
    let uploaded = host.host_sample_bytes();
    println!(
        "host-made samples: {uploaded} bytes uploaded for {} samples",
        prepared.lumitexels.sample_count()
    );
    assert!(uploaded > 0, "the host path uploads what it makes");
    assert_eq!(on_device.materials.len(), on_host.materials.len());
    let e = lumifit::lab::compare::fit_difference(&on_host, &on_device, &prepared);
    println!(
        "device-made vs host-made samples: per-texel BRDF difference {:.4}%, assignment {:.4}",
        100.0 * e.overall,
        e.assignment_accuracy
    );
    assert!(
        e.overall <= 0.005,
        "fits differ by {:.3}%",
        100.0 * e.overall
    );
    assert!(e.assignment_accuracy >= 0.99);
}

/// The depth pass (`shaders/depth.wgsl`) against its CPU reference (`backend/cpu/depth.rs`,
/// a ray cast through each pixel centre), on every camera of the torus scan. Tolerances:
/// where both see the surface, view depths agree within 1e-4 relative (Depth32Float holds
/// NDC depth to f32 precision; the camera maps carry no bias); coverage may differ where
/// a pixel centre lies on a mesh edge, at most 1% of covered pixels. (The rasteriser's
/// top-left rule is watertight; the ray test is not: on this torus one camera has a pixel
/// row in the plane of a ring of vertices, where rays pass between the triangles —
/// 109 of 15,492 pixels, seen first by this test.)
#[test]
fn the_depth_pass_matches_its_ray_cast_reference() {
    use lumifit::backend::layout::DepthView;
    let dir = tempfile::tempdir().unwrap();
    let scan = torus_scan(dir.path());
    let bvh = lumifit::model::visibility::MeshBvh::build(&scan.mesh);
    let sphere = lumifit::backend::gpu::resample_image::bounding_sphere(&scan);
    for camera in &scan.cameras {
        let view = DepthView::camera(camera, sphere);
        let gpu_map = resampler().depth_map(&scan.mesh, &view);
        let cpu_map = lumifit::backend::cpu::depth::depth_map(&bvh, &view);
        assert_eq!(gpu_map.len(), cpu_map.len());
        let (mut covered, mut coverage_differs) = (0usize, 0usize);
        let mut worst = (0usize, 0.0f32);
        for (i, (&g, &c)) in gpu_map.iter().zip(&cpu_map).enumerate() {
            match (g.is_finite(), c.is_finite()) {
                (true, true) => {
                    covered += 1;
                    let d = (g - c).abs() / c;
                    if d > worst.1 {
                        worst = (i, d);
                    }
                }
                (false, false) => {}
                _ => coverage_differs += 1,
            }
        }
        let w = camera.width as usize;
        println!(
            "{}: {covered} covered pixels, coverage differs at {coverage_differs}, worst depth difference {:.2e} at pixel ({}, {})",
            camera.id,
            worst.1,
            worst.0 % w,
            worst.0 / w
        );
        assert!(
            covered > 1000,
            "{}: only {covered} covered pixels",
            camera.id
        );
        assert!(
            worst.1 <= 1e-4,
            "{}: depth differs by {:.3e} (relative) at pixel ({}, {}): GPU {} vs CPU {}",
            camera.id,
            worst.1,
            worst.0 % w,
            worst.0 / w,
            gpu_map[worst.0],
            cpu_map[worst.0]
        );
        assert!(
            coverage_differs as f64 <= 0.01 * covered as f64,
            "{}: coverage differs at {coverage_differs} of {covered} pixels",
            camera.id
        );
    }
}

/// Through a lens (k1 = -0.1 with k2 and tangential terms): the GPU reads photographs
/// where `shaders/shared/lens.wgsl` (f32) puts a point and asks its pinhole depth maps,
/// padded to the undistorted image, about occlusion; the CPU reference projects with the
/// f64 lens maths of `model/camera.rs` and casts rays. Decisions agree as without a lens
/// (99.7% measured); sample values to f32 rounding, as without a lens (r measured 4.9e-7
/// relative, cosines 1.8e-7).
#[test]
fn gpu_visibility_agrees_with_the_ray_cast_reference_through_a_lens() {
    let dir = tempfile::tempdir().unwrap();
    let lens = lumifit::model::camera::Distortion {
        k1: -0.1,
        k2: 0.01,
        p1: 0.0008,
        p2: -0.0005,
        k3: 0.0,
    };
    lumifit::lab::synth::generate_with_lens(&torus_options(64), &lens, dir.path(), |_, _| {})
        .unwrap();
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    assert!(scan.cameras.iter().all(|c| c.lens.is_some()));
    assert_agrees_with_the_reference(&scan);
}
