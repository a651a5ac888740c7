"""experiments/REPORT.md from the runs of experiments/run.py: tables (mean ± std over seeds) and PNG plots."""
from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

CHANCE_CNC = 1 / 6


def machine() -> str:
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return (f"{platform.node()}: {os.cpu_count()} CPU cores, {gpu}, torch {torch.__version__}; load average at the "
            f"end {load}")


def metric_of(row: dict) -> tuple[str, float, bool]:
    """(metric name, value, higher is better) of a fine-tuned pair's eval row."""
    if "top1" in row:
        return "top-1", row["top1"], True
    if "rmse_deg" in row:
        return "RMSE mm", row["rmse_mm"], False
    if "rmse_mm" in row:
        return "RMSE mm", row["rmse_mm"], False
    return "RMSE", row["rmse"], False


def values(rows) -> list[float]:
    return [metric_of(r)[1] for r in rows]


def mean_std(rows) -> str:
    v = values(rows)
    if not v:
        return "-"
    pct = metric_of(rows[0])[2]
    m = statistics.mean(v)
    if len(v) == 1:    # one seed: no spread to show
        return f"{100 * m:.1f}%" if pct else f"{m:.2f}"
    sd = statistics.stdev(v)
    return f"{100 * m:.1f} ± {100 * sd:.1f}%" if pct else f"{m:.2f} ± {sd:.2f}"


def gain(pre, scratch) -> float:
    """Relative improvement of the pre-trained arm over scratch (positive = better), from the seed means."""
    higher = metric_of(scratch[0])[2]
    a, b = statistics.mean(values(pre)), statistics.mean(values(scratch))
    return (a - b) / b if higher else (b - a) / b


