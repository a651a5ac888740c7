"""Fidelity of the optics against real frames, on presses held out of every fit.

taxim's calibration data (a GelSight R1.5 and a GelSight Mini, MIT licence) holds real frames of a 2 mm-radius ball
pressed at known pixel centres with the contact radius in pixels. The presses are split in two halves (even /
odd index): `tacsim calibrate`'s fit (learned shading + press depth) and every other choice below use the even
half only; the table scores the odd half. Rendered side by side for each held-out press:
  calibrated  the learned shading model fitted on the training half (press depth = the fitted global depth scale
              times the depth that matches the labelled contact radius; no per-press tuning on held-out frames)
  parametric  the built-in spec's LED model (`optics.calibration: none`; its LEDs were least-squared on the same
              training half earlier) on the same press fields
  built-in    the built-in spec as shipped (sensors/calibrate_builtins.py: the learned model fitted on the even
              half with the ball centres *detected*, no labels), each held-out press simulated at its detected
              centre and radius with the shipped depth scale (the built-in's own protocol, no label used)
  taxim       taxim's own renderer (jax backend, shadows on) of a 2 mm sphere at the labelled centre, its press
              depth = k * a^2 / (2 R), and either its raw image or its change put on the real frame,
              f0 + (render - taxim's own no-contact render) (the Mini's own background is ~18 grey levels off
              the data pack's f0), k and the variant chosen by the contact-disk MAE on training presses. NB: taxim's bundled polynomial table
              was calibrated by its authors on all of these presses, the held-out ones included.
Metrics (0..255 RGB): SSIM (Gaussian window sigma 1.5, Wang et al. constants), PSNR, L1, MSE on the box of
+-2 contact radii around each press (the rest of the frame is the same real background for all three), the
contact-disk MAE inside 1.5 contact radii and corr(render - background, real - background) in that disk.

    python bench/bench_fidelity.py                  # both sensors (~5-10 min on 2 cores; taxim's render dominates)
    python bench/bench_fidelity.py --no-taxim       # without taxim's renderer (pip install "tacsim[bench]" for it)
    python bench/bench_fidelity.py --sensor gelsight_r15 --no-taxim --fit --strip-mm 8 --split 3
                                                    # + the LED model refitted, each LED as 3 free lights over 8 mm
                                                    #   (~15 min on 2 cores, 2026-12-25)
"""
import argparse
import dataclasses
import sys
import time

import numpy as np

from tacsim.sensors import calibrate as cal
from tacsim.sensors import load_sensor, load_spec
from tacsim.sensors.optics import strip_points
from tacsim.sensors.shading import load_fit_report
from tacsim.sensors.spec import LIGHT_SPREAD_MAX_DEG, RESPONSE_EXPONENT_RANGE

BALL_RADIUS_MM = 2.0
# (parametric spec, taxim calibration set, calibration base spec)
DATASETS = [("gelsight_r15", "gelsight"), ("mini_nomarkers", "gelsight_mini")]
TAXIM_DEPTH_FACTORS = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5)


def ssim(a, b):
    """Mean SSIM over channels (Gaussian window sigma 1.5, C1 = (0.01 L)^2, C2 = (0.03 L)^2, L = 255)."""
    import cv2

    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    blur = lambda x: cv2.GaussianBlur(x, (11, 11), 1.5)  # noqa: E731
    a, b = a.astype(np.float64), b.astype(np.float64)
    ma, mb = blur(a), blur(b)
    va, vb, cov = blur(a * a) - ma ** 2, blur(b * b) - mb ** 2, blur(a * b) - ma * mb
    s = ((2 * ma * mb + c1) * (2 * cov + c2)) / ((ma ** 2 + mb ** 2 + c1) * (va + vb + c2))
    return float(s.mean())


def metrics(img, real, frame, centre, radius):
    H, W = real.shape[:2]
    u0, v0, r = int(round(centre[0])), int(round(centre[1])), int(np.ceil(2 * radius))
    box = (slice(max(v0 - r, 0), min(v0 + r + 1, H)), slice(max(u0 - r, 0), min(u0 + r + 1, W)))
    a, b = img[box].astype(np.float64), real[box].astype(np.float64)
    mse = float(((a - b) ** 2).mean())
    disk = cal.disk(real.shape[:2], centre, 1.5 * radius)
    da, db = (img[disk] - frame[disk]).ravel(), (real[disk] - frame[disk]).ravel()
    corr = float(np.corrcoef(da, db)[0, 1]) if da.std() > 0 and db.std() > 0 else 0.0
    return dict(ssim=ssim(a, b), psnr=10 * np.log10(255 ** 2 / max(mse, 1e-12)), l1=float(np.abs(a - b).mean()),
                mse=mse, disk_mae=float(np.abs(img[disk].astype(np.float64) - real[disk]).mean()), corr=corr)


