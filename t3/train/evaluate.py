"""Evaluation on the val splits: per-dataset loss, top-1/top-5 accuracy, RMSE (mm; degrees for rotation),
and MAE reconstruction grids (PNG: rows of original | masked input | reconstruction).

Pose RMSE is the root of the mean squared Euclidean translation error (mm, after undoing the target
normalisation); rotation error is the geodesic angle between the predicted relative rotation (the 6 numbers
made orthonormal by Gram-Schmidt) and the true one, RMS over samples, in degrees. `baseline_*` is the same
error for always predicting the training mean target (the "dataset average" the paper compares with).
"""
from __future__ import annotations

import contextlib
import math
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from tacsim.errors import UserError
from tacsim.t3.data.augment import denormalise
from tacsim.t3.data.batches import BatchDataset, make_loader
from tacsim.t3.train.cpu import resolve_precision
from tacsim.t3.data.labels import d6_to_matrix, geodesic_deg
from tacsim.t3.model import mae_patch_errors, mae_reconstruction, patchify
from tacsim.t3.data.sampler import eval_specs
from tacsim.t3.data.tasks import forward_loss, n_samples

EVAL_SEED = 1234


def _pose_errors(pred: np.ndarray, true: np.ndarray, kind: str):
    """Per-sample translation error (mm) and, for 6D, rotation error (degrees)."""
    t_err = np.linalg.norm(pred[:, :3] - true[:, :3], axis=1)
    if kind != "pose6":
        return t_err, None
    r_pred = d6_to_matrix(torch.as_tensor(pred[:, 3:9]))
    r_true = d6_to_matrix(torch.as_tensor(true[:, 3:9]))
    return t_err, geodesic_deg(r_pred, r_true).numpy()


def label_unit(keys) -> str | None:
    """The unit the label keys share by their suffix (`x_mm, y_mm` -> mm, `force_N` -> N), else None."""
    units = {k.rsplit("_", 1)[1] for k in keys if "_" in k}
    return units.pop() if len(units) == 1 and all("_" in k for k in keys) else None


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


