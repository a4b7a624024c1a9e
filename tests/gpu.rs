//! The GPU backend against the CPU reference, on lavapipe or a real GPU. Not skipped:
//! without an adapter these tests fail and say how to install one.

use lumifit::backend::gpu::device::GpuContext;
use lumifit::backend::gpu::GpuBackend;
use lumifit::backend::{Backend, ClusterJob};
use lumifit::model::lafortune::ClusterParams;
use lumifit::model::lafortune::{ChannelParams, MAX_PARAMS};
use lumifit::model::lumitexels::Lumitexels;
use rand::{Rng, SeedableRng};
use std::sync::OnceLock;

fn gpu() -> &'static GpuBackend {
    static GPU: OnceLock<GpuBackend> = OnceLock::new();
    GPU.get_or_init(|| {
        let ctx = GpuContext::new(None).unwrap_or_else(|e| {
            panic!("GPU tests need a Vulkan adapter: {e}. On Debian: apt-get install mesa-vulkan-drivers (lavapipe)")
        });
        println!("adapter: {:?}", ctx.adapter);
        GpuBackend::new(ctx)
    })
}

/// Random lumitexels: `texels` texels with 0..max samples each, geometry in the
/// upper hemisphere and values of a plausible BRDF with noise.
fn random_lumitexels(texels: usize, max: usize, seed: u64) -> Lumitexels {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut spread_rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x5eed);
    let mut lt = Lumitexels {
        offsets: vec![0],
        ..Default::default()
    };
    for _ in 0..texels {
        let n = rng.random_range(0..=max);
        for _ in 0..n {
            let dir = |rng: &mut rand_pcg::Pcg64Mcg| {
                let z: f32 = rng.random_range(0.1..1.0);
                let phi: f32 = rng.random_range(0.0..std::f32::consts::TAU);
                let s = (1.0 - z * z).sqrt();
                [s * phi.cos(), s * phi.sin(), z]
            };
            let (wi, wo) = (dir(&mut rng), dir(&mut rng));
            lt.image.push(0);
            lt.w_i.push(wi);
            lt.w_o.push(wo);
            lt.cos_i.push(wi[2]);
            lt.cos_o.push(wo[2]);
            lt.cos_io
                .push(wi[0] * wo[0] + wi[1] * wo[1] + wi[2] * wo[2]);
            lt.r.push([0, 1, 2].map(|_| rng.random_range(0.0..0.5f32)));
            // Half of the samples seen through a pixel footprint (blurred lobes), drawn
            // from a stream of their own (the rest of the data set is as without them).
            let spread = if spread_rng.random_bool(0.5) {
                spread_rng.random_range(0.0..0.004f32)
            } else {
                0.0
            };
            lt.spread.push(spread);
        }
        lt.offsets.push(lt.r.len() as u32);
    }
    lt
}

/// Random parameters of a shader variant: 1–3 Lafortune lobes, or `GGX` (the GGX model).
const GGX: usize = lumifit::model::lafortune::MAX_LOBES + 1;

fn random_params(rng: &mut impl Rng, lobes: usize) -> ClusterParams {
    if lobes == GGX {
        return [0, 1, 2].map(|_| {
            ChannelParams::ggx(
                rng.random_range(0.05..0.8),
                rng.random_range(0.02..0.9),
                rng.random_range(0.05..0.8),
            )
        });
    }
    [0, 1, 2].map(|_| {
        let mut p = [0.0; MAX_PARAMS];
        p[0] = rng.random_range(0.05..0.8);
        for k in 0..lobes {
            let c: f64 = rng.random_range(0.8..1.05);
            p[1 + 3 * k] = -c;
            p[2 + 3 * k] = c * rng.random_range(0.9..1.05);
            p[3 + 3 * k] = rng.random_range(2.0..60.0);
        }
        ChannelParams::lafortune(lobes, p)
    })
}

/// Relative Frobenius difference, and where the largest element difference is.
fn rel_diff(a: &[f64], b: &[f64]) -> (f64, usize, f64) {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    let (at, worst) = a
        .iter()
        .zip(b)
        .enumerate()
        .fold((0, 0.0), |acc, (i, (x, y))| {
            if (x - y).abs() > acc.1 {
                (i, (x - y).abs())
            } else {
                acc
            }
        });
    ((num / den.max(1e-300)).sqrt(), at, worst)
}