class TaximRender:
    """taxim's renderer of a ball press, from the labelled centre and radius."""

    def __init__(self, calib):
        from taxim import Taxim
        from tacsim.sensors.sensor import taxim_calib_dir

        self.sim = Taxim(calib_folder=taxim_calib_dir(calib), backend="jax")
        self.pixmm = self.sim.sensor_params.pixmm
        # taxim's own no-contact image (its processed background; for the Mini set it is ~18 grey levels off
        # the data pack's f0): its press images are used as f0 + (press - own background), like tacsim's
        far = np.full((self.sim.height, self.sim.width), 10.0, dtype=np.float32)
        self.own_bg = np.asarray(self.sim.render(far, with_shadow=True)) * 255
        self.frame = None

    def __call__(self, centre, radius_px, factor):
        H, W = self.sim.height, self.sim.width
        R = BALL_RADIUS_MM / self.pixmm
        v, u = np.mgrid[0:H, 0:W]
        q = R ** 2 - (u - centre[0]) ** 2 - (v - centre[1]) ** 2
        hm = np.where(q > 0, (R - np.sqrt(np.maximum(q, 0))) * self.pixmm, 10.0).astype(np.float32)
        depth = factor * (radius_px * self.pixmm) ** 2 / (2 * BALL_RADIUS_MM)
        img = np.asarray(self.sim.render(hm, with_shadow=True, press_depth=depth)) * 255
        return {"raw": np.clip(img, 0, 255), "on f0": np.clip(self.frame + img - self.own_bg, 0, 255)}


# what --fit refits, per LED of the spec: its position (a strip: its centre and half-length vector), its colour x
# intensity (a strip: the total) and its distance falloff; then the specular weight, shininess, the lights' angular
# spread and the response exponent. Left out: albedo (only its product with the colours is seen) and ambient (a real
# no-contact frame replaces the rendered one, so a uniform light cancels from every press)
STRIP_POINTS = 5   # points per strip of --strip-mm
GLOBAL_FIELDS = ("specular", "shininess", "light_spread_deg", "response_exponent")
GLOBAL_BOUNDS = {"specular": (0.0, np.inf), "shininess": (1.0, np.inf),
                 "light_spread_deg": (0.0, LIGHT_SPREAD_MAX_DEG), "response_exponent": RESPONSE_EXPONENT_RANGE}


def as_strips(leds, length_mm, count=STRIP_POINTS, split=False):
    """The spec's `optics.leds` with each single point light spread over `length_mm` along the gel's edge
    (perpendicular to the LED's direction from the centre, in the membrane's plane; the total light kept): one of
    the spec's strips (`strip_end_mm`, `count`), or with `split` `count` separate point LEDs that a fit moves and
    colours one by one. The start of a fit of extended sources."""
    out = []
    for led in leds:
        if led["position_mm"] is None or led["count"] is not None:
            out.append(led)
            continue
        q = np.array(led["position_mm"], dtype=np.float64)
        half = np.array([-q[1], q[0], 0.0]) / max(np.hypot(q[0], q[1]), 1e-9) * length_mm / 2
        if split:
            out += [{**led, "position_mm": (q + half * t).tolist(), "intensity": led["intensity"] / count}
                    for t in np.linspace(-1, 1, count)]
        else:
            out.append({**led, "position_mm": (q - half).tolist(), "strip_end_mm": (q + half).tolist(),
                        "count": count})
    return out


