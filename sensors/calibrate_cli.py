"""`tacsim calibrate`: fit a sensor's appearance to real ball presses and write a spec that `--sensor PATH` takes."""
import json
import sys


def add_arguments(p):
    p.add_argument("data", help="real presses: a folder (background.png + press images [+ presses.csv with file, "
                                "u, v, radius_px]), a dataPack-style .npz, or taxim:gelsight / taxim:gelsight_mini")
    p.add_argument("--base", required=True,
                   help="built-in sensor name or spec .yaml giving the gel, camera and mechanics of this sensor")
    p.add_argument("--ball-radius", type=float, required=True, help="radius of the calibration ball (mm)")
    p.add_argument("--out", required=True, help="spec file to write (.yaml; the .calib.npz and .background.png "
                                                "go beside it)")
    p.add_argument("--name", help="sensor name in the spec (default: the file name)")
    p.add_argument("--depth-scales", type=float, nargs="+", default=[0.8, 1.0, 1.25, 1.5],
                   help="press depth multipliers tried (of the depth that matches each contact radius); while the "
                        "best is the smallest or largest, up to 4 more steps past it are tried")
    p.add_argument("--detect", action="store_true",
                   help="find every press's ball centre and contact radius in its frame instead of reading them "
                        "(labels off by a few pixels cost more than detection's own error: taxim's Mini set)")
    p.add_argument("--holdout", type=float, default=0.0,
                   help="fraction of presses (every k-th) kept out of the fit and scored (contact-disk MAE)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")


def run(args):
    import os

    # Taichi prints its banner on stdout (Python and C level): keep stdout for the one JSON object
    saved = os.dup(1)
    sys.stdout.flush()
    os.dup2(2, 1)
    try:
        report = _calibrate(args)
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
    if args.json:
        print(json.dumps(report))
    return 0


def _calibrate(args):
    from pathlib import Path

    import numpy as np

    from tacsim.errors import UserError
    from tacsim.sensors import calibrate as cal

    if not args.ball_radius > 0:
        raise UserError(f"--ball-radius {args.ball_radius}: must be a positive number of mm")
    if not all(s > 0 for s in args.depth_scales):
        raise UserError("--depth-scales: each must be a positive number")
    if not 0 <= args.holdout < 1:
        raise UserError(f"--holdout {args.holdout}: allowed: a fraction in [0, 1)")
    cal.spec_outputs(args.out)   # a bad --out fails now, not after the fit
    base = cal.base_spec_path(args.base)
    presses = cal.load_presses(args.data)
    if args.detect:
        presses = cal.with_detected(presses)
    n = len(presses.images)
    test = list(range(1, n, max(2, int(round(1 / args.holdout))))) if args.holdout > 0 else []
    train = [k for k in range(n) if k not in test]
    if len(train) < 2:
        raise UserError(f"{args.data}: {n} presses; at least 2 are needed for the fit")
    sensor, report = cal.calibrate(presses, str(base), args.ball_radius, train, tuple(args.depth_scales),
                                   progress=not args.json)
    # the held-out presses scored and shown (without a holdout, four of the fitted ones are shown)
    shown = test or train[::max(1, len(train) // 4)][:4]
    picture = Path(args.out).with_suffix("").as_posix() + ".check.png"
    maes = cal.check_picture(sensor, presses, args.ball_radius, shown, report["depth_scale"], picture)
    if test:
        report["heldout_presses"] = len(test)
        report["heldout_contact_mae"] = round(float(np.mean(maes)), 3)
    spec, calib, bg = cal.write_spec(sensor, presses, base, args.out, report, args.name, pool_idx=train)
    report.update(spec=str(spec), calibration=str(calib), background=str(bg), picture=picture)
    if not args.json:
        from tacsim.progress import note

        note(f"calibrated {len(train)} presses from {args.data}: depth scale {report['depth_scale']}, "
             f"rms residual {report['rms_residual']:.2f} grey levels"
             + (f", held-out contact-disk MAE {report['heldout_contact_mae']:.2f} ({len(test)} presses)"
                if test else "") + f"\n  -> {spec} (+ {calib.name}, {bg.name}, the background pool); use --sensor {spec}"
             + f"\n  look at the fit: {picture} (real | render | difference x2, one press a row)")
    return report
