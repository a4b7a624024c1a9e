//! `--backend auto` (issue 20): the choice is a pure function of the adapter on offer,
//! the host's cores and the work; the command line says what it chose and why, on
//! standard error and in report.json.

use std::process::Command;

use lumifit::cli::device::{
    auto_choice, explain_in_report, AdapterFacts, AdapterKind, BackendChoice, Work,
    HARDWARE_GPU_MIN_SAMPLES, SOFTWARE_GPU_MIN_SAMPLES,
};

fn lavapipe() -> AdapterFacts {
    AdapterFacts {
        name: "llvmpipe (LLVM 15.0.6, 256 bits)".into(),
        device_type: "Cpu".into(),
        kind: AdapterKind::Software,
    }
}

fn h100() -> AdapterFacts {
    AdapterFacts {
        name: "NVIDIA H100 80GB HBM3".into(),
        device_type: "DiscreteGpu".into(),
        kind: AdapterKind::Hardware,
    }
}

/// One fit of one lobe.
const SMALL_SCAN: Work = Work::Scan {
    photographs: 48,
    texels: 64 * 64,
    fits: 1,
    max_lobes: 1,
};
const BIG_SCAN: Work = Work::Scan {
    photographs: 150,
    texels: 1024 * 1024,
    fits: 1,
    max_lobes: 3,
};
/// `fit`'s default: validation's candidates (1, 2 and 3 lobes), then the refit.
const VALIDATED: Work = Work::Scan {
    photographs: 48,
    texels: 64 * 64,
    fits: 4,
    max_lobes: 3,
};

#[test]
fn software_adapters_take_single_fits_of_the_default_scans_size_only() {
    let single = |photographs: usize, texels: u64| Work::Scan {
        photographs,
        texels,
        fits: 1,
        max_lobes: 1,
    };
    // The default scan (48 photographs, 256² atlas): measured faster on lavapipe.
    let c = auto_choice(Some(&lavapipe()), 2, single(48, 256 * 256));
    assert_eq!(c.backend, BackendChoice::Gpu, "{}", c.reason);
    assert!(
        c.reason.contains("48 photographs x 65536 texels"),
        "{}",
        c.reason
    );
    let range = lumifit::cli::device::SOFTWARE_GPU_SINGLE_FIT_PAIRS;
    for (pairs, backend) in [
        (*range.start() - 1, BackendChoice::Cpu),
        (*range.start(), BackendChoice::Gpu),
        (*range.end(), BackendChoice::Gpu),
        (*range.end() + 1, BackendChoice::Cpu),
    ] {
        let c = auto_choice(Some(&lavapipe()), 2, single(1, pairs));
        assert_eq!(c.backend, backend, "{pairs}: {}", c.reason);
    }
}

#[test]
fn software_adapters_leave_small_and_big_single_fits_to_the_cpu() {
    for work in [SMALL_SCAN, BIG_SCAN, Work::Unknown] {
        for cores in [1, 2, 16, 128] {
            let c = auto_choice(Some(&lavapipe()), cores, work);
            assert_eq!(
                c.backend,
                BackendChoice::Cpu,
                "{work:?} {cores}: {}",
                c.reason
            );
            assert!(
                c.reason.contains("llvmpipe") && c.reason.contains(&format!("{cores} cores")),
                "{}",
                c.reason
            );
        }
    }
}

