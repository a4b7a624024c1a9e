#!/usr/bin/env python3
"""Test scans rendered by an independent renderer (Mitsuba 3), for the fidelity benchmark.

Nothing here comes from lumifit: the geometry (a torus with a sphere floating in its hole,
so the two shadow and occlude each other), its UV atlas, the cameras, the lights and the
pictures are made by this script and by Mitsuba's path tracer (direct lighting from point
lights, as docs/format.md's radiometry says; pixels integrated over their footprint).

Each scene is written as three folders under --out/SCENE:
  scan/    scan.json, mesh.obj, images/*.exr        (what `lumifit fit` gets)
  novel/   the same mesh, other cameras and lights   (views the fit never sees)
  scan/ground_truth/  materials.json + weights.exr + normals.exr in lumifit's output format
           where the materials are Lafortune (so `lumifit evaluate` scores per-texel BRDFs)

Scenes:
  lafortune   orange diffuse-dominant (n 4), green glossy (n 30), gold with per-channel
              exponents 90 / 75 / 60 on the floating sphere — a Lafortune BSDF written here
              as a Mitsuba plugin (Mitsuba has none)
  ggx         rough plastic GGX alpha 0.25 and alpha 0.07 (Fresnel, IOR 1.5) on the torus,
              a rough gold conductor (GGX alpha 0.12, Fresnel from Au's complex IOR) on the sphere

Usage: python3 scripts/mitsuba_scans.py --out DIR [--scene lafortune|ggx|all] [--spp 32]
       [--noise-seed K] [--kinds scan,novel]
Needs: pip install mitsuba numpy OpenEXR (Mitsuba 3.9.1), and on Debian 12 `apt-get install libllvm19`.
"""
import argparse
import json
import math
import os
import sys

import numpy as np

import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
import drjit as dr  # noqa: E402

# ----------------------------------------------------------------------------------------
# Geometry: torus (axis z) and a sphere in its hole, one OBJ with a non-overlapping atlas.

R_MAJOR, R_MINOR, R_SPHERE = 0.55, 0.22, 0.24
SPHERE_CENTRE = np.array([0.0, 0.0, 0.06])


def torus(nu=128, nv=48):
    verts, normals, uvs, faces = [], [], [], []
    for i in range(nu + 1):
        phi = 2 * math.pi * i / nu
        for j in range(nv + 1):
            th = 2 * math.pi * j / nv
            c = np.array([math.cos(phi), math.sin(phi), 0.0])
            n = c * math.cos(th) + np.array([0, 0, 1.0]) * math.sin(th)
            verts.append(c * R_MAJOR + n * R_MINOR)
            normals.append(n)
            # torus: u in [0.005, 0.695], v in [0.005, 0.995]
            uvs.append((0.005 + 0.69 * i / nu, 0.005 + 0.99 * j / nv))
    for i in range(nu):
        for j in range(nv):
            a = i * (nv + 1) + j
            b = (i + 1) * (nv + 1) + j
            faces.append((a, b, b + 1))
            faces.append((a, b + 1, a + 1))
    return verts, normals, uvs, faces


def sphere(nu=64, nv=32):
    verts, normals, uvs, faces = [], [], [], []
    for i in range(nu + 1):
        phi = 2 * math.pi * i / nu
        for j in range(nv + 1):
            th = math.pi * j / nv
            n = np.array([math.sin(th) * math.cos(phi), math.sin(th) * math.sin(phi), math.cos(th)])
            verts.append(SPHERE_CENTRE + R_SPHERE * n)
            normals.append(n)
            uvs.append((0.705 + 0.29 * i / nu, 0.995 - 0.99 * j / nv))
    for i in range(nu):
        for j in range(nv):
            a = i * (nv + 1) + j
            b = (i + 1) * (nv + 1) + j
            if j != 0:
                faces.append((a, a + 1, b))
            if j != nv - 1:
                faces.append((b, a + 1, b + 1))
    return verts, normals, uvs, faces


