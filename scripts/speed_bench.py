#!/usr/bin/env python3
"""Issue 20's benchmark in one run: the fit of each standard scan size on every backend,
side by side per stage and in total, with the CPU/GPU ratio and each process's peak memory;
then fit-samples on the same backends beside Ceres and SciPy where they are installed.

    python3 scripts/speed_bench.py [--sizes small,default,big] [--backends cpu,gpu,auto]

Sizes (synthetic bumpy scene, exact Lafortune materials, 320x240 photographs):
  small    48 photographs, 64² atlas
  default  48 photographs, 256² atlas
  big      150 photographs, 1024² atlas (about 1M lumitexels, 30M samples)
Every fit is a separate process: its wall seconds and peak resident memory come from
wait4 (the kernel's own accounting), its stage seconds from its report.json. Each figure is
the best of --repeat rounds, the backends taking turns within each round, so that a
machine whose speed drifts over minutes slows them alike (the peak memory the largest;
Ceres and SciPy run once). Only Python's standard library is
needed; the peers need numpy and scipy (SciPy) and libceres-dev (Ceres), and are skipped,
saying so, when missing. Figures go in docs/measurements.md with the command and date.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

SIZES = {
    "small": ["--views", "24", "--width", "320", "--height", "240", "--atlas", "64"],
    "default": ["--views", "24", "--width", "320", "--height", "240", "--atlas", "256"],
    "big": ["--views", "75", "--width", "320", "--height", "240", "--atlas", "1024"],
}
STAGES = [
    "load",
    "atlas",
    "visibility_and_resampling",
    "clustering",
    "projection",
    "normal_fit",
    "export",
]


def run(cmd, nice, log):
    """Run cmd; return (wall seconds, peak resident MiB, exit status)."""
    if nice:
        cmd = ["nice", "-n", str(nice)] + cmd
    with open(log, "w") as out:
        start = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(p.pid, 0)
        wall = time.perf_counter() - start
    p.returncode = os.waitstatus_to_exitcode(status)
    # ru_maxrss is in KiB on Linux.
    return wall, usage.ru_maxrss / 1024.0, p.returncode


def fail(what, log):
    with open(log) as f:
        tail = f.read()[-2000:]
    sys.exit(f"{what} failed; the end of {log}:\n{tail}")


def round_robin(repeat, onces):
    """`onces`: name -> once() -> dict. Runs every once in turn, `repeat` rounds (so a
    machine whose speed drifts over minutes slows every backend alike), and merges each
    name's runs (merged_runs)."""
    runs = {name: [] for name in onces}
    for _ in range(repeat):
        for name, once in onces.items():
            runs[name].append(once())
    return {name: merged_runs(r) for name, r in runs.items()}


def merged_runs(runs):
    """Runs (dicts) merged: the smallest of each time, the largest peak."""
    merged = {}
    for key in runs[0]:
        values = [r[key] for r in runs]
        if key == "peak_mib":
            merged[key] = max(values)
        elif isinstance(values[0], (int, float)):
            merged[key] = min(values)
        else:
            merged[key] = values[0]
    return merged


def fit_once(lumifit, scan, out, backend, fit_args, nice, log):
    shutil.rmtree(out, ignore_errors=True)
    cmd = [lumifit, "--quiet", "fit", scan, "--out", out, "--backend", backend] + fit_args
    wall, peak, rc = run(cmd, nice, log)
    if rc != 0:
        fail(" ".join(cmd), log)
    with open(os.path.join(out, "report.json")) as f:
        report = json.load(f)
    row = {s: float(report["seconds"].get(s, 0.0)) for s in STAGES}
    validation = report.get("validation") or {}
    row["validation candidates"] = sum(
        float(c.get("seconds", 0.0)) for c in validation.get("candidates", [])
    )
    row["whole process"] = wall
    row["peak_mib"] = peak
    row["chose"] = report.get("backend", backend)
    row["adapter"] = report.get("adapter")
    row["texels"] = report["counts"]["texels_covered"]
    row["samples"] = report["counts"]["samples"]
    return row


