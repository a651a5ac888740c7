"""Per-variant measurements on one fixed, seeded probe set (the same presses on every variant).

Presses are centred on the gel (x = y = 0) unless drawn for the learned metric; forces come from the *base*
design's force range so every variant is pressed equally hard. Image differences are taken against the
variant's own no-contact image; "grey levels" are 0-255 per channel (the largest channel change per pixel).
"""
import math
from dataclasses import asdict, dataclass

import numpy as np

from tacsim.errors import UserError

SPHERE = "sphere:r=2"            # the indenter of the contrast, detection and learned metrics
SHEAR_MM = 0.2                   # probe shift for the marker metric
BISECTIONS = 4                   # refinements of the detection threshold between two tried forces


@dataclass(frozen=True)
class Settings:
    """How thoroughly to measure (quick: for tests and a first look)."""
    scale: float = 1.0            # grid and camera resolution factor applied to every variant alike
    force_levels: int = 5         # contrast levels over the force range
    detect_levels: int = 12       # forces tried (geometric from hi/1000 to hi) for the detection threshold
    learned_frames: int = 320     # frames of the learned metric (3/4 train, 1/4 test)
    learned_epochs: int = 150
    learned_image: int = 32       # the model's input height (width keeps the aspect ratio)
    seed: int = 0

    @classmethod
    def quick(cls, seed=0):
        return cls(scale=0.4, force_levels=3, detect_levels=8, learned_frames=64, learned_epochs=60, seed=seed)

    def to_dict(self):
        return asdict(self)


def scaled_overrides(spec, scale):
    """Overrides that coarsen the mechanics grid and the camera by `scale` (1: none)."""
    if scale == 1.0:
        return {}
    h, w = spec["camera"]["resolution"]
    return {"mechanics.dx_mm": spec["mechanics"]["dx_mm"] / scale,
            "camera.resolution": [max(16, round(h * scale)), max(16, round(w * scale))]}


def load_variant(variant, settings):
    from tacsim.sensors import load_sensor

    spec = variant.spec()
    return load_sensor(variant.base, {**dict(variant.overrides), **scaled_overrides(spec, settings.scale)})


def change(img, ref):
    """Per-pixel largest channel change |img - ref| (grey levels, float32 [H, W])."""
    return np.abs(np.asarray(img, np.float32) - np.asarray(ref, np.float32)).max(axis=2)


def measure(variant, settings, force_range):
    """Every metric of one variant: a JSON-ready dict, plus 'images' (uint8 RGB renders for the gallery)."""
    import torch

    from tacsim import limits
    from tacsim.dataset.flatfilter import THRESHOLDS, robust_score
    from tacsim.mechanics import shapes
    from tacsim.mechanics.engine import press

    torch.manual_seed(settings.seed)
    s = load_variant(variant, settings)
    lo, hi = force_range
    bg_float = s.render_float(None)
    bg = s.background()
    sphere = shapes.heightfield(s.grid, SPHERE)
    noise = float(s.optics.noise_std)
    out = {"variant": variant.name, "settings": {k: v for k, v in variant.settings.items()}, "notes": []}
    images = {}

    def safe_press(probe, force, **kw):
        try:
            return press(s, probe, force=force, **kw)
        except UserError as e:  # e.g. the probe would pass through a thin gel
            out["notes"].append(str(e))
            return None

    # contrast (signal over camera noise) and force sensitivity (image change per newton)
    forces = np.linspace(lo, hi, settings.force_levels)
    signal, depth = [], []
    for f in forces:
        res = safe_press(sphere, float(f))
        if res is None:
            signal.append(math.nan)
            depth.append(math.nan)
            continue
        signal.append(float(np.percentile(change(s.render_float(res), bg_float), 99)))
        depth.append(res.depth_mm)
        if f == forces[-1]:
            images["sphere, top force"] = s.render(res, rng=settings.seed)
    ok = np.isfinite(signal)
    out["contrast"] = {f"{f:.3g}N": (round(v / noise, 3) if noise > 0 and np.isfinite(v) else None)
                       for f, v in zip(forces, signal)}
    out["sensitivity_grey_per_N"] = (float(np.polyfit(forces[ok], np.asarray(signal)[ok], 1)[0])
                                     if ok.sum() >= 2 else None)
    out["depth_per_N_mm"] = (float(np.polyfit(forces[ok], np.asarray(depth)[ok], 1)[0]) if ok.sum() >= 2 else None)

    # smallest detectable force / indentation: the flat-frame score of a noisy, JPEG'd frame vs the flat frame
    rng = np.random.default_rng([settings.seed, 1])
    out["detectable_force_N"] = out["detectable_depth_mm"] = None

    def seen(f):
        res = safe_press(sphere, float(f))
        if res is None:
            return None
        frame = s.render(res, rng=rng, jpeg_quality=s.jpeg_quality)
        return res if robust_score(frame, bg) >= THRESHOLDS["robust"] else None

    levels = np.geomspace(hi / 1000, hi, settings.detect_levels)
    below = None
    for f in levels:
        res = seen(f)
        if res is not None:
            for _ in range(BISECTIONS):  # narrow the bracket (below, f] in log force
                if below is None:
                    break
                mid = math.sqrt(below * f)
                r_mid = seen(mid)
                if r_mid is not None:
                    f, res = mid, r_mid
                else:
                    below = mid
            out["detectable_force_N"], out["detectable_depth_mm"] = round(float(f), 5), round(float(res.depth_mm), 5)
            break
        below = f

    # spatial resolution: width (FWHM) of the image change across a flat punch's edge
    r_punch = round(0.2 * min(s.grid.active_xy_mm[1] - s.grid.active_xy_mm[0],
                              s.grid.active_xy_mm[3] - s.grid.active_xy_mm[2]), 1)
    res = safe_press(shapes.heightfield(s.grid, f"punch:r={r_punch}"), float((lo + hi) / 2))
    out["edge_spread_mm"] = None
    if res is not None:
        out["edge_spread_mm"] = edge_fwhm(s, change(s.render_float(res), bg_float), r_punch)
        images["punch edge"] = s.render(res, rng=settings.seed)

    # marker displacement per newton of tangential force (markers carried by the surface displacement)
    out["marker_shift_mm_per_N"] = out["shear_force_N"] = out["shear_footprint_mm2"] = None
    if s.markers:
        r0 = safe_press(sphere, float((lo + hi) / 2))
        r1 = safe_press(sphere, float((lo + hi) / 2), shear=(SHEAR_MM, 0.0))
        if r0 is not None and r1 is not None:
            a, b = s.render(r0, noise=False), s.render(r1, noise=False)
            shift_mm, out["shear_footprint_mm2"] = marker_shift(s, a, b, SHEAR_MM)
            fx = float(r1.shear_force_N[0])
            out["shear_force_N"] = round(fx, 4)
            if shift_mm is not None and fx > 0:
                out["marker_shift_mm_per_N"] = round(shift_mm / fx, 4)
            images["shear, markers"] = b

    # strain at the top force, and the small-strain warning
    top = next((d for d in reversed(depth) if np.isfinite(d)), None)
    out["strain_top"] = round(limits.strain(s, top), 4) if top is not None else None
    out["strain_warning"] = bool(top is None or out["strain_top"] > limits.STRAIN_WARN)
    if out["strain_warning"]:
        out["notes"].append(f"strain {out['strain_top']} at {hi:g} N is beyond the validated mechanics "
                            f"(> {limits.STRAIN_WARN}): forces there are estimates")

    from tacsim.design.learned import learned_errors

    out["learned"] = learned_errors(s, settings, force_range, safe_press, SPHERE)
    out["grid"] = {"dx_mm": s.grid.dx_mm, "image": list(s.image_size)}
    return out, images


