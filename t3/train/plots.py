"""PNG plots of training runs: the loss curve of a run directory's metrics.csv (matplotlib, no display)."""
from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def loss_curve(metrics_csv: Path, out_png: Path, title: str = "") -> Path | None:
    """Train loss per step (all datasets, and per dataset when several) and val loss per eval step -> PNG;
    None when the csv has no loss rows."""
    series = defaultdict(lambda: ([], []))
    with open(metrics_csv, newline="") as f:
        for r in csv.DictReader(f):
            if r["metric"] != "loss":
                continue
            name = r["split"] if not r["dataset"] else f"{r['split']} {r['dataset']} ({r['task']})"
            series[name][0].append(int(r["step"]))
            series[name][1].append(float(r["value"]))
    if not series:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    per_dataset_train = [k for k in series if k.startswith("train ")]
    for name, (steps, values) in sorted(series.items()):
        if name.startswith("train ") and len(per_dataset_train) < 2:
            continue          # one dataset: its curve is the overall one
        style = "-" if name.startswith("train") else "o--"
        ax.plot(steps, values, style, lw=1.2 if name == "train" else 0.8, ms=4, label=name)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or Path(metrics_csv).parent.name, fontsize=9)
    fig.tight_layout()
    fig.savefig(out_png)
    plt.close(fig)
    return Path(out_png)
