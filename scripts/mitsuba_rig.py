#!/usr/bin/env python3
"""Mirror-sphere calibration rigs rendered by Mitsuba 3, an independent renderer, for
`lumifit calibrate-lights` (issue 21). Outside CI: needs a venv with mitsuba and numpy
(see docs/measurements.md).

  mitsuba_rig.py render --out /work/rigs/A --seed 1 [rig options]
      writes calibration.json (lumifit-light-calibration/1), images/*.exr, truth.json,
      and a copy with 2% multiplicative image noise (added before the clipping, as in a
      sensor): calibration_noise2.json, images_noise2/*.exr. With --ring-flash also a
      photograph per camera lit by a flash at the camera (a point light at its centre; issue 18) and
      calibration_flash.json / calibration_flash_noise2.json, which omit the spheres:
      calibrate-lights finds them from those photographs.
  mitsuba_rig.py evaluate --rig /work/rigs/A --report report.json
      prints the light position errors (% of each light's distance to the spheres'
      centroid) and the highlight errors in pixels against the true specular point; for
      a report with found spheres, also their centre errors (% of the rig's size: the
      diameter of the sphere around the spheres' centroid that holds them all) and
      radius errors (%).
  mitsuba_rig.py silhouettes --scan SCAN [--masks]
      re-renders a `lumifit synth --perturb-poses` scan's photographs (and with --masks its
      object masks, from ray coverage) at the true poses; --material glossy-checker
      renders a checkerboard under a GGX coat instead of white diffuse.
  mitsuba_rig.py pose-error --scan SCAN
      mean vertex reprojection error of scan.json's poses against the true ones.

Camera conventions: lumifit/OpenCV (x right, y down, z forward, pixel centres at
i + 0.5, world_to_camera = [R | t]). Mitsuba's camera looks along its local +z with local
+x to the image's left and +y up, so to_world = [-r0, -r1, r2, C] with r_i the rows of R.
The script checks this (and the principal point) against Mitsuba's own sample_ray.
"""

import argparse
import json
import math
import os
import sys

import numpy as np


def mitsuba():
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    return mi


def look_at_rows(centre, target, up=(0.0, 1.0, 0.0)):
    """world_to_camera rows (OpenCV) of a camera at `centre` looking at `target`."""
    c = np.asarray(centre, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))  # right: y down, z forward
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    t = -r @ c
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def sensor_dict(mi, cam, spp, crop=None):
    r = np.asarray(cam["world_to_camera"])[:3, :3]
    t = np.asarray(cam["world_to_camera"])[:3, 3]
    c = -r.T @ t
    to_world = np.eye(4)
    to_world[:3, 0] = -r[0]
    to_world[:3, 1] = -r[1]
    to_world[:3, 2] = r[2]
    to_world[:3, 3] = c
    w, h = cam["width"], cam["height"]
    fov = 2.0 * math.degrees(math.atan(0.5 * w / cam["fx"]))
    film = {
        "type": "hdrfilm",
        "width": w,
        "height": h,
        "rfilter": {"type": "box"},
        "pixel_format": "rgb",
        "component_format": "float32",
    }
    if crop is not None:
        film["crop_offset_x"], film["crop_offset_y"], film["crop_width"], film["crop_height"] = crop
    return {
        "type": "perspective",
        "fov": fov,
        "fov_axis": "x",
        # Mitsuba: offsets of the film centre from the principal point, in units of the
        # film's width and height (the sign found by check_camera).
        "principal_point_offset_x": (0.5 * w - cam["cx"]) / w,
        "principal_point_offset_y": (0.5 * h - cam["cy"]) / h,
        "to_world": mi.ScalarTransform4f(to_world.tolist()),
        "film": film,
        "sampler": {"type": "independent", "sample_count": spp},
    }


def check_camera(mi, cam):
    """Largest distance (px) between pixel centres and where OpenCV projects Mitsuba's
    rays through them."""
    sensor = mi.load_dict(sensor_dict(mi, cam, 1))
    m = np.asarray(cam["world_to_camera"])
    r = m[:3, :3]
    worst = 0.0
    w, h = cam["width"], cam["height"]
    for px, py in [(0.5, 0.5), (w - 0.5, 0.5), (w / 3 + 0.5, 2 * h / 3 + 0.5), (w - 0.5, h - 0.5)]:
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(px / w, py / h), mi.Point2f(0.5, 0.5))
        d = np.array([ray.d.x[0], ray.d.y[0], ray.d.z[0]], float)
        q = r @ d
        u = cam["fx"] * q[0] / q[2] + cam["cx"]
        v = cam["fy"] * q[1] / q[2] + cam["cy"]
        worst = max(worst, math.hypot(u - px, v - py))
    return worst


