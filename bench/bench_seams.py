"""Seams: how smooth is a sphere press on every built-in sensor's LED model?

A hard terminator line or sector edge across a dent is a kink or a step in the rendered change: a large second
difference at any resolution. Per sensor (the LED model: `optics.calibration: none`, markers off, no noise, the
sensor's own resolution), a 2 mm sphere pressed at the centre at mid gantry force: the largest second difference
(along rows or columns, any channel) of the rendered change inside 1.2 contact radii over the change's largest
magnitude there, with point lights (`optics.light_spread_deg: 0`, tacsim 0.2.0) and extended ones (the default).
Dents only a few pixels across (densetact, gs_360) keep a large ratio at any spread: their profile itself turns
within a few pixels.

    python bench/bench_seams.py                  # every built-in (~1 min on 2 cores)
    python bench/bench_seams.py --sensors mini_nomarkers gelsight_r15
"""
import argparse
import sys
import time

import numpy as np


def seam_ratio(sensor, force):
    """The ratio above for one sensor (any overrides already applied) pressed at `force` N."""
    from tacsim.mechanics import shapes
    from tacsim.mechanics.engine import press
    from tacsim.sensors.calibrate import contact_radius_mm

    res = press(sensor, shapes.heightfield(sensor.grid, "sphere:r=2", x=0.0, y=0.0), force=force)
    d = sensor.render_float(res).astype(np.float64) - np.asarray(sensor.background(), np.float64)
    u, v = sensor.sensor_to_pixel(np.array([0.0, 0.0, 0.0]))
    a = contact_radius_mm(res) / float(sensor.view.footprint_mm[int(v), int(u)])
    H, W = d.shape[:2]
    yy, xx = np.mgrid[1:H - 1, 1:W - 1]
    inside = (xx - u) ** 2 + (yy - v) ** 2 <= (1.2 * a) ** 2
    c = d[1:-1, 1:-1]
    d2 = np.maximum(np.abs(d[1:-1, 2:] - 2 * c + d[1:-1, :-2]), np.abs(d[2:, 1:-1] - 2 * c + d[:-2, 1:-1])).max(-1)
    return float(d2[inside].max() / np.abs(c[inside]).max()), float(a)


def main(argv=None):
    from tacsim.sensors import list_sensors, load_sensor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensors", nargs="+", default=list_sensors())
    ap.add_argument("--spreads", type=float, nargs="+", default=[0.0, 25.0], help="light_spread_deg values")
    args = ap.parse_args(argv)
    t0 = time.time()
    print("| sensor | force (N) | contact radius (px) | " + " | ".join(f"spread {s:g}°" for s in args.spreads) + " |")
    print("|---|---|---|" + "---|" * len(args.spreads))
    for name in args.sensors:
        ratios = []
        for spread in args.spreads:
            sensor = load_sensor(name, {"optics.calibration": None, "markers": None, "optics.light_spread_deg": spread})
            lo, hi = sensor.spec["mechanics"]["force_range_N"]
            r, a = seam_ratio(sensor, (lo + hi) / 2)
            ratios.append(r)
        print(f"| {name} | {(lo + hi) / 2:.2g} | {a:.0f} | " + " | ".join(f"{r:.3f}" for r in ratios) + " |")
        sys.stdout.flush()
    print(f"({time.time() - t0:.0f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
