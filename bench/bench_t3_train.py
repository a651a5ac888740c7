"""Training speed of T3-tiny: the trainer's own step (Trainer.train_step: input normalisation, autocast, loss,
backward, clipping, fused AdamW, schedule) against a model-only step (forward + backward + AdamW on a ready float
batch) in the same run, for classification, MAE (mask 0.8) and 3D pose (pairs by roll, the default, and by
random partner), fp32 and bf16; then the loader (decode + augment of the same batches) against the step, and
the trainer fed by its loader. Batch 32, 224x224.

    .venv/bin/python bench/bench_t3_train.py [--rounds 5] [--threads 2] [--precisions fp32,bf16]
    .venv/bin/python bench/bench_t3_train.py --compare [--threads 1]

Every timed variant runs one step per round, round-robin (after 2 warm-up steps), so load spikes on a shared
machine hit all alike; best (median) of --rounds. --compare instead measures the CPU choices behind these
figures: the bf16 model-only step with torch's fused attention kernel vs explicit matmuls (t3/model.py
Attention), each with glibc's default allocator and with freed memory kept (t3/train/cpu.py); on a loaded machine
compare at 1 thread (2-thread steps swing with the load: OpenMP threads wait for descheduled peers).
Floors (issue 8, this 2-core machine, 2 threads): bf16 classification >= 50 img/s, MAE >= 15 img/s, pose >= 25
pairs/s, trainer >= 95% of the model-only step, the loader faster than the step. The OpenMP wait policy matters
at 2 threads: PASSIVE (idle threads sleep at once; the polite setting on a shared machine) measured ~30% slower
than ACTIVE or unset for the bf16 classification step, so the header prints it."""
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

TASKS = {"classification": ("cls_cnc", None), "MAE (mask 0.8)": ("mae_recon_single", None),
         "pose 3D, roll pairs": ("pose_estimation_3d", "roll"), "pose 3D, random pairs": ("pose_estimation_3d", "random")}
FLOORS = {"classification": 50.0, "MAE (mask 0.8)": 15.0, "pose 3D, roll pairs": 25.0}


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
                x, y, z = rng.uniform(-5, 5, 3)
                tw.write({"__key__": f"s{i:05d}", "jpg": jpg.tobytes(),
                          "json": json.dumps({"obj_idx": i % 6, "x_mm": x, "y_mm": y, "z_mm": z}).encode()})
        (d / "count.txt").write_text(f"{n}\n")


def load_average() -> str:
    return "load average " + " / ".join(f"{v:.1f}" for v in os.getloadavg()) + f" (1/5/15 min) on {os.cpu_count()} cores"


class Timer:
    """Round-robin timing of named step functions; each call processes `n` samples (images or pairs)."""

    def __init__(self):
        self.fns, self.times = {}, {}

    def add(self, name, fn, n):
        self.fns[name] = (fn, n)
        self.times[name] = []

    def run(self, rounds: int, warmup: int = 2):
        for _ in range(warmup):
            for fn, _ in self.fns.values():
                fn()
        for _ in range(rounds):
            for name, (fn, _) in self.fns.items():
                t0 = time.perf_counter()
                fn()
                self.times[name].append(time.perf_counter() - t0)

    def rate(self, name):
        """(best, median) samples/s."""
        n, ts = self.fns[name][1], self.times[name]
        return n / min(ts), n / float(np.median(ts))


def make_trainer(tmp: Path, task: str, pairing, precision: str, args, workers: int = 0):
    from tacsim.t3.config import validate
    from tacsim.t3.train import Trainer

    entry = {"folder": "bench_ds", "sensor": "wedge", "task": task}
    if pairing:
        entry["pairing"] = pairing
    tag = f"{task}_{pairing}_{precision}_{workers}_{time.monotonic_ns()}"
    raw = {"run": {"out_dir": str(tmp / f"run_{tag}")},
           "model": {"size": "tiny", "img_size": args.img},
           "data": {"root": str(tmp), "batch_size": args.batch, "workers": workers,
                    "datasets": [entry]},
           "train": {"phase": "multitask", "steps": 100000, "precision": precision, "threads": args.threads}}
    trainer = Trainer(validate(raw), quiet=True)
    trainer.model.train()
    return trainer