def random_unit(rng):
    while True:
        v = rng.uniform(-1, 1, 3)
        n = np.linalg.norm(v)
        if 0.1 < n <= 1:
            return v / n


def segment_distance(p, a, b):
    ab = b - a
    s = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + s * ab))


def specular_point(camera, light, centre, radius):
    """The point of the sphere whose normal bisects the directions to camera and light."""
    n = camera - centre + light - centre
    n /= np.linalg.norm(n)
    for _ in range(200):
        p = centre + radius * n
        a = camera - p
        b = light - p
        m = a / np.linalg.norm(a) + b / np.linalg.norm(b)
        m /= np.linalg.norm(m)
        if np.linalg.norm(m - n) < 1e-15:
            break
        n = m
    return centre + radius * n


def project(cam, p):
    m = np.asarray(cam["world_to_camera"])
    q = m[:3, :3] @ p + m[:3, 3]
    return np.array([cam["fx"] * q[0] / q[2] + cam["cx"], cam["fy"] * q[1] / q[2] + cam["cy"]])


def make_rig(a):
    rng = np.random.default_rng(a.seed)
    spheres = []
    while len(spheres) < a.spheres:
        r = rng.uniform(*a.sphere_radius)
        c = rng.uniform(-a.spread, a.spread, 3) * np.array([1.0, 0.6, 1.0])
        if all(np.linalg.norm(c - np.asarray(s["centre"])) > r + s["radius"] + 0.08 for s in spheres):
            spheres.append({"centre": c.tolist(), "radius": float(r)})
    centroid = np.mean([s["centre"] for s in spheres], axis=0)
    cams = {}
    while len(cams) < a.cameras:
        d = random_unit(rng)
        if d[2] < 0.35 or abs(d[1]) > 0.6:
            continue  # cameras on the front half, not from straight above or below
        if any(d @ np.asarray(v["_dir"]) > 0.9 for v in cams.values()):
            continue
        dist = rng.uniform(*a.camera_distance)
        centre = centroid + d * dist
        target = centroid + rng.uniform(-0.03, 0.03, 3)
        m = look_at_rows(centre, target)
        reach = max(np.linalg.norm(np.asarray(s["centre"]) - centroid) + s["radius"] for s in spheres)
        half = math.asin(min(0.99, reach / dist)) * a.margin
        f = 0.5 * a.height / math.tan(half)
        cams[f"cam{len(cams):02d}"] = {
            "width": a.width,
            "height": a.height,
            "fx": f,
            "fy": f,
            "cx": a.width / 2 + rng.uniform(-6, 6),
            "cy": a.height / 2 + rng.uniform(-6, 6),
            "world_to_camera": m.tolist(),
            "_dir": d.tolist(),
        }
    camera_centres = []
    for c in cams.values():
        m = np.asarray(c["world_to_camera"])
        camera_centres.append(-m[:3, :3].T @ m[:3, 3])
    lights = {}
    while len(lights) < a.lights:
        d = random_unit(rng)
        if d[1] < -0.3:
            continue
        p = centroid + d * rng.uniform(*a.light_distance)
        # A bulb must not hide a sphere from a camera, nor sit inside another object.
        ok = True
        for cc in camera_centres:
            for s in spheres:
                if segment_distance(p, cc, np.asarray(s["centre"])) < s["radius"] + a.bulb + 0.02:
                    ok = False
        if ok:
            lights[f"light{len(lights):02d}"] = {"position": p.tolist()}
    for c in cams.values():
        del c["_dir"]
    return spheres, cams, lights


def scene_dict(mi, a, spheres, light, cam, spp, crop=None):
    s = {"type": "scene", "integrator": {"type": "path", "max_depth": 5}}
    s["sensor"] = sensor_dict(mi, cam, spp, crop)
    bsdf = (
        {"type": "roughconductor", "material": "Cr", "distribution": "ggx", "alpha": a.alpha}
        if a.alpha > 0
        else {"type": "conductor", "material": "Cr"}
    )
    for i, sp in enumerate(spheres):
        s[f"sphere{i}"] = {"type": "sphere", "center": sp["centre"], "radius": sp["radius"], "bsdf": bsdf}
    if light is None:
        s["room"] = {"type": "constant", "radiance": {"type": "rgb", "value": [a.ambient] * 3}}
        return s
    # A bulb: a small spherical area emitter whose total power gives the requested
    # radiance; its own surface is black.
    s["bulb"] = {
        "type": "sphere",
        "center": light["position"],
        "radius": a.bulb,
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
        "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [a.radiance] * 3}},
    }
    s["room"] = {"type": "constant", "radiance": {"type": "rgb", "value": [a.ambient] * 3}}
    return s