class LedFit:
    """The fitted parameters of one spec's LEDs as a vector: each strip's points move, and share their colour and
    falloff, together (a strip of 5 points is 10 numbers, not 35), so finite differences stay cheap."""

    def __init__(self, optics, leds):
        self.start = optics
        self.sizes = [led["count"] or 1 for led in leds]
        self.first = np.cumsum([0] + self.sizes[:-1])

    def _lights(self, g):
        return slice(self.first[g], self.first[g] + self.sizes[g])

    def vector(self):
        o, x, lo = self.start, [], []
        for g, n in enumerate(self.sizes):
            pts = o.led_xyz[self._lights(g)]
            x += list(pts.mean(0)) + (list((pts[-1] - pts[0]) / 2) if n > 1 else [])
            x += list(o.led_rgb[self._lights(g)].sum(0)) + [o.led_falloff[self.first[g]]]
            lo += [-np.inf] * (6 if n > 1 else 3) + [0.0] * 4
        x += [getattr(o, f) for f in GLOBAL_FIELDS]
        lo += [GLOBAL_BOUNDS[f][0] for f in GLOBAL_FIELDS]
        hi = [np.inf] * (len(x) - len(GLOBAL_FIELDS)) + [GLOBAL_BOUNDS[f][1] for f in GLOBAL_FIELDS]
        return np.clip(x, lo, hi), np.array(lo), np.array(hi)

    def groups(self, x):
        """-> [(first point, last point, total rgb, falloff)] per LED and the global values, from a vector."""
        out, k = [], 0
        for n in self.sizes:
            c, k = np.asarray(x[k:k + 3]), k + 3
            half = np.zeros(3)
            if n > 1:
                half, k = np.asarray(x[k:k + 3]), k + 3
            out.append((c - half, c + half, np.asarray(x[k:k + 3]), float(x[k + 3])))
            k += 4
        return out, dict(zip(GLOBAL_FIELDS, map(float, x[k:])))

    def optics(self, x):
        leds, rest = self.groups(x)
        xyz, rgb, fall = self.start.led_xyz.copy(), self.start.led_rgb.copy(), self.start.led_falloff.copy()
        for g, (a, b, total, f) in enumerate(leds):
            n = self.sizes[g]
            xyz[self._lights(g)] = strip_points(a, b, n)
            rgb[self._lights(g)] = total / n
            fall[self._lights(g)] = f
        return dataclasses.replace(self.start, led_xyz=xyz, led_rgb=rgb, led_falloff=fall, **rest)

    def yaml(self, x):
        """The fitted values as the spec's `optics.leds` entries (colour normalised to a max of 1 x intensity)."""
        leds, rest = self.groups(x)
        lines = []
        for (a, b, total, fall), n in zip(leds, self.sizes):
            peak = float(max(total.max(), 1e-9))
            pos = f"position_mm: {[round(float(c), 2) for c in a]}"
            if n > 1:
                pos += f"  strip_end_mm: {[round(float(c), 2) for c in b]}  count: {n}"
            half = f"{1 / np.sqrt(fall):.1f}" if fall > 0 else "null"
            lines.append(f"    - colour: {[round(float(c) / peak, 3) for c in total]}  intensity: {peak:.3f}  "
                         f"{pos}  half_distance_mm: {half}")
        lines.append("  " + "  ".join(f"{k}: {v:.3f}" for k, v in rest.items()))
        return "\n".join(lines)


def fit_leds(spec_name, presses, train, depth_scale=1.0, scale=4, max_nfev=200, strip_mm=0.0, split=0,
             shadows=False):
    """Least squares of the LED model (`LedFit`'s parameters) on the training presses (contact-disk residuals at
    1/scale of the pixels; each press at `depth_scale` times the depth matching its labelled radius, as the rows
    are scored), from the spec's values. -> (the fitted Optics, resolution-free: positions in mm; its spec lines)."""
    from scipy.optimize import least_squares

    small = cal.downscaled(presses, scale)
    h, w = small.frame.shape[:2]
    leds = load_spec(spec_name)["optics"]["leds"]
    if strip_mm > 0:
        leds = as_strips(leds, strip_mm, split or STRIP_POINTS, split=bool(split))
    sensor = load_sensor(spec_name, {"camera.resolution": [h, w], "optics.calibration": None,
                                     "mechanics.dx_mm": 0.118, "optics.leds": leds, "optics.shadows": shadows})
    sims = cal.ball_presses(sensor, small, BALL_RADIUS_MM, train, (depth_scale,))[depth_scale]
    masks = [cal.disk((h, w), small.centres[k], 1.5 * small.radii[k]) for k in train]
    fitter = LedFit(sensor.optics, leds)
    x0, lo, hi = fitter.vector()

    def residual(x):
        sensor.set_optics(fitter.optics(x))
        return np.concatenate([(sensor.render_float(r)[m] - small.images[k][m]).ravel()
                               for r, m, k in zip(sims, masks, train)])

    t0 = time.time()
    fit = least_squares(residual, x0, bounds=(lo, hi), max_nfev=max_nfev, diff_step=1e-3, x_scale="jac")
    print(f"  {spec_name}: LED refit ({len(x0)} parameters) rms {np.sqrt(np.mean(residual(x0) ** 2)):.2f} -> "
          f"{np.sqrt(np.mean(fit.fun ** 2)):.2f} grey levels on {len(train)} presses ({fit.nfev} evaluations, "
          f"{time.time() - t0:.0f} s)", file=sys.stderr)
    return fitter.optics(fit.x), fitter.yaml(fit.x)