@torch.no_grad()
def evaluate(model, cfg, data, device, precision: str = "bf16", max_batches: int | None = 50,
             recon_dir: Path | None = None, recon_tag: str = "eval", recon_images: int = 8,
             batch_size: int | None = None, workers: int | None = None, mask_ratio: float | None = None, log=None):
    """-> list of rows {dataset, task, n, loss, [top1, top5 | rmse | rmse_mm, rmse_deg, baseline_*], corrupt}.
    A val image that does not decode is left out of n and the metrics, counted in `corrupt` and logged."""
    was_training = model.training
    model.eval()
    entries = data.val
    present = [i for i, e in enumerate(entries) if e is not None]
    rows = []
    if not present:
        return rows
    bs = batch_size or cfg.train["eval_batch_size"] or cfg.data["batch_size"]
    sub = [entries[i] for i in present]
    specs = eval_specs([e.split.pairable for e in sub], [e.split.is_pair for e in sub],
                       lambda d, i, rng: sub[d].split.partner(i, rng), bs, max_batches, EVAL_SEED)
    loader = make_loader(BatchDataset(sub, drop_corrupt=True), specs, cfg.data["workers"] if workers is None else workers,
                         cfg.data["prefetch"])
    mr = cfg.train["mask_ratio"] if mask_ratio is None else mask_ratio
    acc = {d: {"loss": 0.0, "n": 0, "top1": 0, "top5": 0, "pred": [], "true": [], "sums": {}, "corrupt": []}
           for d in range(len(sub))}
    recon_done = set()
    autocast = (torch.autocast(device.type, dtype=torch.bfloat16) if resolve_precision(precision, device.type) == "bf16"
                else contextlib.nullcontext())
    gen = torch.Generator(device=device)
    for batch in loader:
        if batch.get("error"):
            raise UserError(batch["error"])
        d = batch["dataset"]
        ds = cfg.datasets[present[d]]
        norm = data.image_norm[ds.name]
        kind = ds.decoder["type"]
        n = n_samples(batch)
        gen.manual_seed(EVAL_SEED + d)
        loss, out, x, y = forward_loss(model, batch, ds, norm, device, mr, autocast, generator=gen)
        a = acc[d]
        a["corrupt"] += batch.get("corrupt") or []
        a["n"] += n
        a["loss"] += float(loss) * n          # the batch's mean loss (the training objective)
        if kind == "mae":
            spec = model.decoder_specs[ds.task]
            for k, (err, ref) in mae_patch_errors(x, out["pred"], out["mask"], spec["norm_pix"],
                                                  spec.get("loss", "paper")).items():
                e0, r0 = a["sums"].get(k, (0.0, 0.0))
                a["sums"][k] = (e0 + err, r0 + ref)
            if "locate_loss" in out:   # the print-locating pretext (decoder option locate), its batch mean
                e0, r0 = a["sums"].get("locate", (0.0, 0.0))
                a["sums"]["locate"] = (e0 + float(out["locate_loss"]) * n, r0 + n)
            if recon_dir is not None and recon_images and d not in recon_done:
                save_recon_grid(x[:recon_images].float(), out["pred"][:recon_images], out["mask"][:recon_images],
                                norm["mean"], norm["std"],
                                Path(recon_dir) / f"{recon_tag}_{ds.name.replace('/', '_')}.png",
                                spec["norm_pix"], spec.get("loss", "paper"))
                recon_done.add(d)
            continue
        pred = out["pred"].float()
        if kind == "dense":   # squared errors in the field's unit, and those of predicting its mean
            std = data.target_norm(ds)["std"][0]
            true = patchify(y[:, None].float())
            for k, v in (("sse", ((pred - true) ** 2).sum()), ("base", (true ** 2).sum())):
                a["sums"][k] = a["sums"].get(k, 0.0) + float(v) * std ** 2
            a["sums"]["pixels"] = a["sums"].get("pixels", 0) + true.numel()
            continue
        if kind == "cls":
            k = min(5, pred.shape[1])
            topk = pred.topk(k, dim=1).indices
            a["top1"] += int((topk[:, 0] == y).sum())
            a["top5"] += int((topk == y[:, None]).any(1).sum())
        else:
            a["pred"].append(pred.cpu().numpy())
            a["true"].append(y.cpu().numpy())
    for d, a in acc.items():
        ds = cfg.datasets[present[d]]
        kind, label_kind = ds.decoder["type"], ds.label.kind
        row = {"dataset": ds.name, "task": ds.task, "sensor": ds.sensor, "encoder": ds.encoder, "n": a["n"],
               "loss": a["loss"] / max(1, a["n"]), "corrupt": len(a["corrupt"])}
        if a["corrupt"] and log is not None:
            log(f"warning: {ds.name} val: {len(a['corrupt'])} corrupt image(s) left out of the metrics (first: "
                f"{a['corrupt'][0]}); check the dataset with `tacsim check`")
        if kind == "mae":
            # reconstruction error where the prints are and where the gel is flat (model.mae_patch_errors)
            for k, (err, ref) in a["sums"].items():
                row[k] = err / ref if ref > 0 else float("nan")
        elif kind == "dense" and a["sums"]:
            row["rmse"] = math.sqrt(a["sums"]["sse"] / a["sums"]["pixels"])
            row["baseline_rmse"] = math.sqrt(a["sums"]["base"] / a["sums"]["pixels"])
        elif kind == "cls":
            row["top1"] = a["top1"] / max(1, a["n"])
            row["top5"] = a["top5"] / max(1, a["n"])
        elif kind in ("reg", "pose") and a["pred"]:
            t = data.target_norm(ds)
            mean, std = np.asarray(t["mean"], float), np.asarray(t["std"], float)
            if mean.shape != (a["pred"][0].shape[1],):
                raise ValueError(f"target normalisation of ({ds.name}, {ds.task}) has {mean.size} values for "
                                 f"{a['pred'][0].shape[1]} outputs")
            pred = np.concatenate(a["pred"]) * std + mean
            true = np.concatenate(a["true"]) * std + mean
            base = np.broadcast_to(mean, true.shape)
            if kind == "reg":
                # rmse: RMS over samples of the error vector's length (one output: its absolute error), in the
                # label's unit; rmse_<key>: per output
                row["rmse"] = _rms(np.linalg.norm(pred - true, axis=1))
                row["baseline_rmse"] = _rms(np.linalg.norm(base - true, axis=1))
                keys = ds.label.keys if len(ds.label.keys) == pred.shape[1] else ()
                if len(keys) > 1:
                    for k, key in enumerate(keys):
                        row[f"rmse_{key}"] = _rms(pred[:, k] - true[:, k])
                        row[f"baseline_rmse_{key}"] = _rms(base[:, k] - true[:, k])
                unit = label_unit(keys)
                if unit:
                    row["unit"] = unit
            else:
                t_err, r_err = _pose_errors(pred, true, label_kind)
                b_t, b_r = _pose_errors(np.array(base), true, label_kind)
                row["rmse_mm"] = _rms(t_err)
                row["baseline_rmse_mm"] = _rms(b_t)
                if r_err is not None:
                    row["rmse_deg"] = _rms(r_err)
                    row["baseline_rmse_deg"] = _rms(b_r)
        rows.append(row)
    if was_training:
        model.train()
    return rows