def part_of_torus_vertex(v):
    """Material of a torus point: 0 where x > 0.12 y (a slanted half), 1 elsewhere."""
    return 0 if v[0] > 0.12 * v[1] else 1


def write_obj(path, parts):
    """parts: list of (verts, normals, uvs, faces); one OBJ, vertices shared per part."""
    with open(path, "w") as f:
        f.write("# torus with a floating sphere (scripts/mitsuba_scans.py)\n")
        base = 0
        for verts, normals, uvs, faces in parts:
            for v in verts:
                f.write("v %.7f %.7f %.7f\n" % tuple(v))
            for n in normals:
                f.write("vn %.7f %.7f %.7f\n" % tuple(n))
            for t in uvs:
                f.write("vt %.7f %.7f\n" % t)
            for a, b, c in faces:
                a, b, c = a + base + 1, b + base + 1, c + base + 1
                f.write(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}\n")
            base += len(verts)


def split_by_material(parts, material_of_face):
    """One OBJ per material (Mitsuba gives a shape one BSDF): faces grouped."""
    groups = {}
    for p, (verts, normals, uvs, faces) in enumerate(parts):
        for face in faces:
            m = material_of_face(p, verts, face)
            groups.setdefault(m, []).append((p, face))
    return groups


# ----------------------------------------------------------------------------------------
# A Lafortune BSDF for Mitsuba (docs/format.md section 2), per-channel parameters.


class Lafortune(mi.BSDF):
    def __init__(self, props):
        mi.BSDF.__init__(self, props)
        spec = json.loads(props["spec"])
        self.rho = mi.Color3f(*spec["rho_d"])
        self.lobes = [(mi.Color3f(*l["cxy"]), mi.Color3f(*l["cz"]), mi.Color3f(*l["n"])) for l in spec["lobes"]]
        self.m_flags = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        self.m_components = [self.m_flags]

    def _f(self, wi, wo):
        f = self.rho / math.pi
        for cxy, cz, n in self.lobes:
            base = cxy * (wi.x * wo.x + wi.y * wo.y) + cz * (wi.z * wo.z)
            f += dr.select(base > 0, dr.power(dr.maximum(base, 1e-30), n), 0.0)
        return f

    def eval(self, ctx, si, wo, active=True):
        ok = active & (si.wi.z > 0) & (wo.z > 0)
        return dr.select(ok, self._f(si.wi, wo) * wo.z, 0.0)

    def pdf(self, ctx, si, wo, active=True):
        ok = active & (si.wi.z > 0) & (wo.z > 0)
        return dr.select(ok, mi.warp.square_to_cosine_hemisphere_pdf(wo), 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def sample(self, ctx, si, sample1, sample2, active=True):
        wo = mi.warp.square_to_cosine_hemisphere(sample2)
        bs = mi.BSDFSample3f()
        bs.wo = wo
        bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(wo)
        bs.eta = 1.0
        bs.sampled_type = mi.UInt32(+mi.BSDFFlags.GlossyReflection)
        bs.sampled_component = 0
        ok = active & (si.wi.z > 0) & (bs.pdf > 0)
        value = dr.select(ok, self._f(si.wi, wo) * wo.z / dr.maximum(bs.pdf, 1e-12), 0.0)
        return bs, value

    def traverse(self, callback):
        pass

    def to_string(self):
        return "Lafortune[]"


mi.register_bsdf("lafortune_test", lambda props: Lafortune(props))

LAFORTUNE = [
    # orange, diffuse-dominant, broad lobe
    {"rho_d": [0.62, 0.30, 0.08], "lobes": [{"cxy": [-0.55, -0.55, -0.55], "cz": [0.58, 0.58, 0.58], "n": [4.0, 4.0, 4.0]}]},
    # green glossy
    {"rho_d": [0.08, 0.35, 0.10], "lobes": [{"cxy": [-1.0, -1.0, -1.0], "cz": [1.0, 1.0, 1.0], "n": [30.0, 30.0, 30.0]}]},
    # gold, sharp, per-channel exponents
    {"rho_d": [0.03, 0.02, 0.01], "lobes": [{"cxy": [-1.03, -1.02, -1.01], "cz": [1.0, 0.99, 0.97], "n": [90.0, 75.0, 60.0]}]},
]


def bsdf_dicts(scene):
    if scene == "lafortune":
        return [{"type": "lafortune_test", "spec": json.dumps(m)} for m in LAFORTUNE]
    if scene == "ggx":
        return [
            {"type": "roughplastic", "distribution": "ggx", "alpha": 0.25, "int_ior": 1.5,
             "diffuse_reflectance": {"type": "rgb", "value": [0.55, 0.22, 0.08]}, "nonlinear": False},
            {"type": "roughplastic", "distribution": "ggx", "alpha": 0.07, "int_ior": 1.5,
             "diffuse_reflectance": {"type": "rgb", "value": [0.06, 0.30, 0.10]}, "nonlinear": False},
            {"type": "roughconductor", "distribution": "ggx", "alpha": 0.12, "material": "Au"},
        ]
    raise SystemExit(f"unknown scene {scene}")


# ----------------------------------------------------------------------------------------
# Cameras (OpenCV convention of docs/format.md) and lights.

W, H, FX = 320, 240, 380.0


def look_at(eye, target, up=(0, 0, 1)):
    """world_to_camera (4x4, row-major) of an OpenCV camera at eye looking at target."""
    eye, target, up = map(np.asarray, (eye, target, up))
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0, 1.0, 0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)  # down in the image
    r = np.stack([x, y, z])
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = -r @ eye
    return m