/// Every cluster's normal equations of `job` on the GPU against the CPU reference.
fn check_lm_job(data: &Lumitexels, job: &ClusterJob, label: &str, cost_tolerance: f64) {
    let want = lumifit::backend::cpu::lm_normal_equations::lm_normal_equations(data, job);
    let got = gpu().lm_normal_equations(data, job);
    assert_eq!(want.len(), got.len(), "{label}: cluster count");
    for k in 0..want.len() {
        for c in 0..3 {
            let (w, g) = (&want[k][c], &got[k][c]);
            assert_eq!(w.samples, g.samples, "{label}: samples of cluster {k}");
            // Texels without samples have cost 0 on both.
            let cost = (g.cost - w.cost).abs() / w.cost.max(1e-30);
            let flat = |ne: &lumifit::math::lm::NormalEquations| {
                ne.jtj.iter().flatten().copied().collect::<Vec<f64>>()
            };
            let (jtj, at, worst) = rel_diff(&flat(g), &flat(w));
            let (jtr, _, _) = rel_diff(&g.jtr, &w.jtr);
            if k < 4 {
                println!(
                    "{label} cluster {k} channel {c}: cost {cost:.2e} jtj {jtj:.2e} jtr {jtr:.2e}"
                );
            }
            assert!(
                cost < cost_tolerance,
                "{label}: cost differs by {cost:e} (cluster {k}, channel {c})"
            );
            assert!(
                jtj < 1e-4,
                "{label}: JᵀJ differs by {jtj:e} (cluster {k}, channel {c}), worst at entry {at} by {worst:e}"
            );
            assert!(
                jtr < 1e-4,
                "{label}: Jᵀr differs by {jtr:e} (cluster {k}, channel {c})"
            );
        }
    }
}

#[test]
fn lm_normal_equations_match_the_cpu_reference() {
    let data = random_lumitexels(3000, 40, 1);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(2);
    let texels: Vec<u32> = (0..3000).collect();
    for lobes in 1..=GGX {
        let params: Vec<ClusterParams> = (0..4).map(|_| random_params(&mut rng, lobes)).collect();
        // Four clusters of interleaved texels: many tiles each, summed by reduce_tiles.
        let cluster: Vec<u32> = (0..3000).map(|t| (t * 7 % 4) as u32).collect();
        let job = ClusterJob {
            texels: &texels,
            cluster: &cluster,
            params: &params,
            channels: None,
        };
        check_lm_job(&data, &job, &format!("lobes {lobes}, 4 clusters"), 1e-5);
        // Four clusters of consecutive texels: long ranges, read in place from the data
        // set's samples (tiles of any length, each range's last step masked).
        let blocks: Vec<u32> = (0..3000).map(|t| (t / 750) as u32).collect();
        let in_place = ClusterJob {
            cluster: &blocks,
            ..job
        };
        check_lm_job(&data, &in_place, &format!("lobes {lobes}, in place"), 1e-5);
        // Only the channels a solver still waits for: the same sums there, zero elsewhere.
        let wanted = [
            [true, false, true],
            [false, false, true],
            [true, true, true],
            [false, true, false],
        ];
        let masked = ClusterJob {
            channels: Some(&wanted),
            ..job
        };
        check_lm_job(
            &data,
            &masked,
            &format!("lobes {lobes}, channels masked"),
            1e-5,
        );
        let got = gpu().lm_normal_equations(&data, &masked);
        let all = gpu().lm_normal_equations(&data, &job);
        for (k, w) in wanted.iter().enumerate() {
            for c in 0..3 {
                let (g, a) = (&got[k][c], &all[k][c]);
                if w[c] {
                    assert_eq!(
                        (g.cost, g.jtr, g.jtj),
                        (a.cost, a.jtr, a.jtj),
                        "cluster {k}, channel {c}"
                    );
                } else {
                    assert_eq!((g.cost, g.samples), (0.0, 0), "cluster {k}, channel {c}");
                    assert!(g
                        .jtr
                        .iter()
                        .chain(g.jtj.iter().flatten())
                        .all(|&v| v == 0.0));
                }
            }
        }
    }
    // Two starts of each of two clusters: clusters 0 and 2, 1 and 3 share a member list
    // (and its upload), as in fit_clusters.
    let params: Vec<ClusterParams> = (0..4).map(|_| random_params(&mut rng, 2)).collect();
    let (a, b): (Vec<u32>, Vec<u32>) = (0..3000u32).partition(|t| t % 3 == 0);
    let starts_texels = [a.clone(), b.clone(), a, b].concat();
    let starts_cluster: Vec<u32> = [0u32, 1, 2, 3]
        .iter()
        .zip([1000usize, 2000, 1000, 2000])
        .flat_map(|(&c, n)| std::iter::repeat_n(c, n))
        .collect();
    let job = ClusterJob {
        texels: &starts_texels,
        cluster: &starts_cluster,
        params: &params,
        channels: None,
    };
    check_lm_job(&data, &job, "shared member lists", 1e-5);
    // One texel per cluster (principal_direction's per-texel gradients): one tile per
    // cluster, no reduction pass.
    let own: Vec<u32> = (0..3000).collect();
    let per_texel: Vec<ClusterParams> = (0..3000).map(|t| params[t % 4]).collect();
    let job = ClusterJob {
        texels: &texels,
        cluster: &own,
        params: &per_texel,
        channels: None,
    };
    // One texel's cost is a sum of 40 squared residuals that nearly cancel the radiance:
    // the f32 model's relative error shows more than in a cluster's sum.
    check_lm_job(&data, &job, "per-texel", 1e-4);
}

