"""The main job's T3 part: a short MAE pre-training over the generated gantry datasets (two sensors), then
fine-tuning a 3D pose head (pose_estimation_3d: the probe displacement between two presses of one probe) on one
sensor, evaluated on that sensor's held-out val split, next to the same fine-tuning from scratch. Prints the eval
table, writes the MAE reconstruction grid, and ends with the scratch-vs-pre-trained comparison and whether
pre-training helped within the budget.

    from tacsim.t3.studies.demo import run_demo
    summary = run_demo("out/data", "out/t3_demo", minutes_budget=8)

Step counts are sized to the budget from a timing of the real training step on this machine.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from tacsim.errors import UserError
from tacsim.t3.config import validate
from tacsim.t3.data.batches import SplitData
from tacsim.t3.data.fota import find_shards
from tacsim.t3.data.labels import get_label_fn


def find_gantry_datasets(data_root: Path) -> list[dict]:
    """Sub-folders of data_root in FoTa layout whose labels carry obj_idx (the gantry protocol)."""
    found = []
    for folder in sorted(p for p in Path(data_root).iterdir() if p.is_dir()):
        if not (folder / "train").is_dir() or not (folder / "val").is_dir():
            continue
        try:
            find_shards(folder / "train")
            split = SplitData(folder.name, folder / "train", get_label_fn("demo", "none"))
        except UserError:
            continue
        labels = split.labels(0)
        if "obj_idx" not in labels:
            continue
        sensor = str(labels.get("sensor") or folder.name.split("_")[0])
        found.append({"folder": folder.name, "sensor": sensor, "n": split.n})
    return found


def _base(out: Path, name: str, data_root: Path, datasets, phase: str, steps: int, img: int, batch: int, lr: float,
          workers: int, threads: int | None):
    return {"run": {"name": name, "out_dir": str(out / name), "seed": 0},
            "model": {"size": "tiny", "img_size": img},
            # each dataset's median frame subtracted: the fixed illumination pattern otherwise swamps the print
            "data": {"root": str(data_root), "datasets": datasets, "batch_size": batch, "workers": workers,
                     "background": "median"},
            "augment": {"crop_scale": [0.5, 1.0]},
            "train": {"phase": phase, "steps": steps, "lr": lr, "warmup_steps": max(1, steps // 20),
                      "weight_decay": 0.05, "checkpoint_every": 0, "eval_every": 0, "eval_batches": None,
                      "log_every": 5, "precision": "bf16", "recon_images": 8, "threads": threads}}


def _time_step(raw: dict, n: int = 3) -> float:
    """Seconds per optimizer step of this config through the trainer's own step (after one warm-up)."""
    from tacsim.t3.train import Trainer

    tr = Trainer(validate(raw), quiet=True)
    tr.model.train()
    ds = tr.cfg.datasets[0]
    entry = tr.data.train[0]
    from tacsim.t3.data.batches import BatchDataset
    from tacsim.t3.data.sampler import eval_specs

    spec = eval_specs([entry.split.pairable], [entry.split.is_pair], lambda d, i, rng: entry.split.partner(i, rng),
                      raw["data"]["batch_size"], 1, 0)[0]
    batch = BatchDataset([entry])[spec]
    batch["dataset"] = 0
    tr.train_step(0, [batch])
    t0 = time.perf_counter()
    for k in range(n):
        tr.train_step(k + 1, [batch])
    del tr, ds
    return (time.perf_counter() - t0) / n


# The fine-tuning task: the pose head learns within the few hundred steps a CPU demo affords (2.15 mm against a
# 16.3 mm dataset mean on svelte, measured); the probe classifier (cls_cnc) learns more slowly even with the
# background frame subtracted (cls_wedge ~50% after 200 steps at 96 px, experiments/REPORT.md).
DEMO_TASK = {"task": "pose_estimation_3d", "pair_within": "obj_idx"}


