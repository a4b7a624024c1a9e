#!/usr/bin/env bash
# The figures of issue 18's second session (docs/measurements.md, "Issue 18: capture in,
# continued"): TIFF and JPEG brackets, spheres from the ring flash on the synth rig.
# (The Mitsuba rig: see the section.) Usage: scripts/measure_capture2.sh WORK_DIR
set -euo pipefail
work=${1:?work dir}
lumifit=${LUMIFIT:-target/release/lumifit}
mkdir -p "$work"
synth="--views 12 --lights 8 --width 320 --height 240 --atlas 128 --spp 4"

# 1. HDR: 5 brackets 4x apart as 8-bit TIFF and JPEG (gamma 1/2.2, recovered; the JPEG's
# exposure times in EXIF only) and 16-bit TIFF (linear), merged back.
FORMATS="8 tiff,16 tiff,8 jpeg" FITS="" LUMIFIT="$lumifit" "$(dirname "$0")/measure_capture3.sh" "$work"

# 2. Spheres from the ring flash: the synth rig (6 cameras of 640x480, 4 spheres, 8
# lights), noise-free and with 2% noise; lights with the true and with the found spheres.
for n in 0 0.02; do
  $lumifit --quiet synth --out "$work/rig$n" --views 3 --lights 8 --lights-per-view 1 \
    --width 160 --height 120 --atlas 32 --spp 1 --noise $n --mirror-spheres --ring-flash
  $lumifit calibrate-lights "$work/rig$n/calibration/calibration.json" --report "$work/rig$n/true.json" >/dev/null
  $lumifit calibrate-lights "$work/rig$n/calibration/calibration_flash.json" --report "$work/rig$n/flash.json" | grep '^sphere'
done
python3 - "$work" <<'PY'
import json, math, sys
w = sys.argv[1]
for n in ["0", "0.02"]:
    scan = json.load(open(f"{w}/rig{n}/scan.json"))
    t = json.load(open(f"{w}/rig{n}/calibration/calibration.json"))["spheres"]
    cen = [sum(s["centre"][i] for s in t) / len(t) for i in range(3)]
    size = 2 * max(math.dist(s["centre"], cen) + s["radius"] for s in t)
    found = json.load(open(f"{w}/rig{n}/flash.json"))["spheres_found"]
    ce, re_ = [], []
    for f in found:
        s = min(t, key=lambda s: math.dist(s["centre"], f["centre"]))
        ce.append(100 * math.dist(s["centre"], f["centre"]) / size)
        re_.append(100 * abs(f["radius"] - s["radius"]) / s["radius"])
    print(f"noise {n}: {len(found)} spheres of {len(t)}, centre error max {max(ce):.4f}% of the rig ({size:.3f}), radius error max {max(re_):.3f}%")
    for rep in ["true", "flash"]:
        r = json.load(open(f"{w}/rig{n}/{rep}.json"))
        e = [100 * math.dist(l["position"], scan["lights"][l["light"]]["position"]) / math.dist(scan["lights"][l["light"]]["position"], cen) for l in r["lights"]]
        print(f"noise {n}, {rep} spheres: {len(e)} lights, error mean {sum(e)/len(e):.3f}%, max {max(e):.3f}%")
PY
