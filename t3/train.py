"""The one T3 trainer: pre-training I (MAE), pre-training II (multi-task) and fine-tuning.

    trainer = Trainer(load_config("configs/tacsim_pretrain_mae.yaml"), resume=False)
    summary = trainer.run()

Each optimizer step takes `grad_accum` batches, each from one dataset (one encoder-decoder pair) chosen by
the mixture sampler. AdamW, linear warm-up then cosine decay, bf16 autocast, gradient clipping, freezing of
encoder/trunk with a scheduled unfreeze, a separate lr scale for everything outside the trunk.
Run directory (run.out_dir): checkpoints/step_NNNNNNN/ (every train.checkpoint_every steps, the last
train.keep_checkpoints kept), final/ (the finished model), metrics.csv, tb/ (TensorBoard), recon/ (MAE
reconstruction grids), eval.json, config.yaml. `--resume` restarts from the newest checkpoint with the
optimizer, scheduler, sampler and step; the RNG is reseeded from (seed, step, rank) at every step, so a
resumed run continues the same trajectory. Under `torchrun` it runs DDP (gloo on CPU, nccl on GPU).
"""
from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
import yaml
from tacsim.progress import tqdm

from tacsim.dataset.shards import read_count
from tacsim.errors import UserError
from tacsim.runtime import use_cuda
from tacsim.t3 import checkpoint as ckpt
from tacsim.t3.augment import Geometry, to_model_input
from tacsim.t3.config import Config
from tacsim.t3.data import (BatchDataset, LoaderEntry, SplitData, cached_image_stats, fit_target_norm,
                            image_size_of, make_loader, tacsim_image_stats)
from tacsim.t3.model import build_t3
from tacsim.t3.sampler import MixtureSampler, eval_specs, mixture_weights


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