#[test]
fn lm_normal_equations_are_identical_from_run_to_run() {
    let data = random_lumitexels(500, 30, 3);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(4);
    let params = vec![random_params(&mut rng, 2)];
    let texels: Vec<u32> = (0..500).collect();
    let job = ClusterJob {
        texels: &texels,
        cluster: &vec![0; 500],
        params: &params,
        channels: None,
    };
    let a = gpu().lm_normal_equations(&data, &job);
    let b = gpu().lm_normal_equations(&data, &job);
    assert_eq!(a, b);
}

#[test]
fn texel_errors_and_projection_match_the_cpu_reference() {
    let data = random_lumitexels(2000, 30, 5);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(6);
    let texels: Vec<u32> = (0..2000).rev().collect();
    // 3 and 6 basis BRDFs take the vector projection kernel (one and two column blocks),
    // 10 the wide one.
    for (k, variant) in [(3, 1), (6, 1), (10, 1), (3, GGX), (10, GGX)] {
        let basis: Vec<ClusterParams> = (0..k).map(|_| random_params(&mut rng, variant)).collect();
        let want = lumifit::backend::cpu::texel_errors::texel_errors(&data, &texels, &basis);
        let got = gpu().texel_errors(&data, &texels, &basis);
        // f32 lobes b^n with n up to 60 are good to about n·2^-24 relative (4e-6), their
        // squared errors to twice that: 3e-5 leaves a margin and still catches any wrong
        // term. GGX's D near its peak divides by t² with t = 1 − (N·H)²(1 − α²) ≥ α²,
        // formed from f32 cosines: good to about 2^-23/α² relative (5e-5 at the test's
        // α ≥ 0.05), its squared errors to twice that.
        let tolerance = if variant == GGX { 1e-3 } else { 3e-5 };
        for (i, (w, g)) in want.iter().zip(&got).enumerate() {
            assert!(
                (w - g).abs() <= tolerance * w.abs() + 1e-9,
                "k = {k}, variant {variant}: texel_errors entry {i}: cpu {w} gpu {g}"
            );
        }
        let want = lumifit::backend::cpu::projection::projection(&data, &texels, &basis);
        let got = gpu().projection(&data, &texels, &basis);
        let (gram, at, worst) = rel_diff(&got.gram, &want.gram);
        let (atb, _, _) = rel_diff(&got.atb, &want.atb);
        let (btb, _, _) = rel_diff(&got.btb, &want.btb);
        println!(
            "k = {k}, variant {variant}: projection: gram {gram:.2e} atb {atb:.2e} btb {btb:.2e}"
        );
        // GGX: the peak's f32 precision above, squared in the Gram matrix.
        let tolerance = if variant == GGX { 5e-4 } else { 1e-5 };
        assert!(
            gram < tolerance && atb < tolerance && btb < 1e-5,
            "k = {k}, variant {variant}: gram {gram:e} (worst at {at} by {worst:e}) atb {atb:e} btb {btb:e}"
        );
    }
}