def run_demo(data_root, out_dir, minutes_budget: float = 11.0, img_size: int = 64, batch_size: int = 32,
             target_sensor: str | None = "svelte", workers: int = 2, threads: int | None = None) -> dict:
    """MAE pre-training over every gantry dataset in data_root, then pose_estimation_3d fine-tuning on one sensor
    (from the MAE checkpoint and from scratch), evaluated on that sensor's val split. -> summary dict (also
    demo_summary.json). target_sensor: the sensor to fine-tune on (the first dataset when it is absent)."""
    t_start = time.time()
    data_root, out = Path(data_root), Path(out_dir)
    datasets = find_gantry_datasets(data_root)
    if not datasets:
        raise UserError(f"{data_root}: no gantry datasets (FoTa layout with train/ and val/, labels with obj_idx)")
    target = next((d for d in datasets if d["sensor"] == target_sensor), datasets[0])
    os.environ.setdefault("TACSIM_CACHE", str(out / "cache"))
    out.mkdir(parents=True, exist_ok=True)
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    say(f"T3 demo: MAE over {[d['folder'] for d in datasets]}, then {DEMO_TASK['task']} on {target['folder']} "
        f"({target['sensor']}), T3-tiny at {img_size}x{img_size}, budget {minutes_budget} min")

    mae_sets = [{"folder": d["folder"], "sensor": d["sensor"]} for d in datasets]
    cls_set = [{"folder": target["folder"], "sensor": target["sensor"], **DEMO_TASK}]
    # budget: timing ~10%, MAE 36%, fine-tune from MAE 27%, from scratch 27% (evaluation is cheap at this size)
    probe_dir = out / "timing"
    t_mae = _time_step(_base(probe_dir, "mae", data_root, mae_sets[:1], "mae", 10, img_size, batch_size, 1e-3, 0,
                             threads))
    # half the batch, twice the steps: chosen when a pose pair cost two images (roll pairing now costs one);
    # the demo's step budgets were measured with it
    ft_batch = max(8, batch_size // 2)
    t_cls = _time_step(_base(probe_dir, "cls", data_root, cls_set, "finetune", 10, img_size, ft_batch, 1e-3, 0,
                             threads))
    budget_s = 60 * minutes_budget - (time.time() - t_start)
    mae_steps = int(max(20, min(3000, 0.36 * budget_s / (t_mae * 1.15))))
    cls_steps = int(max(20, min(3000, 0.27 * budget_s / (t_cls * 1.15))))
    say(f"measured {t_mae:.2f} s per MAE step, {t_cls:.2f} s per fine-tuning step -> {mae_steps} MAE steps, "
        f"{cls_steps} fine-tuning steps")

    from tacsim.t3.train.evaluate import format_table
    from tacsim.t3.train import train

    runs = {}
    raw = _base(out, "pretrain_mae", data_root, mae_sets, "mae", mae_steps, img_size, batch_size, 1.5e-3, workers,
                threads)
    raw["train"]["time_limit_min"] = 0.42 * minutes_budget
    runs["pretrain_mae"] = train(validate(raw))
    mae_ckpt = runs["pretrain_mae"]["checkpoint"]
    for name, init in (("finetune_from_mae", mae_ckpt), ("finetune_from_scratch", None)):
        raw = _base(out, name, data_root, cls_set, "finetune", cls_steps, img_size, ft_batch, 5e-4, workers, threads)
        # no colour jitter for these few hundred steps: with the paper's jitter (hue 0.3 scrambles the colour-coded
        # normals) and lr 1e-3 the pose head stayed at the baseline RMSE; without it, it learns (measured)
        raw["augment"]["jitter"] = None
        raw["model"]["init"] = init
        raw["train"]["time_limit_min"] = 0.3 * minutes_budget
        runs[name] = train(validate(raw))
    rows = []
    for name, s in runs.items():
        for r in s["eval"] or []:
            rows.append({**r, "dataset": f"{r['dataset']} [{name}]"})
    table = format_table(rows, title=f"T3 demo: evaluation on the val splits ({img_size}x{img_size}, T3-tiny)")
    print(table)
    mae_losses = runs["pretrain_mae"]["losses"]
    cls_losses = runs["finetune_from_mae"]["losses"]

    def head_tail(x):
        k = max(1, len(x) // 10)
        return (sum(x[:k]) / k, sum(x[-k:]) / k) if x else (None, None)

    grids = sorted(str(p) for p in (out / "pretrain_mae" / "recon").glob("*.png"))
    summary = {"datasets": datasets, "target": target, "img_size": img_size, "mae_steps": runs["pretrain_mae"]["steps"],
               "finetune_steps": runs["finetune_from_mae"]["steps"],
               "mae_loss_first_last": head_tail(mae_losses), "finetune_loss_first_last": head_tail(cls_losses),
               "scratch_loss_first_last": head_tail(runs["finetune_from_scratch"]["losses"]),
               "eval": rows, "recon_grids": grids, "minutes": (time.time() - t_start) / 60,
               "checkpoints": {k: v["checkpoint"] for k, v in runs.items()}}
    (out / "demo_summary.json").write_text(json.dumps(summary, indent=1))
    (out / "demo_table.txt").write_text(table + "\n")
    a, b = summary["mae_loss_first_last"]
    c, d = summary["finetune_loss_first_last"]
    print(f"MAE loss {a:.3f} -> {b:.3f} over {summary['mae_steps']} steps; fine-tuning loss {c:.3f} -> {d:.3f} over "
          f"{summary['finetune_steps']} steps; reconstruction grid(s): {', '.join(grids)}; "
          f"{summary['minutes']:.1f} min")
    summary["verdict"] = scratch_vs_pretrained(runs, target, summary["mae_steps"])
    (out / "demo_summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def scratch_vs_pretrained(runs: dict, target: dict, mae_steps: int) -> str:
    """The demo's last word: the fine-tuned pose head from scratch against from the MAE weights, and whether
    pre-training helped within this budget (printed as a table and one line)."""
    def rmse(name):
        rows = runs[name]["eval"] or []
        return rows[0]["rmse_mm"] if rows else float("nan"), rows[0].get("baseline_rmse_mm") if rows else None

    (scr, base), (pre, _) = rmse("finetune_from_scratch"), rmse("finetune_from_mae")
    print(f"\n== scratch vs pre-trained: {DEMO_TASK['task']} on {target['folder']} val (RMSE mm, lower is better)")
    print(f"{'from scratch':<28}{scr:8.2f}\n{'from the MAE pre-training':<28}{pre:8.2f}\n"
          f"{'dataset mean (baseline)':<28}{base if base is not None else float('nan'):8.2f}")
    if pre < scr:
        verdict = (f"pre-training helped: {pre:.2f} mm against {scr:.2f} mm from scratch "
                   f"({100 * (scr - pre) / scr:.0f}% lower)")
    else:
        verdict = (f"within this CPU budget ({mae_steps} MAE steps) pre-training does not help yet ({pre:.2f} mm "
                   f"against {scr:.2f} mm from scratch); larger runs are measured by `make experiments` "
                   f"(experiments/REPORT.md)")
    print(verdict)
    return verdict


def main(argv=None):
    import argparse

    p = argparse.ArgumentParser(description="T3 demo on generated gantry datasets")
    p.add_argument("data_root")
    p.add_argument("out_dir")
    p.add_argument("--minutes", type=float, default=8.0)
    p.add_argument("--img-size", type=int, default=64)
    p.add_argument("--sensor", default="svelte", help="sensor to fine-tune on")
    a = p.parse_args(argv)
    try:
        run_demo(a.data_root, a.out_dir, a.minutes, a.img_size, target_sensor=a.sensor)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
