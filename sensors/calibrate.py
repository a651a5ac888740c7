"""Calibrate a sensor's appearance from real frames of a ball pressed into it (`tacsim calibrate`).

Input: a no-contact frame and frames of a ball of known radius pressed at several places, with the ball's pixel
centre and contact radius read from the data (taxim's dataPack.npz, a presses.csv) or detected. Each press is
simulated with tacsim's own mechanics (a sphere at that place, the depth whose contact radius matches, times one
global depth scale); the camera sees the deformed membrane normal n at every pixel. The learned shading model
(`shading.LearnedShading`: a polynomial in the normal's x, y components times a polynomial in the image position)
is then a ridge least-squares fit of  real - frame  against  F(n_deformed) - F(n_undeformed)  plus the in-gel
shadow features of the displacement (sensors/shadows.py: the light a dent blocks) over the pixels near the
contacts and their shadow tails. The depth scale is chosen among a few candidates by the residual on the same
presses, so press depth and shading are fitted together; the gel's curvature enters through n_undeformed (the base spec's gel
shape). Output: a spec (the base spec with the learned model, the real frame as background, the press frames with
their contacts blended out as its `randomize.background_pool`) and a calibration file beside it, usable as
`--sensor PATH` everywhere.
"""
import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import yaml

from tacsim.errors import UserError
from tacsim.io import atomic_write, output_path, write_image
from tacsim.sensors import shading
# the real frames a fit reads (re-exported: callers use cal.load_presses, cal.with_detected, ...)
from tacsim.sensors.press_frames import (RealPresses, detect_ball, downscaled, load_presses,  # noqa: F401
                                         marker_dots, ready_for_fit, with_detected, without_markers)

FIT_DISK = 2.5          # pixels within this many contact radii of a press centre feed the fit (the shadow tail too)
FIT_STRIDE = 2          # every FIT_STRIDE-th pixel in each direction (neighbours carry nearly the same data)
RIDGE = 1e-4            # ridge weight relative to the mean diagonal of the normal equations
MAX_DEPTH_FRACTION = 0.9  # candidate press depths stay below this fraction of the gel thickness
REFINE_FACTORS = (0.9, 0.95, 1.05, 1.1)  # per-press depth multipliers tried around the current depth
BACKGROUND_CLEAR = 3.0  # press frames count towards the background this many contact radii from the contact
BRACKET_STEPS = 4       # extra depth scales tried past the end of the list while the best is at an end
SATURATED = 253         # real values at or above this are clipped by the camera: left out of the fit


# ----------------------------------------------------------------------------------------------------------------
# Simulating the calibration presses

def contact_radius_mm(res):
    return float(np.sqrt(res.contact_area_mm2 / np.pi))


def press_matching_radius(sensor, probe_z, radius_mm, ball_radius_mm, iterations=8):
    """Depth-controlled press whose contact radius matches `radius_mm` (a^2 grows about linearly with depth)."""
    from tacsim.mechanics.engine import press

    cap = MAX_DEPTH_FRACTION * sensor.gel.thickness_mm
    depth = min(radius_mm ** 2 / ball_radius_mm, cap)
    best = None
    for _ in range(iterations):
        res = press(sensor, probe_z, depth=depth)
        a = contact_radius_mm(res)
        if best is None or abs(a - radius_mm) < abs(contact_radius_mm(best) - radius_mm):
            best = res
        if abs(a - radius_mm) < 0.25 * sensor.grid.dx_mm:
            break
        depth = min(depth * (radius_mm / max(a, 1e-3)) ** 2, cap)
    return best


def matched_presses(sensor, presses, ball_radius_mm, idx, progress=False):
    """[PressResult per press in idx]: the ball press matching each measured contact radius."""
    from tacsim.mechanics import shapes

    it = idx
    if progress:
        from tacsim.progress import tqdm

        it = tqdm(idx, desc="simulating presses", unit="press", leave=False)
    out = []
    for k in it:
        u, v = presses.centres[k]
        (x, y, _), ok = sensor.pixel_to_sensor(u, v)
        if not ok:
            raise UserError(f"{presses.names[k]}: press centre ({u:.0f}, {v:.0f}) px does not see the gel")
        radius_mm = presses.radii[k] * float(sensor.view.footprint_mm[int(round(v)), int(round(u))])
        probe_z = shapes.heightfield(sensor.grid, f"sphere:r={ball_radius_mm}", x=float(x), y=float(y))
        out.append(press_matching_radius(sensor, probe_z, radius_mm, ball_radius_mm))
    return out


def scaled_presses(sensor, bases, scale):
    """The same balls at `scale` times the depths of `bases`, or None when one would be deeper than the layer
    model holds for (that scale is out for every press)."""
    from tacsim.mechanics.engine import press

    if scale == 1.0:
        return list(bases)
    if any(b.depth_mm * scale >= MAX_DEPTH_FRACTION * sensor.gel.thickness_mm for b in bases):
        return None
    return [press(sensor, b.probe_z, depth=b.depth_mm * scale) for b in bases]


