"""The task registry and the one `batch -> inputs -> loss` path used by training and evaluation.

A task is a decoder (type mae|cls|reg|pose and its output size) plus the label function its data uses by
default; the decoder type fixes the loss (MAE reconstruction, cross-entropy, MSE on normalised targets) and the
metrics `t3 eval` reports (cls: top1/top5; reg: rmse in the label's unit; pose: rmse_mm (+ rmse_deg for 6D)).
The tasks below are the ones the released T3 weights name (shared/FOTA_FORMAT.md); a config may declare more.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch.nn.functional as F

from tacsim.t3.data.augment import to_model_input
from tacsim.t3.model import patchify

MAE_TASK = "mae_recon_single"
# which label kinds each decoder type trains on
LABEL_KINDS = {"mae": ("none",), "cls": ("cls",), "reg": ("reg",), "pose": ("pose3", "pose6"), "dense": ("dense",)}
METRICS = {"mae": ("loss",), "cls": ("top1", "top5"), "reg": ("rmse",), "pose": ("rmse_mm", "rmse_deg"),
           "dense": ("rmse",)}


@dataclass(frozen=True)
class Task:
    decoder: dict          # {"type": ..., "out": N} (mae: {"type": "mae", "norm_pix": True})
    label: str             # default label function (labels.LABELS)


TASKS = {
    MAE_TASK: Task({"type": "mae", "norm_pix": True}, "none"),
    "cls_cnc": Task({"type": "cls", "out": 6}, "obj_idx"),
    "pose_estimation_3d": Task({"type": "pose", "out": 3}, "xyz"),
    "pose_estimation_6d_mini": Task({"type": "pose", "out": 9}, "pose_quat"),
    "pose_estimation_6d_wedge": Task({"type": "pose", "out": 9}, "pose_quat"),
    "pose_estimation_6d_digit": Task({"type": "pose", "out": 9}, "pose_quat"),
    "variance_estimation": Task({"type": "reg", "out": 1}, "visgel_vars"),
    "cls_touch_and_go": Task({"type": "cls", "out": 22}, "touch_and_go"),
    "cls_calandra17": Task({"type": "cls", "out": 106}, "calandra17"),
    "cls_yuan18_textile_type": Task({"type": "cls", "out": 20}, "yuan18_textile_type"),
    "cls_yuan18_smoothness": Task({"type": "cls", "out": 5}, "yuan18_smoothness"),
    "cls_yuan18_fuzziness": Task({"type": "cls", "out": 4}, "yuan18_fuzziness"),
    "cls_objectfolder": Task({"type": "cls", "out": 100}, "objectfolder_material"),
    # tacsim: contact location and radius (x_mm, y_mm, contact_radius_mm), phase II's task and the real presses'
    "contact_xyr": Task({"type": "reg", "out": 3}, "contact_xyr"),
    "force": Task({"type": "reg", "out": 1}, "force"),       # normal force (N)
    "depth": Task({"type": "reg", "out": 1}, "depth"),       # indentation depth (mm)
}


def known_task(name: str) -> Task | None:
    """The registry's task, including any `pose_estimation_6d_<sensor>` (one 6D pose head per sensor)."""
    if name in TASKS:
        return TASKS[name]
    if name.startswith("pose_estimation_6d"):
        return Task({"type": "pose", "out": 9}, "pose_quat")
    return None


def known_decoder(name: str) -> dict | None:
    task = known_task(name)
    return copy.deepcopy(task.decoder) if task else None


def default_label(name: str) -> str | None:
    task = known_task(name)
    return task.label if task else None


def loss(kind: str, out: dict, target):
    """The task loss of a model output: MAE's own reconstruction loss, cross-entropy, or MSE."""
    if kind == "mae":
        return out["loss"]
    pred = out["pred"].float()
    if kind == "cls":
        return F.cross_entropy(pred, target)
    if kind == "dense":   # target [B, S, S] (normalised) -> patches [B, L, P*P], the decoder's layout
        return F.mse_loss(pred, patchify(target[:, None]))
    return F.mse_loss(pred, target)


def batch_inputs(batch: dict, image_norm: dict, device):
    """uint8 batch -> model input on the device (colour jitter here when the loader did not do it). A pose
    batch holds each distinct image once plus `pairs` [2, B], the two images of each pair."""
    return to_model_input(batch["images"], batch.get("jitter"), image_norm["mean"], image_norm["std"], device)


def n_samples(batch: dict) -> int:
    """Samples (pose: pairs) in a batch."""
    return batch["pairs"].shape[1] if "pairs" in batch else len(batch["images"])


def forward_loss(model, batch: dict, ds, image_norm: dict, device, mask_ratio: float, autocast, generator=None):
    """The one batch -> inputs -> output -> loss path: (loss, model output, inputs, target on the device)."""
    x = batch_inputs(batch, image_norm, device)
    target = batch.get("target")
    if target is not None:
        target = target.to(device, non_blocking=True)
    pairs = batch.get("pairs")
    kw = {} if pairs is None else {"pairs": pairs.to(device, non_blocking=True)}
    with autocast:
        out = model(x, encoder=ds.encoder, decoder=ds.task, mask_ratio=mask_ratio, generator=generator, **kw)
    return loss(ds.decoder["type"], out, target), out, x, target