#[test]
fn one_lumitexel_of_a_million_samples_matches_the_cpu_reference() {
    // fit-samples makes one lumitexel of all samples: long sums must stay accurate.
    let truth: lumifit::model::lafortune::Lafortune = serde_json::from_str(
        r#"{"rho_d": [0.2, 0.28, 0.45], "lobes": [{"cxy": [-1.02, -1.01, -1.03], "cz": [0.95, 0.97, 0.96], "n": [80.0, 90.0, 70.0]}, {"cxy": [-0.45, -0.40, -0.48], "cz": [0.2, 0.25, 0.3], "n": [3.0, 2.6, 3.7]}]}"#,
    )
    .unwrap();
    let set = lumifit::io::samples_csv::SampleSet::from_rows(
        &lumifit::lab::synth::samples::synthetic_samples(&truth, 1_000_000, 0.02, 1),
    );
    let params = [truth.channel(0), truth.channel(1), truth.channel(2)];
    let want =
        lumifit::backend::cpu::texel_errors::texel_errors(&set.lumitexels, &[0], &[params])[0];
    let got = gpu().texel_errors(&set.lumitexels, &[0], &[params])[0];
    assert!(
        (got - want).abs() < 1e-4 * want,
        "texel_errors: cpu {want:e} gpu {got:e}"
    );
    let job = ClusterJob {
        texels: &[0],
        cluster: &[0],
        params: &[params],
        channels: None,
    };
    let (w, g) = (
        lumifit::backend::cpu::lm_normal_equations::lm_normal_equations(&set.lumitexels, &job),
        gpu().lm_normal_equations(&set.lumitexels, &job),
    );
    let cost =
        |ne: &[lumifit::math::lm::NormalEquations; 3]| ne.iter().map(|n| n.cost).sum::<f64>();
    assert!(
        (cost(&g[0]) - cost(&w[0])).abs() < 1e-5 * cost(&w[0]),
        "cost: cpu {:e} gpu {:e}",
        cost(&w[0]),
        cost(&g[0])
    );
}

#[test]
fn a_fit_on_the_gpu_matches_the_fit_on_the_cpu() {
    use lumifit::fit::{fit_scan, FitOptions};
    use lumifit::io::scan::{Scan, ScanLoadOptions};
    let dir = tempfile::tempdir().unwrap();
    let options = lumifit::lab::synth::SynthOptions {
        views: 8,
        width: 320,
        height: 240,
        atlas: 96,
        ..Default::default()
    };
    lumifit::lab::synth::generate(&options, dir.path(), |_, _| {}).unwrap();
    let scan = Scan::load(dir.path(), ScanLoadOptions::default()).unwrap();
    // Both fits on the same lumitexels (the CPU's ray-cast visibility): this compares the
    // backends' kernels; tests/gpu_visibility.rs compares the visibility paths.
    let fit = FitOptions::default();
    let (on_cpu, prepared) = fit_scan(
        &scan,
        lumifit::backend::cpu::device(),
        &fit,
        0.0,
        &lumifit::progress::Quiet,
    )
    .unwrap();
    let on_gpu_kernels = lumifit::backend::Device {
        backend: gpu(),
        resampler: &lumifit::backend::cpu::resample_image::CpuResampler,
    };
    let (on_gpu, _) =
        fit_scan(&scan, on_gpu_kernels, &fit, 0.0, &lumifit::progress::Quiet).unwrap();
    assert_eq!(
        on_gpu.materials.len(),
        on_cpu.materials.len(),
        "same number of clusters"
    );
    // The GPU fit judged against the CPU fit as the reference, per texel (BRDF error).
    let e = lumifit::lab::compare::fit_difference(&on_cpu, &on_gpu, &prepared);
    println!(
        "GPU vs CPU fit: per-texel BRDF difference {:.4}%, basis {:?}",
        100.0 * e.overall,
        e.per_basis
    );
    assert!(
        e.overall <= 0.005,
        "per-texel BRDFs differ by {:.3}%",
        100.0 * e.overall
    );
    assert!(
        e.assignment_accuracy >= 0.99,
        "clusters differ: {}",
        e.assignment_accuracy
    );
    assert!(on_gpu.report.adapter.is_some());
}