def default_threads(local_world: int = 1) -> int:
    """torch threads per process: the cores shared among local ranks, but 1 on a busy machine -- with other
    jobs running, OpenMP threads wait for descheduled peers (measured 3-4x slower than 1 thread here)."""
    cores = os.cpu_count() or 1
    threads = max(1, cores // local_world)
    try:
        if os.getloadavg()[0] > 0.5 * cores:
            threads = 1
    except OSError:
        pass
    return threads


# ----------------------------------------------------------------------------------------------
# data set-up: indexes, label checks, image and target normalisation, loader entries
# ----------------------------------------------------------------------------------------------
class DataSetup:
    """The config's datasets made ready for loading: one LoaderEntry per dataset and split."""

    def __init__(self, cfg: Config, norms: dict | None = None, splits=("train", "val"), log=print,
                 device_type: str = "cpu"):
        d, aug, img = cfg.data, cfg.augment, cfg.model["img_size"]
        norms = norms or {}
        known_images, known_targets = norms.get("image_norm", {}), norms.get("targets", {})
        self.specs = cfg.datasets
        self.train, self.val = [], []
        self.image_norm, self.targets, self.info = {}, {}, {}
        for ds in cfg.datasets:
            tr = SplitData(ds.name, ds.path / ds.train_split, ds.label, ds.pair_within) if "train" in splits else None
            va = None
            if "val" in splits:
                if (ds.path / ds.val_split).is_dir() and read_count(ds.path / ds.val_split) != 0:
                    va = SplitData(ds.name, ds.path / ds.val_split, ds.label, ds.pair_within)
                else:  # missing, or empty as in a tiny run (tacsim check warns alike)
                    log(f"note: dataset {ds.name}: no samples in a {ds.val_split}/ split; it is not evaluated")
            ref = tr if tr is not None else va
            if ref is None:
                raise UserError(f"{ds.where}.folder: {ds.path} has no {ds.val_split}/ split to evaluate")
            ref.check_labels()
            if ds.image_stats is not None:
                mean, std, src = ds.image_stats["mean"], ds.image_stats["std"], "config"
            elif ds.name in known_images:
                mean, std, src = known_images[ds.name]["mean"], known_images[ds.name]["std"], "checkpoint"
            else:
                stats = tacsim_image_stats(ds.path)
                src = "tacsim metadata"
                if stats is None:
                    stats = cached_image_stats(ref, d["image_stats_samples"])
                    src = f"{min(d['image_stats_samples'], ref.n)} images"
                mean, std = stats
            self.image_norm[ds.name] = {"sensor": ds.sensor, "mean": list(mean), "std": list(std)}
            kind = ds.label.kind
            if kind in ("reg", "pose3", "pose6"):
                t = known_targets.get(ds.name)
                if t is None or t.get("task") != ds.task:
                    t = self._fallback_target(ds, known_targets)
                if t is None:
                    if tr is None:
                        tr_fit = SplitData(ds.name, ds.path / ds.train_split, ds.label, ds.pair_within)
                    else:
                        tr_fit = tr
                    mean_t, std_t = fit_target_norm(tr_fit, seed=cfg.run["seed"])
                    t = {"task": ds.task, "kind": kind, "mean": mean_t, "std": std_t, "from": "train split"}
                self.targets[ds.name] = t
            size_hint = image_size_of(ref)
            jitter_on_loader = aug_jitter_on_loader(ds.augment, device_type)
            pose = ds.decoder["type"] == "pose"
            train_geo = Geometry(img, random_crop=ds.augment["random_crop"] and not pose,
                                 crop_scale=tuple(ds.augment["crop_scale"]),
                                 hflip=0.5 if ds.augment["flips"] and not pose else 0.0,
                                 vflip=0.5 if ds.augment["flips"] and not pose else 0.0)
            t = self.targets.get(ds.name, {})
            if tr is not None:
                self.train.append(LoaderEntry(tr, train_geo, ds.augment["jitter"], jitter_on_loader, size_hint,
                                              t.get("mean"), t.get("std")))
            self.val.append(None if va is None else
                            LoaderEntry(va, Geometry(img), None, True, size_hint, t.get("mean"), t.get("std")))
            self.info[ds.name] = {"sensor": ds.sensor, "encoder": ds.encoder, "task": ds.task,
                                  "label": ds.label.name, "train_size": tr.n if tr else None,
                                  "val_size": va.n if va else None, "image_size": list(size_hint),
                                  "image_norm_from": src}
            n_tr = f"{tr.n} train" if tr else ""
            n_va = f"{va.n} val" if va else "no val"
            log(f"dataset {ds.name}: sensor {ds.sensor} -> encoder {ds.encoder}, task {ds.task}, "
                f"{', '.join(x for x in (n_tr, n_va) if x)}, images {size_hint[0]}x{size_hint[1]} (HxW), "
                f"mean/std from {src}")

    def _fallback_target(self, ds, known: dict):
        """Zero-shot eval of a dataset the checkpoint never saw: the stats of a dataset with the same task."""
        same = [(n, t) for n, t in known.items() if t.get("task") == ds.task]
        if not same:
            return None
        enc = [(n, t) for n, t in same if t.get("encoder") == ds.encoder]
        name, t = (enc or same)[0]
        return {**t, "from": f"checkpoint ({name})"}

    def meta(self) -> dict:
        targets = {}
        for ds in self.specs:
            if ds.name in self.targets:
                targets[ds.name] = {**self.targets[ds.name], "encoder": ds.encoder}
        return {"image_norm": self.image_norm, "targets": targets, "datasets": self.info}


def aug_jitter_on_loader(aug: dict, device_type: str) -> bool:
    """Where colour jitter runs: in the loader (OpenCV, ~18x faster than batched torch on this CPU) or on
    the training device (batched torch, the better place on a GPU)."""
    if aug["jitter_on"] == "loader":
        return True
    if aug["jitter_on"] == "device":
        return False
    return device_type != "cuda"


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


def task_loss(kind: str, out: dict, target):
    if kind == "mae":
        return out["loss"]
    pred = out["pred"].float()
    if kind == "cls":
        return F.cross_entropy(pred, target)
    return F.mse_loss(pred, target)


def step_seed(seed: int, step: int, micro: int, rank: int) -> int:
    return int(np.random.SeedSequence([seed, step, micro, rank]).generate_state(1)[0])


def _ckpt_step(path: Path) -> int:
    try:
        return int(path.name.split("_")[-1])
    except ValueError:
        return -1


def latest_checkpoint(run_dir: Path) -> Path | None:
    cands = [p for p in (run_dir / "checkpoints").glob("step_*") if (p / ckpt.ARCH_FILE).exists()]
    best = max(cands, key=_ckpt_step) if cands else None
    final = run_dir / "final"
    if (final / ckpt.ARCH_FILE).exists():
        try:
            fstep = ckpt.read_checkpoint_json(final)["meta"].get("step", -1)
        except UserError:
            fstep = -1
        if best is None or fstep >= _ckpt_step(best):
            return final
    return best


def _init_architecture(path: str) -> tuple[dict, dict]:
    """(encoder_map, decoder_specs) of an init checkpoint, ours or the original layout."""
    if ckpt.is_original_layout(path):
        found = ckpt.inspect_original(path)
        return {e: e for e in found["encoders"]}, found["decoders"]
    arch = ckpt.read_checkpoint_json(path)["architecture"]
    return dict(arch["encoders"]), dict(arch["decoders"])


# ----------------------------------------------------------------------------------------------
# the trainer
# ----------------------------------------------------------------------------------------------
class Trainer:
    def __init__(self, cfg: Config, resume: bool = False, quiet: bool = False):
        self.cfg = cfg
        self.dist = Dist()
        self.quiet = quiet or not self.dist.main
        self.device = self.dist.device
        t = cfg.train
        if self.device.type == "cpu":
            torch.set_num_threads(t["threads"] or default_threads(self.dist.local_world))
        self.run_dir = cfg.out_dir
        self.total_steps = t["steps"]
        self.corrupt: list[str] = []
        self._check_run_dir(resume)

        # model (and, when resuming, the train state)
        self.start_step, train_state, init_meta = 0, None, {}
        if resume:
            path = latest_checkpoint(self.run_dir)
            self.model, meta = ckpt.load_checkpoint(path)
            train_state = ckpt.load_train_state(path)
            if train_state is None:
                raise UserError(f"--resume: {path} has no train_state.pt (not written by the trainer)")
            self.start_step = int(train_state["step"])
            init_meta = meta
            self.log(f"resuming {self.run_dir} from {path.name} at step {self.start_step}/{self.total_steps}")
        else:
            self.model, init_meta = self._build_model()
        self.model.to(self.device)

        # data (normalisation reused from the checkpoint the weights came from, for the same datasets)
        self.data = DataSetup(cfg, norms=init_meta, log=self.log, device_type=self.device.type)
        self._check_model_covers_data()

        # optimiser, schedule, freezing
        self.trainable = {n for n, p in self.model.named_parameters() if p.requires_grad}
        self.is_frozen = False
        self.frozen_parts = [p for p, on in (("encoders", t["freeze_encoder"]), ("trunk", t["freeze_trunk"])) if on]
        unfrozen = train_state.get("unfrozen", False) if train_state else False
        if self.frozen_parts and not unfrozen and not (t["unfreeze_at"] is not None and self.start_step >= t["unfreeze_at"]):
            self._set_frozen(True)
        groups = param_groups(self.model, t["lr"], t["weight_decay"], t["nontrunk_lr_scale"])
        try:   # the fused kernel is ~3.7x faster than foreach on this CPU (31M-parameter tiny MAE model)
            self.optimizer = torch.optim.AdamW(groups, lr=t["lr"], betas=tuple(t["betas"]), eps=t["eps"], fused=True)
        except (RuntimeError, TypeError):
            self.optimizer = torch.optim.AdamW(groups, lr=t["lr"], betas=tuple(t["betas"]), eps=t["eps"])
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lr_lambda(t["warmup_steps"], self.total_steps, t["min_lr"] / t["lr"]))
        sampler_state = None
        if train_state:
            self.optimizer.load_state_dict(train_state["optimizer"])
            self.scheduler.load_state_dict(train_state["scheduler"])
            sampler_state = train_state["sampler"]
            self.corrupt = list(train_state.get("corrupt", []))
            if train_state.get("world_size", 1) != self.dist.world:
                self.log(f"note: the run was started with {train_state.get('world_size')} process(es), resumed "
                         f"with {self.dist.world}: the global batch changes")
        self.ddp = self._wrap()

        # the batch plan
        pools = [e.split.pairable for e in self.data.train]
        weights = mixture_weights([e.split.n for e in self.data.train], cfg.data["weighting"],
                                  [ds.weight for ds in cfg.datasets])
        self.sampler = MixtureSampler(pools, weights, cfg.data["batch_size"], cfg.run["seed"], self.dist.rank,
                                      self.dist.world, partner=lambda d, i, rng: self.data.train[d].split.partner(i, rng),
                                      pair=[e.split.is_pair for e in self.data.train], state=sampler_state)
        self.weights = weights
        self.tb = self.csv = None

    # -- helpers ----------------------------------------------------------------------------------
    def log(self, msg: str):
        if not self.quiet:
            tqdm.write(msg, file=sys.stderr)

    def _check_run_dir(self, resume: bool):
        has = latest_checkpoint(self.run_dir) if self.run_dir.exists() else None
        if resume and has is None:
            raise UserError(f"--resume: no checkpoint in {self.run_dir}/checkpoints (nothing to resume)")
        if not resume and has is not None:
            raise UserError(f"run.out_dir: {self.run_dir} already holds a run (checkpoint {has.name}); "
                            f"continue it with --resume or choose another run.out_dir / run.name")

    def _build_model(self):
        cfg = self.cfg
        m = cfg.model
        encoder_map = {e: e for e in cfg.encoders}
        encoder_map.update({ds.sensor: ds.encoder for ds in cfg.datasets})
        decoders = {ds.task: ds.decoder for ds in cfg.datasets}
        for task, spec in cfg.decoders.items():
            decoders.setdefault(task, spec)
        meta = {}
        if m["init"] and cfg.train["phase"] != "finetune":
            # pre-training II from I keeps every component of the checkpoint (e.g. the MAE decoder)
            enc0, dec0 = _init_architecture(m["init"])
            for s, e in enc0.items():
                encoder_map.setdefault(s, e)
            for k, v in dec0.items():
                decoders.setdefault(k, v)
        torch.manual_seed(cfg.run["seed"])        # the same random init on every rank and every run
        model = build_t3(m["size"], encoder_map, decoders, img_size=m["img_size"])
        if m["init"]:
            def part_of(rel):
                return "trunk" if rel == "trunk.pth" else rel.split("/")[0]

            wanted = set(m["init_parts"])
            keep = {part: {k: v.clone() for k, v in getattr(model, part).state_dict().items()}
                    for part in ("encoders", "trunk", "decoders") if part not in wanted}
            report = ckpt.load_weights_into(model, m["init"])
            for part, state in keep.items():      # parts the config does not take from the checkpoint
                getattr(model, part).load_state_dict(state)
            loaded = [r for r in report["loaded"] if part_of(r) in wanted]
            fresh = report["skipped"] + [r for r in report["loaded"] if part_of(r) not in wanted]
            self.log(f"init from {m['init']}: loaded {loaded}; new (random) {fresh}"
                     + (f"; interpolated {report['interpolated']}" if report["interpolated"] else ""))
            if not ckpt.is_original_layout(m["init"]):
                meta = ckpt.read_checkpoint_json(m["init"]).get("meta", {})
        return model, meta

    def _check_model_covers_data(self):
        for ds in self.cfg.datasets:
            if ds.encoder not in self.model.encoders:
                raise UserError(f"{ds.where}.sensor: {ds.sensor!r} -> encoder {ds.encoder!r} is not in the model "
                                f"(encoders: {sorted(self.model.encoders)})")
            if ds.task not in self.model.decoders:
                raise UserError(f"{ds.where}.task: {ds.task!r} is not a decoder of the model "
                                f"({sorted(self.model.decoders)})")

    def _set_frozen(self, frozen: bool):
        for part in self.frozen_parts:
            for name, p in getattr(self.model, part).named_parameters(prefix=part):
                if name in self.trainable:
                    p.requires_grad_(not frozen)
        self.is_frozen = frozen

    def _wrap(self):
        module = self.model
        if self.dist.enabled:
            # one dataset per step and every rank on the same dataset: unused encoders/decoders are the same on
            # all ranks; find_unused_parameters lets DDP skip them
            module = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True)
        if self.cfg.train["compile"]:
            module = torch.compile(module)   # optional: no gain measured on this CPU (issue 4)
        return module

    def _autocast(self):
        if self.cfg.train["precision"] == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _inputs(self, batch, entry_list):
        """uint8 batch -> model input on the device (colour jitter here when not done in the loader)."""
        d = batch["dataset"]
        name = self.cfg.datasets[d].name
        norm = self.data.image_norm[name]
        x = to_model_input(batch["images"], batch.get("jitter"), norm["mean"], norm["std"], self.device)
        if "images2" in batch:
            x = (x, to_model_input(batch["images2"], batch.get("jitter"), norm["mean"], norm["std"], self.device))
        return x

    def forward_loss(self, module, batch, entries):
        ds = self.cfg.datasets[batch["dataset"]]
        x = self._inputs(batch, entries)
        target = batch.get("target")
        if target is not None:
            target = target.to(self.device, non_blocking=True)
        with self._autocast():
            out = module(x, encoder=ds.encoder, decoder=ds.task, mask_ratio=self.cfg.train["mask_ratio"])
        return task_loss(ds.decoder["type"], out, target), out, x

    def _take(self, it):
        batch = next(it)
        if batch.get("error"):
            raise UserError(batch["error"])
        if batch.get("corrupt"):
            for where in batch["corrupt"]:
                self.corrupt.append(where)
                self.log(f"warning: skipped a corrupt image: {where} (replaced by another sample)")
        return batch

    # -- checkpoints --------------------------------------------------------------------------------
    def meta(self, step: int) -> dict:
        return {"phase": self.cfg.train["phase"], "step": step, "run": self.cfg.run["name"],
                "config": self.cfg.raw, "sensor_map": self.cfg.sensor_map, **self.data.meta(),
                "corrupt_images": len(self.corrupt)}

    def train_state(self, step: int, sampler_state: dict) -> dict:
        return {"step": step, "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                "sampler": sampler_state, "world_size": self.dist.world, "seed": self.cfg.run["seed"],
                "unfrozen": bool(self.frozen_parts) and not self.is_frozen_now(),
                "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state()},
                "corrupt": self.corrupt}

    def is_frozen_now(self) -> bool:
        return getattr(self, "is_frozen", False)

    def save(self, step: int, sampler_state: dict, final: bool = False):
        if not self.dist.main:
            return
        path = self.run_dir / ("final" if final else f"checkpoints/step_{step:07d}")
        ckpt.save_checkpoint(path, self.model, self.meta(step), self.train_state(step, sampler_state))
        keep = self.cfg.train["keep_checkpoints"]
        old = sorted((p for p in (self.run_dir / "checkpoints").glob("step_*") if p.is_dir()), key=_ckpt_step)
        for p in old[:-keep]:
            shutil.rmtree(p, ignore_errors=True)
        return path

    # -- logging ------------------------------------------------------------------------------------
    def _open_logs(self):
        if not self.dist.main:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.yaml").write_text(yaml.safe_dump(self.cfg.raw, sort_keys=False))
        from torch.utils.tensorboard import SummaryWriter

        self.tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.start_step or None)
        new = not (self.run_dir / "metrics.csv").exists()
        self._csv_file = open(self.run_dir / "metrics.csv", "a", newline="")
        self.csv = csv.writer(self._csv_file)
        if new:
            self.csv.writerow(["step", "time_s", "split", "dataset", "task", "metric", "value"])

    def record(self, step: int, split: str, dataset: str, task: str, metric: str, value: float):
        if self.csv is None:
            return
        self.csv.writerow([step, round(time.time() - self.t0, 3), split, dataset, task, metric, f"{value:.6g}"])
        tag = f"{split}/{metric}" if not dataset else f"{split}/{dataset}/{metric}"
        self.tb.add_scalar(tag, value, step)

    # -- evaluation ---------------------------------------------------------------------------------
    def evaluate(self, step: int, final: bool = False):
        from tacsim.t3.evaluate import evaluate, format_table

        if not self.dist.main:
            return None
        rows = evaluate(self.model, self.cfg, self.data, self.device, precision=self.cfg.train["precision"],
                        max_batches=self.cfg.train["eval_batches"],
                        recon_dir=self.run_dir / "recon", recon_tag=f"step_{step:07d}",
                        recon_images=self.cfg.train["recon_images"])
        for r in rows:
            for k, v in r.items():
                if isinstance(v, (int, float)) and k not in ("n",):
                    self.record(step, "val", r["dataset"], r["task"], k, float(v))
        if final:
            self.log(format_table(rows, title=f"evaluation at step {step} (val splits)"))
        return rows

    def train_step(self, step: int, batches: list):
        """One optimizer step over len(batches) accumulated micro-batches -> (loss, [(dataset, loss)], grad norm)."""
        t = self.cfg.train
        self.optimizer.zero_grad(set_to_none=True)
        step_loss, tasks = 0.0, []
        for micro, batch in enumerate(batches):
            torch.manual_seed(step_seed(self.cfg.run["seed"], step, micro, self.dist.rank))
            sync = micro == len(batches) - 1 or not self.dist.enabled
            with (contextlib.nullcontext() if sync else self.ddp.no_sync()):
                loss, _, _ = self.forward_loss(self.ddp, batch, self.data.train)
                (loss / len(batches)).backward()
            value = float(loss.detach())
            step_loss += value / len(batches)
            tasks.append((batch["dataset"], value))
        gnorm = None
        if t["grad_clip"]:
            gnorm = torch.nn.utils.clip_grad_norm_([p for p in self.model.parameters() if p.grad is not None],
                                                   t["grad_clip"])
        self.optimizer.step()
        self.scheduler.step()
        return step_loss, tasks, gnorm

    # -- the loop -----------------------------------------------------------------------------------
    def run(self, stop_at: int | None = None) -> dict:
        """Train to train.steps (or stop_at: a test hook that simulates an interruption)."""
        cfg, t = self.cfg, self.cfg.train
        self.t0 = time.time()
        self._open_logs()
        if self.start_step >= self.total_steps:
            self.log(f"{self.run_dir}: already trained to step {self.start_step}")
            return {"steps": self.start_step, "stopped_early": False, "losses": []}
        dataset = BatchDataset(self.data.train)
        loader = make_loader(dataset, self.sampler, cfg.data["workers"], cfg.data["prefetch"],
                             pin_memory=self.device.type == "cuda")
        it = iter(loader)
        end = self.total_steps if stop_at is None else min(stop_at, self.total_steps)
        accum = t["grad_accum"]
        bar = tqdm(total=self.total_steps, initial=self.start_step, desc=f"t3 {t['phase']}", unit="step",
                   disable=self.quiet, dynamic_ncols=True, file=sys.stderr)
        losses, ema, n_img, t_rate = [], None, 0, time.time()
        step = self.start_step
        sampler_state = self.sampler.state()
        stopped_early = False
        self.model.train()
        try:
            while step < end:
                if t["time_limit_min"] and time.time() - self.t0 > 60 * t["time_limit_min"]:
                    self.log(f"train.time_limit_min={t['time_limit_min']} reached at step {step}: stopping")
                    stopped_early = True
                    break
                if self.frozen_parts and self.is_frozen_now() and t["unfreeze_at"] is not None and step >= t["unfreeze_at"]:
                    self._set_frozen(False)
                    self.ddp = self._wrap()
                    self.log(f"step {step}: unfroze {self.frozen_parts}")
                batches = [self._take(it) for _ in range(accum)]
                step_loss, tasks, gnorm = self.train_step(step, batches)
                n_img += sum(len(b["images"]) * (2 if "images2" in b else 1) for b in batches)
                sampler_state = batches[-1]["state"]
                step += 1
                losses.append(step_loss)
                ema = step_loss if ema is None else 0.9 * ema + 0.1 * step_loss
                bar.update(1)
                if step % t["log_every"] == 0 or step == end:
                    rate = n_img / max(1e-9, time.time() - t_rate)
                    bar.set_postfix(loss=f"{ema:.4f}", img_s=f"{rate:.1f}")
                    self.record(step, "train", "", "", "loss", step_loss)
                    self.record(step, "train", "", "", "lr", self.optimizer.param_groups[0]["lr"])
                    self.record(step, "train", "", "", "img_per_s", rate)
                    if gnorm is not None:
                        self.record(step, "train", "", "", "grad_norm", float(gnorm))
                    for d, l in tasks:
                        self.record(step, "train", cfg.datasets[d].name, cfg.datasets[d].task, "loss", l)
                    n_img, t_rate = 0, time.time()
                if t["checkpoint_every"] and step % t["checkpoint_every"] == 0 and step < self.total_steps:
                    self.save(step, sampler_state)
                if t["eval_every"] and step % t["eval_every"] == 0 and step < self.total_steps:
                    self.evaluate(step)
                    self.model.train()
                    self.dist.barrier()
        finally:
            bar.close()
            del it
        finished = step >= self.total_steps
        if step > self.start_step or finished:
            self.save(step, sampler_state, final=finished)
        rows = self.evaluate(step, final=True) if (finished or stopped_early) else None
        summary = {"steps": step, "finished": finished, "stopped_early": stopped_early, "losses": losses,
                   "corrupt_images": list(self.corrupt), "eval": rows,
                   "checkpoint": str(self.run_dir / ("final" if finished else f"checkpoints/step_{step:07d}")),
                   "seconds": time.time() - self.t0}
        if self.dist.main:
            if self.corrupt:
                self.log(f"skipped {len(self.corrupt)} corrupt image(s) (each replaced by another sample); first: "
                         f"{self.corrupt[0]}")
            if rows is not None:
                (self.run_dir / "eval.json").write_text(json.dumps(rows, indent=1))
            if finished and t.get("export_original"):
                ckpt.export_original(self.model, self.run_dir / "final_original")
                self.log(f"exported the original component layout to {self.run_dir / 'final_original'}")
            if self.tb is not None:
                self.tb.close()
                self._csv_file.close()
        self.dist.barrier()
        return summary


def train(cfg: Config, resume: bool = False, stop_at: int | None = None, quiet: bool = False) -> dict:
    return Trainer(cfg, resume=resume, quiet=quiet).run(stop_at=stop_at)