def fib_dirs(n, z_min, seed):
    rng = np.random.default_rng(seed)
    out = []
    golden = math.pi * (3 - math.sqrt(5))
    off = rng.uniform(0, 2 * math.pi)
    for i in range(n):
        z = z_min + (1 - z_min) * (i + 0.5) / n
        r = math.sqrt(1 - z * z)
        a = i * golden + off
        out.append(np.array([r * math.cos(a), r * math.sin(a), z]))
    return out


def point_light_scene(sensor, light, shapes):
    """A scene dict: `shapes` lit by one point light (a scan.json light entry), direct
    lighting only, seen by `sensor`."""
    scene = {"type": "scene",
             "integrator": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0},
             "sensor": sensor,
             "light": {"type": "point", "position": light["position"],
                       "intensity": {"type": "rgb", "value": light["intensity"]}}}
    scene.update(shapes)
    return scene


def sensor_dict(w2c):
    c2w = np.linalg.inv(w2c)
    eye = c2w[:3, 3]
    fwd = c2w[:3, 2]
    down = c2w[:3, 1]
    fov = math.degrees(2 * math.atan(W / (2 * FX)))
    return {
        "type": "perspective",
        "fov": fov,
        "fov_axis": "x",
        "near_clip": 0.05,
        "far_clip": 100.0,
        "to_world": mi.ScalarTransform4f().look_at(origin=eye.tolist(), target=(eye + fwd).tolist(), up=(-down).tolist()),
        "film": {"type": "hdrfilm", "width": W, "height": H, "pixel_format": "rgb",
                 "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": 32},
    }