def render(a):
    mi = mitsuba()
    spheres, cams, lights = make_rig(a)
    worst = max(check_camera(mi, c) for c in cams.values())
    print(f"camera convention check: worst reprojection {worst:.2e} px")
    if worst > 1e-3:
        sys.exit("Mitsuba's camera does not match the OpenCV intrinsics")
    os.makedirs(os.path.join(a.out, "images"), exist_ok=True)
    os.makedirs(os.path.join(a.out, "images_noise2"), exist_ok=True)
    rng = np.random.default_rng(a.seed + 1000)
    images, clipped = [], []
    for ci, (cid, cam) in enumerate(cams.items()):
        m = np.asarray(cam["world_to_camera"])
        cc = -m[:3, :3].T @ m[:3, 3]
        for li, (lid, light) in enumerate(lights.items()):
            scene = mi.load_dict(scene_dict(mi, a, spheres, light, cam, a.spp))
            img = np.array(mi.render(scene), dtype=np.float32)
            peak = 0.0
            # Around every true specular point, many more samples: a sensor integrates the
            # highlight's edge exactly, and the test is the locator, not the renderer's noise.
            for s in spheres:
                p = specular_point(cc, np.asarray(light["position"]), np.asarray(s["centre"]), s["radius"])
                u, v = project(cam, p)
                half = a.window // 2
                x0 = int(max(0, min(cam["width"] - a.window, round(u) - half)))
                y0 = int(max(0, min(cam["height"] - a.window, round(v) - half)))
                crop = (x0, y0, a.window, a.window)
                sc = mi.load_dict(scene_dict(mi, a, spheres, light, cam, a.hi_spp, crop))
                window = np.array(mi.render(sc), dtype=np.float32)
                img[y0 : y0 + a.window, x0 : x0 + a.window] = window
                peak = max(peak, float(window.max()))
            # Noise before clipping, as in a sensor: a saturated pixel reads the
            # saturation level exactly, noisy or not.
            noisy = img * rng.normal(1.0, 0.02, img.shape).astype(np.float32)
            # Exposure clipping on every third photograph: the sensor saturates at a
            # third of the brightest highlight's peak.
            if (ci * len(lights) + li) % 3 == 0:
                level = np.float32(peak / 3.0)
                clipped.append(f"{cid}_{lid}")
                img = np.minimum(img, level)
                noisy = np.minimum(noisy, level)
            name = f"{cid}_{lid}.exr"
            mi.Bitmap(img).write(os.path.join(a.out, "images", name))
            mi.Bitmap(np.maximum(noisy, 0.0).astype(np.float32)).write(os.path.join(a.out, "images_noise2", name))
            images.append({"camera": cid, "light": lid, "name": name})
            print(f"rendered {cid} {lid}", flush=True)
    flash = []
    if a.ring_flash:
        for cid, cam in cams.items():
            m = np.asarray(cam["world_to_camera"])
            cc = -m[:3, :3].T @ m[:3, 3]
            scene = scene_dict(mi, a, spheres, None, cam, a.flash_spp)
            # The flash: a point light at the camera's centre (a ring flash around the
            # lens, seen from the spheres, is as good as at the centre).
            scene["flash"] = {"type": "point", "position": cc.tolist(), "intensity": {"type": "rgb", "value": [a.flash_intensity] * 3}}
            img = np.array(mi.render(mi.load_dict(scene)), dtype=np.float32)
            name = f"{cid}_flash.exr"
            mi.Bitmap(img).write(os.path.join(a.out, "images", name))
            noisy = img * rng.normal(1.0, 0.02, img.shape).astype(np.float32)
            mi.Bitmap(np.maximum(noisy, 0.0).astype(np.float32)).write(os.path.join(a.out, "images_noise2", name))
            flash.append({"camera": cid, "name": name})
            print(f"rendered {cid} flash", flush=True)
    for folder, suffix in [("images", ""), ("images_noise2", "_noise2")]:
        cal = {
            "format": "lumifit-light-calibration/1",
            "cameras": cams,
            "spheres": spheres,
            "images": [{"file": f"{folder}/{i['name']}", "camera": i["camera"], "light": i["light"]} for i in images],
        }
        with open(os.path.join(a.out, f"calibration{suffix}.json"), "w") as f:
            json.dump(cal, f, indent=1)
        if flash:
            del cal["spheres"]
            cal["flash_images"] = [{"file": f"{folder}/{i['name']}", "camera": i["camera"]} for i in flash]
            with open(os.path.join(a.out, f"calibration_flash{suffix}.json"), "w") as f:
                json.dump(cal, f, indent=1)
    with open(os.path.join(a.out, "truth.json"), "w") as f:
        json.dump({"lights": lights, "spheres": spheres, "clipped": clipped, "options": vars(a)}, f, indent=1)


