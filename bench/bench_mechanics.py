"""Contact mechanics: validation against closed forms, and force-controlled press speed at 240x320.

    .venv/bin/python bench/bench_mechanics.py [--quick]

Table 1: Hertz (sphere on a thick layer), Boussinesq flat punch, layer-thickness monotonicity, grid halving.
Table 2: frames/s of force-controlled presses on a 240x320 sensor (the built-in `mini`), split into
mechanics (rasterise/analytic probe + contact solve + displacement fields), optics (render) and JPEG encoding.
"""
import argparse
import math
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from flatgel import flat_gel  # noqa: E402

from tacsim.mechanics import shapes  # noqa: E402
from tacsim.mechanics.engine import press  # noqa: E402


def row(*cols, widths=(34, 14, 14, 10)):
    print("  ".join(str(c).ljust(w) for c, w in zip(cols, widths)))


def validation():
    estar, nu = 0.3, 0.45
    E = estar * (1 - nu * nu)
    print("\n## Validation against closed-form solutions (grid 0.05 mm, 240x240)")
    row("case", "simulated", "closed form", "error")
    s = flat_gel(240, 240, 0.05, E=E, nu=nu, h=1e9)
    R = 6.0
    for F in (0.3, 1.0, 2.1):
        res = press(s, shapes.heightfield(s.grid, f"paraboloid:r={R}"), force=F)
        d = (3 * F / (4 * estar * math.sqrt(R))) ** (2 / 3)
        a = math.sqrt(R * d)
        row(f"Hertz R=6 F={F} N: depth (mm)", f"{res.depth_mm:.4f}", f"{d:.4f}", f"{res.depth_mm / d - 1:+.2%}")
        ar = math.sqrt(res.contact_area_mm2 / math.pi)
        row(f"Hertz R=6 F={F} N: radius (mm)", f"{ar:.4f}", f"{a:.4f}", f"{ar / a - 1:+.2%}")
    for a in (1.0, 2.0):
        res = press(s, shapes.heightfield(s.grid, f"punch:r={a}"), depth=0.1)
        f = 2 * estar * a * 0.1
        row(f"flat punch a={a} d=0.1: force (N)", f"{res.force_N:.4f}", f"{f:.4f}", f"{res.force_N / f - 1:+.2%}")
    print("\n## Layer thickness at equal depth (sphere r=4, depth 0.5 mm, E*=0.3 MPa, nu=0.45)")
    row("thickness h (mm)", "force (N)", "vs half-space")
    half = None
    for h in (1e9, 8.0, 4.0, 2.0, 1.0):
        g = flat_gel(160, 160, 0.075, E=E, nu=nu, h=h)
        f = press(g, shapes.heightfield(g.grid, "sphere:r=4"), depth=0.5).force_N
        half = half or f
        row("half-space" if h > 1e6 else h, f"{f:.4f}", f"x{f / half:.3f}")
    print("\n## Grid halving (sphere r=4, depth 0.4 mm, h=2 mm)")
    row("dx (mm)", "force (N)", "change")
    prev = None
    for dx, n in ((0.1, 90), (0.05, 180), (0.025, 360)):
        g = flat_gel(n, n, dx, E=E, nu=nu, h=2.0)
        f = press(g, shapes.heightfield(g.grid, "sphere:r=4"), depth=0.4).force_N
        row(dx, f"{f:.5f}", "" if prev is None else f"{f / prev - 1:+.3%}")
        prev = f


def speed(n_frames):
    import cv2

    from tacsim.probes import raster
    from tacsim.probes import gantry_probes
    from tacsim.sensors import load_sensor

    sensor = load_sensor("mini")
    rng = np.random.default_rng(0)
    lo, hi = sensor.force_range_N
    xmin, xmax, ymin, ymax = sensor.grid.active_xy_mm
    probes = gantry_probes()
    cases = [("sphere r=5 (smooth)", lambda x, y, r: shapes.heightfield(sensor.grid, "sphere:r=5", x=x, y=y)),
             ("dimples r=4 (textured field)",
              lambda x, y, r: shapes.heightfield(sensor.grid, "dimples:r=4,pitch=1,depth=0.2", x=x, y=y, rot=r))]
    for p in probes:
        cases.append((f"gantry probe {p.name} (mesh)",
                      lambda x, y, r, m=p.mesh: raster.heightfield(sensor.grid, m, raster.pose_matrix(x, y, 0, r))))
    print(f"\n## Force-controlled presses on `mini` ({sensor.grid.ny}x{sensor.grid.nx} grid, "
          f"{sensor.image_size[0]}x{sensor.image_size[1]} image), {n_frames} frames each, torch threads "
          f"{torch.get_num_threads()}")
    print("  ".join(s.ljust(w) for s, w in zip(("probe", "mech ms", "optics ms", "jpeg ms", "frames/s", "CG it"),
                                                 (32, 9, 10, 8, 9, 6))))
    for name, make in cases:
        sensor.render(press(sensor, make(0.0, 0.0, 0.0), force=lo), rng=rng)  # warm-up: kernels compiled, caches
        tm = to = tj = 0.0
        its = []
        for _ in range(n_frames):
            x, y = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
            t0 = time.perf_counter()
            res = press(sensor, make(x, y, rng.uniform(0, 360)), force=rng.uniform(lo, hi))
            t1 = time.perf_counter()
            img = sensor.render(res, rng=rng)
            t2 = time.perf_counter()
            cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
            t3 = time.perf_counter()
            tm += t1 - t0
            to += t2 - t1
            tj += t3 - t2
            its.append(res.iterations)
        n = n_frames
        fps = n / (tm + to + tj)
        print("  ".join(s.ljust(w) for s, w in zip(
            (name, f"{1e3 * tm / n:.1f}", f"{1e3 * to / n:.1f}", f"{1e3 * tj / n:.1f}", f"{fps:.1f}",
             f"{np.mean(its):.0f}"), (32, 9, 10, 8, 9, 6))))


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer frames, no validation table")
    ap.add_argument("--frames", type=int, default=30)
    a = ap.parse_args()
    if not a.quick:
        validation()
    speed(5 if a.quick else a.frames)
