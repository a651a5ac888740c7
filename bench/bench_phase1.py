"""Phase I objectives side by side: the paper's MAE (per-patch normalised targets, uniform masking) against the
print objective (t3/model.py: mae_loss "print" + masking "print", half of each print kept visible), same data,
steps, seed, architecture and mask ratio 0.8 (configs/pretrain/phase1_mae.yaml).

Printed per objective, averaged over the val splits of every dataset: how much of the print each reconstruction
leaves unexplained on the masked *contact* patches and on the masked *flat* ones (model.mae_patch_errors;
pixels: the reconstruction against the print energy, 1.0 = no better than the flat level; the paper's arm is
given each patch's true mean and std, as MAE's figures are, which favours it), and the objective's own value.
The reconstruction grids (original | masked input | reconstruction) of the first datasets are copied to --figures.

    python bench/bench_phase1.py                                    # trains the paper arm beside the recipe's
    python bench/bench_phase1.py --print-run runs/tacsim_phase1     # reuse `make pretrain`'s phase I
    python bench/bench_phase1.py --steps 20 --out out/phase1_quick  # a short check
"""
import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
METRICS = ("pixels_contact", "pixels_flat", "objective_contact", "objective_flat", "loss")


def arm_config(base: dict, loss: str, out: Path, steps: int | None) -> dict:
    raw = json.loads(json.dumps(base))
    if loss == "paper":   # the paper's objective and uniform masking; the print arm is the config's as it is
        raw["model"]["decoders"] = {"mae_recon_single": {"type": "mae"}}
    raw["run"].update(name=f"phase1_{loss}", out_dir=str(out / f"phase1_{loss}"))
    if steps:
        raw["train"].update(steps=steps, warmup_steps=max(1, steps // 20), checkpoint_every=steps)
    raw["train"]["eval_batches"] = None   # whole val splits for the comparison
    return raw


def train_arm(raw: dict) -> Path:
    from tacsim.t3.config import validate
    from tacsim.t3.train import train

    run = Path(raw["run"]["out_dir"])
    if not (run / "eval.json").is_file():
        shutil.rmtree(run, ignore_errors=True)
        train(validate(raw, source=raw["run"]["name"]), quiet=True)
    return run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(REPO / "configs/pretrain/phase1_mae.yaml"))
    ap.add_argument("--steps", type=int, default=None, help="default: the config's")
    ap.add_argument("--print-run", default=None, help="a finished run of the print loss with the same config")
    ap.add_argument("--out", default="out/phase1_compare")
    ap.add_argument("--figures", default=None, help="copy the final reconstruction grids here")
    ap.add_argument("--set", action="append", default=[], help="config override KEY=VALUE (both arms)")
    args = ap.parse_args(argv)
    from tacsim.t3.config import load_config

    base = load_config(args.config, overrides=args.set).raw   # ${VAR} expanded, overrides applied, checked
    out = Path(args.out).resolve()
    t0 = time.time()
    runs = {}
    for loss in ("paper", "print"):
        if loss == "print" and args.print_run:
            runs[loss] = Path(args.print_run)
            continue
        runs[loss] = train_arm(arm_config(base, loss, out, args.steps))
        print(f"phase I with the {loss} loss: {runs[loss]} ({time.time() - t0:.0f} s)", file=sys.stderr)
    print(f"phase I objectives, {args.config} ({args.steps or base['train']['steps']} steps), val splits, masked "
          f"patches; mean over datasets; {time.time() - t0:.0f} s")
    print("| objective | unexplained print, contact patches | unexplained print, flat patches | "
          "own objective, contact | own objective, flat | val loss |")
    print("|---|---|---|---|---|---|")
    for loss, run in runs.items():
        rows = [r for r in json.loads((run / "eval.json").read_text()) if r.get("task") == "mae_recon_single"]
        vals = [np.nanmean([r.get(m, np.nan) for r in rows]) for m in METRICS]
        print(f"| {loss} | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
    if args.figures:
        fig = Path(args.figures)
        fig.mkdir(parents=True, exist_ok=True)
        for loss, run in runs.items():
            grids = sorted((run / "recon").glob("*.png"))
            last = max((g.name.split("_")[1] for g in grids), default=None)
            final = [g for g in grids if g.name.split("_")[1] == last]
            # the two sensors with real presses first (spheres: one print per frame)
            final.sort(key=lambda g: ("spheres_cnc_gelsight_r15" not in g.name, "spheres_cnc_mini" not in g.name))
            for g in final[:2]:
                shutil.copy(g, fig / f"phase1_{loss}_{g.name.split('_', 2)[2]}")


if __name__ == "__main__":
    main()