def evaluate(a):
    truth = json.load(open(os.path.join(a.rig, "truth.json")))
    cal = json.load(open(os.path.join(a.rig, a.calibration)))
    report = json.load(open(a.report))
    spheres = truth["spheres"]
    centroid = np.mean([s["centre"] for s in spheres], axis=0)
    if "spheres_found" in report:
        # Found spheres come in their own order: each is matched to the nearest true one.
        size = 2 * max(np.linalg.norm(np.asarray(s["centre"]) - centroid) + s["radius"] for s in spheres)
        order, ce, re_ = [], [], []
        for f in report["spheres_found"]:
            j = int(np.argmin([np.linalg.norm(np.asarray(f["centre"]) - np.asarray(s["centre"])) for s in spheres]))
            order.append(j)
            ce.append(100 * np.linalg.norm(np.asarray(f["centre"]) - np.asarray(spheres[j]["centre"])) / size)
            re_.append(100 * abs(f["radius"] - spheres[j]["radius"]) / spheres[j]["radius"])
            if a.verbose:
                print(f"sphere {j}: centre error {ce[-1]:.4f}% of the rig, radius error {re_[-1]:.3f}%, residual {f['residual_rms']:.2e}")
        print(
            f"{a.rig} {a.calibration}: {len(order)} spheres found of {len(spheres)}: centre error max {max(ce):.4f}% of the rig's size ({size:.3f}), "
            f"radius error max {max(re_):.3f}%"
        )
        spheres = [spheres[j] for j in order]
    errors = []
    for l in report["lights"]:
        t = np.asarray(truth["lights"][l["light"]]["position"])
        e = 100 * np.linalg.norm(np.asarray(l["position"]) - t) / np.linalg.norm(t - centroid)
        errors.append(e)
        expected = l.get("expected_error_percent")
        if a.verbose:
            print(f"{l['light']}: error {e:.3f}%, expected {expected}")
    px, cpx = [], []
    for r in report["rays"]:
        img = cal["images"][r["image"]]
        cam = cal["cameras"][img["camera"]]
        m = np.asarray(cam["world_to_camera"])
        cc = -m[:3, :3].T @ m[:3, 3]
        s = spheres[r["sphere"]]
        p = specular_point(cc, np.asarray(truth["lights"][img["light"]]["position"]), np.asarray(s["centre"]), s["radius"])
        px.append(np.linalg.norm(project(cam, p) - np.asarray(r["pixel"])))
        cpx.append(np.linalg.norm(project(cam, p) - np.asarray(r.get("centroid", r["pixel"]))))
    wrong = sum(1 for e in cpx if e > 2.0)
    px = np.sort([e for e, c in zip(px, cpx) if c <= 2.0])
    cpx = np.sort([c for c in cpx if c <= 2.0])
    expected = [l["expected_error_percent"] for l in report["lights"] if "expected_error_percent" in l]
    print(
        f"{a.rig} {a.calibration}: {len(errors)} lights, position error mean {np.mean(errors):.3f}%, "
        f"max {np.max(errors):.3f}% of the distance to the spheres' centroid; "
        f"highlights: {len(px)} rays (and {wrong} blobs more than 2 px from the true specular point: second reflections, which the robust triangulation is there to leave out), error against the true specular point median {np.median(px):.3f} px, "
        f"p90 {px[int(0.9 * (len(px) - 1))]:.3f} px, max {px[-1]:.3f} px "
        f"(blob centroids: median {np.median(cpx):.3f}, p90 {cpx[int(0.9 * (len(cpx) - 1))]:.3f}, max {cpx[-1]:.3f} px)"
        + (f"; expected error (covariance) mean {np.mean(expected):.3f}%, max {np.max(expected):.3f}%" if expected else "")
    )


