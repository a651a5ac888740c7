"""The README's pictures. docs/builtin_presses.png: a sphere press on every built-in sensor (`gallery`);
docs/insertion_episode.png: the insertion task (`insertion_strip`).
docs/real_vs_tacsim.png: one real GelSight R1.5 frame of a 2 mm-radius ball press (the
calibration data pack the PyPI package taxim ships) beside tacsim's render of a sphere:r=2 press at the same
place with the built-in `gelsight_r15` as shipped (its learned shading, sensors/calibrate_builtins.py, fitted on
the even presses) and with its parametric LED model (`--set optics.calibration=none`).

    .venv/bin/python docs/make_figures.py        # ~1 min on 2 cores

The press shown is an odd one, which no fit saw. The built-in's render is simulated as its calibration was fitted:
at the ball centre and contact radius detected in the real frame, times the shipped depth scale; the LED model's
at the labelled centre and radius.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BALL_MM = 2.0
CROP = 190  # px, square crop around the press (full frames are 480 x 640)


def crop(img, centre, size=CROP):
    H, W = img.shape[:2]
    u0 = int(np.clip(round(centre[0]) - size // 2, 0, W - size))
    v0 = int(np.clip(round(centre[1]) - size // 2, 0, H - size))
    return img[v0:v0 + size, u0:u0 + size]


def save_panels(fig, axes, out, title):
    """A grid of picture panels without axes, titled, written as an optimised PNG."""
    for ax in axes.flat:
        ax.set_axis_off()
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=80, pil_kwargs={"optimize": True})
    print(f"wrote {out} ({Path(out).stat().st_size // 1024} KB)", file=sys.stderr)


def gallery(out):
    """docs/builtin_presses.png: a 2 mm sphere pressed at mid force range into every built-in sensor as shipped,
    cropped to 3 contact radii around it (the learned shading on gelsight_r15 / mini / mini_nomarkers, extended
    LEDs elsewhere), beside the Mini's LED model with point lights (tacsim 0.2.0's look)."""
    import matplotlib.pyplot as plt

    from tacsim.mechanics import shapes
    from tacsim.mechanics.engine import press
    from tacsim.sensors import calibrate as cal
    from tacsim.sensors import list_sensors, load_sensor

    cases = [(name, name, {}) for name in list_sensors()]
    cases += [("mini_nomarkers, LED model", "mini_nomarkers", {"optics.calibration": None}),
              ("mini_nomarkers, point LEDs (0.2.0)", "mini_nomarkers",
               {"optics.calibration": None, "optics.light_spread_deg": 0.0})]
    cols = 5
    rows = -(-len(cases) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.4 * rows), dpi=80)
    for ax, (title, name, over) in zip(axes.flat, cases):
        sensor = load_sensor(name, over)
        lo, hi = sensor.spec["mechanics"]["force_range_N"]
        res = press(sensor, shapes.heightfield(sensor.grid, "sphere:r=2", x=0.0, y=0.0), force=(lo + hi) / 2)
        img = np.clip(sensor.render(res, rng=np.random.default_rng(0)), 0, 255).astype(np.uint8)
        u, v = sensor.sensor_to_pixel(np.array([0.0, 0.0, 0.0]))
        a = cal.contact_radius_mm(res) / float(sensor.view.footprint_mm[int(v), int(u)])
        ax.imshow(crop(img, (u, v), size=int(min(6 * a, *img.shape[:2]))))
        ax.set_title(f"{title}\n{(lo + hi) / 2:.2g} N", fontsize=8)
    save_panels(fig, axes, out, "A 2 mm-radius sphere pressed into every built-in sensor (crops of 6 contact radii)")


def insertion_strip(out):
    """docs/insertion_episode.png: the insertion task (tacsim.tasks.insertion) with the USB part: an expert
    episode (side camera and the change of both fingertip frames at its first, middle and last step) and a push
    1.5 mm off the holes that jams (the pins on the board; the grasp loaded until the part slips in the hand)."""
    import matplotlib.pyplot as plt

    from tacsim.tasks.insertion import InsertionEnv, expert_action

    def change(img, bg):
        return np.clip(128 + 3 * (img.astype(np.float32) - bg), 0, 255).astype(np.uint8)

    with InsertionEnv("usb", camera_px=160, seed=0) as env:
        bg = env.sensor.render(None, noise=False).astype(np.float32)
        frames = [(env.reset(0), "start")]
        done = False
        while not done:
            obs, done, info = env.step(expert_action(env))
            frames.append((obs, f"step {info['step']}: {info['contact']}, {info['depth_mm']:.1f} mm in"))
        shown = [frames[0], frames[len(frames) // 2], frames[-1]]
        env.reset(0)
        env.state.hand_cmd_mm[0] += 1.5
        for _ in range(6):
            obs, _, info = env.step([0.0, 0.0, -1.0])
        shown.append((obs, f"1.5 mm off the holes, pushed: {info['contact']},\n"
                           f"{info['force_N'][2]:.1f} N, slipped {info['slipped_mm']:.1f} mm in the hand"))
    fig, axes = plt.subplots(3, len(shown), figsize=(2.6 * len(shown), 6.4), dpi=80)
    for j, (obs, title) in enumerate(shown):
        axes[0, j].imshow(obs["camera"])
        axes[0, j].set_title(title, fontsize=8)
        for i, side in ((1, "left"), (2, "right")):
            axes[i, j].imshow(change(obs["tactile"][side], bg))
            axes[i, j].set_title(f"{side} Wedge, change x3", fontsize=8)
    save_panels(fig, axes, out, "Insertion in simulation: USB part, 12 pins, 0.4 mm clearance (expert episode; a jam)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--press", type=int, default=None,
                    help="which real press (default: the held-out (odd) press nearest the image centre)")
    ap.add_argument("--out", default=str(HERE / "real_vs_tacsim.png"))
    ap.add_argument("--gallery", default=str(HERE / "builtin_presses.png"), help="the built-in sensors' figure")
    ap.add_argument("--insertion", default=str(HERE / "insertion_episode.png"), help="the insertion task's figure")
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    gallery(args.gallery)
    insertion_strip(args.insertion)
    import matplotlib.pyplot as plt

    from tacsim.sensors import calibrate as cal
    from tacsim.sensors import load_sensor
    from tacsim.sensors.shading import load_fit_report

    presses = cal.load_presses("taxim:gelsight")
    n = len(presses.images)
    if args.press is None:
        H, W = presses.frame.shape[:2]
        odd = list(range(1, n, 2))
        k = min(odd, key=lambda i: np.hypot(*(presses.centres[i] - [(W - 1) / 2, (H - 1) / 2])))
    else:
        k = args.press
    shipped = load_sensor("gelsight_r15")
    shipped_scale = load_fit_report(shipped.spec["optics"]["calibration"])["depth_scale"]
    leds = load_sensor("gelsight_r15", {"optics.calibration": None})
    real = presses.images[k]
    mask = cal.disk(real.shape[:2], presses.centres[k], 1.5 * presses.radii[k])
    panels = [("real GelSight R1.5 frame\n(taxim data pack, press %d)" % k, real, presses.frame, None)]
    for label, sensor, where, s in (
            (f"tacsim, built-in gelsight_r15\n(shipped learned shading, depth x{shipped_scale:g})", shipped,
             cal.with_detected(presses, [k]), shipped_scale),
            ("tacsim, gelsight_r15 LED model\n(optics.calibration=none)", leds, presses, 1.0)):
        res = cal.ball_presses(sensor, where, BALL_MM, [k], (s,))[s][0]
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
                 f"press\n({CROP} x {CROP} px crops of 480 x 640 frames; no fit saw this press)",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80, pil_kwargs={"optimize": True})
    print(f"wrote {args.out} ({Path(args.out).stat().st_size // 1024} KB)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
