#!/usr/bin/env python3
"""Copy a scan and give every photograph a mask that drops a random share of its pixels.

A sample is rejected when its bilinear read touches a masked pixel (docs/format.md,
"Masks"), so masking a share p of the pixels drops about 1 - (1 - p)^4 of the samples:
p = 0.0025 drops about 1% (the fit's report.json counts them under `masked`). Used by
scripts/stability_bench.sh for the "1% of the samples dropped" perturbation.

Usage: python3 scripts/drop_samples.py SCAN OUT [--pixels 0.0025] [--seed 5]
Needs only Python's standard library.
"""
import argparse
import json
import os
import random
import shutil
import struct
import zlib


def write_png_grey(path, width, height, rows):
    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    raw = b"".join(b"\x00" + bytes(r) for r in rows)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw, 6)))
        f.write(chunk(b"IEND", b""))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scan")
    ap.add_argument("out")
    ap.add_argument("--pixels", type=float, default=0.0025)
    ap.add_argument("--seed", type=int, default=5)
    a = ap.parse_args()
    if not 0.0 <= a.pixels < 1.0:
        raise SystemExit("--pixels must be in [0, 1)")
    if os.path.exists(a.out):
        raise SystemExit(f"{a.out} exists; give a new folder")
    with open(os.path.join(a.scan, "scan.json")) as f:
        scan = json.load(f)
    shutil.copytree(a.scan, a.out, ignore=shutil.ignore_patterns("ground_truth"))
    os.makedirs(os.path.join(a.out, "masks"), exist_ok=True)
    rng = random.Random(a.seed)
    dropped = total = 0
    for img in scan["images"]:
        cam = scan["cameras"][img["camera"]]
        w, h = int(cam["width"]), int(cam["height"])
        rows = []
        for _ in range(h):
            row = [0 if rng.random() < a.pixels else 255 for _ in range(w)]
            dropped += row.count(0)
            rows.append(row)
        total += w * h
        name = "masks/" + os.path.splitext(os.path.basename(img["file"]))[0] + ".png"
        write_png_grey(os.path.join(a.out, name), w, h, rows)
        img["mask"] = name
    with open(os.path.join(a.out, "scan.json"), "w") as f:
        json.dump(scan, f, indent=1)
    print(f"{a.out}: {dropped} of {total} pixels masked ({100.0 * dropped / total:.3f}%)")


if __name__ == "__main__":
    main()