def _no_scale(sensor):
    return UserError(f"no depth scale keeps every press shallower than {MAX_DEPTH_FRACTION} x the gel thickness "
                     f"({sensor.gel.thickness_mm:g} mm); try smaller --depth-scales")


def ball_presses(sensor, presses, ball_radius_mm, idx, depth_scales=(1.0,), progress=False):
    """{scale: [PressResult per press in idx]}: the press matching each measured contact radius, then the same
    ball at `scale` times that depth (scales too deep for the layer model left out)."""
    bases = matched_presses(sensor, presses, ball_radius_mm, idx, progress)
    out = {s: scaled_presses(sensor, bases, s) for s in depth_scales}
    out = {s: v for s, v in out.items() if v is not None}
    if not out:
        raise _no_scale(sensor)
    return out


# ----------------------------------------------------------------------------------------------------------------
# The shading fit

def disk(shape, centre, radius):
    v, u = np.mgrid[0:shape[0], 0:shape[1]]
    return (u - centre[0]) ** 2 + (v - centre[1]) ** 2 <= radius ** 2


def _scaled_positions(shape):
    H, W = shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return (2 * u - (W - 1)) / (W - 1), (2 * v - (H - 1)) / (H - 1)


def design(sensor, results, presses, idx, stride=FIT_STRIDE):
    """Per press, the rows of the fit: features F(n_def) - F(n_undef) and the shadow features [M, n_features +
    shadows.N_FEATURES], targets real - frame [M, 3] and weights [M, 3] (0 for saturated real values)."""
    H, W = sensor.image_size
    u, v = _scaled_positions((H, W))
    n0 = sensor.pixel_normals(None)
    sub = np.zeros((H, W), dtype=bool)
    sub[::stride, ::stride] = True
    out = []
    for res, k in zip(results, idx):
        m = disk((H, W), presses.centres[k], FIT_DISK * presses.radii[k]) & sub & sensor.view.valid
        n1 = sensor.pixel_normals(res)
        X = np.concatenate([shading.LearnedShading.features(n1[m, 0], n1[m, 1], u[m], v[m])
                            - shading.LearnedShading.features(n0[m, 0], n0[m, 1], u[m], v[m]),
                            sensor.shadow_features(res)[m]], axis=1)
        real = presses.images[k][m].astype(np.float64)
        weight = (real < SATURATED).astype(np.float64)
        if presses.dots is not None:   # marker dots are the marker model's business, not the shading's
            weight *= ~presses.dots[k][m][:, None]
        out.append((X, real - presses.frame[m], weight))
    return out


def _stack(rows):
    return tuple(np.concatenate([r[i] for r in rows]) for i in range(3))


def _residual(rows, coef):
    X, Y, w = rows
    return float((w * (X @ coef - Y) ** 2).sum() / max(w.sum(), 1.0))


def fit_shading(X, Y, weight, ridge=RIDGE):
    """Ridge least squares per colour channel: coef [n_features, 3] and the rms residual (grey levels)."""
    coef = np.zeros((X.shape[1], 3))
    sq = 0.0
    for c in range(3):
        w = weight[:, c]
        A = X.T @ (X * w[:, None])
        A += np.eye(len(A)) * ridge * np.trace(A) / len(A)
        coef[:, c] = np.linalg.solve(A, X.T @ (Y[:, c] * w))
        sq += float((w * (X @ coef[:, c] - Y[:, c]) ** 2).sum()) / max(w.sum(), 1)
    return coef, float(np.sqrt(sq / 3))


def background_estimate(presses, idx, clear=BACKGROUND_CLEAR):
    """The no-contact appearance as the per-pixel mean of the no-contact frame and the press frames `idx` away
    from their contacts (beyond `clear` contact radii): many frames average the camera noise down, which a
    single frame would bake into every rendered image."""
    total = presses.frame.astype(np.float64).copy()
    count = np.ones(presses.frame.shape[:2])
    for k in idx:
        far = ~disk(presses.frame.shape[:2], presses.centres[k], clear * presses.radii[k])
        total[far] += presses.images[k][far]
        count[far] += 1
    return (total / count[..., None]).astype(np.float32)


def background_pool(presses, idx, background, clear=BACKGROUND_CLEAR):
    """Each press frame of `idx` with its contact (within `clear` contact radii, feathered) replaced by
    `background` (the estimate the fit used): real no-contact-like frames that keep what changes from frame to
    frame on a real sensor (illumination drift, the gel settling), for `--randomize` to draw from."""
    import cv2

    out = []
    for k in idx:
        keep = (~disk(presses.frame.shape[:2], presses.centres[k], clear * presses.radii[k])).astype(np.float32)
        keep = cv2.GaussianBlur(keep, (0, 0), 0.5 * presses.radii[k])[..., None] * keep[..., None]
        out.append(keep * presses.images[k] + (1 - keep) * background)
    return out


