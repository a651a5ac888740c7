"""Sim-to-real: does a model trained on tacsim frames localise a ball on a *real* sensor?

Real data: taxim's real GelSight R1.5 presses (48 frames of a 2 mm-radius ball at labelled pixel centres; MIT
licence), the Mini's (24), or your own folder of ball presses (`--real FOLDER --ball-radius MM --base SPEC`: what
`tacsim calibrate` reads). The even half is the real training set (and the calibration set), the odd half the
held-out real test set. Label (`--target xy`, the default): the contact centre in the sensor frame (x_mm, y_mm),
from the labelled pixel centre through the camera model; `--target xyr` adds the contact radius (contact_radius_mm:
the labelled radius through the camera; a tacsim frame's is that of a disc of its contact area) to one 3-output
head, and the table its RMSE and the mean's. Arms, all T3-tiny (`build_t3` through the project's trainer: `t3
finetune`, from scratch, a regression head), scored by `t3 eval` on the real test half:
  tacsim            frames of `tacsim generate` with the spec `tacsim calibrate` fitted on the real training half
                    (a 2 mm sphere at random places, depths spanning the fitted calibration depths)
  tacsim+randomize  the same with `--randomize`
  real              the real training half only (imported into the FoTa layout by `import_presses` below)
  mixed             one config, both datasets (tacsim+randomize and the real training half; the real entry takes
                    the synthetic one's image and target normalisation, `norm_from`, so one decoder sees one
                    mapping from image to millimetres; half the batches from each, --weighting equal)
beside two baselines: the mean of the real training labels, and (location only) the centroid of the blurred
difference image (real - no-contact frame) mapped through the camera.

    python bench/bench_sim2real.py                    # the full setting (~20-30 min on 2 cores)
    python bench/bench_sim2real.py --quick            # a small one (a few minutes; what a test could run)
    python bench/bench_sim2real.py --sensor mini      # the GelSight Mini set
    python bench/bench_sim2real.py --real my_presses --ball-radius 2.5 --base mini   # your own sensor

`import_presses` is also the documented way to bring a user's own real frames into the FoTa layout: any folder
`tacsim calibrate` reads (background.png + images + presses.csv) becomes OUT/<name>/{train,val} shards whose
json has x_mm, y_mm (and u_px, v_px, radius_px), so it sits beside tacsim datasets in one t3 config.
"""
import argparse
import copy
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from tacsim.dataset.real_presses import centroid_baseline, import_presses, labels_mm, radii_mm  # noqa: F401
from tacsim.errors import UserError
from tacsim.t3.studies.transfer import JITTER, SETS  # taxim's two press sets and the mild jitter of these frames

BALL_MM = 2.0         # taxim's ball
SYNTH_LONG_SIDE = 160  # px: the tacsim training frames (one mechanics cell per pixel); T3 sees 64 x 64 anyway
REAL_LONG_SIDE = 320   # px: the imported real frames (taxim's 480 x 640 R1.5 frames are halved)
TARGETS = {"xy": ({"keys": ["x_mm", "y_mm"], "kind": "reg"}, "contact_xy"), "xyr": ("contact_xyr", "contact_xyr")}


def label_of(target):
    """The T3 `label` of a target, a fresh copy per dataset entry (a shared object would be a YAML anchor, which
    t3 configs refuse)."""
    return copy.deepcopy(TARGETS[target][0])


def rmse(pred, true):
    return float(np.sqrt(np.mean(np.sum((pred - true) ** 2, axis=1))))


def run(cmd, log):
    t = time.time()
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if r.returncode:
        sys.exit(f"failed ({r.returncode}): {' '.join(map(str, cmd))}; see {log}")
    return time.time() - t


def fitted_size(shape, long_side):
    """(rows, cols) of an image of `shape` scaled down so that its long side is at most `long_side` (portrait too)."""
    h, w = shape[:2]
    k = min(1.0, long_side / max(h, w))
    return max(1, round(h * k)), max(1, round(w * k))


