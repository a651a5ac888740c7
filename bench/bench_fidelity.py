"""Fidelity of the sensor optics against real frames: taxim's calibration data (a GelSight R1.5 and a GelSight Mini,
MIT licence) holds real frames of a 2 mm-radius ball pressed at known pixel centres with the contact radius in
pixels. For each one we render the same press (sphere r = 2 mm at that centre, the depth that reproduces the
measured contact radius) and score it inside a disk of 1.5x the contact radius:
  MAE   mean absolute error (0..255) between rendered and real image,
  corr  correlation of (render - background) with (real - background),
next to the background-only baseline (the real no-contact frame scored as if it were the render).

    python bench/bench_fidelity.py              # score the built-in specs
    python bench/bench_fidelity.py --fit        # also least-squares a few optics parameters on half the presses
                                                # (scored on the other half) and print them as YAML
"""
import argparse
import sys
import time

import numpy as np
from tqdm import tqdm

from tacsim.mechanics import shapes
from tacsim.sensors import load_sensor
from tacsim.sensors.sensor import taxim_calib_dir

from tacsim.mechanics.engine import press

BALL_RADIUS_MM = 2.0
# (sensor, taxim calibration set, the MAE of taxim's own calibrated renderer on it, from the issue)
DATASETS = [("gelsight_r15", "gelsight", 5.4), ("mini_nomarkers", "gelsight_mini", 10.5)]


def real_presses(calib):
    """RGB float32 frames: no-contact f0, presses [N, H, W, 3], centres (u, v) px, contact radii px."""
    d = np.load(taxim_calib_dir(calib) / "dataPack.npz", allow_pickle=False)
    f0 = d["f0"][..., ::-1].astype(np.float32)   # taxim stores BGR
    imgs = d["imgs"][..., ::-1].astype(np.float32)
    return f0, imgs, d["touch_center"].astype(np.float64), d["touch_radius"].astype(np.float64)


def contact_radius_mm(res):
    return float(np.sqrt(res.contact_area_mm2 / np.pi))


def press_matching_radius(sensor, probe_z, radius_mm, iterations=8):
    """Depth-controlled press whose contact radius matches `radius_mm` (a^2 grows about linearly with depth)."""
    depth = radius_mm ** 2 / BALL_RADIUS_MM
    best = None
    for _ in range(iterations):
        res = press(sensor, probe_z, depth=depth)
        a = contact_radius_mm(res)
        if best is None or abs(a - radius_mm) < abs(contact_radius_mm(best) - radius_mm):
            best = res
        if abs(a - radius_mm) < 0.25 * sensor.grid.dx_mm:
            break
        depth *= (radius_mm / max(a, 1e-3)) ** 2
    return best


def disk_mask(shape, centre, radius):
    v, u = np.mgrid[0:shape[0], 0:shape[1]]
    return (u - centre[0]) ** 2 + (v - centre[1]) ** 2 <= radius ** 2


def score(img, real, f0, mask):
    a, b = img[mask].astype(np.float64), real[mask].astype(np.float64)
    da, db = (a - f0[mask]).ravel(), (b - f0[mask]).ravel()
    corr = float(np.corrcoef(da, db)[0, 1]) if da.std() > 0 and db.std() > 0 else 0.0
    return float(np.abs(a - b).mean()), corr


class CachedPress:
    """The fields of a press as saved by --cache (what render needs, plus the scalars the table reports)."""

    def __init__(self, data, device):
        import torch

        for k in ("uz", "ux", "uy"):
            setattr(self, k, torch.from_numpy(data[k]).to(device))
        self.contact_area_mm2, self.depth_mm = float(data["contact_area_mm2"]), float(data["depth_mm"])


def prepare(sensor_name, calib, cache=None, overrides=None):
    import os

    sensor = load_sensor(sensor_name, overrides)
    f0, imgs, centres, radii = real_presses(calib)
    if sensor.image_size != f0.shape[:2]:
        sensor = load_sensor(sensor_name, {**(overrides or {}), "camera.resolution": list(f0.shape[:2])})
    presses = []
    for k in tqdm(range(len(imgs)), desc=f"{sensor_name}: presses", unit="press", leave=False):
        (x, y, _), _ = sensor.pixel_to_sensor(centres[k, 0], centres[k, 1])
        u, v = int(round(centres[k, 0])), int(round(centres[k, 1]))
        radius_mm = radii[k] * float(sensor.view.footprint_mm[v, u])
        path = None if cache is None else os.path.join(cache, f"{sensor_name}_{calib}_{k:03d}.npz")
        if path and os.path.isfile(path):
            res = CachedPress(np.load(path), sensor.device)
        else:
            probe_z = shapes.heightfield(sensor.grid, f"sphere:r={BALL_RADIUS_MM}", x=float(x), y=float(y))
            res = press_matching_radius(sensor, probe_z, radius_mm)
            if path:
                os.makedirs(cache, exist_ok=True)
                np.savez(path, uz=res.uz.cpu().numpy(), ux=res.ux.cpu().numpy(), uy=res.uy.cpu().numpy(),
                         contact_area_mm2=res.contact_area_mm2, depth_mm=res.depth_mm)
        presses.append(dict(res=res, mask=disk_mask(f0.shape[:2], centres[k], 1.5 * radii[k]), real=imgs[k],
                            radius_mm=radius_mm, sim_radius_mm=contact_radius_mm(res), depth_mm=res.depth_mm))
    return sensor, f0, presses