def pixel_x_mm(sensor, row):
    """x (mm) of the gel point each pixel of image row `row` sees (NaN where it sees no gel)."""
    w = sensor.image_size[1]
    pts, valid = sensor.pixel_to_sensor(np.arange(w, dtype=float), np.full(w, float(row)))
    return np.where(valid, pts[..., 0], np.nan)


def edge_fwhm(sensor, diff, r):
    """FWHM (mm) of the image-change peak at the punch's edge (x = +r) along the image row through the centre."""
    u, v = sensor.sensor_to_pixel(np.array([[0.0, 0.0, 0.0]]))
    row = int(round(float(np.asarray(v).ravel()[0])))
    x = pixel_x_mm(sensor, row)
    prof = diff[row]
    near = np.isfinite(x) & (np.abs(x - r) < max(2.5, 0.8 * r))
    if near.sum() < 3:
        return None
    idx = np.flatnonzero(near)
    k = idx[np.argmax(prof[idx])]
    half = prof[k] / 2
    if prof[k] <= 0:
        return None

    def cross(step):
        j = k
        while j + step in idx and prof[j + step] > half:
            j += step
        if j + step not in idx:
            return x[j]
        t = (prof[j] - half) / (prof[j] - prof[j + step])  # linear interpolation to the half level
        return x[j] + t * (x[j + step] - x[j])

    return round(float(abs(cross(1) - cross(-1))), 4)


def marker_shift(sensor, before, after, shear_mm):
    """(p95 shift (mm) of the marker pixels, area (mm^2) where the image moved by more than half the probe's
    shift `shear_mm`) between two renders, from dense optical flow along x."""
    import cv2

    g0 = cv2.cvtColor(before, cv2.COLOR_RGB2GRAY)
    g1 = cv2.cvtColor(after, cv2.COLOR_RGB2GRAY)
    flow_x = cv2.calcOpticalFlowFarneback(g0, g1, None, 0.5, 3, 9, 5, 5, 1.1, 0)[..., 0]
    x = pixel_x_mm(sensor, sensor.image_size[0] // 2)
    mm_per_px = float(np.nanmedian(np.abs(np.diff(x))))
    shift_mm = flow_x * mm_per_px
    dark = g0 < 0.6 * np.median(g0)  # marker dots
    if dark.sum() < 5:
        return None, None
    p95 = float(np.percentile(shift_mm[dark], 95))
    footprint = float((shift_mm > shear_mm / 2).sum()) * mm_per_px ** 2
    return round(p95, 4), round(footprint, 3)