def print_fits(size, rows, backends):
    first = rows[backends[0]]
    print(f"\n### {size}: {first['texels']} lumitexels, {first['samples']} samples\n")
    head = ["stage"] + [f"{b} (s)" for b in backends]
    ratio = "cpu" in rows and "gpu" in rows
    if ratio:
        head.append("cpu / gpu")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for stage in STAGES + ["validation candidates", "whole process"]:
        if all(rows[b][stage] == 0.0 for b in backends):
            continue
        cells = [stage] + [f"{rows[b][stage]:.2f}" for b in backends]
        if ratio:
            g = rows["gpu"][stage]
            cells.append(f"{rows['cpu'][stage] / g:.2f}x" if g > 0 else "—")
        print("| " + " | ".join(cells) + " |")
    cells = ["peak memory (MiB)"] + [f"{rows[b]['peak_mib']:.0f}" for b in backends]
    if ratio:
        cells.append("")
    print("| " + " | ".join(cells) + " |")
    if "gpu" in rows:
        a = rows["gpu"]["adapter"]
        print(f"\ngpu: {rows['gpu']['chose']}; adapter {a.get('name') if isinstance(a, dict) else a}")
    if "auto" in rows:
        fastest = min(rows[b]["whole process"] for b in backends if b != "auto")
        print(
            f"\nauto chose {rows['auto']['chose']}; "
            f"{rows['auto']['whole process'] / fastest:.3f}x the faster backend's whole process"
        )