#[test]
fn projection_solved_on_the_gpu_matches_the_cpu_reference() {
    let ctx = GpuContext::new(None).unwrap_or_else(|e| {
        panic!("GPU tests need a Vulkan adapter: {e}. On Debian: apt-get install mesa-vulkan-drivers (lavapipe)")
    });
    let mut solver = GpuBackend::new(ctx);
    solver.solve_projection_on_gpu = true;
    let data = random_lumitexels(3000, 30, 8);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
    let texels: Vec<u32> = (0..3000)
        .filter(|&t| data.samples_of(t as usize) > 0)
        .collect();
    for k in 1..=4 {
        let basis: Vec<ClusterParams> = (0..k).map(|_| random_params(&mut rng, 1)).collect();
        let nearest: Vec<u32> = texels.iter().map(|&t| t % k as u32).collect();
        let want = lumifit::backend::cpu::projection::projection_weights(
            &data,
            &texels,
            &lumifit::backend::cpu::projection::projection(&data, &texels, &basis),
            &nearest,
        );
        let got = solver.projection_weights(&data, &texels, &basis, &nearest);
        let mut worst = (0.0f64, 0usize);
        for (i, &texel) in texels.iter().enumerate() {
            // Relative to the texel's total weight: f32 sums and solve hold the weights to
            // about 1e-4, and a weight of ~1e-3 on the boundary may come out as 0 (its
            // support differs), which moves the others by as much.
            let total: f64 = want.weights[i * k..(i + 1) * k]
                .iter()
                .sum::<f64>()
                .max(1.0);
            for a in 0..k {
                let d = (got.weights[i * k + a] - want.weights[i * k + a]).abs() / total;
                if d > worst.0 {
                    worst = (d, i);
                }
            }
            let (w, g) = (want.squared_residual[i], got.squared_residual[i]);
            assert!(
                (w - g).abs() <= 1e-3 * w.abs() + 1e-6,
                "k = {k}, texel {texel}: residual cpu {w} gpu {g}"
            );
        }
        println!(
            "k = {k}: largest weight difference {:.2e} of the texel's total (texel {})",
            worst.0, texels[worst.1]
        );
        assert!(
            worst.0 < 2e-3,
            "k = {k}: weights differ by {:.2e} at texel {}: cpu {:?} gpu {:?}",
            worst.0,
            texels[worst.1],
            &want.weights[worst.1 * k..(worst.1 + 1) * k],
            &got.weights[worst.1 * k..(worst.1 + 1) * k]
        );
    }
}

/// Normal-fit problems with known tilts: samples of a blend of `basis` under a tilted
/// normal (1% noise), the mesh normal as start.
fn tilted_problems(
    basis: &[ClusterParams],
    texels: usize,
    seed: u64,
) -> lumifit::backend::normal_problems::NormalProblems {
    use lumifit::backend::cpu::normal_fit::normal_model;
    use lumifit::backend::normal_problems::{NormalProblems, NormalSample, NormalTexel};
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let k = basis.len();
    let mut p = NormalProblems {
        k,
        ..Default::default()
    };
    let dir = |rng: &mut rand_pcg::Pcg64Mcg| {
        let z: f64 = rng.random_range(0.2..1.0);
        let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let s = (1.0 - z * z).sqrt();
        [s * phi.cos(), s * phi.sin(), z]
    };
    for t in 0..texels {
        let truth = [rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3)];
        let weights: Vec<f32> = (0..k).map(|_| rng.random_range(0.0..1.0f32)).collect();
        let count = rng.random_range(8..40);
        let start = p.samples.len() as u32;
        for _ in 0..count {
            let (wi, wo) = (dir(&mut rng), dir(&mut rng));
            let mut s = NormalSample {
                wi_x: wi[0] as f32,
                wi_y: wi[1] as f32,
                wo_x: wo[0] as f32,
                wo_y: wo[1] as f32,
                r: 0.0,
                g: 0.0,
                b: 0.0,
                // Half of the samples seen through a footprint.
                spread: if rng.random_bool(0.5) {
                    rng.random_range(0.0..0.004)
                } else {
                    0.0
                },
            };
            let (v, _) = normal_model(truth, &s, &weights, basis);
            let noise = |rng: &mut rand_pcg::Pcg64Mcg| 1.0 + 0.01 * rng.random_range(-1.0..1.0);
            s.r = (v[0] * noise(&mut rng)) as f32;
            s.g = (v[1] * noise(&mut rng)) as f32;
            s.b = (v[2] * noise(&mut rng)) as f32;
            p.samples.push(s);
        }
        p.entries.push(NormalTexel {
            start,
            count,
            start_a: 0.0,
            start_b: 0.0,
            prior: 1e-5,
            pad: [0; 3],
        });
        p.weights.extend_from_slice(&weights);
        p.texels.push(t as u32);
    }
    p
}

