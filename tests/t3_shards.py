"""Test helper (not a test module): small self-made FoTa-layout datasets written with webdataset.TarWriter.

Images carry their labels: a bright probe print whose shape is the class (obj_idx, 6 shapes), whose
position is (x_mm, y_mm) and whose brightness follows the depth, on a sensor-coloured background.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import webdataset as wds

SENSOR_BG = {"svelte": (60, 90, 150), "mini": (150, 80, 60), "wedge": (90, 140, 90)}


def draw(obj: int, x: float, y: float, depth: float, size=(48, 64), sensor="svelte", rng=None):
    h, w = size
    img = np.zeros((h, w, 3), np.float32) + np.asarray(SENSOR_BG.get(sensor, (100, 100, 100)), np.float32)
    cx, cy = int((x + 1) / 2 * (w - 1)), int((y + 1) / 2 * (h - 1))
    r = max(3, min(h, w) // 6)
    v = float(120 + 100 * depth)
    colour = (v, v, v)
    canvas = np.zeros((h, w), np.uint8)
    if obj == 0:
        cv2.circle(canvas, (cx, cy), r, 255, -1)
    elif obj == 1:
        cv2.rectangle(canvas, (cx - r, cy - r), (cx + r, cy + r), 255, -1)
    elif obj == 2:
        cv2.circle(canvas, (cx, cy), r, 255, 2)
    elif obj == 3:
        cv2.line(canvas, (cx - r, cy), (cx + r, cy), 255, 2)
        cv2.line(canvas, (cx, cy - r), (cx, cy + r), 255, 2)
    elif obj == 4:
        cv2.line(canvas, (cx - r, cy - r), (cx + r, cy + r), 255, 3)
    else:
        cv2.line(canvas, (cx - r, cy), (cx + r, cy), 255, 4)
    m = canvas.astype(np.float32)[..., None] / 255
    img = img * (1 - m) + np.asarray(colour, np.float32) * m
    if rng is not None:
        img += rng.normal(0, 3, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def write_split(split_dir: Path, samples, shard_size: int = 10_000, sep: str = "-", count=True):
    """samples: list of (key, jpg bytes, labels dict or None)."""
    split_dir.mkdir(parents=True, exist_ok=True)
    for s in range(0, max(1, len(samples)), shard_size):
        with wds.TarWriter(str(split_dir / f"data{sep}{s // shard_size:06d}.tar")) as tw:
            for key, jpg, labels in samples[s:s + shard_size]:
                item = {"__key__": key, "jpg": jpg}
                if labels is not None:
                    item["json"] = json.dumps(labels).encode()
                tw.write(item)
    if count:
        (split_dir / "count.txt").write_text(f"{len(samples)}\n")


def encode(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 92])
    return buf.tobytes()


def gantry_labels(rng, obj, sensor, seq):
    x, y = rng.uniform(-0.7, 0.7, 2)
    depth = rng.uniform(0, 1)
    return {"x_mm": float(x * 8), "y_mm": float(y * 6), "z_mm": float(-depth), "obj_idx": int(obj),
            "force_N": float(0.3 + 1.8 * depth), "probe": f"probe{obj}", "contact_area_mm2": float(5 + 10 * depth),
            "depth_mm": float(depth), "sensor": sensor, "sequence": int(seq)}


def write_dataset(root: Path, name: str, sensor: str = "svelte", n_train: int = 60, n_val: int = 24,
                  size=(48, 64), shard_size: int = 10_000, sep: str = "-", seed: int = 0, pose6: bool = False,
                  corrupt_keys=(), drop_key: str | None = None, drop_at=None) -> Path:
    """A gantry-like dataset (or franka-like with pose6) with train/ and val/ splits."""
    rng = np.random.default_rng(seed)
    folder = Path(root) / name
    for split, n in (("train", n_train), ("val", n_val)):
        samples = []
        for i in range(n):
            obj = i % 6
            lab = gantry_labels(rng, obj, sensor, i)
            if pose6:
                q = rng.normal(size=4) * np.array([0.05, 0.05, 0.2, 1.0])
                q /= np.linalg.norm(q)
                lab.update(quat_x=float(q[0]), quat_y=float(q[1]), quat_z=float(q[2]), quat_w=float(q[3]))
            img = draw(obj, lab["x_mm"] / 8, lab["y_mm"] / 6, lab["depth_mm"], size, sensor, rng)
            key = f"{split}{i:05d}"
            jpg = encode(img)
            if key in corrupt_keys:
                jpg = jpg[: len(jpg) // 3]          # truncated JPEG
            if drop_key and (drop_at is None or i in drop_at):
                lab.pop(drop_key, None)
            samples.append((key, jpg, lab))
        write_split(folder / split, samples, shard_size, sep)
    return folder


def config(root: Path, out_dir: Path, datasets, phase="mae", steps=4, img=32, **train):
    t = {"phase": phase, "steps": steps, "lr": 1e-3, "warmup_steps": 1, "checkpoint_every": 0, "eval_every": 0,
         "eval_batches": 2, "log_every": 1, "precision": "fp32", "recon_images": 2, "threads": 1}
    t.update(train)
    return {"run": {"name": out_dir.name, "out_dir": str(out_dir), "seed": 0},
            "model": {"size": "tiny", "img_size": img},
            "data": {"root": str(root), "datasets": datasets, "batch_size": 4, "workers": 0},
            "train": t}
