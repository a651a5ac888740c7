"""Optics cost per frame at 240x320: surface normals, shading (+ markers, + noise), the whole render call, the
optional shadows, and JPEG encoding. Prints a markdown table (best and median of repeated runs).

    python bench/bench_optics.py [--repeats 30]
"""
import argparse
import dataclasses
import time
from types import SimpleNamespace

import cv2
import numpy as np
import torch

from tacsim.sensors import load_sensor
from tacsim.sensors import optics as optics_mod


def timed(fn, repeats):
    fn()  # compile / warm up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * min(times), 1e3 * float(np.median(times))


def dent(sensor):
    Y, X = torch.meshgrid(sensor.grid.y, sensor.grid.x, indexing="ij")
    uz = (0.6 * torch.clamp(1 - (X ** 2 + Y ** 2) / 3.0 ** 2, min=0) ** 2).float().to(sensor.device)
    ux = (0.1 * torch.clamp(1 - (X ** 2 + Y ** 2) / 4.0 ** 2, min=0)).float().to(sensor.device)
    return SimpleNamespace(uz=uz, ux=ux, uy=torch.zeros_like(uz))


def sync(sensor):
    if sensor.device.type == "cuda":
        torch.cuda.synchronize()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args(argv)
    rows = []
    for name in ("mini", "wedge"):
        s = load_sensor(name, {"camera.resolution": [240, 320]})
        res = dent(s)
        uz, ux, uy = s._fields(res)
        H, W = s.image_size
        out = torch.empty((H, W, 3), dtype=torch.uint8, device=s.device)
        tag = f"{name} ({s.grid.ny}x{s.grid.nx} grid, {len(s.optics.led_xyz)} LEDs{', markers' if s.markers else ''})"

        def pack():
            optics_mod.pack_surface(s.grid.surface_z, uz, ux, uy, s.grid.dx_mm, s._surf)
            sync(s)

        def shade(seed):
            s._render_packed(s._offset, seed, out)
            sync(s)

        rng = np.random.default_rng(0)
        rows.append((tag, "normals (pack_surface kernel)", *timed(pack, args.repeats)))
        rows.append((tag, "shading (+ markers if any), no noise", *timed(lambda: shade(-1), args.repeats)))
        rows.append((tag, "shading (+ markers) + noise", *timed(lambda: shade(12345), args.repeats)))
        rows.append((tag, "render() total (to numpy)", *timed(lambda: s.render(res, rng), args.repeats)))
        img = s.render(res, rng)
        rows.append((tag, "JPEG encode q=90 (cv2)", *timed(
            lambda: cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90]), args.repeats)))
        rows.append((tag, "render(jpeg_quality=90) total", *timed(lambda: s.render(res, rng, jpeg_quality=90),
                                                                  args.repeats)))
        s.set_optics(dataclasses.replace(s.optics, shadows=True))
        rows.append((tag, "render() with shadows", *timed(lambda: s.render(res, rng), args.repeats)))
    print(f"Optics at 240x320, best / median of {args.repeats} runs, device {s.device}")
    print("| sensor | stage | best ms | median ms |")
    print("|---|---|---|---|")
    for tag, stage, best, med in rows:
        print(f"| {tag} | {stage} | {best:.2f} | {med:.2f} |")


if __name__ == "__main__":
    main()
