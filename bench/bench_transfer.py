"""Real-task transfer: does tacsim pre-training make T3 better on *real* frames with few labels?

Real data: the ball presses taxim ships (GelSight R1.5: 48 frames, Mini: 24; 2 mm-radius ball at labelled pixel
centres and radii). The even half is the training pool, the odd half the held-out test set, as in
bench_sim2real. Task: contact location (x_mm, y_mm) and contact radius (contact_radius_mm) in one 3-output
regression head (`label: contact_xyr`). Each cell fine-tunes T3-tiny on the first 4, 8 or all presses of the
training pool (a seeded subset, `train_limit`) and scores the whole test half:
  scratch   random initialisation
  phase I   from the print-weighted, print-locating MAE checkpoint (no labels in pre-training); a new head
            trained on its frozen encoder and trunk
  phase II  from the multi-task checkpoint (tacsim labels); its `contact_xyr` head and normalisation
            (`norm_from: init`) carry over
One pre-trained pair of checkpoints (`make pretrain`: configs/pretrain/) serves every cell. Baselines: the
mean of the training presses' labels, the difference-image centroid (location only), and the detected print
(`detect_ball`'s centre, no label) shifted by the training presses' mean label offset: about the best that
reading the image can score against labels that sit off the prints (taxim's Mini).

    python bench/bench_transfer.py                      # 2 sensors x 3 counts x 3 seeds x 3 arms
    python bench/bench_transfer.py --quick              # seconds per cell: what the tests run
    python bench/bench_transfer.py --phase1 DIR --phase2 DIR --sensors r15 --seeds 0
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")   # before torch loads (2 cores: spinning threads stall)

import numpy as np  # noqa: E402

from tacsim.t3.studies.transfer import (ARMS, FROZEN, LRS, SETS, cell_config, detected_baseline,  # noqa: E402
                                        import_real, mean_baseline, run_cell)

def fmt(values):
    v = np.asarray(values, float)
    return f"{v.mean():.3f}" if len(v) == 1 else f"{v.mean():.3f} ± {v.std():.3f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensors", nargs="+", choices=sorted(SETS), default=["r15", "mini"])
    ap.add_argument("--counts", nargs="+", default=["4", "8", "all"], help="training presses per cell (or all)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS))
    ap.add_argument("--phase1", default="runs/tacsim_phase1/final", help="phase I checkpoint (make pretrain)")
    ap.add_argument("--phase2", default="runs/tacsim_phase2/final", help="phase II checkpoint (make pretrain)")
    ap.add_argument("--steps", type=int, default=150, help="fine-tuning steps per cell")
    ap.add_argument("--lr", nargs="+", metavar="ARM=LR", default=[],
                    help="fine-tuning lr of an arm, e.g. phase2=1e-4 (default: "
                         + ", ".join(f"{a} {v:g}" for a, v in LRS.items()) + ")")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--img-size", type=int, default=64, help="must be the checkpoints' input size")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="out/transfer")
    ap.add_argument("--quick", action="store_true", help="one sensor, 4 presses, one seed, 3 steps")
    ap.add_argument("--json", action="store_true", help="the results as JSON on stdout (the table goes to stderr)")
    args = ap.parse_args(argv)
    if args.quick:
        args.sensors, args.counts, args.seeds, args.steps = args.sensors[:1], ["4"], args.seeds[:1], 3
    counts = [None if c == "all" else int(c) for c in args.counts]
    lrs = dict(LRS)
    for item in args.lr:
        arm, _, value = item.partition("=")
        try:
            lr = float(value)
        except ValueError:
            lr = 0.0
        if arm not in ARMS or not lr > 0:
            ap.error(f"--lr {item}: expected ARM=LR with ARM one of {', '.join(ARMS)} and LR > 0")
        lrs[arm] = lr
    for arm, path in (("phase1", args.phase1), ("phase2", args.phase2)):
        if arm in args.arms and not (Path(path) / "checkpoint.json").is_file():
            sys.exit(f"error: --{arm} {path}: no checkpoint there; make one with `make pretrain`")
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    results = []
    for key in args.sensors:
        real = import_real(key, out)
        for count in counts:
            for seed in args.seeds:
                mloc, mrad = mean_baseline(real, count, seed)
                dloc = detected_baseline(real, count, seed)
                for arm in args.arms:
                    init = {"scratch": None, "phase1": args.phase1, "phase2": args.phase2}[arm]
                    loc, rad, secs = run_cell(cell_config(arm, init, key, real, count, seed, out, args.steps, lrs[arm],
                                                          args.batch, args.img_size, args.threads))
                    results.append({"sensor": key, "count": count or len(real["train"]), "seed": seed, "arm": arm,
                                    "location_rmse_mm": loc, "radius_rmse_mm": rad, "seconds": round(secs, 1),
                                    "mean_location_rmse_mm": mloc, "mean_radius_rmse_mm": mrad,
                                    "detected_location_rmse_mm": dloc,
                                    "centroid_location_rmse_mm": real["centroid_rmse"]})
                    print(f"{key} n={count or 'all'} seed {seed} {arm}: location {loc:.3f} mm, radius {rad:.3f} mm "
                          f"({secs:.0f} s)", file=sys.stderr)

    # the table: mean ± std over seeds
    lines = [f"real-task transfer: T3-tiny {args.img_size}x{args.img_size}, {args.steps} fine-tuning steps (lr "
             f"{', '.join(f'{a} {lrs[a]:g}' + (' frozen' if a in FROZEN else '') for a in args.arms)}), seeds "
             f"{args.seeds}, held-out real presses (R1.5 24, Mini 12); RMSE in mm; total {time.time() - t0:.0f} s",
             "| sensor | presses | arm | location RMSE | radius RMSE | vs scratch (location) |",
             "|---|---|---|---|---|---|"]
    for key in args.sensors:
        for count in sorted({r["count"] for r in results if r["sensor"] == key}):
            cell = [r for r in results if r["sensor"] == key and r["count"] == count]
            scratch = [r["location_rmse_mm"] for r in cell if r["arm"] == "scratch"]
            for arm in args.arms:
                rs = [r for r in cell if r["arm"] == arm]
                loc = [r["location_rmse_mm"] for r in rs]
                gain = (f"{100 * (1 - np.mean(loc) / np.mean(scratch)):+.0f} %" if scratch and arm != "scratch"
                        else "–")
                lines.append(f"| {key} | {count} | {arm} | {fmt(loc)} | {fmt([r['radius_rmse_mm'] for r in rs])} | "
                             f"{gain} |")
            per_seed = [r for r in cell if r["arm"] == args.arms[0]]
            lines.append(f"| {key} | {count} | mean of the training labels | "
                         f"{fmt([r['mean_location_rmse_mm'] for r in per_seed])} | "
                         f"{fmt([r['mean_radius_rmse_mm'] for r in per_seed])} | – |")
            lines.append(f"| {key} | {count} | detected print + the training labels' mean offset | "
                         f"{fmt([r['detected_location_rmse_mm'] for r in per_seed])} | – | – |")
        centroid = [r for r in results if r["sensor"] == key][0]["centroid_location_rmse_mm"]
        lines.append(f"| {key} | – | difference-image centroid | {centroid:.3f} | – | – |")
    table = "\n".join(lines)
    if args.json:
        print(table, file=sys.stderr)
        print(json.dumps({"results": results}, indent=1))
    else:
        print(table)


if __name__ == "__main__":
    main()
