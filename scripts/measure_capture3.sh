#!/usr/bin/env bash
# The HDR figures of issue 18's third session (docs/measurements.md, "Issue 18: capture in,
# 2026-12-21"): the scan of section 10 (12 views x 8 lights... as measure_capture2.sh),
# 5 brackets 4x apart as 8-bit PNG, TIFF and JPEG (gamma 1/2.2, response recovered; the
# JPEG's exposure times in EXIF only) and 16-bit TIFF (linear), merged back and compared
# with the originals; then the fit on the originals, the 8-bit PNG and the JPEG merges.
# Usage: scripts/measure_capture3.sh WORK_DIR
#   FORMATS (environment): the brackets, "BITS FORMAT" comma-separated (default all four);
#   FITS: the scans fitted after merging (default "hdr hdr-mpng8 hdr-mjpeg8"; empty: none).
#   scripts/measure_capture2.sh runs its HDR part through this script.
set -euo pipefail
work=${1:?work dir}
lumifit=${LUMIFIT:-target/release/lumifit}
mkdir -p "$work"
synth="--views 12 --lights 8 --width 320 --height 240 --atlas 128 --spp 4"
$lumifit --quiet synth --out "$work/hdr" $synth
IFS=, read -r -a formats <<<"${FORMATS:-8 png,8 tiff,16 tiff,8 jpeg}"
for spec in "${formats[@]}"; do
  set -- $spec
  name="$2$1"
  rm -rf "$work/hdr-b$name" "$work/hdr-src-$name"
  $lumifit --quiet synth --out "$work/hdr-src-$name" $synth --brackets "$1" --bracket-format "$2"
  mv "$work/hdr-src-$name/brackets" "$work/hdr-b$name" && rm -rf "$work/hdr-src-$name"
  d="$work/hdr-m$name"
  rm -rf "$d" && cp -r "$work/hdr" "$d" && rm -rf "$d/images"
  $lumifit hdr "$work/hdr-b$name/brackets.json" --scan "$d" --quiet
  echo "== $name"
  $lumifit --quiet bench images "$work/hdr" "$d"
done
for s in ${FITS-hdr hdr-mpng8 hdr-mjpeg8}; do
  echo "== fit $s"
  $lumifit --quiet bench truth "$work/$s" --backend cpu
done
