#!/usr/bin/env bash
# The figures of issue 18 (docs/measurements.md, 2026-12-17 "Capture in"): lens
# distortion, COLMAP import (pycolmap), HDR brackets, Metashape import (an XML in its
# documented layout, scripts/metashape_from_scan.py). Needs a release build and, for the
# COLMAP part, a venv with pycolmap (VENV, default /work/venv-colmap).
# Usage: scripts/measure_capture.sh WORK_DIR [BACKEND]
# PARTS (default 1234) picks the parts to run: 1 distortion, 2 COLMAP (needs part 1's
# scans in WORK_DIR), 3 HDR, 4 Metashape (needs part 1's scans).
set -euo pipefail
work=${1:?work dir}
backend=${2:-cpu}
parts=${PARTS:-1234}
venv=${VENV:-/work/venv-colmap}
lumifit=${LUMIFIT:-target/release/lumifit}
mkdir -p "$work"
synth="--views 12 --lights 8 --width 320 --height 240 --atlas 128 --spp 4"

# 1. Distortion: the same scene without and with a k1 = -0.1 lens, and the lens scan with
# its "distortion" deleted (what a reader that ignored the field would fit).
if [[ $parts == *1* ]]; then
$lumifit --quiet synth --out "$work/plain" $synth
$lumifit --quiet synth --out "$work/lens" $synth --distortion-k1 -0.1
rm -rf "$work/lens-ignored" && cp -r "$work/lens" "$work/lens-ignored"
python3 - "$work/lens-ignored/scan.json" <<'PY'
import json, sys
p = sys.argv[1]; s = json.load(open(p))
for c in s["cameras"].values():
    c.pop("distortion", None)
json.dump(s, open(p, "w"), indent=1)
PY
for s in plain lens lens-ignored; do
  $lumifit --quiet bench truth "$work/$s" --backend "$backend"
done
fi

# A copy's cameras spoiled (distortion deleted, moved 0.3 along x), so an import has to
# restore them: spoil SCAN.
spoil() {
  python3 - "$1/scan.json" <<'PY'
import json, sys
p = sys.argv[1]; s = json.load(open(p))
for c in s["cameras"].values():
    c.pop("distortion", None)
    c["world_to_camera"][0][3] += 0.3
json.dump(s, open(p, "w"), indent=1)
PY
}

# The imported cameras against the truth, image by image: compare TRUE_SCAN IMPORTED_SCAN.
compare() {
  python3 - "$1/scan.json" "$2/scan.json" <<'PY'
import json, sys
a = json.load(open(sys.argv[1])); b = json.load(open(sys.argv[2]))
worst = 0.0
for img in a["images"]:
    ca = a["cameras"][img["camera"]]
    cb = b["cameras"][[i for i in b["images"] if i["file"] == img["file"]][0]["camera"]]
    t = max(abs(ca["world_to_camera"][i][3]) for i in range(3))
    for i in range(3):
        for j in range(4):
            scale = 1.0 if j < 3 else t
            worst = max(worst, abs(ca["world_to_camera"][i][j] - cb["world_to_camera"][i][j]) / scale)
    for k in ("fx", "fy", "cx", "cy"):
        worst = max(worst, abs(ca[k] - cb[k]) / ca["fx"])
    da, db = ca.get("distortion", {}), cb.get("distortion", {})
    for k in ("k1", "k2", "p1", "p2", "k3"):
        worst = max(worst, abs(da.get(k, 0.0) - db.get(k, 0.0)) / 0.1)
print(f"{sys.argv[2]}: imported cameras differ from the truth by {worst:.2e} (relative, worst entry)")
PY
}

# 2. COLMAP: models written by pycolmap from the lens scan's true cameras (OPENCV), and
# from the plain scan's (PINHOLE); imported into copies whose cameras were spoiled.
if [[ $parts == *2* ]]; then
for s in plain lens; do
  "$venv/bin/python" scripts/colmap_from_scan.py "$work/$s" "$work/$s-colmap"
  for kind in txt bin; do
    d="$work/$s-imported-$kind"
    rm -rf "$d" && cp -r "$work/$s" "$d"
    spoil "$d"
    $lumifit --quiet import colmap "$work/$s-colmap/$kind" --scan "$d"
    compare "$work/$s" "$d"
  done
  $lumifit --quiet bench truth "$work/$s-imported-bin" --backend "$backend"
done
fi

# 3. HDR: 5 brackets 4x apart, 8-bit (gamma 1/2.2, recovered) and 16-bit (linear), merged
# back into copies of the plain scan.
if [[ $parts == *3* ]]; then
$lumifit --quiet synth --out "$work/hdr" $synth --brackets 8
mv "$work/hdr/brackets" "$work/hdr-brackets8"
$lumifit --quiet synth --out "$work/hdr" $synth --brackets 16
mv "$work/hdr/brackets" "$work/hdr-brackets16"
for bits in 8 16; do
  d="$work/hdr-merged$bits"
  rm -rf "$d" && cp -r "$work/hdr" "$d" && rm -rf "$d/images"
  $lumifit --quiet hdr "$work/hdr-brackets$bits/brackets.json" --scan "$d"
  $lumifit --quiet bench images "$work/hdr" "$d"
done
$lumifit --quiet bench truth "$work/hdr" --backend "$backend"
for bits in 8 16; do
  $lumifit --quiet bench truth "$work/hdr-merged$bits" --backend "$backend"
done
fi

# 4. Metashape: camera XMLs in Metashape's layout (scripts/metashape_from_scan.py) from the
# plain and the lens scans' true cameras, with the identity chunk transform and with a
# similarity of scale 1.7 (the cameras in the chunk's frame, the import must bring them
# onto the mesh); imported into spoiled copies (needs part 1's scans in WORK_DIR).
if [[ $parts == *4* ]]; then
for s in plain lens; do
  for chunk in identity similarity; do
    x="$work/$s-metashape-$chunk.xml"
    python3 scripts/metashape_from_scan.py "$work/$s" "$x" --chunk "$chunk"
    d="$work/$s-metashape-$chunk"
    rm -rf "$d" && cp -r "$work/$s" "$d"
    spoil "$d"
    $lumifit --quiet import metashape "$x" --scan "$d"
    compare "$work/$s" "$d"
    $lumifit --quiet bench truth "$d" --backend "$backend"
  done
done
# The control: the similarity XML read in the chunk's frame (--chunk-frame, the chunk
# transform not applied) must come out far from the truth.
d="$work/lens-metashape-chunk-frame"
rm -rf "$d" && cp -r "$work/lens" "$d"
spoil "$d"
$lumifit --quiet import metashape "$work/lens-metashape-similarity.xml" --chunk-frame --scan "$d"
compare "$work/lens" "$d"
fi
