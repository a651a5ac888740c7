"""The calibrations the built-in GelSight R1.5 and Mini render with (sensors/specs/*.calib.npz, committed).

taxim ships real ball presses of both sensors. Each built-in's learned shading model (`tacsim calibrate`'s fit) is
fitted on the **even** presses only, the training half of bench_sim2real and bench_transfer; the odd half is never
seen by a built-in. The ball centres and contact radii are found in the frames by `calibrate.detect_ball`, not read
from taxim's labels, so a built-in carries no real label either: pre-training on its frames (`make pretrain`)
uses real frames but no real labels. (On the Mini, taxim's own centres sit ~9 px from the prints: the fit with
them leaves 7.2 grey levels of residual, with the detected ones 3.4.) The depth scales tried bracket each fit's
optimum. The parametric LED model stays one `--set optics.calibration=none` away.

    python -m tacsim.sensors.calibrate_builtins        # remake both files (~3 min on 2 cores)
"""
import json
import sys
from pathlib import Path

SPECS = Path(__file__).parent / "specs"
BALL_MM = 2.0
# file -> (taxim press set, the spec whose gel, camera and mechanics the fit uses, depth scales tried)
BUILTINS = {   # (a spec names one as optics.calibration: tacsim:gelsight_r15)
    "gelsight_r15.calib.npz": ("taxim:gelsight", "gelsight_r15", (0.4, 0.5, 0.65)),
    "mini.calib.npz": ("taxim:gelsight_mini", "mini_nomarkers", (0.25, 0.32, 0.4)),  # mini and mini_nomarkers
}


def fit(source, base, scales):
    """(sensor, report) of the fit on the even presses of `source`, with detected centres."""
    from tacsim.sensors import calibrate as cal

    presses = cal.load_presses(source)
    train = list(range(0, len(presses.images), 2))
    presses = cal.with_detected(presses, train)
    sensor, report = cal.calibrate(presses, cal.base_spec_path(base), BALL_MM, train, scales)
    report.update(source=source, base=base, presses_used=train)
    return sensor, report


def main():
    from tacsim.sensors import shading

    for name, (source, base, scales) in BUILTINS.items():
        sensor, report = fit(source, base, scales)
        shading.save_learned(SPECS / name, sensor.optics.learned, report)
        print(f"{name}: depth scale {report['depth_scale']} of {report['depth_scales_tried']}, rms residual "
              f"{report['rms_residual']} grey levels on {report['presses']} presses", file=sys.stderr)
        print(json.dumps({"file": name, **{k: report[k] for k in ("depth_scale", "rms_residual", "presses")}}))


if __name__ == "__main__":
    main()