def sensor_for(base, presses):
    """The base sensor at the frames' resolution, showing the real no-contact frame as its background (and
    without the base's own calibration, if it has one: the fit replaces it)."""
    from tacsim.sensors import load_sensor

    H, W = presses.frame.shape[:2]
    tmp = _frame_file(presses.frame)
    return load_sensor(base, {"camera.resolution": [H, W], "optics.background": tmp, "optics.calibration": None})


def _frame_file(frame):
    """The frame as a .npy in a temporary folder (the spec's background field takes a path)."""
    import tempfile

    folder = tempfile.mkdtemp(prefix="tacsim_calib_")
    path = os.path.join(folder, "background.npy")
    np.save(path, frame.astype(np.float32))
    return path


def calibrate(presses, base, ball_radius_mm, idx=None, depth_scales=(0.8, 1.0, 1.25, 1.5), refine_rounds=1,
              progress=False):
    """Fit the learned shading on the presses `idx` (default all): (sensor with the model set, report dict)."""
    idx = list(range(len(presses.images))) if idx is None else list(idx)
    real = presses
    presses = dataclasses.replace(real, frame=background_estimate(real, idx))
    sensor = sensor_for(base, presses)
    ready = ready_for_fit(real, sensor)   # a marker sensor: dots out; then the background is estimated again
    if ready is not real:
        presses = dataclasses.replace(ready, frame=background_estimate(ready, idx))
        sensor = sensor_for(base, presses)
    bases = matched_presses(sensor, presses, ball_radius_mm, idx, progress)
    tried = {}   # scale -> (coef, rms, rows, sims)

    def score(s):
        sims = scaled_presses(sensor, bases, s)
        if sims is None:
            return False
        rows = design(sensor, sims, presses, idx)
        tried[s] = (*fit_shading(*_stack(rows)), rows, sims)
        return True

    for s in depth_scales:   # one global depth scale first (a bias of the radius -> depth relation) ...
        score(float(s))
    if not tried:
        raise _no_scale(sensor)
    # ... bracketed: while the best is the smallest or largest scale tried, one more step past it
    for _ in range(BRACKET_STEPS):
        order = sorted(tried)
        best = min(tried, key=lambda s: tried[s][1])
        if len(order) < 2 or best not in (order[0], order[-1]):
            break
        nxt = round(best * order[0] / order[1], 4) if best == order[0] else round(best * order[-1] / order[-2], 4)
        if not score(nxt):
            break
    scale = min(tried, key=lambda s: tried[s][1])
    coef, rms, rows, _ = tried[scale]
    rows = list(rows)
    # ... then each press's own depth (radius labels are whole pixels, the mechanics grid is coarse): a few
    # nearby depths scored under the current model, the best kept, and the model refitted on them
    from tacsim.mechanics.engine import press

    chosen = list(tried[scale][3])
    for rnd in range(refine_rounds):
        for n, k in enumerate(idx):
            res0 = chosen[n]
            for f in REFINE_FACTORS:
                if res0.depth_mm * f >= MAX_DEPTH_FRACTION * sensor.gel.thickness_mm:
                    continue
                cand = press(sensor, res0.probe_z, depth=res0.depth_mm * f)
                r = design(sensor, [cand], presses, [k])[0]
                if _residual(r, coef) < _residual(rows[n], coef):
                    chosen[n], rows[n] = cand, r
        coef, rms = fit_shading(*_stack(rows))
    n = shading.LearnedShading.N_FEATURES
    # the range the fit saw: deeper presses saturate at its deepest look (LearnedShading.normal_limit)
    limit = min(1.0, max(float(np.hypot(nm[..., 0], nm[..., 1]).max()) for nm in map(sensor.pixel_normals, chosen)))
    uz_limit = max(float(r.uz.abs().max()) for r in chosen)
    sensor.set_optics(dataclasses.replace(sensor.optics, learned=shading.LearnedShading(coef[:n], coef[n:], limit,
                                                                                        uz_limit)))
    depths = [round(r.depth_mm, 4) for r in chosen]
    report = {"source": presses.source, "base": str(base), "presses": len(idx), "ball_radius_mm": ball_radius_mm,
              "centres_detected": presses.detected, "depth_scale": scale, "rms_residual": round(rms, 3),
              "depth_scales_tried": sorted(tried), "press_depths_mm": depths, "normal_limit": round(limit, 4),
              "uz_limit_mm": round(uz_limit, 4),
              "image_size": list(presses.frame.shape[:2])}
    return sensor, report