def silhouettes(a):
    """Re-render a lumifit scan's object masks (ray coverage) and photographs (a white
    diffuse object, or with --material glossy-checker a UV checkerboard under a GGX coat,
    under each image's point light) at the true poses of ground_truth/cameras.json, with
    Mitsuba."""
    mi = mitsuba()
    scan = json.load(open(os.path.join(a.scan, "scan.json")))
    truth = json.load(open(os.path.join(a.scan, "ground_truth", "cameras.json")))["cameras"]
    mesh = os.path.join(a.scan, scan["mesh"])
    os.makedirs(os.path.join(a.scan, "silhouettes"), exist_ok=True)

    def scene(cam, light, spp):
        s = {"type": "scene", "integrator": {"type": "direct"}}
        sensor = sensor_dict(mi, cam, spp)
        sensor["film"]["pixel_format"] = "rgba"
        s["sensor"] = sensor
        s["object"] = {"type": "obj", "filename": mesh, "face_normals": False, "bsdf": bsdf}
        if light is not None:
            s["light"] = {"type": "point", "position": light["position"],
                          "intensity": {"type": "rgb", "value": light["intensity"]}}
        return s

    if a.material == "diffuse":
        bsdf = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.7, 0.7]}}
    else:
        # Glossy and textured (issue 21's `register --fit`): a checkerboard in the mesh's
        # UVs under a GGX coat, where a Lambertian rendering with one gain per photograph
        # is wrong twice (the texture and the highlights).
        bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": a.alpha, "int_ior": 1.5,
                "nonlinear": False,
                "diffuse_reflectance": {"type": "checkerboard",
                                        "color0": {"type": "rgb", "value": [0.75, 0.6, 0.45]},
                                        "color1": {"type": "rgb", "value": [0.2, 0.25, 0.3]},
                                        "to_uv": mi.ScalarTransform4f().scale([a.checks, a.checks, 1.0])}}
    geometry = mi.load_dict({"type": "scene", "object": {"type": "obj", "filename": mesh}})
    for cid, cam in scan["cameras"].items():
        true_cam = dict(cam, world_to_camera=truth[cid]["world_to_camera"])
        # Coverage: the fraction of a grid of rays over each pixel that Mitsuba's ray
        # intersection says meet the object. (The film's alpha of a rendered mesh came out
        # about half a pixel wider all round than Mitsuba's own rays through the pixel
        # centres, and than an independent rasteriser: 1% of the area on `bumpy`; for an
        # analytic sphere it was exact. The rays are the renderer's geometry without its
        # film.)
        alpha = coverage(mi, geometry, true_cam, a.grid)
        if a.masks:
            mi.Bitmap(np.repeat((alpha * 255.0 + 0.5).astype(np.uint8)[..., None], 3, axis=2)).write(
                os.path.join(a.scan, "silhouettes", f"{cid}.png"))
        for entry in scan["images"]:
            if entry["camera"] != cid:
                continue
            photo = np.array(mi.render(mi.load_dict(scene(true_cam, scan["lights"][entry["light"]], a.photo_spp))), dtype=np.float32)
            mi.Bitmap(np.ascontiguousarray(photo[..., :3])).write(os.path.join(a.scan, entry["file"]))
        print(f"rendered {cid}", flush=True)


def coverage(mi, scene, cam, grid):
    """Per pixel, the fraction of `grid`² stratified rays that hit `scene`."""
    m = np.asarray(cam["world_to_camera"])
    r, centre = m[:3, :3], -m[:3, :3].T @ m[:3, 3]
    w, h = cam["width"], cam["height"]
    out = np.zeros((h, w))
    ys, xs = np.mgrid[:h, :w]
    for j in range(grid):
        for i in range(grid):
            dx = (xs + (i + 0.5) / grid - cam["cx"]) / cam["fx"]
            dy = (ys + (j + 0.5) / grid - cam["cy"]) / cam["fy"]
            d = np.stack([dx, dy, np.ones_like(dx)], -1).reshape(-1, 3) @ r
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            n = len(d)
            ray = mi.Ray3f(
                o=mi.Point3f(*[np.full(n, centre[k], dtype=np.float32) for k in range(3)]),
                d=mi.Vector3f(*[d[:, k].astype(np.float32) for k in range(3)]),
            )
            out += np.array(scene.ray_intersect(ray).is_valid(), dtype=float).reshape(h, w)
    return (out / grid**2).astype(np.float32)


