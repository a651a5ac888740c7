"""`tacsim preview --sensor NAME|all [NAME ...] [--out DIR]`: gallery PNGs of a few presses per sensor, for a person
to look at.

Per sensor: rows = probes (sphere, cylinder, edge, punch) pressed at the centre, columns = three forces across the
sensor's gantry range (low, middle, high), plus the same presses without markers for sensors that have them.
With several sensors (or `all`), also one overview sheet (one row per sensor: background, then each probe at the
middle force).
"""
import sys
from pathlib import Path

import numpy as np

from tacsim.cli import seed_arg

PROBES = [("sphere r=2", "sphere:r=2", 0.0), ("cylinder r=2", "cylinder:r=2,l=8", 30.0),
          ("edge 90deg", "edge:l=8,angle=90,w=4", 0.0), ("punch r=2", "punch:r=2", 0.0)]
TILE_HEIGHT = 200          # tiles are scaled to this height (aspect kept)
OVERVIEW_HEIGHT = 120


def add_arguments(p):
    p.add_argument("--sensor", required=True, nargs="+", metavar="NAME|SPEC_FILE|all",
                   help="one or more sensors (built-in names or spec files), or all for every built-in")
    p.add_argument("--out", default="out/preview", metavar="DIR", help="folder for the PNGs (default out/preview)")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the camera noise")


def _press():
    from tacsim.mechanics.engine import press

    return press


def _label(img, text, height):
    import cv2

    tile = cv2.resize(img, (max(1, round(img.shape[1] * height / img.shape[0])), height), interpolation=cv2.INTER_AREA)
    tile = np.ascontiguousarray(tile)
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    cv2.rectangle(tile, (0, 0), (w + 6, h + base + 5), (0, 0, 0), -1)  # a dark box: the label reads on any image
    cv2.putText(tile, text, (3, h + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def _row(tiles, gap=4):
    h = max(t.shape[0] for t in tiles)
    parts = []
    for t in tiles:
        parts += [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))), np.full((h, gap, 3), 255, np.uint8)]
    return np.concatenate(parts[:-1], axis=1)


def _stack(rows, gap=4):
    w = max(r.shape[1] for r in rows)
    parts = []
    for r in rows:
        parts += [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0)), constant_values=255),
                  np.full((gap, w, 3), 255, np.uint8)]
    return np.concatenate(parts[:-1], axis=0)


def sensor_gallery(sensor, rng, progress=None):
    """(gallery image, overview row) for one sensor: uint8 RGB arrays."""
    from tacsim.mechanics import shapes

    press = _press()
    lo, hi = sensor.force_range_N
    forces = [lo, 0.5 * (lo + hi), hi]
    x0 = 0.5 * (sensor.grid.active_xy_mm[0] + sensor.grid.active_xy_mm[1])
    y0 = 0.5 * (sensor.grid.active_xy_mm[2] + sensor.grid.active_xy_mm[3])
    results = []
    for label, probe, rot in PROBES:
        probe_z = shapes.heightfield(sensor.grid, probe, x=x0, y=y0, rot=rot)
        row = []
        for f in forces:
            row.append(press(sensor, probe_z, force=f))
            if progress is not None:
                progress.update(1)
        results.append(row)
    with_markers = sensor.optics
    variants = [("", with_markers)]
    if sensor.markers:
        variants.append((", no markers", with_markers.without_markers()))
    rows = []
    for (label, _, _), row in zip(PROBES, results):
        tiles = []
        for suffix, optics in variants:
            sensor.set_optics(optics)
            tiles += [_label(sensor.render(res, rng), f"{label}, {res.force_N:.1f} N{suffix}", TILE_HEIGHT)
                      for res in row]
        rows.append(_row(tiles))
    sensor.set_optics(with_markers)
    header = _label(sensor.background(), f"{sensor.name}: background ({sensor.image_size[0]}x{sensor.image_size[1]})",
                    TILE_HEIGHT)
    gallery = _stack([header] + rows)
    overview = _row([_label(sensor.background(), sensor.name, OVERVIEW_HEIGHT)]
                    + [_label(sensor.render(row[1], rng), f"{label}, {row[1].force_N:.1f} N", OVERVIEW_HEIGHT)
                       for (label, _, _), row in zip(PROBES, results)])
    return gallery, overview


def run(args):
    from tacsim.progress import tqdm

    from tacsim.errors import UserError
    from tacsim.io import output_path, safe_name, write_image
    from tacsim.sensors import list_sensors, load_sensor

    output_path(args.out, kind="dir")
    names = []
    for name in args.sensor:
        names += list_sensors() if name == "all" else [name]
    sensors = [load_sensor(n) for n in names]  # validate all before the long part
    for s in sensors:  # the name becomes a file name under --out
        safe_name(s.name, f"sensor {s.path}: name", dots=False)
    try:  # an unwritable --out fails now, not after the renders
        Path(args.out).mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"--out {args.out}: cannot create the folder ({e.strerror or e})") from None
    rng = np.random.default_rng(args.seed)
    overview = []
    with tqdm(total=len(sensors) * len(PROBES) * 3, desc="preview presses", unit="press") as bar:
        for sensor in sensors:
            gallery, row = sensor_gallery(sensor, rng, bar)
            path = write_image(Path(args.out) / f"preview_{sensor.name}.png", gallery)
            tqdm.write(f"wrote {path}", file=sys.stdout)
            overview.append(row)
    if len(sensors) > 1:
        path = write_image(Path(args.out) / "preview_all.png", _stack(overview))
        print(f"wrote {path}")
    return 0