/// The GPU's per-texel normal LM against the CPU reference: the fitted normals agree to
/// 0.01° on average and 99% of them within 0.05° (f32 against f64 sums), per lobe count.
/// The few that differ more are fits that ran out of iterations, where f32 and f64 step
/// sequences part; they stay within 2°.
#[test]
fn normal_fit_matches_the_cpu_reference() {
    use lumifit::backend::cpu::normal_fit::normal_fit;
    use lumifit::backend::normal_problems::NormalFitOptions;
    use lumifit::stages::normal_fit::angle_degrees;
    let tilt = |r: &lumifit::backend::normal_problems::NormalResult| {
        glam::Vec3::new(r.a, r.b, 1.0).normalize()
    };
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(21);
    for lobes in 1..=GGX {
        let basis: Vec<ClusterParams> = (0..3).map(|_| random_params(&mut rng, lobes)).collect();
        let problems = tilted_problems(&basis, 3000, 22 + lobes as u64);
        let options = NormalFitOptions::default();
        let want = normal_fit(&problems, &basis, &options);
        let got = gpu().normal_fit(&problems, &basis, &options);
        let diffs: Vec<f64> = want
            .iter()
            .zip(&got)
            .map(|(w, g)| angle_degrees(tilt(w), tilt(g)))
            .collect();
        let (worst, max) =
            diffs.iter().enumerate().fold(
                (0, 0.0f64),
                |acc, (i, &d)| if d > acc.1 { (i, d) } else { acc },
            );
        let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
        let mut sorted = diffs.clone();
        sorted.sort_by(f64::total_cmp);
        let p99 = sorted[sorted.len() * 99 / 100];
        println!(
            "lobes {lobes}: mean {mean:.2e} deg, p99 {p99:.2e} deg, max {max:.2e} deg at texel {worst}: cpu {:?} gpu {:?}",
            want[worst], got[worst]
        );
        assert!(
            mean < 0.01 && p99 < 0.05 && max < 2.0,
            "lobes {lobes}: normals differ by {mean:e} deg on average, {p99:e} deg at the 99th percentile, {max:e} deg at texel {worst}: cpu {:?} gpu {:?}",
            want[worst],
            got[worst]
        );
        // Both fits moved the normals off the start and lowered every cost.
        let moved = want.iter().filter(|r| r.a != 0.0 || r.b != 0.0).count();
        assert!(moved > 2900, "{moved}");
        for (i, g) in got.iter().enumerate() {
            assert!(g.final_cost <= g.initial_cost, "texel {i}: {g:?}");
        }
    }
}

/// The basis BRDFs sit in a fixed-size uniform array: with the most it holds (16, some
/// weights zero) the GPU still agrees with the CPU reference, and with one more every
/// texel is fitted by the CPU reference (identical results).
#[test]
fn normal_fit_basis_sizes_at_and_past_the_uniform_array() {
    use lumifit::backend::cpu::normal_fit::normal_fit;
    use lumifit::backend::gpu::normal_fit::NORMAL_FIT_MAX_BASIS;
    use lumifit::backend::normal_problems::NormalFitOptions;
    use lumifit::stages::normal_fit::angle_degrees;
    let tilt = |r: &lumifit::backend::normal_problems::NormalResult| {
        glam::Vec3::new(r.a, r.b, 1.0).normalize()
    };
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(31);
    let options = NormalFitOptions::default();
    for k in [NORMAL_FIT_MAX_BASIS, NORMAL_FIT_MAX_BASIS + 1] {
        let mut basis: Vec<ClusterParams> = (0..k).map(|_| random_params(&mut rng, 1)).collect();
        // Dim the basis so that blends of many stay in the range of one.
        for p in &mut basis {
            for c in p.iter_mut() {
                c.p[0] /= k as f64;
                c.p[1] /= k as f64;
                c.p[2] /= k as f64;
            }
        }
        let mut problems = tilted_problems(&basis, 400, 32 + k as u64);
        // Every other texel blends only some of the BRDFs: zero weights are skipped.
        for (i, w) in problems.weights.chunks_mut(k).enumerate() {
            if i % 2 == 1 {
                for (m, v) in w.iter_mut().enumerate() {
                    if (m + i) % 3 != 0 {
                        *v = 0.0;
                    }
                }
            }
        }
        let want = normal_fit(&problems, &basis, &options);
        let got = gpu().normal_fit(&problems, &basis, &options);
        if k > NORMAL_FIT_MAX_BASIS {
            assert_eq!(want, got, "k = {k}: the CPU reference fits every texel");
            continue;
        }
        let diffs: Vec<f64> = want
            .iter()
            .zip(&got)
            .map(|(w, g)| angle_degrees(tilt(w), tilt(g)))
            .collect();
        let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
        let (worst, max) =
            diffs.iter().enumerate().fold(
                (0, 0.0f64),
                |acc, (i, &d)| if d > acc.1 { (i, d) } else { acc },
            );
        println!("k = {k}: mean {mean:.2e} deg, max {max:.2e} deg at texel {worst}");
        assert!(
            mean < 0.01 && max < 2.0,
            "k = {k}: normals differ by {mean:e} deg on average, {max:e} deg at texel {worst}: cpu {:?} gpu {:?}",
            want[worst],
            got[worst]
        );
    }
}

