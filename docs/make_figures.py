"""The README's picture, docs/real_vs_tacsim.png: one real GelSight R1.5 frame of a 2 mm-radius ball press (the
calibration data pack the PyPI package taxim ships) beside tacsim's render of a sphere:r=2 press at the same
place, with the calibrated optics `tacsim calibrate` fits and with the built-in `gelsight_r15` spec.

    .venv/bin/python docs/make_figures.py                 # runs tacsim calibrate (about 1-5 min on 2 cores)
    .venv/bin/python docs/make_figures.py --spec r15cal.yaml --depth-scale 0.8   # reuse a calibration

The calibration is the documented command, `tacsim calibrate taxim:gelsight --base gelsight_r15 --ball-radius 2
--out DIR/r15cal.yaml --holdout 0.5 --json`: it fits on the even presses, so the odd press shown is one the fit
never saw. Each render is the press whose contact radius matches the real press's labelled radius (times the
fitted depth scale for the calibrated spec), as `tacsim calibrate` simulates it.
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BALL_MM = 2.0
CROP = 190  # px, square crop around the press (full frames are 480 x 640)


def calibrate(out_dir):
    """Run the documented `tacsim calibrate` command; returns (spec path, fitted depth scale)."""
    spec = Path(out_dir) / "r15cal.yaml"
    cmd = [sys.executable, "-m", "tacsim", "calibrate", "taxim:gelsight", "--base", "gelsight_r15",
           "--ball-radius", str(BALL_MM), "--out", str(spec), "--holdout", "0.5", "--json", "--quiet"]
    print("running:", " ".join(cmd[2:]), file=sys.stderr)
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        sys.exit(f"tacsim calibrate failed (exit {done.returncode}): {done.stderr.strip()[-2000:]}")
    report = json.loads(done.stdout)
    return spec, float(report["depth_scale"])


def crop(img, centre, size=CROP):
    H, W = img.shape[:2]
    u0 = int(np.clip(round(centre[0]) - size // 2, 0, W - size))
    v0 = int(np.clip(round(centre[1]) - size // 2, 0, H - size))
    return img[v0:v0 + size, u0:u0 + size]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", help="a spec written by tacsim calibrate on taxim:gelsight (default: calibrate now)")
    ap.add_argument("--depth-scale", type=float, default=None,
                    help="with --spec: the depth_scale its calibration report gave (default 1.0)")
    ap.add_argument("--press", type=int, default=None,
                    help="which real press (default: the held-out (odd) press nearest the image centre)")
    ap.add_argument("--out", default=str(HERE / "real_vs_tacsim.png"))
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tacsim.sensors import calibrate as cal
    from tacsim.sensors import load_sensor

    presses = cal.load_presses("taxim:gelsight")
    n = len(presses.images)
    if args.press is None:
        H, W = presses.frame.shape[:2]
        odd = list(range(1, n, 2))
        k = min(odd, key=lambda i: np.hypot(*(presses.centres[i] - [(W - 1) / 2, (H - 1) / 2])))
    else:
        k = args.press
    with tempfile.TemporaryDirectory() as tmp:
        if args.spec:
            spec, scale = Path(args.spec), (args.depth_scale or 1.0)
        else:
            spec, scale = calibrate(tmp)
        calibrated = load_sensor(str(spec))
        builtin = load_sensor("gelsight_r15")
        real = presses.images[k]
        mask = cal.disk(real.shape[:2], presses.centres[k], 1.5 * presses.radii[k])
        panels = [("real GelSight R1.5 frame\n(taxim data pack, press %d)" % k, real, presses.frame, None)]
        for label, sensor, s in ((f"tacsim, calibrated optics\n(tacsim calibrate, depth x{scale:g})", calibrated,
                                  scale),
                                 ("tacsim, built-in gelsight_r15\n(parametric LEDs)", builtin, 1.0)):
            res = cal.ball_presses(sensor, presses, BALL_MM, [k], (s,))[s][0]
            img = sensor.render(res, rng=np.random.default_rng(0)).astype(np.float32)
            mae = float(np.abs(img - real)[mask].mean())
            panels.append((f"{label}\ncontact-disk MAE {mae:.1f} grey levels", img, sensor.background(), res))

    fig, axes = plt.subplots(2, 3, figsize=(3 * CROP / 80, 2 * CROP / 80 + 1.1), dpi=80)
    for j, (title, img, bg, res) in enumerate(panels):
        frame = np.clip(img, 0, 255).astype(np.uint8)
        change = np.clip(128 + 3 * (img.astype(np.float32) - np.asarray(bg, np.float32)), 0, 255).astype(np.uint8)
        axes[0, j].imshow(crop(frame, presses.centres[k]))
        axes[1, j].imshow(crop(change, presses.centres[k]))
        axes[0, j].set_title(title, fontsize=8)
        if res is not None:
            axes[1, j].set_title(f"change x3, depth {res.depth_mm:.2f} mm", fontsize=8)
        else:
            axes[1, j].set_title("change x3 vs the no-contact frame", fontsize=8)
    for ax in axes.flat:
        ax.set_axis_off()
    fig.suptitle("A 2 mm-radius ball pressed into a GelSight R1.5: real frame and tacsim renders of the same "
                 f"press\n({CROP} x {CROP} px crops of 480 x 640 frames; the calibrated spec never saw this press)",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80, pil_kwargs={"optimize": True})
    print(f"wrote {args.out} ({Path(args.out).stat().st_size // 1024} KB)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