def loader_batch(trainer):
    """One real batch of the trainer's own loader path (decode, crop, flips, jitter; pose: pairs)."""
    from tacsim.t3.data.batches import BatchDataset

    return BatchDataset(trainer.data.train)[trainer.sampler.next_spec()]


def step_fns(trainer, task: str, precision: str, batch: dict):
    """(model-only step, trainer step) on the same batch."""
    from tacsim.t3.data import tasks

    model = trainer.model
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4, fused=True)
    ds = trainer.cfg.datasets[0]
    x = tasks.batch_inputs(batch, trainer.data.image_norm[ds.name], trainer.device)   # ready float batch
    y = batch["target"] if "target" in batch else None
    kw = {"pairs": batch["pairs"]} if "pairs" in batch else {}
    kind = ds.decoder["type"]
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()

    def model_step():
        opt.zero_grad(set_to_none=True)
        with autocast:
            out = model(x, encoder="wedge", decoder=task, **kw)
        tasks.loss(kind, out, y).backward()
        opt.step()

    step = [0]

    def trainer_step():
        trainer.train_step(step[0], [batch])
        step[0] += 1

    return model_step, trainer_step


def compare_table(tmp: Path, args):
    """bf16 model-only steps: fused attention vs explicit matmuls, glibc's allocator vs freed memory kept."""
    from tacsim.t3.train.cpu import keep_freed_memory
    from tacsim.t3.model import Attention

    steps, times = {}, {}
    for name in ("classification", "MAE (mask 0.8)"):
        task, pairing = TASKS[name]
        trainer = make_trainer(tmp, task, pairing, "bf16", args)
        steps[name] = step_fns(trainer, task, "bf16", loader_batch(trainer))[0]
    settings = [(name, attn, keep) for name in steps for attn in ("fused", "matmul") for keep in (False, True)]
    for rnd in range(args.rounds + 1):   # round 0: warm-up
        for key in settings:
            name, attn, keep = key
            Attention.matmul_on_cpu_bf16 = attn == "matmul"
            keep_freed_memory(keep)
            steps[name]()                    # one untimed step in this setting (the allocator's steady state)
            t0 = time.perf_counter()
            steps[name]()
            if rnd:
                times.setdefault(key, []).append(time.perf_counter() - t0)
    Attention.matmul_on_cpu_bf16 = True
    keep_freed_memory(True)
    print(f"\nbf16 model-only step, batch {args.batch}, {args.img}x{args.img}, {args.threads} torch thread(s), img/s, "
          f"best (median) of {args.rounds}; {load_average()}")
    print(f"{'step':16s} {'attention':10s} {'glibc default':>16s} {'freed memory kept':>20s}")
    for name in ("classification", "MAE (mask 0.8)"):
        for attn in ("fused", "matmul"):
            cells = [f"{args.batch / min(times[(name, attn, k)]):6.1f} "
                     f"({args.batch / float(np.median(times[(name, attn, k)])):5.1f})" for k in (False, True)]
            print(f"{name:16s} {attn:10s} {cells[0]:>16s} {cells[1]:>20s}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--img", type=int, default=224)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--compare", action="store_true", help="only the attention/allocator comparison")
    ap.add_argument("--loader-steps", type=int, default=6, help="steps of the trainer fed by its loader")
    args = ap.parse_args()
    from tacsim.t3.data.batches import BatchDataset, make_loader

    precisions = args.precisions.split(",")
    tmp = Path(tempfile.mkdtemp(prefix="bench_t3_"))
    os.environ.setdefault("TACSIM_CACHE", str(tmp / "cache"))
    write_tiny_dataset(tmp, n=max(256, 4 * args.batch))
    print(f"T3-tiny training, batch {args.batch}, {args.img}x{args.img}, {args.threads} torch threads, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}; start: {load_average()}")
    if args.compare:
        compare_table(tmp, args)
        return

    # 1. model-only vs trainer step, all variants round-robin
    timer, trainers, batches = Timer(), {}, {}
    for name, (task, pairing) in TASKS.items():
        for precision in precisions:
            trainer = make_trainer(tmp, task, pairing, precision, args)
            batch = loader_batch(trainer)
            model_step, trainer_step = step_fns(trainer, task, precision, batch)
            n = batch["pairs"].shape[1] if "pairs" in batch else len(batch["images"])
            timer.add((name, precision, "model"), model_step, n)
            timer.add((name, precision, "trainer"), trainer_step, n)
            trainers[(name, precision)], batches[(name, precision)] = trainer, batch
    timer.run(args.rounds)
    print(f"\nT3-tiny training step, batch {args.batch}, {args.img}x{args.img}, {args.threads} torch threads, "
          f"best (median) of {args.rounds} rounds; {load_average()}")
    print(f"{'step':22s} {'precision':9s} {'unit':8s} {'model-only':>16s} {'trainer':>16s} {'trainer/model':>14s}"
          f" {'floor':>6s}")
    for name in TASKS:
        for precision in precisions:
            mb, mm = timer.rate((name, precision, "model"))
            tb, tm = timer.rate((name, precision, "trainer"))
            unit = "pairs/s" if name.startswith("pose") else "img/s"
            floor = f"{FLOORS[name]:.0f}" if precision == "bf16" and name in FLOORS else ""
            print(f"{name:22s} {precision:9s} {unit:8s} {mb:7.1f} ({mm:6.1f}) {tb:7.1f} ({tm:6.1f}) "
                  f"{100 * tb / mb:13.0f}% {floor:>6s}")

    # 2. the loader: one process decoding the same batches, against the step it feeds
    precision = "bf16" if "bf16" in precisions else precisions[0]
    print(f"\nloader (one process: JPEG decode at the target size, crop/flips/jitter as the trainer does) against "
          f"the {precision} trainer step; {load_average()}")
    print(f"{'data':22s} {'loader img/s':>13s} {'loader samples/s':>17s} {'step samples/s':>15s} "
          f"{'loader CPU per step':>20s}")
    for name in TASKS:
        trainer = trainers[(name, precision)]
        ds = BatchDataset(trainer.data.train)
        specs = [trainer.sampler.next_spec() for _ in range(args.rounds + 1)]
        ds[specs[0]]
        ts, imgs, samples = [], 0, 0
        for spec in specs[1:]:
            t0 = time.perf_counter()
            b = ds[spec]
            ts.append(time.perf_counter() - t0)
            imgs += len(b["images"])
            samples += b["pairs"].shape[1] if "pairs" in b else len(b["images"])
        per_batch = float(np.median(ts))
        step_rate = timer.rate((name, precision, "trainer"))[1]
        step_s = args.batch / step_rate
        print(f"{name:22s} {imgs / sum(ts):13.0f} {samples / sum(ts):17.0f} {step_rate:15.1f} "
              f"{100 * per_batch / step_s:19.0f}%")

    # 3. the trainer fed by its own DataLoader (workers 0: decode between steps; 1: in a worker process)
    print(f"\ntrainer fed by its loader, {precision}, {args.loader_steps} steps after 2; {load_average()}")
    print(f"{'data':22s} {'workers':>7s} {'samples/s':>10s} {'trainer step alone':>19s} {'ratio':>6s}")
    for name in ("classification", "pose 3D, roll pairs"):
        for workers in (0, 1):
            trainer = trainers[(name, precision)]
            loader = make_loader(BatchDataset(trainer.data.train), trainer.sampler, workers, 2)
            it = iter(loader)
            for k in range(2):
                trainer.train_step(k, [next(it)])
            t0, n = time.perf_counter(), 0
            for k in range(args.loader_steps):
                b = next(it)
                trainer.train_step(k + 2, [b])
                n += b["pairs"].shape[1] if "pairs" in b else len(b["images"])
            rate = n / (time.perf_counter() - t0)
            del it, loader
            alone = timer.rate((name, precision, "trainer"))[1]
            print(f"{name:22s} {workers:7d} {rate:10.1f} {alone:19.1f} {100 * rate / alone:5.0f}%")



if __name__ == "__main__":
    main()