#[test]
fn software_adapters_take_validated_multi_lobe_fits() {
    for cores in [2, 64] {
        let c = auto_choice(Some(&lavapipe()), cores, VALIDATED);
        assert_eq!(c.backend, BackendChoice::Gpu, "{}", c.reason);
        assert!(c.reason.contains("4 fits of up to 3 lobes"), "{}", c.reason);
    }
    // The same on a scan too small to win back the adapter's fixed costs: the CPU.
    let tiny = Work::Scan {
        photographs: 16,
        texels: 64 * 64,
        fits: 4,
        max_lobes: 3,
    };
    let c = auto_choice(Some(&lavapipe()), 2, tiny);
    assert_eq!(c.backend, BackendChoice::Cpu, "{}", c.reason);
    assert!(c.reason.contains("too small"), "{}", c.reason);
    let at_limit = |photographs: usize, texels: u64| Work::Scan {
        photographs,
        texels,
        fits: 4,
        max_lobes: 3,
    };
    let limit = lumifit::cli::device::SOFTWARE_GPU_MIN_PAIRS;
    assert_eq!(
        auto_choice(Some(&lavapipe()), 2, at_limit(1, limit)).backend,
        BackendChoice::Gpu
    );
    assert_eq!(
        auto_choice(Some(&lavapipe()), 2, at_limit(1, limit - 1)).backend,
        BackendChoice::Cpu
    );
    // Several fits of one lobe, or one fit of three: the CPU.
    for (fits, max_lobes) in [(2, 1), (1, 3)] {
        let work = Work::Scan {
            photographs: 48,
            texels: 4096,
            fits,
            max_lobes,
        };
        assert_eq!(
            auto_choice(Some(&lavapipe()), 2, work).backend,
            BackendChoice::Cpu
        );
    }
}

#[test]
fn fit_counts_follow_validation() {
    use lumifit::fit::validate::ValidationOptions;
    let dir = tempfile::tempdir().unwrap();
    let synth = lumifit::lab::synth::SynthOptions {
        views: 4,
        width: 64,
        height: 48,
        atlas: 16,
        ..Default::default()
    };
    lumifit::lab::synth::synthesise(&synth, dir.path(), &lumifit::progress::Quiet).unwrap();
    let scan = lumifit::io::scan::Scan::load(dir.path(), Default::default()).unwrap();
    let work = |fraction, lobes: (usize, usize), fixed| {
        let v = ValidationOptions {
            fraction,
            lobes,
            ..Default::default()
        };
        lumifit::cli::device::scan_work(&scan, &v, fixed)
    };
    let photographs = scan.images.len();
    let scan_of = |fits, max_lobes| Work::Scan {
        photographs,
        texels: 256,
        fits,
        max_lobes,
    };
    // Lafortune 1–3, GGX, the mesh's normals, the sparsity prior, shared lobe shapes,
    // two more folds, two cluster counts on three folds each, the refit.
    assert_eq!(work(0.1, (1, 3), 1), scan_of(16, 3));
    assert_eq!(work(0.1, (2, 2), 2), scan_of(14, 2));
    assert_eq!(work(0.0, (1, 3), 2), scan_of(1, 2));
}

#[test]
fn software_adapters_take_only_large_sample_fits() {
    let at = |samples| auto_choice(Some(&lavapipe()), 2, Work::Samples { samples });
    for samples in [10_000, 1_000_000, 3_000_000, SOFTWARE_GPU_MIN_SAMPLES - 1] {
        let c = at(samples);
        assert_eq!(c.backend, BackendChoice::Cpu, "{samples}");
        assert!(
            c.reason.contains(&format!("{samples} samples")),
            "{}",
            c.reason
        );
    }
    assert_eq!(at(SOFTWARE_GPU_MIN_SAMPLES).backend, BackendChoice::Gpu);
    assert_eq!(at(20_000_000).backend, BackendChoice::Gpu);
}

#[test]
fn hardware_gpus_take_scans_and_all_but_small_sample_fits() {
    for work in [SMALL_SCAN, BIG_SCAN, VALIDATED, Work::Unknown] {
        let c = auto_choice(Some(&h100()), 2, work);
        assert_eq!(c.backend, BackendChoice::Gpu, "{work:?}");
        assert!(
            c.reason.contains("H100") && c.reason.contains("DiscreteGpu"),
            "{}",
            c.reason
        );
    }
    let at = |samples| auto_choice(Some(&h100()), 16, Work::Samples { samples }).backend;
    assert_eq!(at(HARDWARE_GPU_MIN_SAMPLES - 1), BackendChoice::Cpu);
    assert_eq!(at(HARDWARE_GPU_MIN_SAMPLES), BackendChoice::Gpu);
    assert_eq!(at(1_000_000), BackendChoice::Gpu);
}

#[test]
fn no_adapter_means_the_cpu() {
    for work in [SMALL_SCAN, Work::Samples { samples: 5_000_000 }] {
        let c = auto_choice(None, 8, work);
        assert_eq!(c.backend, BackendChoice::Cpu);
        assert_eq!(c.reason, "no GPU adapter");
        assert!(c.adapter.is_none());
    }
}