def training_spec(spec, sensor, long_side=SYNTH_LONG_SIDE):
    """The calibrated spec at `long_side` px (the training frames render faster) with about one mechanics cell per
    pixel: dx = the mechanics grid's width / the small width (R1.5: 320 cells x 0.059 mm / 160 px = 0.118 mm)."""
    rows, cols = fitted_size(spec["camera"]["resolution"], long_side)
    return {**spec, "camera": {**spec["camera"], "resolution": [rows, cols]},
            "mechanics": {**spec["mechanics"], "dx_mm": round(sensor.grid.nx * sensor.grid.dx_mm / cols, 4)}}


def setting(args):
    """(press source, base spec, ball radius mm, name) of the run: taxim's set of --sensor or --real FOLDER."""
    if args.real is None:
        source, base = SETS[args.sensor]
        return source, base, BALL_MM, args.sensor
    if args.ball_radius is None or args.base is None:
        raise UserError("--real FOLDER needs --ball-radius MM (the pressed ball's radius) and --base SPEC (a "
                        "built-in sensor name or a spec .yaml to calibrate from)")
    if not args.ball_radius > 0:
        raise UserError(f"--ball-radius {args.ball_radius:g}: must be > 0 (mm)")
    if not Path(args.real).is_dir():
        raise UserError(f"--real {args.real}: not a folder (background.png, the press images, presses.csv)")
    return args.real, args.base, args.ball_radius, Path(args.real).resolve().name