def rig(n_views, lights_per_view, seed, z_min):
    """Cameras on a sphere (radius 2.1) above z_min, lights on a sphere (radius 2.8);
    each view gets `lights_per_view` lights: one near the camera, the others spread."""
    cams = {}
    lights = {}
    images = []
    dirs = fib_dirs(n_views, z_min, seed)
    light_dirs = fib_dirs(max(8, n_views), z_min, seed + 100)
    for k, d in enumerate(light_dirs):
        lights[f"light{k:02d}"] = {"position": (2.8 * d).tolist(), "intensity": [7.0, 7.0, 7.0]}
    rng = np.random.default_rng(seed + 7)
    for v, d in enumerate(dirs):
        eye = 2.1 * d
        cams[f"cam{v:02d}"] = {"width": W, "height": H, "fx": FX, "fy": FX, "cx": W / 2, "cy": H / 2,
                               "world_to_camera": look_at(eye, [0, 0, 0]).tolist()}
        order = sorted(range(len(light_dirs)), key=lambda k: -float(light_dirs[k] @ d))
        chosen = [order[0]] + list(rng.choice(order[1:len(order) // 2 + 1], lights_per_view - 1, replace=False))
        for k in chosen:
            images.append({"file": f"images/cam{v:02d}_light{k:02d}.exr", "camera": f"cam{v:02d}", "light": f"light{k:02d}"})
    return cams, lights, images


def render_scan(folder, scene, cams, lights, images, spp, groups, part_meshes, seed=0):
    os.makedirs(os.path.join(folder, "images"), exist_ok=True)
    bsdfs = bsdf_dicts(scene)
    shapes = {}
    for m, faces in groups.items():
        path = os.path.join(folder, f"part{m}.obj.tmp")
        write_group_obj(path, part_meshes, faces)
        shapes[f"part{m}"] = {"type": "obj", "filename": path, "bsdf": bsdfs[m], "face_normals": False}
    for img in images:
        cam = cams[img["camera"]]
        light = lights[img["light"]]
        sensor = sensor_dict(np.asarray(cam["world_to_camera"]))
        sensor["sampler"]["sample_count"] = spp
        sc = mi.load_dict(point_light_scene(sensor, light, shapes))
        img_data = mi.render(sc, spp=spp, seed=seed + 7919 * images.index(img))
        mi.util.write_bitmap(os.path.join(folder, img["file"]), img_data)
        print(f"  {folder}/{img['file']}", flush=True)
    for m in groups:
        os.remove(os.path.join(folder, f"part{m}.obj.tmp"))


def write_group_obj(path, parts, faces):
    with open(path, "w") as f:
        index = {}
        out_v, out_n, out_t, out_f = [], [], [], []
        for p, face in faces:
            verts, normals, uvs, _ = parts[p]
            ids = []
            for a in face:
                key = (p, a)
                if key not in index:
                    index[key] = len(out_v) + 1
                    out_v.append(verts[a])
                    out_n.append(normals[a])
                    out_t.append(uvs[a])
                ids.append(index[key])
            out_f.append(ids)
        for v in out_v:
            f.write("v %.7f %.7f %.7f\n" % tuple(v))
        for n in out_n:
            f.write("vn %.7f %.7f %.7f\n" % tuple(n))
        for t in out_t:
            f.write("vt %.7f %.7f\n" % t)
        for a, b, c in out_f:
            f.write(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}\n")


def write_ground_truth(folder, parts, material_of_face, atlas):
    """Per texel: a one-hot weight of the material of the face under the texel centre
    (found by rasterising the atlas; the render gives each face one material, so this is
    what the photographs show), and the interpolated mesh normal."""
    import struct  # noqa: F401
    w_tex, h_tex = atlas
    k = len(LAFORTUNE)
    weights = np.zeros((k, h_tex, w_tex), np.float32)
    normals = np.zeros((3, h_tex, w_tex), np.float32)
    for p, (verts, nrm, uvs, faces) in enumerate(parts):
        verts, nrm, uvs = np.asarray(verts), np.asarray(nrm), np.asarray(uvs)
        for face in faces:
            t = uvs[list(face)] * [w_tex, h_tex]
            lo = np.floor(t.min(0)).astype(int)
            hi = np.ceil(t.max(0)).astype(int)
            (x0, y0), (x1, y1), (x2, y2) = t
            den = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
            if abs(den) < 1e-12:
                continue
            for i in range(max(lo[0], 0), min(hi[0] + 1, w_tex)):
                for jv in range(max(lo[1], 0), min(hi[1] + 1, h_tex)):
                    px, py = i + 0.5, jv + 0.5
                    l0 = ((y1 - y2) * (px - x2) + (x2 - x1) * (py - y2)) / den
                    l1 = ((y2 - y0) * (px - x2) + (x0 - x2) * (py - y2)) / den
                    l2 = 1 - l0 - l1
                    if min(l0, l1, l2) < -1e-9:
                        continue
                    pos = l0 * verts[face[0]] + l1 * verts[face[1]] + l2 * verts[face[2]]
                    n = l0 * nrm[face[0]] + l1 * nrm[face[1]] + l2 * nrm[face[2]]
                    n /= np.linalg.norm(n)
                    row = h_tex - 1 - jv  # v up, row 0 at the top
                    weights[:, row, i] = 0
                    weights[material_of_face(p, verts, face), row, i] = 1
                    normals[:, row, i] = n
    gt = os.path.join(folder, "ground_truth")
    os.makedirs(gt, exist_ok=True)
    write_exr(os.path.join(gt, "weights.exr"), {f"w{c}": weights[c] for c in range(k)})
    write_exr(os.path.join(gt, "normals.exr"), {"X": normals[0], "Y": normals[1], "Z": normals[2]})
    with open(os.path.join(gt, "materials.json"), "w") as f:
        json.dump({"model": "lafortune", "clusters": LAFORTUNE}, f, indent=1)


def write_exr(path, channels):
    """Float channels, one EXR (OpenEXR's own Python binding; pip install OpenEXR)."""
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {n: np.ascontiguousarray(v, np.float32) for n, v in channels.items()}).write(path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--scene", default="all", choices=["lafortune", "ggx", "all"])
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--views", type=int, default=24)
    ap.add_argument("--lights-per-view", type=int, default=2)
    ap.add_argument("--novel-views", type=int, default=6)
    ap.add_argument("--atlas", type=int, default=256)
    ap.add_argument("--noise-seed", type=int, default=0,
                    help="Mitsuba's sampler seed: another value gives the same scan with other Monte Carlo noise")
    ap.add_argument("--kinds", default="scan,novel", help="which folders to render (scan, novel)")
    a = ap.parse_args()

    parts = [torus(), sphere()]

    def material_of_point(p, pos):
        return 2 if p == 1 else part_of_torus_vertex(pos)

    def material_of_face(p, verts, face):
        c = sum(np.asarray(verts[i]) for i in face) / 3
        return material_of_point(p, c)

    groups = split_by_material(parts, material_of_face)
    scenes = ["lafortune", "ggx"] if a.scene == "all" else [a.scene]
    for scene in scenes:
        for kind, views, lpv, seed in [("scan", a.views, a.lights_per_view, 1), ("novel", a.novel_views, 1, 91)]:
            if kind not in a.kinds.split(","):
                continue
            folder = os.path.join(a.out, scene, kind)
            os.makedirs(folder, exist_ok=True)
            write_obj(os.path.join(folder, "mesh.obj"), parts)
            cams, lights, images = rig(views, lpv, seed, -0.6)
            with open(os.path.join(folder, "scan.json"), "w") as f:
                json.dump({"format": "lumifit-scan/1", "mesh": "mesh.obj", "texture_size": [a.atlas, a.atlas],
                           "cameras": cams, "lights": lights, "images": images}, f, indent=1)
            print(f"{scene}/{kind}: {len(images)} images", flush=True)
            render_scan(folder, scene, cams, lights, images, a.spp, groups, parts, a.noise_seed)
            if scene == "lafortune" and kind == "scan":
                write_ground_truth(folder, parts, material_of_face, (a.atlas, a.atlas))


if __name__ == "__main__":
    sys.exit(main())