def summarise(rows):
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensor", action="append", choices=[d[0] for d in DATASETS], help="only this one (repeatable)")
    ap.add_argument("--no-taxim", action="store_true", help="leave taxim's renderer out (it needs jax)")
    ap.add_argument("--taxim-fit-presses", type=int, default=6, help="training presses that choose taxim's depth")
    ap.add_argument("--strip-mm", type=float, default=0.0,
                    help="with --fit: start from each point LED spread into a strip this long along the gel's edge")
    ap.add_argument("--split", type=int, default=0, metavar="N",
                    help="with --strip-mm: N separate point LEDs along that length instead of one strip")
    ap.add_argument("--shadows", action="store_true", help="with --fit: the LED model with cast shadows on "
                                                            "(optics.shadows), fitted and scored")
    ap.add_argument("--fit", action="store_true", help="also refit the LED model on the training half (a row "
                                                        "'parametric (refitted)' and its values on stderr)")
    args = ap.parse_args(argv)
    if (args.strip_mm or args.split or args.shadows) and not args.fit:
        ap.error("--strip-mm, --split and --shadows shape the LEDs of --fit: add --fit")
    if args.strip_mm < 0 or args.split < 0 or (args.split and not args.strip_mm):
        ap.error("--strip-mm L must be > 0 mm, and --split N (N >= 1 lights) needs --strip-mm L")
    print("| sensor (taxim set) | renderer | held-out presses | SSIM | PSNR (dB) | L1 | MSE | contact-disk MAE | "
          "corr |")
    print("|---|---|---|---|---|---|---|---|---|")
    for spec_name, calib in DATASETS:
        if args.sensor and spec_name not in args.sensor:
            continue
        t0 = time.time()
        presses = cal.load_presses(f"taxim:{calib}")
        n = len(presses.images)
        train, test = list(range(0, n, 2)), list(range(1, n, 2))
        learned, report = cal.calibrate(presses, spec_name, BALL_RADIUS_MM, train)
        scale = report["depth_scale"]
        sims = cal.ball_presses(learned, presses, BALL_RADIUS_MM, test, (scale,))[scale]
        H, W = presses.frame.shape[:2]
        param = load_sensor(spec_name, {"camera.resolution": [H, W], "optics.calibration": None})
        shipped = load_sensor(spec_name, {"camera.resolution": [H, W]})
        shipped_scale = load_fit_report(shipped.spec["optics"]["calibration"])["depth_scale"]
        detected = cal.with_detected(presses, test)
        shipped_sims = cal.ball_presses(shipped, detected, BALL_RADIUS_MM, test, (shipped_scale,))[shipped_scale]
        renders = {"calibrated": [learned.render(r, noise=False) for r in sims],
                   "parametric": [param.render(r, noise=False) for r in sims],
                   "built-in (shipped fit)": [shipped.render(r, noise=False) for r in shipped_sims]}
        if args.fit:
            optics, lines = fit_leds(spec_name, presses, train, scale, strip_mm=args.strip_mm, split=args.split,
                                     shadows=args.shadows)
            if args.shadows:
                param = load_sensor(spec_name, {"camera.resolution": [H, W], "optics.calibration": None,
                                                "optics.shadows": True})
            param.set_optics(optics)
            print(lines, file=sys.stderr)
            renders["parametric (refitted)"] = [param.render(r, noise=False) for r in sims]
        print(f"  {spec_name}: calibrated on {len(train)} presses (depth scale {scale}, rms {report['rms_residual']}) "
              f"in {time.time() - t0:.0f} s", file=sys.stderr)
        if not args.no_taxim:
            t1 = time.time()
            tx = TaximRender(calib)
            tx.frame = presses.frame
            fit_idx = train[:args.taxim_fit_presses]
            err = {}
            for f in TAXIM_DEPTH_FACTORS:
                imgs = [tx(presses.centres[k], presses.radii[k], f) for k in fit_idx]
                for mode in ("raw", "on f0"):
                    err[(f, mode)] = np.mean([metrics(im[mode], presses.images[k], presses.frame, presses.centres[k],
                                                      presses.radii[k])["disk_mae"] for im, k in zip(imgs, fit_idx)])
            best = min(err, key=err.get)
            renders[f"taxim (depth x{best[0]}, {best[1]})"] = [tx(presses.centres[k], presses.radii[k], best[0])[best[1]]
                                                              for k in test]
            print(f"  {spec_name}: taxim depth factor {best} (training MAE {err[best]:.2f}), "
                  f"{time.time() - t1:.0f} s", file=sys.stderr)
        for label, imgs in renders.items():
            m = summarise([metrics(img, presses.images[k], presses.frame, presses.centres[k], presses.radii[k])
                           for img, k in zip(imgs, test)])
            print(f"| {spec_name} ({calib}) | {label} | {len(test)} | {m['ssim']:.3f} | {m['psnr']:.2f} | "
                  f"{m['l1']:.2f} | {m['mse']:.1f} | {m['disk_mae']:.2f} | {m['corr']:.3f} |")
        bg = summarise([metrics(presses.frame, presses.images[k], presses.frame, presses.centres[k], presses.radii[k])
                        for k in test])
        print(f"| {spec_name} ({calib}) | background only | {len(test)} | {bg['ssim']:.3f} | {bg['psnr']:.2f} | "
              f"{bg['l1']:.2f} | {bg['mse']:.1f} | {bg['disk_mae']:.2f} | – |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
