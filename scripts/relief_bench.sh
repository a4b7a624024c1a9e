#!/usr/bin/env bash
# Normal fitting on real relief (issue 16), on scans lumifit did not make: Mitsuba renders
# a displaced sphere (scripts/mitsuba_relief.py) over a grid of bump amplitude x wavelength;
# each scan is fitted with and without normal fitting and scored by `lumifit evaluate`
# (normals and heights against the scan's ground_truth/, re-rendering on novel/). One table.
#
# Usage: scripts/relief_bench.sh [--quick] [--relief] OUT PYTHON [LUMIFIT]
#   PYTHON   a Python with Mitsuba 3 (e.g. /work/venv-mitsuba/bin/python; on Debian 12 set
#            DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so)
#   LUMIFIT  the binary (default target/release/lumifit)
#   --quick  36 photographs (18 views x 2 lights) and a 256² atlas instead of the issue's
#            72 photographs and 512²
#   --relief also a third fit with --relief-passes 1 (the only fit that writes height.exr)
#   GRID     env: "AMP:WL ..." in metres (default the five scans below)
#   FIT_FLAGS env: extra flags for every fit (default none: the fit's defaults, as a new
#            user runs it)
# A scan or fit already under OUT is reused (delete it to redo it).
set -euo pipefail
quick=0
relief=0
while [[ $# -gt 0 && $1 == --* ]]; do
  case $1 in
    --quick) quick=1 ;;
    --relief) relief=1 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
  shift
done
if [[ $# -lt 2 ]]; then
  sed -n '2,19p' "$0" >&2
  exit 2
fi
out=$1
py=$2
bin=${3:-target/release/lumifit}
here=$(cd "$(dirname "$0")" && pwd)
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp}
grid=${GRID:-"0.0007:0.035 0.0014:0.035 0.0028:0.035 0.0014:0.02 0.0014:0.07"}
if [[ $quick == 1 ]]; then
  size=(--views 18 --lights-per-view 2 --atlas 256)
else
  size=(--views 36 --lights-per-view 2 --atlas 512)
fi
mkdir -p "$out"

fits=("normals:" "mesh:--no-normal-fit")
[[ $relief == 1 ]] && fits+=("relief:--relief-passes 1")

for cell in $grid; do
  amp=${cell%%:*}
  wl=${cell##*:}
  dir="$out/a${amp}_w${wl}"
  if [[ ! -f $dir/relief.json ]]; then
    start=$(date +%s)
    "$py" "$here/mitsuba_relief.py" --out "$dir" --amplitude "$amp" --wavelength "$wl" "${size[@]}" \
      > "$dir.render.log" 2>&1 || { tail -20 "$dir.render.log" >&2; exit 1; }
    echo "$dir: rendered in $(( $(date +%s) - start )) s" >&2
  fi
  for f in "${fits[@]}"; do
    name=${f%%:*}
    # shellcheck disable=SC2206
    flags=(${f#*:})
    if [[ ! -f $dir/fit_$name/eval.json ]]; then
      start=$(date +%s)
      # shellcheck disable=SC2086
      "$bin" fit "$dir/scan" --out "$dir/fit_$name" --backend cpu --quiet "${flags[@]}" ${FIT_FLAGS:-} \
        > "$dir/fit_$name.log" 2>&1 || { tail -20 "$dir/fit_$name.log" >&2; exit 1; }
      fit_s=$(( $(date +%s) - start ))
      "$bin" evaluate "$dir/fit_$name" --truth "$dir/scan/ground_truth" --novel "$dir/novel" \
        --json "$dir/fit_$name/eval.tmp.json" --quiet > "$dir/fit_$name.eval.log" 2>&1 \
        || { tail -20 "$dir/fit_$name.eval.log" >&2; exit 1; }
      mv "$dir/fit_$name/eval.tmp.json" "$dir/fit_$name/eval.json"
      echo "$dir: fit $name ${fit_s} s" >&2
    fi
  done
done

"$py" - "$out" "$grid" "$relief" <<'EOF'
import json, os, sys
out, grid, relief = sys.argv[1], sys.argv[2].split(), sys.argv[3] == "1"
def load(path):
    with open(path) as f:
        return json.load(f)
def angles(e):
    n = e.get("normals")
    return "—" if n is None else f"{n['mean']:.2f}° ({n['median']:.2f}°, {n['p90']:.2f}°)"
def pct(v):
    return "—" if v is None else f"{100 * v:.1f}%"
head = ["bumps rms (mm)", "wavelength (cm)", "truth height rms (mm)", "texels ≥ 8 samples",
        "mesh normals: error mean (median, p90)", "fitted normals: mean (median, p90)",
        "BRDF error", "novel views: without normal fit", "with"]
if relief:
    head += ["relief pass: normals", "novel", "heights rms error (of truth)"]
print("| " + " | ".join(head) + " |")
print("|" + "---|" * len(head))
for cell in grid:
    amp, wl = cell.split(":")
    d = os.path.join(out, f"a{amp}_w{wl}")
    mesh, fitted = load(f"{d}/fit_mesh/eval.json"), load(f"{d}/fit_normals/eval.json")
    rms = None
    # The truth's height rms over the scored texels comes with a height score only; the
    # renderer's log gives it over all covered texels.
    for line in open(f"{d}.render.log"):
        if line.startswith("ground truth: height rms"):
            rms = line.split()[4]
    row = [f"{1000 * float(amp):.1f}", f"{100 * float(wl):.1f}", rms or "?", str(fitted["normals"]["count"]),
           angles(mesh), angles(fitted), pct(fitted.get("brdf_error")),
           pct(mesh["novel"]["rel_rmse"]), pct(fitted["novel"]["rel_rmse"])]
    if relief:
        r = load(f"{d}/fit_relief/eval.json")
        h = r.get("heights")
        row += [angles(r), pct(r["novel"]["rel_rmse"]),
                "—" if h is None else f"{1000 * h['rms_error']:.2f} mm of {1000 * h['rms_truth']:.2f} mm ({100 * h['relative']:.0f}%)"]
    print("| " + " | ".join(row) + " |")
EOF
