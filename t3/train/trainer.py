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
import os
import shutil
import sys
import time

import cv2
import numpy as np
import torch
import yaml
from tacsim.progress import tqdm

from tacsim.errors import UserError
from tacsim.io import output_path
from tacsim.t3 import checkpoint as ckpt
from tacsim.t3.data import tasks
from tacsim.t3.data.batches import BatchDataset, make_loader
from tacsim.t3.config import Config
from tacsim.t3.train.cpu import keep_freed_memory, resolve_precision
from tacsim.t3.train.loop import (Dist, ckpt_step, default_threads, init_architecture, latest_checkpoint, lr_lambda,
                                  metric_rows_until, param_groups, step_seed)
from tacsim.t3.model import build_t3, check_decoder_spec
from tacsim.t3.train.plots import loss_curve
from tacsim.t3.data.setup import DataSetup
from tacsim.t3.data.sampler import MixtureSampler, mixture_weights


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
            keep_freed_memory()   # no page faults on each step's large activations (t3/train/cpu.py)
        self.run_dir = cfg.out_dir
        self.precision = resolve_precision(t["precision"], self.device.type)
        if self.precision != t["precision"]:
            self.log("note: this CPU has no native bf16 (AVX512-BF16/AMX): training in fp32 (emulated bf16 is "
                     "~80x slower)")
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
            self._check_resumed_decoders(path)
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
                                      pair=[e.split.is_pair for e in self.data.train], state=sampler_state,
                                      pairing=[ds.pairing for ds in cfg.datasets],
                                      groups=[e.split.groups for e in self.data.train])
        self.weights = weights
        self.tb = self.csv = None

    # -- helpers ----------------------------------------------------------------------------------
    def log(self, msg: str):
        if not self.quiet:
            tqdm.write(msg, file=sys.stderr)

    def _check_resumed_decoders(self, path):
        """A resumed model is the checkpoint's: refuse a config whose decoders it was not trained with (e.g. a
        recipe that changed since the run started), rather than train on silently without the change."""
        cfg = self.cfg
        wanted = {**cfg.decoders, **{ds.task: ds.decoder for ds in cfg.datasets}}
        for task, spec in wanted.items():
            had, asked = self.model.decoder_specs.get(task), check_decoder_spec(task, spec)
            if had is not None and asked != had:
                raise UserError(f"--resume: {path} was trained with decoder {task!r} = {had}, the config asks "
                                f"{asked}; resume with the config it started with, or start a new run (another "
                                f"run.out_dir, or remove {self.run_dir})")

    def _check_run_dir(self, resume: bool):
        output_path(self.run_dir, "run.out_dir", kind="dir")   # a link there is refused, never written through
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
            enc0, dec0 = init_architecture(m["init"])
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
        if self.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def forward_loss(self, module, batch):
        ds = self.cfg.datasets[batch["dataset"]]
        loss, out, x, _ = tasks.forward_loss(module, batch, ds, self.data.image_norm[ds.name], self.device,
                                             self.cfg.train["mask_ratio"], self._autocast())
        return loss, out, x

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
                "sampler": sampler_state, "world_size": self.dist.world,
                "unfrozen": bool(self.frozen_parts) and not self.is_frozen_now(),
                "corrupt": self.corrupt}

    def is_frozen_now(self) -> bool:
        return getattr(self, "is_frozen", False)

    def save(self, step: int, sampler_state: dict, final: bool = False):
        if not self.dist.main:
            return
        if self.csv is not None:  # the metrics reach the disk with each checkpoint (a kill -9 keeps them)
            self._csv_file.flush()
            os.fsync(self._csv_file.fileno())
        path = self.run_dir / ("final" if final else f"checkpoints/step_{step:07d}")
        ckpt.save_checkpoint(path, self.model, self.meta(step), self.train_state(step, sampler_state))
        keep = self.cfg.train["keep_checkpoints"]
        old = sorted((p for p in (self.run_dir / "checkpoints").glob("step_*") if p.is_dir()), key=ckpt_step)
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
        metrics = self.run_dir / "metrics.csv"
        header = ["step", "time_s", "split", "dataset", "task", "metric", "value"]
        # A resumed run continues from its checkpoint's step: rows written after it (by the killed run) go, and a
        # file left empty or headerless by a kill gets its header back.
        kept = metric_rows_until(metrics, self.start_step) if self.start_step else []
        with open(metrics, "w", newline="") as f:
            w = csv.writer(f)
            w.writerows([header] + kept)
        self._csv_file = open(metrics, "a", newline="")
        self.csv = csv.writer(self._csv_file)

    def record(self, step: int, split: str, dataset: str, task: str, metric: str, value: float):
        if self.csv is None:
            return
        self.csv.writerow([step, round(time.time() - self.t0, 3), split, dataset, task, metric, f"{value:.6g}"])
        tag = f"{split}/{metric}" if not dataset else f"{split}/{dataset}/{metric}"
        self.tb.add_scalar(tag, value, step)

    # -- evaluation ---------------------------------------------------------------------------------
    def evaluate(self, step: int, final: bool = False):
        from tacsim.t3.train.evaluate import evaluate, format_table, not_learnt

        if not self.dist.main:
            return None
        rows = evaluate(self.model, self.cfg, self.data, self.device, precision=self.precision,
                        max_batches=self.cfg.train["eval_batches"],
                        recon_dir=self.run_dir / "recon", recon_tag=f"step_{step:07d}",
                        recon_images=self.cfg.train["recon_images"], log=self.log)
        for r in rows:
            for k, v in r.items():
                if isinstance(v, (int, float)) and k not in ("n",):
                    self.record(step, "val", r["dataset"], r["task"], k, float(v))
        if final:
            self.log(format_table(rows, title=f"evaluation at step {step} (val splits)"))
            idle = not_learnt(rows, self.model.decoder_specs)
            if idle:   # multi-task runs: a task that learnt nothing must not hide in the average
                self.log("warning: no better than the baseline at the end (val): " + "; ".join(idle))
        self._log_images(step)
        return rows

    def _log_images(self, step: int, n: int = 4):
        """TensorBoard images: this step's MAE grids (original | masked | reconstruction) and attention-rollout
        panels (image | encoder | encoder+trunk) of the first n val images of each dataset."""
        if self.tb is None:
            return
        from tacsim.t3.train.attention import attention_panels
        from tacsim.t3.data.augment import to_model_input

        for png in sorted((self.run_dir / "recon").glob(f"step_{step:07d}_*.png")):
            img = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB)
            self.tb.add_image(f"recon/{png.stem[len(f'step_{step:07d}_'):]}", img, step, dataformats="HWC")
        done = set()
        was_training = self.model.training
        self.model.eval()
        for ds, entry in zip(self.cfg.datasets, self.data.val):
            if entry is None or ds.name in done:
                continue
            done.add(ds.name)
            rng = np.random.default_rng(0)
            views = [entry.load(i, rng) for i in range(min(n, entry.split.n))]   # val entries: evaluation geometry
            views = [v for v in views if v is not None]
            if not views:
                continue
            norm = self.data.image_norm[ds.name]
            x = to_model_input(torch.from_numpy(np.stack(views)).permute(0, 3, 1, 2), None, norm["mean"], norm["std"],
                               self.device)
            panels = attention_panels(self.model, x, ds.encoder, norm["mean"], norm["std"])
            self.tb.add_image(f"attention/{ds.name}", np.concatenate(list(panels), axis=0), step, dataformats="HWC")
        self.model.train(was_training)

    def train_step(self, step: int, batches: list):
        """One optimizer step over len(batches) accumulated micro-batches -> (loss, [(dataset, loss)], grad norm)."""
        t = self.cfg.train
        self.optimizer.zero_grad(set_to_none=True)
        step_loss, tasks = 0.0, []
        for micro, batch in enumerate(batches):
            torch.manual_seed(step_seed(self.cfg.run["seed"], step, micro, self.dist.rank))
            sync = micro == len(batches) - 1 or not self.dist.enabled
            with (contextlib.nullcontext() if sync else self.ddp.no_sync()):
                loss, _, _ = self.forward_loss(self.ddp, batch)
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
        if self.start_step >= self.total_steps:  # said even under --quiet: the exit status alone would puzzle
            print(f"{self.run_dir}: already trained to step {self.start_step} of {self.total_steps}; nothing to do",
                  file=sys.stderr)
            return {"steps": self.start_step, "finished": True, "stopped_early": False, "losses": [],
                    "checkpoint": str(self.run_dir / "final")}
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
                n_img += sum(len(b["images"]) for b in batches)   # images through the model (pose: distinct ones)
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
            if self.tb is not None:
                self._csv_file.flush()
                loss_curve(self.run_dir / "metrics.csv", self.run_dir / "loss_curve.png",
                           f"{self.cfg.run['name']} ({t['phase']})")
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
