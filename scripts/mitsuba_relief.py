#!/usr/bin/env python3
"""A relief scan rendered by an independent renderer (Mitsuba 3), for issue 16.

The photographed surface has real displacement: a fine mesh of a sphere (radius 0.5, so a
~1 m object) displaced along the radial (base) normal by an analytic height field, bumps of
rms --amplitude at --wavelength (a sum of plane waves in 3D, normalised to that rms over the
sphere) plus grooves of depth --groove-depth (two families of parallel planes 8 wavelengths
apart cutting the sphere, a cos^8 profile across each, less its mean). scan.json names the SMOOTH base mesh
(a lat-long sphere with a non-overlapping atlas), so the fit sees the relief only in the
photographs: parallax, self-shadowing, masking and tilted shading.

Materials are not Lafortune (three patches of longitude sectors): rough plastic GGX alpha
0.25 and 0.07 (Fresnel, IOR 1.5) and a rough gold conductor (GGX alpha 0.12), the `ggx`
scene's BSDFs of scripts/mitsuba_scans.py. Cameras, lights, the pixel footprint (box filter)
and direct lighting from point lights are those of mitsuba_scans.py (imported, not copied).

Written under --out:
  scan/     scan.json, mesh.obj (the smooth base), images/*.exr       (what `lumifit fit` gets)
  novel/    the same base mesh, other cameras and lights               (views the fit never sees)
  scan/ground_truth/normals.exr  X, Y, Z: the true unit normal of the displaced surface per
            texel (object space; where the base normal through the texel centre meets it)
  scan/ground_truth/height.exr   H: the displacement along the base normal per texel, scene
            units, measured from the base mesh (as lumifit's `synth --scene displaced`)
  No materials.json / weights.exr: the materials are not Lafortune, so there is no per-texel
  BRDF truth in lumifit's format (score BRDFs on novel views instead).

Usage: python3 scripts/mitsuba_relief.py --out DIR [--amplitude 0.0014] [--wavelength 0.035]
       [--groove-depth 0.004] [--views 36 --lights-per-view 2] [--width 480 --height 360]
       [--atlas 512] [--spp 32] [--kinds scan,novel]
Needs what mitsuba_scans.py needs (mitsuba, numpy, OpenEXR).
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mitsuba_scans as ms  # noqa: E402  (sets the llvm_ad_rgb variant)

mi = ms.mi

RADIUS = 0.5


class Relief:
    """h(x) for x on the base sphere (|x| = RADIUS) and its 3D gradient."""

    def __init__(self, amplitude, wavelength, groove_depth, seed=5, waves=24):
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(waves, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        self.k = d * (2 * math.pi / wavelength)
        self.phase = rng.uniform(0, 2 * math.pi, waves)
        self.spacing = 8 * wavelength
        self.groove_depth = groove_depth
        # Groove planes: normal z, and a tilted direction (so grooves cross).
        a2 = np.array([0.8, 0.35, 0.3])
        self.groove_dirs = np.stack([[0, 0, 1.0], a2 / np.linalg.norm(a2)])
        # Normalise the bumps to rms `amplitude` over the sphere (uniform directions).
        probe = rng.normal(size=(200000, 3))
        probe = RADIUS * probe / np.linalg.norm(probe, axis=1, keepdims=True)
        self.scale = 1.0
        rms = math.sqrt(float(np.mean(self._bumps(probe)[0] ** 2)))
        self.scale = amplitude / rms if amplitude > 0 else 0.0

    def _bumps(self, x):
        arg = x @ self.k.T + self.phase
        h = self.scale * np.cos(arg).sum(1)
        g = -self.scale * np.sin(arg) @ self.k
        return h, g

    def __call__(self, x):
        """Heights and 3D gradients at points x (N x 3)."""
        h, g = self._bumps(x)
        for a in self.groove_dirs:
            phase = math.pi * (x @ a) / self.spacing
            c, s = np.cos(phase), np.sin(phase)
            # Less its mean over a period (35/128), so the base sphere is the mean surface.
            h = h - self.groove_depth * (c ** 8 - 35 / 128)
            # d/dx of -D cos^8(pi x.a / S) = 8 D cos^7 sin (pi / S) a
            g = g + (8 * self.groove_depth * c ** 7 * s * math.pi / self.spacing)[:, None] * a
        return h, g

    def surface(self, n):
        """The displaced surface over unit directions n: points and unit normals.

        The surface is r(n) = RADIUS + h(RADIUS n); its normal is along
        n - RADIUS / (RADIUS + h) * P grad h, with P the projection onto the tangent plane."""
        h, g = self(RADIUS * n)
        gt = g - (g * n).sum(1, keepdims=True) * n
        normal = n - (RADIUS / (RADIUS + h))[:, None] * gt
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        return (RADIUS + h)[:, None] * n, normal, h


def lat_long(nu, nv):
    """Directions, UVs and faces of a lat-long grid (u in [0.005, 0.995] over longitude,
    v from 0.995 at the north pole to 0.005 at the south): a non-overlapping atlas."""
    i, j = np.meshgrid(np.arange(nu + 1), np.arange(nv + 1), indexing="ij")
    phi = 2 * math.pi * i / nu
    th = math.pi * j / nv
    n = np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th)], -1).reshape(-1, 3)
    uv = np.stack([0.005 + 0.99 * i / nu, 0.995 - 0.99 * j / nv], -1).reshape(-1, 2)
    a = (i[:-1, :-1] * (nv + 1) + j[:-1, :-1]).ravel()
    b = a + (nv + 1)
    jj = j[:-1, :-1].ravel()
    faces = []
    top = jj != 0
    faces.append(np.stack([a, a + 1, b], -1)[top])
    bottom = jj != nv - 1
    faces.append(np.stack([b, a + 1, b + 1], -1)[bottom])
    return n, uv, np.concatenate(faces)


def material_of(n):
    """Three materials in six longitude sectors, the boundaries wavy in latitude."""
    phi = np.arctan2(n[:, 1], n[:, 0]) + 0.25 * np.sin(3 * np.arccos(np.clip(n[:, 2], -1, 1)))
    sector = np.floor((phi + math.pi) / (math.pi / 3)).astype(int) % 6
    return sector % 3


BASE_NU, BASE_NV = 256, 128


def write_base_obj(path):
    n, uv, faces = lat_long(BASE_NU, BASE_NV)
    v = RADIUS * n
    with open(path, "w") as f:
        f.write("# smooth base sphere of a relief scan (scripts/mitsuba_relief.py)\n")
        f.write("".join("v %.7f %.7f %.7f\n" % tuple(p) for p in v))
        f.write("".join("vn %.7f %.7f %.7f\n" % tuple(p) for p in n))
        f.write("".join("vt %.7f %.7f\n" % tuple(p) for p in uv))
        f.write("".join("f {0}/{0}/{0} {1}/{1}/{1} {2}/{2}/{2}\n".format(*(t + 1)) for t in faces))


def fine_meshes(relief, wavelength, bsdfs):
    """The photographed surface: one Mitsuba mesh per material, about 10 vertices per
    wavelength (at most 2048 around), with the analytic normals as vertex normals."""
    nu = int(min(2048, max(720, math.ceil(2 * math.pi * RADIUS / (wavelength / 10)))))
    nu += nu % 2
    nv = nu // 2
    n, uv, faces = lat_long(nu, nv)
    p, normal, _ = relief.surface(n)
    centroid = n[faces].mean(1)
    mat = material_of(centroid / np.linalg.norm(centroid, axis=1, keepdims=True))
    meshes = {}
    for m in range(3):
        f = faces[mat == m]
        used, inverse = np.unique(f.ravel(), return_inverse=True)
        props = mi.Properties()
        props["bsdf"] = mi.load_dict(bsdfs[m])
        mesh = mi.Mesh(f"part{m}", len(used), len(f), props=props, has_vertex_normals=True,
                       has_vertex_texcoords=True)
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(p[used].ravel().astype(np.float32))
        params["vertex_normals"] = mi.Float(normal[used].ravel().astype(np.float32))
        params["vertex_texcoords"] = mi.Float(uv[used].ravel().astype(np.float32))
        params["faces"] = mi.UInt32(inverse.astype(np.uint32))
        params.update()
        meshes[m] = mesh
    return meshes, (nu, nv, len(faces))


def render(folder, meshes, cams, lights, images, spp, seed):
    os.makedirs(os.path.join(folder, "images"), exist_ok=True)
    shapes = {f"part{m}": mesh for m, mesh in meshes.items()}
    for k, img in enumerate(images):
        sensor = ms.sensor_dict(np.asarray(cams[img["camera"]]["world_to_camera"]))
        sensor["sampler"]["sample_count"] = spp
        light = lights[img["light"]]
        data = mi.render(mi.load_dict(ms.point_light_scene(sensor, light, shapes)), spp=spp,
                         seed=seed + 7919 * k)
        mi.util.write_bitmap(os.path.join(folder, img["file"]), data)
        print(f"  {folder}/{img['file']}", flush=True)


def write_ground_truth(folder, relief, atlas):
    """Per texel centre: the base-mesh point under it (the base triangle found from the
    regular lat-long grid), the true surface along the base normal there, its normal and
    its height above the base mesh. Row 0 at the top (v up), zero where there is no surface."""
    w, h = atlas
    i, jv = np.meshgrid(np.arange(w), np.arange(h), indexing="xy")
    u = (i + 0.5) / w
    v = (jv + 0.5) / h
    # Grid coordinates of the base mesh: s over longitude cells, t over latitude cells.
    s = (u - 0.005) / 0.99 * BASE_NU
    t = (0.995 - v) / 0.99 * BASE_NV
    inside = (s >= 0) & (s <= BASE_NU) & (t >= 0) & (t <= BASE_NV)
    s, t = np.clip(s, 0, BASE_NU - 1e-9), np.clip(t, 0, BASE_NV - 1e-9)
    ci, cj = np.floor(s).astype(int), np.floor(t).astype(int)
    fs, ft = s - ci, t - cj

    def vert(a, b):
        phi = 2 * math.pi * a / BASE_NU
        th = math.pi * b / BASE_NV
        return np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th)], -1)

    # Cell corners: A (i, j), B (i+1, j), A1 (i, j+1), B1 (i+1, j+1). Triangles (A, A1, B)
    # where fs + ft <= 1, else (B, A1, B1): barycentric interpolation of positions and normals.
    A, B, A1, B1 = vert(ci, cj), vert(ci + 1, cj), vert(ci, cj + 1), vert(ci + 1, cj + 1)
    lower = (fs + ft <= 1)[..., None]
    fs3, ft3 = fs[..., None], ft[..., None]
    n_base = np.where(lower, A * (1 - fs3 - ft3) + B * fs3 + A1 * ft3,
                      B * (1 - ft3) + A1 * (1 - fs3) + B1 * (fs3 + ft3 - 1))
    p_base = RADIUS * n_base  # vertices are RADIUS * their normals
    d = n_base / np.linalg.norm(n_base, axis=-1, keepdims=True)
    flat_p, flat_d = p_base.reshape(-1, 3), d.reshape(-1, 3)
    # The point where the base normal meets r(n) = RADIUS + h(n): a few fixed-point steps
    # on the distance along the normal (the base normal is nearly radial).
    dist = np.zeros(len(flat_p))
    for _ in range(4):
        q = flat_p + dist[:, None] * flat_d
        n_q = q / np.linalg.norm(q, axis=1, keepdims=True)
        pts, _, _ = relief.surface(n_q)
        dist = dist + (np.linalg.norm(pts, axis=1) - np.linalg.norm(q, axis=1)) / np.maximum((n_q * flat_d).sum(1), 0.5)
    q = flat_p + dist[:, None] * flat_d
    _, normal, _ = relief.surface(q / np.linalg.norm(q, axis=1, keepdims=True))
    normal = normal.reshape(h, w, 3) * inside[..., None]
    height = dist.reshape(h, w) * inside
    # Row 0 at the top: texel row jv counts from v = 0 (bottom).
    normal, height = normal[::-1], height[::-1]
    gt = os.path.join(folder, "ground_truth")
    os.makedirs(gt, exist_ok=True)
    ms.write_exr(os.path.join(gt, "normals.exr"), {c: normal[..., k] for k, c in enumerate("XYZ")})
    ms.write_exr(os.path.join(gt, "height.exr"), {"H": height})
    covered = inside[::-1]
    return float(np.sqrt(np.mean(height[covered] ** 2)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--amplitude", type=float, default=0.0014, help="rms of the bumps, scene units")
    ap.add_argument("--wavelength", type=float, default=0.035, help="wavelength of the bumps, scene units")
    ap.add_argument("--groove-depth", type=float, default=0.004)
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--lights-per-view", type=int, default=2)
    ap.add_argument("--novel-views", type=int, default=6)
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--atlas", type=int, default=512)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--noise-seed", type=int, default=0)
    ap.add_argument("--kinds", default="scan,novel")
    a = ap.parse_args()

    # mitsuba_scans' cameras read its module-level image size; keep its field of view.
    ms.FX = ms.FX * a.width / ms.W
    ms.W, ms.H = a.width, a.height
    relief = Relief(a.amplitude, a.wavelength, a.groove_depth)
    t0 = time.time()
    meshes, (nu, nv, nf) = fine_meshes(relief, a.wavelength, ms.bsdf_dicts("ggx"))
    print(f"fine mesh {nu}x{nv} ({nf} triangles), {time.time() - t0:.1f} s", flush=True)
    for kind, views, lpv, seed in [("scan", a.views, a.lights_per_view, 1), ("novel", a.novel_views, 1, 91)]:
        if kind not in a.kinds.split(","):
            continue
        folder = os.path.join(a.out, kind)
        os.makedirs(folder, exist_ok=True)
        write_base_obj(os.path.join(folder, "mesh.obj"))
        cams, lights, images = ms.rig(views, lpv, seed, -0.6)
        with open(os.path.join(folder, "scan.json"), "w") as f:
            json.dump({"format": "lumifit-scan/1", "mesh": "mesh.obj", "texture_size": [a.atlas, a.atlas],
                       "cameras": cams, "lights": lights, "images": images}, f, indent=1)
        if kind == "scan":
            rms = write_ground_truth(folder, relief, (a.atlas, a.atlas))
            print(f"ground truth: height rms {rms * 1000:.3f} mm over the covered texels", flush=True)
        t1 = time.time()
        print(f"{kind}: {len(images)} images", flush=True)
        render(folder, meshes, cams, lights, images, a.spp, a.noise_seed)
        print(f"{kind}: rendered in {time.time() - t1:.0f} s", flush=True)
    with open(os.path.join(a.out, "relief.json"), "w") as f:
        json.dump({"amplitude": a.amplitude, "wavelength": a.wavelength, "groove_depth": a.groove_depth,
                   "radius": RADIUS, "fine_mesh": [nu, nv], "views": a.views,
                   "lights_per_view": a.lights_per_view, "size": [a.width, a.height], "atlas": a.atlas,
                   "spp": a.spp}, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