#[test]
fn adapters_are_classed_by_type_and_by_software_driver_names() {
    let kind = |name, t| AdapterFacts::new(name, t).kind;
    assert_eq!(
        kind("llvmpipe (LLVM 15.0.6, 256 bits)", wgpu::DeviceType::Cpu),
        AdapterKind::Software
    );
    // Some software drivers report another type: their names give them away.
    assert_eq!(
        kind("SwiftShader Device (LLVM 10.0.0)", wgpu::DeviceType::Other),
        AdapterKind::Software
    );
    assert_eq!(
        kind("lavapipe", wgpu::DeviceType::VirtualGpu),
        AdapterKind::Software
    );
    assert_eq!(
        kind("NVIDIA H100 80GB HBM3", wgpu::DeviceType::DiscreteGpu),
        AdapterKind::Hardware
    );
    assert_eq!(
        kind("Intel(R) UHD Graphics 630", wgpu::DeviceType::IntegratedGpu),
        AdapterKind::Hardware
    );
    assert_eq!(
        AdapterFacts::new("x", wgpu::DeviceType::DiscreteGpu).device_type,
        "DiscreteGpu"
    );
}

#[test]
fn the_report_says_what_auto_chose_and_why() {
    // The CPU chosen over a software adapter: the adapter is named, unused.
    let c = auto_choice(Some(&lavapipe()), 2, SMALL_SCAN);
    let (mut backend, mut adapter) = ("cpu (2 threads)".to_string(), None);
    explain_in_report(&c, &mut backend, &mut adapter);
    assert!(
        backend.starts_with("cpu (2 threads) (auto: software adapter llvmpipe"),
        "{backend}"
    );
    let a = adapter.unwrap();
    assert_eq!(a["used"], false);
    assert_eq!(a["name"], "llvmpipe (LLVM 15.0.6, 256 bits)");
    assert_eq!(a["auto"], c.reason.as_str());
    // The GPU chosen: its adapter report gets the reason.
    let c = auto_choice(Some(&h100()), 2, SMALL_SCAN);
    let (mut backend, mut adapter) = (
        "gpu (H100)".to_string(),
        Some(serde_json::json!({"name": "H100"})),
    );
    explain_in_report(&c, &mut backend, &mut adapter);
    assert!(backend.contains("(auto: hardware GPU"), "{backend}");
    assert_eq!(adapter.unwrap()["auto"], c.reason.as_str());
    // No adapter: nothing to name.
    let c = auto_choice(None, 2, SMALL_SCAN);
    let (mut backend, mut adapter) = ("cpu (2 threads)".to_string(), None);
    explain_in_report(&c, &mut backend, &mut adapter);
    assert_eq!(backend, "cpu (2 threads) (auto: no GPU adapter)");
    assert!(adapter.is_none());
}

#[test]
fn fit_samples_says_on_stderr_and_in_its_report_what_auto_chose() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("s.csv");
    let truth = lumifit::lab::synth::samples::peers_material(1);
    let rows = lumifit::lab::synth::samples::synthetic_samples(&truth, 2000, 0.0, 3);
    lumifit::io::samples_csv::write_samples_csv(&csv, &rows).unwrap();
    let out = dir.path().join("fit");
    let o = Command::new(env!("CARGO_BIN_EXE_lumifit"))
        .args([
            "--quiet",
            "fit-samples",
            csv.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .env("XDG_RUNTIME_DIR", "/tmp")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let line: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("backend auto: "))
        .collect();
    assert_eq!(line.len(), 1, "{stderr}");
    // 2000 samples go to the CPU on any adapter.
    assert!(line[0].starts_with("backend auto: cpu: "), "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let backend = report["backend"].as_str().unwrap();
    assert!(
        backend.starts_with("cpu (") && backend.contains("(auto: "),
        "{backend}"
    );
    assert!(report["read_seconds"].as_f64().unwrap() >= 0.0);
    // With an adapter on offer, report.json names it as unused.
    if !report["adapter"].is_null() {
        assert_eq!(report["adapter"]["used"], false);
    }
}