def t3_config(name, out, datasets, steps, img_size, batch, seed):
    return {"run": {"name": name, "out_dir": str(out / "runs" / name), "seed": seed},
            "model": {"size": "tiny", "img_size": img_size},
            "data": {"root": str(out), "batch_size": batch, "workers": 0, "datasets": datasets},
            # location labels: no geometric augmentation; mild colour jitter only (the paper's hue 0.3 and
            # brightness/contrast 0.4 swamp these low-contrast frames: nothing was learnt in 600 steps)
            "augment": {"random_crop": False, "flips": False, "jitter": JITTER},
            "train": {"phase": "finetune", "steps": steps, "lr": 5e-4, "weight_decay": 0.05,
                      "warmup_steps": max(1, steps // 20), "precision": "bf16", "threads": 2,
                      "checkpoint_every": steps, "eval_every": 0, "eval_batches": None, "log_every": 20}}


def main(argv=None):
    try:
        return bench(argv)
    except UserError as e:  # one line, exit 2 (the project's rule for bad input)
        print(f"error: {e}", file=sys.stderr)
        return 2


def bench(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensor", choices=sorted(SETS), default="r15", help="taxim's real press set")
    ap.add_argument("--real", metavar="FOLDER", help="your own real ball presses instead (background.png, the "
                    "press images, presses.csv with file, u, v, radius_px; centres and radii missing are detected)")
    ap.add_argument("--ball-radius", type=float, metavar="MM", help="with --real: the pressed ball's radius")
    ap.add_argument("--base", metavar="SPEC", help="with --real: the built-in sensor or spec .yaml to calibrate")
    ap.add_argument("--target", choices=sorted(TARGETS), default="xy",
                    help="xy: contact location (default); xyr: location and contact radius, one 3-output head")
    ap.add_argument("--quick", action="store_true", help="small setting: 240 frames, 150 steps")
    ap.add_argument("--frames", type=int, default=1200, help="tacsim frames per synthetic dataset")
    ap.add_argument("--steps", type=int, default=600, help="training steps per arm")
    ap.add_argument("--img-size", type=int, default=64)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--workers", type=int, default=2, help="tacsim generate workers")
    ap.add_argument("--arms", nargs="+", default=["tacsim", "tacsim+randomize", "real", "mixed"])
    ap.add_argument("--out", default="out/sim2real")
    ap.add_argument("--reuse", action="store_true",
                    help="keep the calibration and the tacsim datasets a previous run finished in --out")
    ap.add_argument("--seed", type=int, default=0, help="training seed (the data stay those of seed 0)")
    ap.add_argument("--weighting", choices=["sqrt", "equal"], default="equal",
                    help="how often a batch comes from each dataset of the mixed arm (t3's data.weighting; with "
                         "the paper's sqrt the 24 real presses get 14%% of the batches)")
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.steps = 240, 150
    from tacsim.sensors import calibrate as cal

    source, base, ball_mm, key = setting(args)
    task = TARGETS[args.target][1]
    t0 = time.time()
    presses = cal.load_presses(source)
    n = len(presses.images)
    if n < 4:
        raise UserError(f"{source}: {n} press(es); the bench needs at least 4 (half to calibrate and train on, "
                        "half to score)")
    out = Path(args.out).resolve() / key
    out.mkdir(parents=True, exist_ok=True)
    train, test = list(range(0, n, 2)), list(range(1, n, 2))

    # 1. calibrate on the real training half; a smaller copy of the spec renders the training frames faster
    spec_path = out / "spec" / "calibrated.yaml"
    if args.reuse and spec_path.with_suffix(".calib.npz").is_file():  # the fit is deterministic: keep it
        from tacsim.sensors import load_sensor

        from tacsim.sensors.shading import load_fit_report

        sensor = load_sensor(str(spec_path))
        report = load_fit_report(spec_path.with_suffix(".calib.npz"))
    else:
        sensor, report = cal.calibrate(presses, base, ball_mm, train)
        cal.write_spec(sensor, presses, cal.base_spec_path(base), spec_path, report, name=f"{key}cal",
                       pool_idx=train)
    spec = training_spec(yaml.safe_load(spec_path.read_text()), sensor)
    small = spec_path.with_name("calibrated_small.yaml")
    small.write_text(yaml.safe_dump(spec, sort_keys=False))
    depths = report["press_depths_mm"]
    lo, hi = float(np.percentile(depths, 5)), float(np.percentile(depths, 95))
    print(f"calibrated on {len(train)} real presses: depth scale {report['depth_scale']}, rms "
          f"{report['rms_residual']} grey levels, training depths {lo:.2f}-{hi:.2f} mm ({time.time() - t0:.0f} s)",
          file=sys.stderr)

    # 2. the real data in FoTa layout: train = the training half, val = the held-out test half
    xy = import_presses(presses, sensor, out / "real", f"real_{key}", train, test,
                        fitted_size(presses.images.shape[1:], REAL_LONG_SIDE))
    real_r = radii_mm(sensor, presses.centres, presses.radii)
    real_ds = {"folder": f"real/real_{key}", "sensor": sensor.encoder, "task": task, "label": label_of(args.target)}

    # 3. tacsim datasets (the calibrated spec; with and without --randomize)
    sim = {}
    for arm, extra in (("tacsim", []), ("tacsim+randomize", ["--randomize"])):
        if arm not in args.arms and not ("mixed" in args.arms and arm == "tacsim+randomize"):
            continue
        root = out / ("sim_rand" if extra else "sim")
        done = (root / f"cnc_{spec['name']}" / "metadata.json").is_file()
        secs = 0.0 if args.reuse and done else run([sys.executable, "-m", "tacsim.cli", "generate", "--sensor", str(small), "--probe",
                    f"sphere:r={ball_mm:g}", "--depth-range", f"{lo:.3f}", f"{hi:.3f}", "--no-rotate", "-n",
                    str(args.frames), "--seed", "0", "--workers", str(args.workers), "--overwrite",
                    "--out", str(root), *extra], out / f"generate_{root.name}.log")
        sim[arm] = {"folder": f"{root.name}/cnc_{spec['name']}", "sensor": sensor.encoder, "task": task,
                    "label": label_of(args.target), "name": f"{arm}"}
        print(f"generated {args.frames} frames for {arm} in {secs:.0f} s", file=sys.stderr)

    # 4. train each arm, evaluate on the real test half (named like the training dataset whose normalisation
    #    the model learnt)
    arms = {"tacsim": [sim.get("tacsim")], "tacsim+randomize": [sim.get("tacsim+randomize")],
            "real": [dict(real_ds, name="real")],
            # the randomised synthetic set (the better one) with the real frames, normalised alike (norm_from)
            "mixed": [sim.get("tacsim+randomize"), dict(real_ds, name="real", norm_from="tacsim+randomize")]}
    results = {}
    for arm in args.arms:
        cfg = t3_config(f"{arm.replace('+', '_')}_{args.steps}steps_seed{args.seed}", out, arms[arm], args.steps,
                        args.img_size, args.batch, args.seed)
        cfg["data"]["weighting"] = args.weighting
        shutil.rmtree(cfg["run"]["out_dir"], ignore_errors=True)  # this bench's own earlier run of the arm
        path = out / f"{arm.replace('+', '_')}.yaml"
        path.write_text(yaml.safe_dump(cfg, sort_keys=False))
        secs = run([sys.executable, "-m", "tacsim.t3.cli", "finetune", "--config", str(path)], out / f"{arm}.log")
        name_for_eval = arms[arm][-1]["name"]
        ev = dict(cfg, data=dict(cfg["data"], datasets=[dict(real_ds, name=name_for_eval)]))
        ev_path = out / f"{arm.replace('+', '_')}_eval.yaml"
        ev_path.write_text(yaml.safe_dump(ev, sort_keys=False))
        r = subprocess.run([sys.executable, "-m", "tacsim.t3.cli", "eval", "--config", str(ev_path), "--checkpoint",
                            cfg["run"]["out_dir"] + "/final", "--json"], capture_output=True, text=True,
                           env={**os.environ, "OMP_NUM_THREADS": "1"})
        if r.returncode:
            sys.exit(f"t3 eval failed: {r.stderr[-2000:]}")
        rows = json.loads(r.stdout)["results"]
        row = [x for x in rows if x.get("task") == task][0]
        loc = float(np.hypot(row["rmse_x_mm"], row["rmse_y_mm"])) if args.target == "xyr" else row["rmse"]
        radius = row.get("rmse_contact_radius_mm")
        results[arm] = (loc, radius, secs)
        print(f"{arm}: real test location RMSE {loc:.3f} mm" + (f", radius RMSE {radius:.3f} mm" if radius else "")
              + f" (n={row['n']}), trained in {secs:.0f} s", file=sys.stderr)

    mean_rmse = rmse(np.broadcast_to(xy[train].mean(axis=0), xy[test].shape), xy[test])
    mean_r = float(np.sqrt(np.mean((real_r[train].mean() - real_r[test]) ** 2)))
    cent_rmse = rmse(centroid_baseline(presses, sensor, test), xy[test])
    print(f"\nreal {key} test half: {len(test)} presses (radii {real_r[test].min():.2f}-{real_r[test].max():.2f} mm); "
          f"{args.frames} tacsim frames per synthetic set, {args.steps} steps, training seed {args.seed}, T3-tiny "
          f"{args.img_size}x{args.img_size}, target {args.target}; total {time.time() - t0:.0f} s")
    with_r = args.target == "xyr"
    print("| trained on | contact-location RMSE on real test (mm) |" + (" contact-radius RMSE (mm) |" if with_r else "")
          + " training time (s) |")
    print("|---|---|" + ("---|" if with_r else "") + "---|")
    for arm, (v, rad, secs) in results.items():
        print(f"| {arm} | {v:.3f} |" + (f" {rad:.3f} |" if with_r else "") + f" {secs:.0f} |")
    print(f"| baseline: mean of the real training labels | {mean_rmse:.3f} |" + (f" {mean_r:.3f} |" if with_r else "")
          + " – |")
    print(f"| baseline: difference-image centroid | {cent_rmse:.3f} |" + (" – |" if with_r else "") + " – |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