def samples_bench(args, work):
    peers = args.peers
    csv = os.path.join(work, f"samples_{args.samples}.csv")
    have_numpy = subprocess.run(
        [sys.executable, "-c", "import numpy"], capture_output=True
    ).returncode == 0
    if not have_numpy:
        print("\nfit-samples: skipped (gen_samples.py needs numpy)")
        return
    if not os.path.exists(csv):
        with open(os.path.join(work, "truth.json"), "w") as truth:
            subprocess.run(
                [sys.executable, os.path.join(peers, "gen_samples.py"), csv, "--n",
                 str(args.samples), "--lobes", "2", "--noise", "0.02", "--seed", "1"],
                check=True, stdout=truth)
    rows = []

    def last_line(log):
        with open(log) as f:
            lines = [l.strip() for l in f if "seconds=" in l]
        return lines[-1] if lines else ""

    def field(line, key):
        for part in line.split():
            if part.startswith(key + "="):
                return part.split("=", 1)[1]
        return "?"

    def samples_once(b):
        log = os.path.join(work, f"fit_samples_{b}.log")

        def once():
            out = os.path.join(work, f"fit_samples_{b}")
            shutil.rmtree(out, ignore_errors=True)
            cmd = [args.lumifit, "--quiet", "fit-samples", csv, "--lobes", "2",
                   "--backend", b, "--out", out]
            wall, peak, rc = run(cmd, args.nice, log)
            if rc != 0:
                fail(" ".join(cmd), log)
            line = last_line(log)
            return {"whole process": wall, "peak_mib": peak,
                    "fit": float(field(line, "seconds")), "cost": field(line, "cost")}
        return once

    merged = round_robin(args.repeat, {b: samples_once(b) for b in args.backends})
    for b in args.backends:
        rows.append((f"lumifit --backend {b}", merged[b]))
    ceres = None
    if shutil.which("pkg-config") and subprocess.run(
            ["pkg-config", "--exists", "eigen3"]).returncode == 0 and os.path.exists(
            "/usr/include/ceres/ceres.h"):
        exe = os.path.join(work, "ceres_fit")
        if not os.path.exists(exe):
            flags = subprocess.run(["pkg-config", "--cflags", "eigen3"], capture_output=True,
                                   text=True).stdout.split()
            subprocess.run(["g++", "-O3", "-march=native", "-o", exe,
                            os.path.join(peers, "ceres_fit.cc")] + flags +
                           ["-lceres", "-lglog", "-lgflags", "-lpthread"], check=True)
        log = os.path.join(work, "ceres.log")
        wall, peak, rc = run([exe, csv, "2"], args.nice, log)
        if rc != 0:
            fail("ceres_fit", log)
        line = last_line(log)
        ceres = {"whole process": wall, "peak_mib": peak,
                 "fit": float(field(line, "seconds")), "cost": field(line, "cost")}
        rows.append(("Ceres (all cores)", ceres))
    else:
        print("\nCeres: skipped (apt-get install -y libceres-dev)")
    if subprocess.run([sys.executable, "-c", "import numpy, scipy"],
                      capture_output=True).returncode == 0:
        log = os.path.join(work, "scipy.log")
        wall, peak, rc = run([sys.executable, os.path.join(peers, "scipy_fit.py"), csv,
                              "--lobes", "2"], args.nice, log)
        if rc != 0:
            fail("scipy_fit.py", log)
        line = last_line(log)
        rows.append(("SciPy least_squares", {"whole process": wall, "peak_mib": peak,
                                             "fit": float(field(line, "seconds")),
                                             "cost": field(line, "cost")}))
    else:
        print("\nSciPy: skipped (python3 -m pip install numpy scipy)")
    print(f"\n### fit-samples: {args.samples} two-lobe samples, 2% noise\n")
    head = ["program", "whole process (s)", "fit (s)", "peak memory (MiB)", "final cost"]
    if ceres:
        head.append("Ceres' whole process / this")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for name, r in rows:
        cells = [name, f"{r['whole process']:.3f}", f"{r['fit']:.3f}", f"{r['peak_mib']:.0f}",
                 r["cost"]]
        if ceres:
            cells.append(f"{ceres['whole process'] / r['whole process']:.1f}x")
        print("| " + " | ".join(cells) + " |")


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    root = os.path.dirname(here)
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lumifit", default=os.path.join(root, "target/release/lumifit"))
    ap.add_argument("--work", help="keeps scans (reused) and logs; default a new temporary folder")
    ap.add_argument("--sizes", default="small,default,big")
    ap.add_argument("--backends", default="cpu,gpu,auto")
    ap.add_argument("--fit-args", default="", help="extra fit flags for small and default "
                    "(default none: the default, validated fit)")
    ap.add_argument("--big-fit-args", default="--validate 0",
                    help="extra fit flags for the big scan (default --validate 0)")
    ap.add_argument("--samples", type=int, default=1000000,
                    help="fit-samples size; 0 skips that part")
    ap.add_argument("--peers", default=os.path.join(root, "..", "shared", "peers"))
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--nice", type=int, default=0)
    ap.add_argument("--no-build", action="store_true")
    args = ap.parse_args()
    args.backends = [b for b in args.backends.split(",") if b]
    sizes = [s for s in args.sizes.split(",") if s]
    for s in sizes:
        if s not in SIZES:
            sys.exit(f"unknown size {s}: one of {', '.join(SIZES)}")
    os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")
    if not args.no_build:
        subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=root, check=True)
    work = args.work or tempfile.mkdtemp(prefix="lumifit-speed-")
    os.makedirs(work, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                            capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "diff", "--quiet"], cwd=root).returncode != 0
    print(f"## speed_bench: {time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, "
          f"{args.lumifit} (checkout {commit}{'+dirty' if dirty else ''}), work {work}")
    for size in sizes:
        scan = os.path.join(work, f"scan_{size}")
        if not os.path.exists(os.path.join(scan, "scan.json")):
            log = os.path.join(work, f"synth_{size}.log")
            _, _, rc = run([args.lumifit, "--quiet", "synth", "--out", scan] + SIZES[size],
                           args.nice, log)
            if rc != 0:
                fail(f"synth {size}", log)
        fit_args = (args.big_fit_args if size == "big" else args.fit_args).split()
        def fit_of(b):
            out = os.path.join(work, f"fit_{size}_{b}")
            log = os.path.join(work, f"fit_{size}_{b}.log")
            return lambda: fit_once(args.lumifit, scan, out, b, fit_args, args.nice, log)

        rows = round_robin(args.repeat, {b: fit_of(b) for b in args.backends})
        print_fits(f"{size} ({' '.join(SIZES[size])}; fit {' '.join(fit_args) or 'defaults'})",
                   rows, args.backends)
        sys.stdout.flush()
    if args.samples > 0:
        samples_bench(args, work)


if __name__ == "__main__":
    main()