/// Member uploads gathered on the device from the data set's chunks (`gather_samples`)
/// give bit-identical normal equations to uploads built on the host by the CPU
/// reference, with chunks and gather pieces shrunk to a few rows so that lumitexels are
/// cut at source-chunk and output-piece edges; and the device path uploads no member
/// samples from the host.
#[test]
fn member_uploads_gathered_on_the_device_match_the_host_built_ones() {
    let data = random_lumitexels(2500, 40, 11);
    assert!(
        data.sample_count() > 40_000,
        "spans several 8192-sample chunks"
    );
    let make = |on_device: bool| {
        let ctx = GpuContext::new(None).expect("adapter (see gpu())");
        let mut g = GpuBackend::new(ctx);
        g.samples_on_device = on_device;
        g.max_chunk_rows = 2;
        g.max_gather_piece_rows = 1;
        g
    };
    let (device, host) = (make(true), make(false));
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(12);
    let texels: Vec<u32> = (0..2500).collect();
    let params: Vec<ClusterParams> = (0..3).map(|_| random_params(&mut rng, 2)).collect();
    // Clusters of scattered texels: every run gathers from several chunks.
    let cluster: Vec<u32> = (0..2500).map(|t| (t * 5 % 3) as u32).collect();
    let job = ClusterJob {
        texels: &texels,
        cluster: &cluster,
        params: &params,
        channels: None,
    };
    let got = device.lm_normal_equations(&data, &job);
    let want = host.lm_normal_equations(&data, &job);
    let uploaded_by_device = device.host_sample_bytes();
    let uploaded_by_host = host.host_sample_bytes();
    for k in 0..3 {
        for c in 0..3 {
            let (g, w) = (&got[k][c], &want[k][c]);
            assert_eq!(g.samples, w.samples, "cluster {k} channel {c}: samples");
            assert_eq!(
                g.cost.to_bits(),
                w.cost.to_bits(),
                "cluster {k} channel {c}: cost {} vs {}",
                g.cost,
                w.cost
            );
            assert_eq!(g.jtr, w.jtr, "cluster {k} channel {c}: Jᵀr");
            assert_eq!(g.jtj, w.jtj, "cluster {k} channel {c}: JᵀJ");
        }
    }
    // Both uploaded the data set once (32 bytes a sample); only the host path also
    // uploaded the member runs.
    let data_bytes = 32 * data.sample_count() as u64;
    assert_eq!(
        uploaded_by_device, data_bytes,
        "device path uploads only the data set"
    );
    assert!(
        uploaded_by_host > data_bytes,
        "host path uploads the runs too ({uploaded_by_host} bytes)"
    );
    // And against the CPU backend, as the other kernels are checked.
    let reference = lumifit::backend::cpu::lm_normal_equations::lm_normal_equations(&data, &job);
    for k in 0..3 {
        let (jtj, at, worst) = rel_diff(
            &got[k][0].jtj.iter().flatten().copied().collect::<Vec<_>>(),
            &reference[k][0]
                .jtj
                .iter()
                .flatten()
                .copied()
                .collect::<Vec<_>>(),
        );
        assert!(
            jtj < 1e-4,
            "cluster {k}: JᵀJ differs from the CPU by {jtj:e}, worst at {at} by {worst:e}"
        );
    }
}