def baseline(rows) -> str:
    r = rows[0]
    if "top1" in r:
        return f"{100 * CHANCE_CNC:.1f}% (chance)"
    for k in ("baseline_rmse_mm", "baseline_rmse"):
        if k in r:
            return f"{statistics.mean(x[k] for x in rows):.2f} (dataset mean)"
    return "-"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_main(table: dict, pairs: list, arms: list, path: Path):
    plt = _plt()
    fig, axes = plt.subplots(1, len(pairs), figsize=(4 * len(pairs), 3.2), dpi=100)
    for ax, pair in zip(axes, pairs):
        rows = [table[(pair, a)] for a in arms]
        name, _, higher = metric_of(rows[0][0])
        means = [statistics.mean(values(r)) for r in rows]
        sds = [statistics.stdev(values(r)) if len(r) > 1 else 0 for r in rows]
        ax.bar(arms, means, yerr=sds, color=["#999", "#4a90d9", "#2c5f8a"], capsize=4)
        ax.set_title(f"{pair} ({name}, {'higher' if higher else 'lower'} is better)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_lines(series: dict, xlabel: str, ylabel: str, title: str, path: Path, logx: bool = False):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    for label, pts in series.items():
        xs = sorted(pts)
        ax.errorbar(xs, [pts[x][0] for x in xs], yerr=[pts[x][1] for x in xs], marker="o", capsize=3, label=label)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _pt(rows):
    v = values(rows)
    return statistics.mean(v), statistics.stdev(v) if len(v) > 1 else 0.0


def write_report(ex, parts: dict):
    s, plan = ex.s, ex.plan
    ex.figures.mkdir(parents=True, exist_ok=True)
    rel = lambda p: Path(p).relative_to(ex.report_path.parent).as_posix()  # noqa: E731
    main, pairs = parts.get("main", {}), [p["name"] for p in plan["held_out"]]
    arms = ["scratch", "mae", "mae_mt"]
    L = []
    L.append(f"# T3 on tacsim data: the paper's experiments — scale `{ex.scale}`\n")
    missing = [k for k in ("main", "resolution", "background", "labels", "mask", "zero_shot", "sizes", "attention") if k not in parts]
    if missing:
        L.append(f"**Partial report**: not run yet: {', '.join(missing)} (the run was interrupted or is in progress).\n")
    if ex.scale == "quick":
        L.append("**This is the QUICK scale** (`QUICK=1 make experiments`): the pipeline end to end with tiny data "
                 "and a few dozen steps per run. Its numbers show that every arm runs, not what T3 learns; the "
                 "default scale (`make experiments`) is the one the issue's floors are about.\n")
    L.append(f"- machine: {machine()}")
    runs_s = sum(r["wall_s"] for r in ex.results.values())
    L.append(f"- written {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; wall time: data generation "
             f"{ex.timings['data'] / 60:.1f} min + the {len(ex.results)} t3 runs {runs_s / 60:.1f} min = "
             f"{(ex.timings['data'] + runs_s) / 60:.1f} min (summed over the invocations of run.py that made them; "
             f"the last invocation took {ex.timings['total'] / 60:.1f} min)")
    d = plan["data"]
    L.append(f"- data (`tacsim generate`, seed 0): gantry {s['gantry_frames']} frames per sensor for "
             f"{', '.join(d['gantry'])} and {d['zero_shot']} (zero-shot only), Franka {s['franka_frames']} steps per "
             f"side on {d['franka']['sensor']} ({', '.join(d['franka']['tools'])}); 80/20 train/val by sequence")
    L.append(f"- model T3-{s['size']} at {s['img_size']}×{s['img_size']} px, batch {s['batch_size']}, AdamW lr "
             f"{s['lr']}, {precision()}; MAE {s['mae_steps']} steps (mask 0.8), multi-task {s['multitask_steps']} steps, "
             f"fine-tuning {s['finetune_steps']} steps; seeds {s['seeds']}; evaluation on the whole val split; "
             f"input background: {s['background']} (median: each dataset's median frame subtracted, "
             f"`data.background`)")
    L.append(f"- every run's config: `{ex.out}/configs/<run>.yaml` (rerun one with `t3 finetune --config ...`)\n")

    pretraining_section(ex, L, rel)

    # main table
    if "main" in parts:
        L.append("## Pre-training on held-out sensor–task pairs\n")
        L.append("Held-out pairs are never in pre-training II. Arms: *scratch* (random init), *mae* (encoder + trunk "
                 "from pre-training I), *mae_mt* (from pre-training II, which starts from I). Mean ± std over seeds.\n")
        L.append("| pair | metric | scratch | MAE | MAE + multi-task | baseline | gain MAE | gain MAE+MT |")
        L.append("|---|---|---|---|---|---|---|---|")
        gains = {"mae": [], "mae_mt": []}
        for pair in pairs:
            rows = [main[(pair, a)] for a in arms]
            g = {a: gain(main[(pair, a)], main[(pair, "scratch")]) for a in ("mae", "mae_mt")}
            for a in g:
                gains[a].append(g[a])
            name, _, higher = metric_of(rows[0][0])
            L.append(f"| {pair} | {name} {'↑' if higher else '↓'} | " + " | ".join(mean_std(r) for r in rows)
                     + f" | {baseline(rows[0])} | {100 * g['mae']:+.1f}% | {100 * g['mae_mt']:+.1f}% |")
        for pair in pairs:
            if "rmse_deg" in main[(pair, "scratch")][0]:
                deg = [statistics.mean(r["rmse_deg"] for r in main[(pair, a)]) for a in arms]
                base = statistics.mean(r["baseline_rmse_deg"] for r in main[(pair, "scratch")])
                L.append(f"\n{pair} rotation error (RMS geodesic, degrees): scratch {deg[0]:.2f}, MAE {deg[1]:.2f}, "
                         f"MAE + multi-task {deg[2]:.2f}; dataset mean {base:.2f}.")
        med = {a: statistics.median(v) for a, v in gains.items()}
        L.append(f"\nMedian gain over scratch: MAE {100 * med['mae']:+.1f}%, MAE + multi-task {100 * med['mae_mt']:+.1f}% "
                 f"(paper: +24% median on FoTa).\n")
        plot_main(main, pairs, arms, ex.figures / "held_out.png")
        L.append(f"![held-out pairs]({rel(ex.figures / 'held_out.png')})\n")

    # resolution
    if "resolution" in parts:
        res = parts["resolution"]
        L.append("## Is the probe classifier learnable at this input size?\n")
        L.append(f"`cls_cnc` on {pairs[0]} from scratch, seed 0, {s['finetune_steps']} steps, at each input size:\n")
        L.append("| input px | top-1 | train loss (last 5 logged) | wall s |")
        L.append("|---|---|---|---|")
        for img, rows in sorted(res.items()):
            run = _run_name(ex, img, pairs[0])
            L.append(f"| {img} | {100 * rows[0]['top1']:.1f}% | {_last_loss(ex, run)} | {_wall(ex, run)} |")
        L.append("")

    if parts.get("background"):
        L.append("## What subtracting the background frame does\n")
        L.append(f"`cls_cnc` on {pairs[0]} from scratch, seed 0, {s['finetune_steps']} steps, "
                 f"{s['img_size']} px, with and without `data.background: median`:\n")
        L.append("| data.background | top-1 | train loss (last 5 logged) | wall s |")
        L.append("|---|---|---|---|")
        for mode, (run, rows) in parts["background"].items():
            L.append(f"| {mode} | {100 * rows[0]['top1']:.1f}% | {_last_loss(ex, run)} | {_wall(ex, run)} |")
        L.append("")

    # label counts
    if "labels" in parts:
        lc = parts["labels"]
        L.append(f"## Fine-tuning against the number of labelled samples ({pairs[0]})\n")
        L.append("| labelled train samples | scratch | MAE + multi-task |")
        L.append("|---|---|---|")
        counts = sorted({n for _, n in lc})
        for n in counts:
            L.append(f"| {n} | {mean_std(lc[('scratch', n)])} | {mean_std(lc[('mae_mt', n)])} |")
        L.append(f"| all (the whole train split) | {mean_std(main[(pairs[0], 'scratch')])} | "
                 f"{mean_std(main[(pairs[0], 'mae_mt')])} |\n")
        name = metric_of(main[(pairs[0], "scratch")][0])[0]
        plot_lines({arm: {n: _pt(lc[(arm, n)]) for n in counts} for arm in ("scratch", "mae_mt")},
                   "labelled train samples", name, f"{pairs[0]}: label-count curve", ex.figures / "label_curve.png", logx=True)
        L.append(f"![label-count curve]({rel(ex.figures / 'label_curve.png')})\n")

    # masking sweep
    if "mask" in parts:
        ms = parts["mask"]
        L.append(f"## Masking ratio of pre-training I ({pairs[0]}, fine-tuned from MAE only)\n")
        L.append(f"MAE at each ratio for {s['sweep_mae_steps']} steps, then the same fine-tuning.\n")
        L.append("| mask ratio | " + " | ".join(f"{r:g}" for r in sorted(ms)) + " |")
        L.append("|---|" + "---|" * len(ms))
        L.append("| " + name + " | " + " | ".join(mean_std(ms[r]) for r in sorted(ms)) + " |\n")
        plot_lines({"MAE → fine-tune": {r: _pt(ms[r]) for r in ms}}, "mask ratio", name, "masking sweep",
                   ex.figures / "mask_sweep.png")
        L.append(f"![masking sweep]({rel(ex.figures / 'mask_sweep.png')})\n")

    # zero-shot
    if "zero_shot" in parts:
        zs = parts["zero_shot"]
        z = d["zero_shot"]
        L.append(f"## Zero-shot transfer to {z} (left out of pre-training; through the {d['zero_shot_encoder']} encoder)\n")
        L.append(f"The multi-task checkpoint evaluated as it is (`t3 eval` with `model.sensor_map: {{{z}: "
                 f"{d['zero_shot_encoder']}}}`), against the dataset mean (pose; the normalisation mean the checkpoint "
                 f"holds for the task) or chance (classes), and against fine-tuning on {s['few_shot']} labelled samples "
                 f"from that checkpoint (few-shot) or from scratch.\n")
        L.append("| pair | metric | zero-shot | baseline | few-shot | scratch (same labels) |")
        L.append("|---|---|---|---|---|---|")
        for pname in (f"pose3_{z}", f"cls_{z}"):
            zrow = zs[(pname, "zero-shot")]
            m, v, higher = metric_of(zrow[0])
            shown = f"{100 * v:.1f}%" if higher else f"{v:.2f}"
            L.append(f"| {pname} | {m} {'↑' if higher else '↓'} | {shown} | {baseline(zrow)} | "
                     f"{mean_std(zs[(pname, 'few-shot')])} | {mean_std(zs[(pname, 'scratch')])} |")
        L.append("")

    # sizes
    if "sizes" in parts and parts["sizes"]:
        if True:
            sz = parts["sizes"]
            L.append(f"## Model size ({pairs[0]}, seed {s['seeds'][0]})\n")
            L.append("| size | scratch | MAE |")
            L.append("|---|---|---|")
            for size in dict.fromkeys(k[0] for k in sz):
                L.append(f"| {size} | {mean_std(sz[(size, 'scratch')])} | {mean_std(sz.get((size, 'mae'), []))} |")
            L.append("")

    # attention
    if "attention" in parts:
        L.append("## Attention maps (`t3 attention`, multi-task checkpoint)\n")
        L.append("Each panel: the val image as the model sees it"
                 + (" (its background frame subtracted: grey = no change, the colours are the print)"
                    if s["background"] != "none" else "")
                 + " | attention rollout through the sensor's encoder | through encoder + trunk (red = most "
                 "attended; normalised per image).\n")
        for png in parts["attention"]:
            L.append(f"![{png.stem}]({rel(png)})")
        L.append("")

    # floors
    if "main" in parts and "zero_shot" in parts:
        cls_pre = max(statistics.mean(values(main[(pairs[0], a)])) for a in ("mae", "mae_mt"))
        zrow = zs[(f"pose3_{z}", "zero-shot")][0]
        L.append("## The issue's floors (meant for the default scale)\n")
        L.append("| floor | measured | met |")
        L.append("|---|---|---|")
        L.append(f"| cls_cnc val top-1 ≥ 90% (pre-trained arm) | {100 * cls_pre:.1f}% | {'yes' if cls_pre >= 0.9 else 'no'} |")
        best = max(med.values())
        L.append(f"| median held-out gain ≥ 10% over scratch | {100 * best:+.1f}% | {'yes' if best >= 0.10 else 'no'} |")
        zs_ok = zrow["rmse_mm"] < zrow["baseline_rmse_mm"]
        L.append(f"| zero-shot pose beats the dataset mean | {zrow['rmse_mm']:.2f} vs {zrow['baseline_rmse_mm']:.2f} mm | "
                 f"{'yes' if zs_ok else 'no'} |\n")

    notes = ex.report_path.parent / f"notes_{ex.scale}.md"     # hand-made measurements beside the pipeline
    if notes.exists():
        L.append(notes.read_text().rstrip() + "\n")
    L.append("## Runs\n")
    L.append("| run | wall s |")
    L.append("|---|---|")
    for name_, r in sorted(ex.results.items()):
        L.append(f"| {name_} | {r['wall_s']:.0f} |")
    ex.report_path.write_text("\n".join(L) + "\n")


def precision() -> str:
    """What the configs' bf16 becomes on this machine (fp32 on a CPU without native bf16)."""
    from tacsim.t3.train.cpu import resolve_precision

    import torch

    real = resolve_precision("bf16", "cuda" if torch.cuda.is_available() else "cpu")
    return "bf16" if real == "bf16" else "fp32 (bf16 asked; this CPU has no native bf16)"


def pretraining_section(ex, L, rel):
    """Phase I and II on their own val splits: where phase I's reconstruction is better than the flat level, and
    which of phase II's tasks it learnt (each against its baseline), with phase I's reconstruction pictures."""
    import json
    import shutil

    size = ex.s["size"]
    p1, p2 = (ex.out / "runs" / f"{k}_{size}_m80" for k in ("mae", "multitask"))
    if not (p1 / "eval.json").exists():
        return
    L.append("## Pre-training I and II on their own val splits\n")
    rows = json.loads((p1 / "eval.json").read_text())
    has_locate = any("locate" in r for r in rows)     # the runs' own rows say whether phase I had the pretext
    L.append(f"Phase I (`mae_loss: {ex.plan.get('mae_loss', 'paper')}`, `mae_masking: "
             f"{ex.plan.get('mae_masking', 'random')}`, `locate: {ex.plan.get('mae_locate', 0)}`), "
             f"{ex.s['mae_steps']} steps: the masked patches' error against predicting each patch's flat level (1.0 = "
             "no better than flat; contact patches hold the print, flat ones are within 3 sigma of the image's noise "
             "floor, relative to their own tiny energy)" + ("; locate: the print-locating pretext's error relative "
                                                             "to predicting zeros (its share of the val loss is "
                                                             "`locate` times it)" if has_locate else "") + ".\n")
    L.append("| dataset | val loss | contact patches | flat patches |" + (" locate |" if has_locate else ""))
    L.append("|---|---|---|---|" + ("---|" if has_locate else ""))
    for r in rows:
        L.append(f"| {r['dataset']} | {r['loss']:.3f} | {r.get('objective_contact', float('nan')):.3f} | "
                 f"{r.get('objective_flat', float('nan')):.2f} |"
                 + (f" {r.get('locate', float('nan')):.3f} |" if has_locate else ""))
    recon = sorted((p1 / "recon").glob("*.png"))[:2]
    if recon:
        ex.figures.mkdir(parents=True, exist_ok=True)
        L.append("\nReconstructions at the last step (each row one val image: the input | what the encoder sees "
                 "(masked) | the reconstruction, the visible patches pasted in):\n")
        for png in recon:
            dst = ex.figures / f"phase1_{png.name.split('_', 2)[-1]}"
            shutil.copyfile(png, dst)
            L.append(f"![{dst.stem}]({rel(dst)})")
        L.append("")
    if (p2 / "eval.json").exists():
        L.append(f"Phase II (multi-task from phase I), {ex.s['multitask_steps']} steps: every task on its val "
                 "split against its baseline (regression: the train labels' mean; classes: chance). A task that "
                 "is not better than its baseline was not learnt.\n")
        L.append("| dataset | task | val | baseline | learnt |")
        L.append("|---|---|---|---|---|")
        for r in json.loads((p2 / "eval.json").read_text()):
            if "top1" in r:
                val, base = f"top-1 {100 * r['top1']:.1f}%", f"{100 * CHANCE_CNC:.1f}%"
                ok = r["top1"] > 1.5 * CHANCE_CNC
            else:
                key = "rmse_mm" if "rmse_mm" in r else "rmse"
                unit = "mm" if key == "rmse_mm" else r.get("unit", "")
                val, base = f"RMSE {r[key]:.2f} {unit}", f"{r['baseline_' + key]:.2f}"
                ok = r[key] < 0.9 * r["baseline_" + key]
                if "rmse_contact_radius_mm" in r:
                    val += f" (radius {r['rmse_contact_radius_mm']:.2f})"
                    base += f" (radius {r['baseline_rmse_contact_radius_mm']:.2f})"
            L.append(f"| {r['dataset']} | {r['task']} | {val} | {base} | {'yes' if ok else '**no**'} |")
        L.append("\n(learnt: top-1 over 1.5 x chance, or RMSE under 0.9 x the baseline)\n")


def _run_name(ex, img: int, pair: str) -> str:
    return f"ft_{pair}_scratch_s0" if img == ex.s["img_size"] else f"res_{pair}_{img}px"


def _last_loss(ex, run: str) -> str:
    import csv

    path = ex.out / "runs" / run / "metrics.csv"
    with open(path, newline="") as f:
        v = [float(r["value"]) for r in csv.DictReader(f) if r["split"] == "train" and r["metric"] == "loss"
             and not r["dataset"]]
    return f"{statistics.mean(v[-5:]):.3f}" if v else "-"


def _wall(ex, run: str) -> str:
    return f"{ex.results[run]['wall_s']:.0f}"
