"""Training images/s of T3-tiny: the trainer's own step (Trainer.train_step: input normalisation, autocast,
loss, backward, clipping, fused AdamW, schedule) against a model-only step (forward + backward + AdamW on a
ready float batch), for the classification and the MAE step, batch 32, 224x224, fp32 and bf16.

    .venv/bin/python bench/bench_t3_train.py [--steps 5] [--batch 32] [--img 224] [--threads N]

Best of --steps timed steps after 2 warm-up steps. Prints a table; floors from the issue: the trainer step
reaches >= 90% of the model-only rate (model-only measured earlier on an idle machine: ~33 img/s fp32, ~55
img/s bf16 for the tiny classification step)."""
import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import webdataset as wds


def write_tiny_dataset(root: Path, n: int = 64):
    """A throwaway FoTa-layout dataset (240x320 JPEGs, gantry labels) the Trainer can be built on."""
    rng = np.random.default_rng(0)
    for split in ("train", "val"):
        d = root / "bench_ds" / split
        d.mkdir(parents=True, exist_ok=True)
        with wds.TarWriter(str(d / "data-000000.tar")) as tw:
            for i in range(n):
                img = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
                ok, jpg = cv2.imencode(".jpg", img)
                tw.write({"__key__": f"s{i:05d}", "jpg": jpg.tobytes(),
                          "json": json.dumps({"obj_idx": i % 6, "x_mm": 0.0, "y_mm": 0.0, "z_mm": 0.0}).encode()})
        (d / "count.txt").write_text(f"{n}\n")


def best_rate(fn, batch, steps, warmup=2):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return batch / min(times), batch / float(np.median(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--img", type=int, default=224)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    from tacsim.t3.config import validate
    from tacsim.t3.train import Trainer

    threads = args.threads or os.cpu_count()
    torch.set_num_threads(threads)
    tmp = Path(tempfile.mkdtemp(prefix="bench_t3_"))
    os.environ.setdefault("TACSIM_CACHE", str(tmp / "cache"))
    write_tiny_dataset(tmp)
    rows = []
    for task in ("cls_cnc", "mae_recon_single"):
        for precision in ("fp32", "bf16"):
            raw = {"run": {"out_dir": str(tmp / f"run_{task}_{precision}")},
                   "model": {"size": "tiny", "img_size": args.img},
                   "data": {"root": str(tmp), "batch_size": args.batch, "workers": 0,
                            "datasets": [{"folder": "bench_ds", "sensor": "wedge", "task": task}]},
                   "train": {"phase": "multitask", "steps": 1000, "precision": precision, "threads": threads}}
            trainer = Trainer(validate(raw), quiet=True)
            trainer.model.train()
            batch = {"dataset": 0, "images": torch.randint(0, 256, (args.batch, 3, args.img, args.img),
                                                           dtype=torch.uint8),
                     "target": torch.randint(0, 6, (args.batch,)), "jitter": None}
            step = [0]

            def trainer_step():
                trainer.train_step(step[0], [batch])
                step[0] += 1

            model = trainer.model
            opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)
            x = torch.randn(args.batch, 3, args.img, args.img)
            y = batch["target"]
            autocast = (torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16"
                        else contextlib.nullcontext())

            def model_step():
                opt.zero_grad(set_to_none=True)
                with autocast:
                    out = model(x, encoder="wedge", decoder=task)
                loss = out["loss"] if task == "mae_recon_single" else torch.nn.functional.cross_entropy(
                    out["pred"].float(), y)
                loss.backward()
                opt.step()

            m_best, m_med = best_rate(model_step, args.batch, args.steps)
            t_best, t_med = best_rate(trainer_step, args.batch, args.steps)
            rows.append((task, precision, m_best, m_med, t_best, t_med, t_best / m_best))
            print(f"  {task:16s} {precision}: model {m_best:6.1f} img/s, trainer {t_best:6.1f} img/s", file=sys.stderr)
    print(f"\nT3-tiny training step, batch {args.batch}, {args.img}x{args.img}, {threads} torch threads "
          f"(best of {args.steps}; median in brackets)")
    print(f"{'step':18s} {'precision':9s} {'model-only img/s':>20s} {'trainer img/s':>20s} {'trainer/model':>14s}")
    for task, prec, mb, mm, tb, tm, ratio in rows:
        name = "classification" if task == "cls_cnc" else "MAE (mask 0.8)"
        print(f"{name:18s} {prec:9s} {mb:9.1f} ({mm:6.1f})   {tb:9.1f} ({tm:6.1f})   {100 * ratio:12.0f}%")


if __name__ == "__main__":
    main()