/// `relit` and `gather_normal_samples` make on the device what the CPU references make
/// on the host, across chunk and piece edges: texel errors on the device's relit copy
/// match the CPU backend's on the host's within the `texel_errors` tolerance (3e-5), and
/// the normal fit on device-made samples finds the normals it finds on uploaded ones;
/// neither uploads samples beyond the data set and its directions.
#[test]
fn relit_and_normal_samples_made_on_the_device_match_the_host() {
    use lumifit::backend::normal_problems::{NormalFitOptions, NormalProblems};
    use lumifit::stages::normal_fit::angle_degrees;
    let data = random_lumitexels(2500, 40, 31);
    let n = data.sample_count() as u64;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(32);
    // Per texel a turned frame and a tilted shading normal in it.
    let frames: Vec<[glam::Vec3; 3]> = (0..2500)
        .map(|_| {
            let q = glam::Quat::from_euler(
                glam::EulerRot::XYZ,
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                rng.random_range(0.0..std::f32::consts::TAU),
            );
            [q * glam::Vec3::X, q * glam::Vec3::Y, q * glam::Vec3::Z]
        })
        .collect();
    let normals: Vec<glam::Vec3> = frames
        .iter()
        .map(|f| (f[2] + 0.2 * f[0] * rng.random_range(-1.0..1.0f32)).normalize())
        .collect();
    let mut g = GpuBackend::new(GpuContext::new(None).expect("adapter (see gpu())"));
    g.max_chunk_rows = 2;
    g.max_gather_piece_rows = 1;
    let relit = g.relit(&data, &normals);
    assert_eq!(
        g.host_sample_bytes(),
        2 * 32 * n,
        "the data set and its directions, once"
    );
    let texels: Vec<u32> = (0..2500).collect();
    let params: Vec<ClusterParams> = (0..3).map(|_| random_params(&mut rng, 2)).collect();
    let got = g.texel_errors(&relit, &texels, &params);
    let want = lumifit::backend::cpu::CpuBackend.texel_errors(&relit, &texels, &params);
    let (diff, at, worst) = rel_diff(&got, &want);
    assert!(
        diff < 3e-5,
        "texel errors on the relit samples differ by {diff:e}, worst at entry {at} by {worst:e}"
    );
    assert_eq!(
        g.host_sample_bytes(),
        2 * 32 * n,
        "relit samples were uploaded"
    );
    // Normal fits of the relit texels' problems, samples made on the device and uploaded.
    let basis = &params;
    let weights: Vec<Vec<f32>> = (0..2500)
        .map(|_| (0..3).map(|_| rng.random_range(0.0..1.0f32)).collect())
        .collect();
    let with_samples: Vec<u32> = texels
        .iter()
        .copied()
        .filter(|&t| data.samples_of(t as usize) >= 6)
        .collect();
    let mut problems = NormalProblems::build(
        &data,
        &with_samples,
        |t| frames[t as usize],
        |t| weights[t as usize].clone(),
        |_| [0.0, 0.0],
        3,
        1e-3,
    );
    // Highlights left out (every texel counts as sharp here): the device must make the
    // kept samples only, from runs with gaps.
    let dropped = problems.drop_highlights(1.5, 6, basis, 0.0);
    assert!(dropped > 1000, "some samples left out ({dropped})");
    let options = NormalFitOptions::default();
    let on_device = g.normal_fit(&problems, basis, &options);
    assert_eq!(
        g.host_sample_bytes(),
        2 * 32 * n,
        "normal-fit samples were uploaded"
    );
    let uploaded = NormalProblems {
        source: None,
        ..problems.clone()
    };
    let from_host = g.normal_fit(&uploaded, basis, &options);
    assert!(g.host_sample_bytes() > 2 * 32 * n);
    let tilt = |r: &lumifit::backend::normal_problems::NormalResult| {
        glam::Vec3::new(r.a, r.b, 1.0).normalize()
    };
    let diffs: Vec<f64> = on_device
        .iter()
        .zip(&from_host)
        .map(|(a, b)| angle_degrees(tilt(a), tilt(b)))
        .collect();
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    let max = diffs.iter().copied().fold(0.0, f64::max);
    println!("device-made vs uploaded normal-fit samples: mean {mean:.2e} deg, max {max:.2e} deg over {} texels", diffs.len());
    assert!(
        mean < 1e-3 && max < 0.5,
        "normals differ by {mean:e} deg on average, {max:e} at most"
    );
    let moved = on_device
        .iter()
        .filter(|r| r.a != 0.0 || r.b != 0.0)
        .count();
    assert!(
        moved > diffs.len() / 2,
        "the fits moved the normals ({moved})"
    );
}
