#!/usr/bin/env bash
# Stability of a fit under small changes of its samples (issue 15), outside CI: the same
# scan fitted with CPU and with GPU visibility, from a second rendering with other Monte
# Carlo noise, and with about 1% of its samples dropped (scripts/drop_samples.py masks);
# each fit is compared per texel with the first (`lumifit evaluate A --truth B`: the
# relative RMS of the per-texel BRDFs over the direction grid), and with the ground
# truth where the scene has one. Figures: docs/measurements.md.
#
# Usage: scripts/stability_bench.sh OUT_DIR [PYTHON] [-- FIT_OPTIONS...]
#   OUT_DIR holds scripts/mitsuba_scans.py's scenes (rendered here when missing) and gets,
#   per scene, the second rendering under OUT_DIR/noise1 and the fits stab_*.
#   SCENES (environment) picks the scenes, default "lafortune ggx": a scene's validated
#   choice (report.json's chosen_*) differs per scene, so each can get its own options.
set -euo pipefail
out=${1:?usage: scripts/stability_bench.sh OUT_DIR [PYTHON] [-- FIT_OPTIONS...]}
shift
py=python3
if [ $# -gt 0 ] && [ "$1" != "--" ]; then py=$1; shift; fi
[ $# -gt 0 ] && [ "$1" = "--" ] && shift
here=$(cd "$(dirname "$0")/.." && pwd)
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp}
cargo build --release --manifest-path "$here/Cargo.toml" >/dev/null
lumifit="$here/target/release/lumifit"
[ -d "$out/lafortune/scan" ] || "$py" "$here/scripts/mitsuba_scans.py" --out "$out"
[ -d "$out/noise1/lafortune/scan" ] ||
  "$py" "$here/scripts/mitsuba_scans.py" --out "$out/noise1" --noise-seed 1 --kinds scan
for scene in ${SCENES:-lafortune ggx}; do
  d="$out/$scene"
  echo "== $scene (fit options: ${*:-defaults})"
  [ -d "$d/drop" ] || python3 "$here/scripts/drop_samples.py" "$d/scan" "$d/drop"
  rm -rf "$d"/stab_*
  "$lumifit" --quiet fit "$d/scan" --out "$d/stab_base" --backend cpu "$@" >/dev/null
  "$lumifit" --quiet fit "$d/scan" --out "$d/stab_gpu_visibility" --backend cpu --visibility gpu "$@" >/dev/null
  "$lumifit" --quiet fit "$out/noise1/$scene/scan" --out "$d/stab_noise" --backend cpu "$@" >/dev/null
  "$lumifit" --quiet fit "$d/drop" --out "$d/stab_drop" --backend cpu "$@" >/dev/null
  python3 - "$d" <<'PY'
import json, sys
d = sys.argv[1]
a = json.load(open(f"{d}/stab_base/report.json"))["counts"]["samples"]
r = json.load(open(f"{d}/stab_drop/report.json"))
b = r["counts"]["samples"]
print(f"dropped samples: {a - b} of {a} ({100.0 * (a - b) / a:.2f}%; masked {r['rejected_pairs']['masked']})")
PY
  for v in gpu_visibility noise drop; do
    echo -n "$v against base: "
    "$lumifit" --quiet evaluate "$d/stab_$v" --truth "$d/stab_base"
  done
  if [ -d "$d/scan/ground_truth" ]; then
    for v in base gpu_visibility noise drop; do
      echo -n "$v against the truth: "
      "$lumifit" --quiet evaluate "$d/stab_$v" --truth "$d/scan/ground_truth"
    done
  fi
done
