"""The trainer's loop pieces: torchrun's ranks (Dist), torch threads, the lr schedule, parameter groups, per-step
seeds, and the run directory's checkpoints and metrics rows."""
from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from tacsim.errors import UserError
from tacsim.runtime import use_cuda
from tacsim.t3 import checkpoint as ckpt


# ----------------------------------------------------------------------------------------------
# distributed
# ----------------------------------------------------------------------------------------------
class Dist:
    """rank / world size from torchrun's environment; initialises the process group when world > 1."""

    def __init__(self):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(self.world)))
        if use_cuda():  # --device / TACSIM_ARCH
            self.device = torch.device("cuda", self.local_rank)
            torch.cuda.set_device(self.device)
        else:
            self.device = torch.device("cpu")
        self.enabled = self.world > 1
        if self.enabled and not dist.is_initialized():
            dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self):
        if self.enabled:
            dist.barrier()

    def broadcast_object(self, obj):
        if not self.enabled:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]


def busy_cores(window_s: float = 0.25) -> float | None:
    """How many cores other processes keep busy now: the machine's non-idle share of /proc/stat's CPU time over
    a short window in which this process sleeps, times the core count (None without /proc/stat).

    Not the load average: its minute-long memory holds this process's own past work (`make pretrain` and
    `make experiments` start a run right after generating data or after another run), which had every such
    run trained on 1 thread (experiments' MAE: 8.7 img/s against 12.4 on 2)."""
    def ticks():
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]   # user nice system idle iowait irq softirq steal
        return sum(v), v[3] + v[4]

    try:
        total0, idle0 = ticks()
        time.sleep(window_s)
        total1, idle1 = ticks()
    except (OSError, ValueError, IndexError):
        return None
    if total1 <= total0:
        return None
    return (1.0 - (idle1 - idle0) / (total1 - total0)) * (os.cpu_count() or 1)


def default_threads(local_world: int = 1) -> int:
    """torch threads per process: the cores shared among local ranks, but 1 while other processes keep half the
    cores busy -- with other jobs running, OpenMP threads wait for descheduled peers (measured 3-4x slower than
    1 thread here)."""
    cores = os.cpu_count() or 1
    threads = max(1, cores // local_world)
    busy = busy_cores()
    if busy is None:
        try:
            busy = os.getloadavg()[0]
        except OSError:
            busy = 0.0
    return 1 if busy > 0.5 * cores else threads


# ----------------------------------------------------------------------------------------------
# optimisation pieces
# ----------------------------------------------------------------------------------------------
def lr_lambda(warmup: int, total: int, min_ratio: float):
    def f(step):
        if warmup and step < warmup:
            return (step + 1) / warmup
        progress = (step - warmup) / max(1, total - warmup)
        return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))
    return f


def param_groups(model, lr: float, weight_decay: float, nontrunk_scale: float):
    """Trunk at lr, encoders/decoders at lr * nontrunk_scale; no weight decay on biases, norms, tokens, positions."""
    groups = {}
    for name, p in model.named_parameters():
        if not p.requires_grad and "decoder_pos_embed" in name:
            continue   # the MAE decoder's fixed sin-cos positions are never trained
        trunk = name.startswith("trunk.")
        decay = p.ndim >= 2 and not any(k in name for k in ("pos_embed", "cls_token", "mask_token"))
        key = (trunk, decay)
        if key not in groups:
            groups[key] = {"params": [], "lr": lr * (1.0 if trunk else nontrunk_scale),
                           "weight_decay": weight_decay if decay else 0.0,
                           "name": f"{'trunk' if trunk else 'nontrunk'}_{'decay' if decay else 'nodecay'}"}
        groups[key]["params"].append(p)
    return [groups[k] for k in sorted(groups)]


def step_seed(seed: int, step: int, micro: int, rank: int) -> int:
    return int(np.random.SeedSequence([seed, step, micro, rank]).generate_state(1)[0])


def ckpt_step(path: Path) -> int:
    try:
        return int(path.name.split("_")[-1])
    except ValueError:
        return -1


def latest_checkpoint(run_dir: Path) -> Path | None:
    cands = [p for p in (run_dir / "checkpoints").glob("step_*") if (p / ckpt.ARCH_FILE).exists()]
    best = max(cands, key=ckpt_step) if cands else None
    final = run_dir / "final"
    if (final / ckpt.ARCH_FILE).exists():
        try:
            fstep = ckpt.read_checkpoint_json(final)["meta"].get("step", -1)
        except UserError:
            fstep = -1
        if best is None or fstep >= ckpt_step(best):
            return final
    return best


def init_architecture(path: str) -> tuple[dict, dict]:
    """(encoder_map, decoder_specs) of an init checkpoint, ours or the original layout."""
    if ckpt.is_original_layout(path):
        found = ckpt.inspect_original(path)
        return {e: e for e in found["encoders"]}, found["decoders"]
    arch = ckpt.read_checkpoint_json(path)["architecture"]
    return dict(arch["encoders"]), dict(arch["decoders"])


def metric_rows_until(path: Path, step: int) -> list:
    """The data rows of metrics.csv with step <= `step` (none if the file is missing, empty or unreadable)."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, csv.Error, UnicodeDecodeError):
        return []
    out = []
    for row in rows:
        try:
            if int(row[0]) <= step:
                out.append(row)
        except (ValueError, IndexError):  # the header, or a line cut by the kill
            continue
    return out