def pose_error(a):
    """Mean (over cameras) of the mean reprojection error of the mesh's vertices between
    scan.json's poses (or a register report's) and the true ones."""
    scan = json.load(open(os.path.join(a.scan, "scan.json")))
    truth = json.load(open(os.path.join(a.scan, "ground_truth", "cameras.json")))["cameras"]
    v = np.array([[float(x) for x in l.split()[1:4]] for l in open(os.path.join(a.scan, scan["mesh"])) if l.startswith("v ")])
    found = {c: cam["world_to_camera"] for c, cam in scan["cameras"].items()}
    if a.report:
        found = {r["camera"]: r["world_to_camera"] for r in json.load(open(a.report))}
    errors = []
    for cid, cam in scan["cameras"].items():
        def proj(m):
            m = np.asarray(m)
            q = v @ m[:3, :3].T + m[:3, 3]
            return np.stack([cam["fx"] * q[:, 0] / q[:, 2] + cam["cx"], cam["fy"] * q[:, 1] / q[:, 2] + cam["cy"]], 1)
        errors.append(np.linalg.norm(proj(found[cid]) - proj(truth[cid]["world_to_camera"]), axis=1).mean())
    print(f"{a.scan}: {len(errors)} cameras, mean vertex reprojection error {np.mean(errors):.3f} px (worst camera {np.max(errors):.3f} px)")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render")
    r.add_argument("--out", required=True)
    r.add_argument("--seed", type=int, default=1)
    r.add_argument("--spheres", type=int, default=3)
    r.add_argument("--sphere-radius", type=float, nargs=2, default=[0.12, 0.15])
    r.add_argument("--spread", type=float, default=0.35)
    r.add_argument("--cameras", type=int, default=5)
    r.add_argument("--camera-distance", type=float, nargs=2, default=[2.2, 2.6])
    r.add_argument("--lights", type=int, default=16)
    r.add_argument("--light-distance", type=float, nargs=2, default=[1.5, 1.9])
    r.add_argument("--bulb", type=float, default=0.015)
    r.add_argument("--alpha", type=float, default=0.01, help="GGX roughness of the chrome; 0: a perfect mirror")
    r.add_argument("--radiance", type=float, default=400.0)
    r.add_argument("--ambient", type=float, default=0.05)
    r.add_argument("--margin", type=float, default=1.7, help="half field of view / the rig's angular radius")
    r.add_argument("--width", type=int, default=640)
    r.add_argument("--height", type=int, default=480)
    r.add_argument("--spp", type=int, default=16)
    r.add_argument("--hi-spp", type=int, default=1024)
    r.add_argument("--window", type=int, default=24)
    r.add_argument("--ring-flash", action="store_true", help="also photographs lit by a flash at each camera (issue 18)")
    r.add_argument("--flash-spp", type=int, default=256)
    r.add_argument("--flash-intensity", type=float, default=2.0)
    e = sub.add_parser("evaluate")
    e.add_argument("--rig", required=True)
    e.add_argument("--calibration", default="calibration.json")
    e.add_argument("--report", required=True)
    e.add_argument("--verbose", action="store_true")
    m = sub.add_parser("silhouettes")
    m.add_argument("--scan", required=True)
    m.add_argument("--spp", type=int, default=256)
    m.add_argument("--photo-spp", type=int, default=16)
    m.add_argument("--masks", action="store_true", help="also write silhouettes/ID.png")
    m.add_argument("--grid", type=int, default=8, help="rays per pixel side of the masks' coverage")
    m.add_argument("--material", choices=["diffuse", "glossy-checker"], default="diffuse",
                   help="white diffuse, or a checkerboard (in UV) under a GGX coat (roughplastic)")
    m.add_argument("--alpha", type=float, default=0.1, help="GGX roughness of the glossy coat")
    m.add_argument("--checks", type=float, default=8.0, help="checkerboard squares per UV unit / 2")
    q = sub.add_parser("pose-error")
    q.add_argument("--scan", required=True)
    q.add_argument("--report", help="take the poses of a `register --report` file instead")
    a = p.parse_args()
    {"render": render, "evaluate": evaluate, "silhouettes": silhouettes, "pose-error": pose_error}[a.cmd](a)


if __name__ == "__main__":
    main()