def save_recon_grid(x, pred, mask, mean, std, path: Path, norm_pix: bool = True, loss: str = "paper"):
    """PNG grid: one row per image: original | masked input | reconstruction (visible patches kept)."""
    recon = mae_reconstruction(x, pred, mask, norm_pix=norm_pix, loss=loss)
    p = x.shape[-1] // int(round(math.sqrt(mask.shape[1])))
    g = int(round(math.sqrt(mask.shape[1])))
    m = mask.float().reshape(-1, 1, g, g)
    m = F.interpolate(m, scale_factor=p, mode="nearest")
    orig = denormalise(x.float(), mean, std)
    masked = orig * (1 - m) + 0.5 * m        # hidden patches shown grey
    rec = denormalise(recon.float(), mean, std)
    rows = torch.cat([orig, masked, rec], dim=3)                 # [B, 3, S, 3S]
    grid = torch.cat(list(rows), dim=1)                          # [3, B*S, 3S]
    img = (grid.permute(1, 2, 0).cpu().numpy() * 255).round().astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def not_learnt(rows, decoder_specs) -> list[str]:
    """'dataset task: metric vs baseline' for each row no better than its baseline: the mean predictor's
    RMSE (reg, pose, dense) or chance (cls, 1/classes)."""
    out = []
    for r in rows:
        for metric in ("rmse", "rmse_mm"):
            if metric in r and f"baseline_{metric}" in r and r[metric] >= r[f"baseline_{metric}"]:
                base = r[f"baseline_{metric}"]
                out.append(f"{r['dataset']} {r['task']}: {metric} {r[metric]:.4g} vs baseline {base:.4g}")
        if "top1" in r:
            chance = 1.0 / decoder_specs.get(r["task"], {}).get("out", 1)
            if r["top1"] <= chance:
                out.append(f"{r['dataset']} {r['task']}: top1 {r['top1']:.1%} vs chance {chance:.1%}")
    return out


def _fmt(v, pct=False):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{100 * v:.1f}%" if pct else f"{v:.4g}"


def format_table(rows, title: str = "evaluation") -> str:
    """A plain-text table of evaluate() rows."""
    head = ["dataset", "task", "n", "loss", "top1", "top5", "rmse", "rmse_mm", "rmse_deg", "baseline"]
    lines = []
    for r in rows:
        base = r.get("baseline_rmse_mm", r.get("baseline_rmse"))
        if "baseline_rmse_deg" in r:
            base = f"{_fmt(base)} mm / {_fmt(r['baseline_rmse_deg'])} deg"
        rmse = _fmt(r.get("rmse")) + (f" {r['unit']}" if r.get("unit") and "rmse" in r else "")
        if "baseline_rmse" in r and r.get("unit"):
            base = f"{_fmt(base)} {r['unit']}"
        lines.append([r["dataset"], r["task"], str(r["n"]), _fmt(r["loss"]), _fmt(r.get("top1"), True),
                      _fmt(r.get("top5"), True), rmse, _fmt(r.get("rmse_mm")), _fmt(r.get("rmse_deg")),
                      base if isinstance(base, str) else _fmt(base)])
    widths = [max(len(h), *(len(l[i]) for l in lines)) if lines else len(h) for i, h in enumerate(head)]
    out = [title, "  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.ljust(w) for c, w in zip(l, widths)) for l in lines]
    return "\n".join(out)
