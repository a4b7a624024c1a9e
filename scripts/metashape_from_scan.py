#!/usr/bin/env python3
"""Write a Metashape camera export (File > Export > Cameras, "Agisoft XML") from a lumifit
scan's true cameras, to measure `lumifit import metashape` on a file lumifit's reader did
not write. Plain Python 3, no packages.

    python3 scripts/metashape_from_scan.py SCAN_DIR OUT.xml [--chunk identity|similarity]

Written in Metashape's documented layout (its manual's appendix "Camera models", frame
cameras), not through lumifit's code: one <sensor> per scan camera with an adjusted
<calibration> (f = fy, b1 = fx - fy, cx, cy as offsets from the image centre, k1-k3, and
Metashape's P1/P2, which are OpenCV's p2/p1), one <camera> per scan image entry labelled by
the photograph's stem with its camera-to-chunk <transform> (row-major 4x4), one camera
without a transform (never aligned), and the chunk's <transform> (rotation, translation,
scale) from the chunk's frame to the world. `--chunk similarity` puts the cameras in a
chunk frame that a similarity of scale 1.7 (and a rotation and a translation) takes to the
scan's frame, so an import that ignored the chunk transform would be visibly wrong;
`identity` (the default) writes the identity.
"""

import json
import math
import os
import sys


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def transpose(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def apply(a, v):
    return [sum(a[i][k] * v[k] for k in range(3)) for i in range(3)]


def axis_angle(axis, angle):
    n = math.sqrt(sum(x * x for x in axis))
    x, y, z = (c / n for c in axis)
    c, s, C = math.cos(angle), math.sin(angle), 1.0 - math.cos(angle)
    return [[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C]]


def orthonormal(r):
    """The nearest rotation by Gram-Schmidt on the rows: synth stores rotations as f32."""
    out = []
    for row in r:
        v = list(row)
        for u in out:
            d = sum(a * b for a, b in zip(v, u))
            v = [a - d * b for a, b in zip(v, u)]
        n = math.sqrt(sum(a * a for a in v))
        out.append([a / n for a in v])
    return out


def fmt(values):
    return " ".join(repr(float(v)) for v in values)


def main(argv):
    args = [a for a in argv if not a.startswith("--")]
    chunk = "identity"
    if "--chunk" in argv:
        chunk = argv[argv.index("--chunk") + 1]
        args.remove(chunk)
    if len(args) != 2 or chunk not in ("identity", "similarity"):
        sys.exit(__doc__)
    scan_dir, out = args
    scan = json.load(open(os.path.join(scan_dir, "scan.json")))
    if chunk == "similarity":
        scale, rot, trans = 1.7, axis_angle([-0.2, 0.9, 0.4], 1.1), [10.0, -3.0, 0.5]
    else:
        scale, rot, trans = 1.0, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0] * 3
    rot_t = transpose(rot)
    sensors, cameras = [], []
    names = sorted(scan["cameras"])
    for sid, name in enumerate(names):
        c = scan["cameras"][name]
        d = c.get("distortion") or {}
        w, h = c["width"], c["height"]
        sensors.append(
            f'      <sensor id="{sid}" label="{name}" type="frame">\n'
            f'        <resolution width="{w}" height="{h}"/>\n'
            f'        <property name="pixel_width" value="0.0043"/>\n'
            f'        <property name="fixed" value="false"/>\n'
            f'        <calibration type="frame" class="adjusted">\n'
            f'          <resolution width="{w}" height="{h}"/>\n'
            f'          <f>{c["fy"]!r}</f>\n'
            f'          <cx>{c["cx"] - 0.5 * w!r}</cx>\n'
            f'          <cy>{c["cy"] - 0.5 * h!r}</cy>\n'
            f'          <b1>{c["fx"] - c["fy"]!r}</b1>\n'
            f'          <k1>{d.get("k1", 0.0)!r}</k1>\n'
            f'          <k2>{d.get("k2", 0.0)!r}</k2>\n'
            f'          <k3>{d.get("k3", 0.0)!r}</k3>\n'
            f'          <p1>{d.get("p2", 0.0)!r}</p1>\n'
            f'          <p2>{d.get("p1", 0.0)!r}</p2>\n'
            f'        </calibration>\n'
            f'      </sensor>\n')
        m = c["world_to_camera"]
        r_w2c = orthonormal([row[:3] for row in m[:3]])
        t_w2c = [m[i][3] for i in range(3)]
        r_c2w = transpose(r_w2c)
        centre = [-x for x in apply(r_c2w, t_w2c)]
        # World = scale * rot * chunk + trans, so the chunk frame holds rot^T (world - trans) / scale.
        r = matmul(rot_t, r_c2w)
        t = [x / scale for x in apply(rot_t, [centre[i] - trans[i] for i in range(3)])]
        rows = [r[0] + [t[0]], r[1] + [t[1]], r[2] + [t[2]], [0.0, 0.0, 0.0, 1.0]]
        for img in scan["images"]:
            if img["camera"] != name:
                continue
            stem = os.path.splitext(os.path.basename(img["file"]))[0]
            cameras.append(
                f'      <camera id="{len(cameras)}" sensor_id="{sid}" component_id="0" label="{stem}">\n'
                f'        <transform>{fmt(v for row in rows for v in row)}</transform>\n'
                f'      </camera>\n')
    cameras.append(
        f'      <camera id="{len(cameras)}" sensor_id="0" component_id="0" label="never_aligned"/>\n')
    xml = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<document version="2.0.0">\n'
        '  <chunk label="Chunk 1" enabled="true">\n'
        f'    <sensors next_id="{len(sensors)}">\n' + "".join(sensors) + '    </sensors>\n'
        '    <components next_id="1" active_id="0">\n'
        '      <component id="0" label="Component 1"/>\n'
        '    </components>\n'
        f'    <cameras next_id="{len(cameras)}" next_group_id="0">\n' + "".join(cameras)
        + '    </cameras>\n'
        '    <transform>\n'
        f'      <rotation locked="true">{fmt(v for row in rot for v in row)}</rotation>\n'
        f'      <translation locked="true">{fmt(trans)}</translation>\n'
        f'      <scale locked="true">{scale!r}</scale>\n'
        '    </transform>\n'
        '  </chunk>\n'
        '</document>\n')
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        f.write(xml)
    print(f"wrote {len(cameras) - 1} cameras of {len(sensors)} sensors to {out} (chunk {chunk})")


if __name__ == "__main__":
    main(sys.argv[1:])