def write_spec(sensor, presses, base_path, out_path, report, name=None, pool_idx=None):
    """Write OUT.yaml (the base spec's YAML with the learned model and the real frame), OUT.calib.npz,
    OUT.background.png and, for the presses `pool_idx`, OUT.backgrounds/*.png (the `randomize.background_pool`
    of the spec: `background_pool`) beside it; returns the paths of the first three."""
    out, calib, bg = spec_outputs(out_path)
    presses = ready_for_fit(presses, sensor)
    out.parent.mkdir(parents=True, exist_ok=True)
    stem = out.with_suffix("")
    with open(base_path) as f:
        spec = yaml.safe_load(f)
    base_name = spec.get("name")
    spec["name"] = name or stem.name
    spec["description"] = f"{base_name} calibrated by tacsim calibrate from {report['presses']} real presses"
    spec.setdefault("camera", {})["resolution"] = list(presses.frame.shape[:2])
    spec.setdefault("optics", {})
    spec["optics"]["background"] = bg.name
    spec["optics"]["calibration"] = calib.name
    spec["optics"]["vignetting"] = 0.0  # the real frame and the learned model hold it
    shading.save_learned(calib, sensor.optics.learned, report)
    background = sensor._frame.cpu().numpy()  # the background estimate the fit used
    write_image(bg, np.clip(np.round(background), 0, 255).astype(np.uint8), "--out")
    if pool_idx:
        folder = Path(f"{stem}.backgrounds")
        folder.mkdir(exist_ok=True)
        names = []
        for k, frame in zip(pool_idx, background_pool(presses, pool_idx, background)):
            names.append(f"{folder.name}/press_{k:03d}.png")
            write_image(out.parent / names[-1], np.clip(np.round(frame), 0, 255).astype(np.uint8), "--out")
        spec["randomize"] = dict(spec.get("randomize") or {}, background_pool=names)
    header = (f"# Written by `tacsim calibrate` from {presses.source}: the learned shading model in {calib.name}, "
              f"the real no-contact frame in {bg.name}.\n# Fit: {json.dumps(report)}\n")
    atomic_write(out, header + yaml.safe_dump(spec, sort_keys=False, default_flow_style=None, width=120))
    return out, calib, bg


def check_picture(sensor, presses, ball_radius_mm, idx, scale, path, size=(240, 320), rows_shown=4):
    """The contact-disk mean absolute difference (grey levels) of each press in idx rendered at depth `scale`,
    and OUT.check.png for a person to look at the fit: real | calibrated render | difference (x2 about mid grey)
    of `rows_shown` of them spread over idx, each frame at `size`."""
    import cv2

    from tacsim.io import write_image

    rows, maes = [], []
    for res, k in zip(ball_presses(sensor, presses, ball_radius_mm, idx, (scale,))[scale], idx):
        real = presses.images[k].astype(np.float32)
        render = sensor.render(res, noise=False).astype(np.float32)
        maes.append(float(np.abs(render - real)[disk(real.shape[:2], presses.centres[k], 1.5 * presses.radii[k])]
                          .mean()))
        if len(rows) >= rows_shown or k not in idx[::max(1, len(idx) // rows_shown)]:
            continue
        panels = [real, render, 128 + 2 * (render - real)]
        rows.append(np.concatenate([cv2.resize(np.clip(p, 0, 255), size[::-1], interpolation=cv2.INTER_AREA)
                                    for p in panels], axis=1))
    write_image(path, np.round(np.concatenate(rows, axis=0)).astype(np.uint8), "--out (its .check.png)")
    return maes


def spec_outputs(out_path):
    """(OUT.yaml, OUT.calib.npz, OUT.background.png), each checked before any work (tacsim.io.output_path)."""
    out = output_path(out_path)
    if out.suffix not in (".yaml", ".yml"):
        raise UserError(f"--out {out_path!r}: the spec must be a .yaml file")
    stem = out.with_suffix("")
    calib = output_path(f"{stem}.calib.npz", "--out (its .calib.npz)")
    bg = output_path(f"{stem}.background.png", "--out (its .background.png)")
    output_path(f"{stem}.backgrounds", "--out (its .backgrounds/)", kind="dir")
    output_path(f"{stem}.check.png", "--out (its .check.png)")
    return out, calib, bg


def base_spec_path(base):
    """The YAML file of a built-in sensor name or a spec path."""
    from tacsim.sensors import spec as spec_mod

    p = Path(base)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise UserError(f"--base {base!r}: no such spec file")
        return p
    folder = Path(spec_mod.__file__).parent / "specs"
    path = folder / f"{base}.yaml"
    if not path.is_file():
        names = ", ".join(sorted(q.stem for q in folder.glob("*.yaml")))
        raise UserError(f"--base {base!r}: not a built-in sensor ({names}) or a .yaml file")
    return path