def evaluate(sensor, f0, presses, idx):
    rows = []
    for k in idx:
        p = presses[k]
        img = sensor.render(p["res"], noise=False)
        mae, corr = score(img, p["real"], f0, p["mask"])
        bg_mae, _ = score(f0, p["real"], f0, p["mask"])
        rows.append((mae, corr, bg_mae))
    return np.array(rows)


FIT_FIELDS = ("led_xyz", "led_rgb", "specular", "shininess")
FIT_BOUNDS = {"led_xyz": (-60.0, 60.0), "led_rgb": (0.0, 20.0), "specular": (0.0, 10.0), "shininess": (1.0, 200.0)}


def fit(sensor_name, sensor, f0, presses, idx, max_nfev=40):
    """Least-squares of LED positions and colours and the specular lobe on the presses `idx`: float renders at
    half resolution (the optics do not depend on it; 4x cheaper), residuals inside the disks."""
    import cv2
    from scipy.optimize import least_squares

    H, W = sensor.image_size
    half = sensor.with_overrides({"camera.resolution": [H // 2, W // 2]})
    start = sensor.optics
    names = start.vector_names()
    vec0 = start.to_vector()
    free = np.array([n.split("[")[0] in FIT_FIELDS for n in names])
    lo = np.array([FIT_BOUNDS[n.split("[")[0]][0] for n in np.array(names)[free]])
    hi = np.array([FIT_BOUNDS[n.split("[")[0]][1] for n in np.array(names)[free]])
    hi[[n.startswith("led_xyz") and n.endswith(".2]") for n in np.array(names)[free]]] = 0.0  # LEDs below the gel
    sub = []
    for k in idx:
        p = presses[k]
        real = cv2.resize(p["real"], (W // 2, H // 2), interpolation=cv2.INTER_AREA)
        mask = cv2.resize(p["mask"].astype(np.float32), (W // 2, H // 2), interpolation=cv2.INTER_AREA) > 0.5
        sub.append((p["res"], real[mask], mask))

    def residual(x):
        vec = vec0.copy()
        vec[free] = x
        half.set_optics(start.from_vector(vec))
        return np.concatenate([(np.clip(half.render_float(res)[mask], 0, 255) - real).ravel()
                               for res, real, mask in sub]) / 255.0

    x0 = np.clip(vec0[free], lo + 1e-6, hi - 1e-6)
    t = time.time()
    r0 = residual(x0)
    sol = least_squares(residual, x0, bounds=(lo, hi), x_scale="jac", diff_step=1e-3, max_nfev=max_nfev)
    vec = vec0.copy()
    vec[free] = sol.x
    sensor.set_optics(start.from_vector(vec))
    print(f"  fit {sensor_name}: {len(names)} optics parameters, {free.sum()} free, {sol.nfev} evaluations, "
          f"{time.time() - t:.0f} s, rms residual {np.sqrt(np.mean(r0 ** 2)) * 255:.2f} -> "
          f"{np.sqrt(np.mean(sol.fun ** 2)) * 255:.2f} grey levels", file=sys.stderr)
    return sensor.optics


def optics_yaml(optics):
    lines = ["  leds:"]
    for k in range(len(optics.led_xyz)):
        rgb = optics.led_rgb[k]
        intensity = float(rgb.max()) if rgb.max() > 0 else 1.0
        lines.append(f"    - colour: [{', '.join(f'{c / intensity:.3f}' for c in rgb)}]")
        lines.append(f"      intensity: {intensity:.3f}")
        lines.append(f"      position_mm: [{', '.join(f'{c:.2f}' for c in optics.led_xyz[k])}]")
    lines.append(f"  specular: {optics.specular:.3f}")
    lines.append(f"  shininess: {optics.shininess:.2f}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", action="store_true", help="least-squares LED positions/colours on the even presses")
    ap.add_argument("--max-nfev", type=int, default=40)
    ap.add_argument("--cache", help="folder to keep the press fields in (reruns skip the mechanics)")
    ap.add_argument("--sensor", action="append", choices=[d[0] for d in DATASETS],
                    help="only this data set (repeatable; default both)")
    ap.add_argument("--shadows", action="store_true", help="render with the optional membrane shadows")
    args = ap.parse_args(argv)
    print("| sensor (taxim set) | presses | contact radius real / sim (mm) | MAE render | MAE background | "
          "corr(render-bg, real-bg) | taxim's MAE |")
    print("|---|---|---|---|---|---|---|")
    for sensor_name, calib, taxim_mae in DATASETS:
        if args.sensor and sensor_name not in args.sensor:
            continue
        overrides = {"optics.shadows": True} if args.shadows else None
        sensor, f0, presses = prepare(sensor_name, calib, args.cache, overrides)
        idx = list(range(len(presses)))
        label = sensor_name + (" +shadows" if args.shadows else "")
        if args.fit:
            train, test = idx[0::2], idx[1::2]
            optics = fit(sensor_name, sensor, f0, presses, train, args.max_nfev)
            print(f"# fitted optics for {sensor_name}:\n{optics_yaml(optics)}", file=sys.stderr)
            idx, label = test, f"{label} fitted (held-out half)"
        rows = evaluate(sensor, f0, presses, idx)
        real_r = np.mean([presses[k]["radius_mm"] for k in idx])
        sim_r = np.mean([presses[k]["sim_radius_mm"] for k in idx])
        print(f"| {label} ({calib}) | {len(idx)} | {real_r:.2f} / {sim_r:.2f} | {rows[:, 0].mean():.2f} | "
              f"{rows[:, 2].mean():.2f} | {rows[:, 1].mean():.3f} | {taxim_mae} |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
