"""`make experiments`: the T3 paper's experiments (section 5) on tacsim data, end to end, into experiments/REPORT.md.

    python experiments/run.py [--scale quick|default|gpu] [--out DIR]      (QUICK=1 in the environment = quick)

1. data: `tacsim generate` for the gantry sensors of plan.yaml (incl. a dome and a finger), the zero-shot sensor,
   and Franka data of one sensor (each dataset is generated once; a rerun reuses it);
2. pre-training I (MAE over every pre-training dataset) and II (multi-task from I), with `t3 pretrain`;
3. fine-tuning with `t3 finetune` on the held-out sensor-task pairs from scratch, from I and from II, for every
   seed; label-count curves; the masking sweep (MAE at each ratio, then the same fine-tune); tiny vs small;
4. zero-shot transfer with `t3 eval` (the left-out sensor through a pre-trained encoder, model.sensor_map)
   against the dataset mean and few-shot fine-tuning; attention maps with `t3 attention`;
5. experiments/REPORT.md with the tables and PNG plots (experiments/figures/); the quick and GPU scales write
   REPORT_quick.md / REPORT_gpu.md (figures in REPORT_quick_figures/, REPORT_gpu_figures/).
Every run's config is written to OUT/configs/<run>.yaml (rerun one by hand with `t3 finetune --config ...`);
a run whose eval.json exists is not run again and one stopped midway resumes from its newest checkpoint, so an
interrupted `make experiments` continues where it stopped.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tarfile
import time
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from report import write_report  # noqa: E402
CLS, POSE = "top1", "rmse_mm"


def train_args(command: str, config: Path, run_dir: Path) -> list:
    """The `t3 pretrain|finetune` arguments of one run: with --resume where a stopped run left a checkpoint (the
    trainer refuses to start over one, so without it an interrupted `make experiments` failed at that run)."""
    from tacsim.t3.train.loop import latest_checkpoint

    resume = run_dir.is_dir() and latest_checkpoint(run_dir) is not None
    return [command, "--config", str(config), "--quiet"] + (["--resume"] if resume else [])


def say(msg: str):
    print(msg, file=sys.stderr, flush=True)


class Experiments:
    def __init__(self, plan: dict, scale: str, out: Path, report: Path):
        self.plan, self.scale, self.s = plan, scale, plan["scales"][scale]
        self.out, self.report_path = out, report
        self.data = out / "data"
        self.figures = report.parent / ("figures" if report.name == "REPORT.md" else f"{report.stem}_figures")
        self.timings: dict[str, float] = {}
        self.results: dict[str, dict] = {}

    # -- data ------------------------------------------------------------------------------------------------
    def generate(self):
        from tacsim.cli import main as tacsim_main

        d, s = self.plan["data"], self.s
        jobs = [(f"cnc_{name}", ["--sensor", name, "--probes", "6", "-n", str(s["gantry_frames"])])
                for name in [*d["gantry"], d["zero_shot"]]]
        fr = d["franka"]
        jobs.append((f"franka_{fr['sensor']}", ["--sensor", fr["sensor"], "--protocol", "franka", "--tools",
                                                 *fr["tools"], "-n", str(s["franka_frames"])]))
        for name, argv in jobs:
            done = self.data / f".{name}.done"
            if done.exists():
                continue
            t0 = time.time()
            say(f"== generate {name}")
            argv = ["generate", *argv, "--out", str(self.data), "--seed", "0", "--workers", "2"]
            if tacsim_main(argv) != 0:
                raise SystemExit(f"tacsim {' '.join(argv)} failed")
            done.write_text(f"{time.time() - t0:.1f}\n")
        self.timings["data"] = sum(float(p.read_text()) for p in self.data.glob(".*.done"))

    # -- configs and runs ------------------------------------------------------------------------------------
    def config(self, name: str, datasets: list, phase: str, steps: int, seed: int = 0, init: str | None = None,
               size: str | None = None, mask_ratio: float = 0.8, sensor_map: dict | None = None,
               init_parts: list | None = None, background: str | None = None) -> Path:
        s = self.s
        raw = {"run": {"name": name, "out_dir": str(self.out / "runs" / name), "seed": seed},
               "model": {"size": size or s["size"], "img_size": s["img_size"], "init": init,
                         "sensor_map": sensor_map or {}},
               # every tacsim frame is the same illumination pattern plus a print that moves pixels by ~0.1 std:
               # with the median frame subtracted the ViT leaves chance on cls_cnc (experiments/REPORT.md)
               "data": {"root": str(self.data), "datasets": datasets, "batch_size": s["batch_size"],
                        "workers": s["workers"], "background": background or s["background"]},
               # every probe print stays in view (no crops; pose never has them) and colour is kept: tacsim's
               # images code the surface normal in colour, and the paper's hue jitter (0.3) scrambles it (the
               # demo's pose head stayed at the baseline with it; measured)
               "augment": {"random_crop": False, "flips": False, "jitter": None},
               "train": {"phase": phase, "steps": steps, "lr": s["lr"], "warmup_steps": max(1, steps // 10),
                         "weight_decay": 0.05, "mask_ratio": mask_ratio, "checkpoint_every": 0, "eval_every": 0,
                         "eval_batches": None, "log_every": 5, "precision": "bf16", "recon_images": 8}}
        if init_parts:
            raw["model"]["init_parts"] = init_parts
        if phase == "mae":   # the plan's phase I objective (t3/model.py mae_loss, MAE_MASKINGS)
            raw["model"]["decoders"] = {"mae_recon_single": {
                "type": "mae", "loss": self.plan.get("mae_loss", "paper"),
                "masking": self.plan.get("mae_masking", "random"), "locate": self.plan.get("mae_locate", 0)}}
        path = self.out / "configs" / f"{name}.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
        return path

    def run(self, command: str, name: str, config: Path) -> list:
        """`t3 pretrain|finetune --config` (skipped when the run has finished before) -> its eval rows."""
        from tacsim.t3.cli import main as t3_main

        run_dir = self.out / "runs" / name
        if not (run_dir / "eval.json").exists():
            t0 = time.time()
            say(f"== t3 {command} {name}")
            if t3_main(train_args(command, config, run_dir)) != 0:
                raise SystemExit(f"t3 {command} --config {config} failed")
            (run_dir / "wall_s.txt").write_text(f"{time.time() - t0:.1f}\n")
        rows = json.loads((run_dir / "eval.json").read_text())
        self.results[name] = {"rows": rows, "wall_s": float((run_dir / "wall_s.txt").read_text())}
        return rows

    def evaluate(self, name: str, config: Path, checkpoint: Path) -> list:
        """`t3 eval --config --checkpoint --json` -> rows (cached in OUT/evals/<name>.json)."""
        from tacsim.t3.cli import main as t3_main

        cache = self.out / "evals" / f"{name}.json"
        if not cache.exists():
            say(f"== t3 eval {name}")
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                rc = t3_main(["eval", "--config", str(config), "--checkpoint", str(checkpoint), "--json"])
            if rc != 0:
                raise SystemExit(f"t3 eval --config {config} failed")
            cache.parent.mkdir(parents=True, exist_ok=True)
            cache.write_text(json.dumps(json.loads(buf.getvalue())["results"], indent=1))
        return json.loads(cache.read_text())

    def final(self, name: str) -> str:
        return str(self.out / "runs" / name / "final")

    @staticmethod
    def dataset(pair: dict, **extra) -> dict:
        d = {"folder": pair["folder"], "sensor": pair["sensor"], "task": pair["task"]}
        if pair.get("pair_within"):
            d["pair_within"] = pair["pair_within"]
        return {**d, **extra}

    # -- the experiments -------------------------------------------------------------------------------------
    def pretraining(self, size: str | None = None, mask_ratio: float = 0.8, steps: int | None = None
                    ) -> tuple[str, str | None]:
        """Phase I (MAE) over every pre-training dataset, and phase II (multi-task) from it (only for the main
        size, ratio and steps). -> (names of the two runs; None when II is not run)."""
        d, s = self.plan["data"], self.s
        size = size or s["size"]
        main = steps is None or steps == s["mae_steps"]
        steps = steps or s["mae_steps"]
        tag = f"{size}_m{int(round(mask_ratio * 100))}" + ("" if main else f"_{steps}steps")
        mae = [{"folder": f"cnc_{g}", "sensor": g} for g in d["gantry"]]
        mae.append({"folder": f"*_{d['franka']['sensor'].capitalize()}_{d['franka']['sensor'].capitalize()}_*",
                    "sensor": d["franka"]["sensor"]})
        p1 = f"mae_{tag}"
        self.run("pretrain", p1, self.config(p1, mae, "mae", steps, size=size, mask_ratio=mask_ratio))
        if size != s["size"] or mask_ratio != 0.8 or not main:
            return p1, None
        p2 = f"multitask_{tag}"
        mt = [self.dataset(p) for p in self.plan["multitask"]]
        self.run("pretrain", p2, self.config(p2, mt, "multitask", s["multitask_steps"], init=self.final(p1)))
        return p1, p2

    def finetune(self, name: str, pair: dict, seed: int, init: str | None, size: str | None = None,
                 limit: int | None = None, sensor_map: dict | None = None, background: str | None = None) -> dict:
        extra = {"train_limit": limit} if limit else {}
        cfg = self.config(name, [self.dataset(pair, **extra)], "finetune", self.s["finetune_steps"], seed=seed,
                          init=init, size=size, sensor_map=sensor_map,
                          init_parts=["encoders", "trunk", "decoders"] if init else None, background=background)
        return self.run("finetune", name, cfg)[0]

    def main_arms(self, p1: str, p2: str):
        """scratch vs MAE vs MAE+multi-task on every held-out pair and seed."""
        table = {}
        for pair in self.plan["held_out"]:
            for arm, init in (("scratch", None), ("mae", self.final(p1)), ("mae_mt", self.final(p2))):
                table[(pair["name"], arm)] = [self.finetune(f"ft_{pair['name']}_{arm}_s{seed}", pair, seed, init)
                                              for seed in self.s["seeds"]]
        return table

    def label_curve(self, p2: str):
        pair = self.plan["held_out"][0]
        curve = {}
        for n in self.s["label_counts"]:
            for arm, init in (("scratch", None), ("mae_mt", self.final(p2))):
                curve[(arm, n)] = [self.finetune(f"lc_{pair['name']}_{arm}_n{n}_s{seed}", pair, seed, init, limit=n)
                                   for seed in self.s["seeds"][:self.s["side_seeds"]]]
        return curve

    def mask_sweep(self):
        pair = self.plan["held_out"][0]
        sweep = {}
        steps = self.s["sweep_mae_steps"]
        for r in self.s["mask_sweep"]:
            p1, _ = self.pretraining(mask_ratio=r, steps=steps)
            # at the main ratio and steps these are the main arms' runs
            same = r == 0.8 and steps == self.s["mae_steps"]
            names = [f"ft_{pair['name']}_mae_s{seed}" if same else f"ms_{pair['name']}_{p1}_s{seed}"
                     for seed in self.s["seeds"][:self.s["side_seeds"]]]
            sweep[r] = [self.finetune(n, pair, seed, self.final(p1)) for n, seed in zip(names, self.s["seeds"][:self.s["side_seeds"]])]
        return sweep

    def sizes(self, p1: str):
        pair = self.plan["held_out"][0]
        other = "small" if self.s["size"] == "tiny" else "tiny"
        q1 = self.pretraining(size=other)[0] if self.s["size_pretrained"] else None
        out = {}
        for size, mae in ((self.s["size"], p1), (other, q1)):
            for arm, init in (("scratch", None), ("mae", mae and self.final(mae))):
                if init is None and arm == "mae":
                    continue
                seeds = self.s["seeds"][:1]
                names = [f"ft_{pair['name']}_{arm}_s{seed}" if size == self.s["size"] else
                         f"sz_{pair['name']}_{size}_{arm}_s{seed}" for seed in seeds]
                out[(size, arm)] = [self.finetune(n, pair, seed, init, size=size) for n, seed in zip(names, seeds)]
        return out

    def resolution(self):
        """Is the probe classifier learnable at this input size? cls_cnc from scratch at each probe size."""
        pair = self.plan["held_out"][0]
        out = {}
        main = self.s["img_size"]
        for img in self.s["resolution_probe"]:
            name = f"ft_{pair['name']}_scratch_s0" if img == main else f"res_{pair['name']}_{img}px"
            self.s["img_size"] = img
            try:
                out[img] = [self.finetune(name, pair, 0, None)]
            finally:
                self.s["img_size"] = main
        return out

    def background(self):
        """cls_cnc from scratch with and without the background frame subtracted (the main arm's seed-0 run is
        the one with it). -> {mode: (run name, eval rows)}."""
        pair, mode = self.plan["held_out"][0], self.s["background"]
        if mode == "none":
            return {}
        runs = {mode: f"ft_{pair['name']}_scratch_s0", "none": f"bg_{pair['name']}_none_s0"}
        return {m: (run, [self.finetune(run, pair, 0, None, background=m)]) for m, run in runs.items()}

    def zero_shot(self, p2: str):
        d = self.plan["data"]
        z, enc = d["zero_shot"], d["zero_shot_encoder"]
        pairs = [{"name": f"pose3_{z}", "folder": f"cnc_{z}", "sensor": z, "task": "pose_estimation_3d",
                  "pair_within": "obj_idx"},
                 {"name": f"cls_{z}", "folder": f"cnc_{z}", "sensor": z, "task": "cls_cnc"}]
        out = {}
        for pair in pairs:
            cfg = self.config(f"zs_{pair['name']}", [self.dataset(pair)], "finetune", self.s["finetune_steps"],
                              sensor_map={z: enc})   # only evaluated: the steps are never run
            out[(pair["name"], "zero-shot")] = self.evaluate(f"zs_{pair['name']}", cfg, Path(self.final(p2)))
            for arm, init, smap in (("few-shot", self.final(p2), {z: enc}), ("scratch", None, None)):
                out[(pair["name"], arm)] = [self.finetune(f"fs_{pair['name']}_{arm}_s{seed}", pair, seed, init,
                                                          limit=self.s["few_shot"], sensor_map=smap)
                                            for seed in self.s["seeds"][:self.s["side_seeds"]]]
        return out

    def attention(self, p2: str):
        """`t3 attention` on two val images of two sensors with the multi-task checkpoint."""
        from tacsim.t3.cli import main as t3_main

        shown = []
        for sensor in self.plan["data"]["gantry"][1:3]:
            img_dir = self.out / "attention_inputs" / sensor
            img_dir.mkdir(parents=True, exist_ok=True)
            shard = sorted((self.data / f"cnc_{sensor}" / "val").glob("data-*.tar"))[0]
            with tarfile.open(shard) as tf:
                jpgs = [m for m in tf if m.name.endswith(".jpg")][:2]
                for m in jpgs:
                    (img_dir / m.name).write_bytes(tf.extractfile(m).read())
            out = self.figures / f"attention_{sensor}"
            argv = ["attention", "--checkpoint", self.final(p2), "--sensor", sensor, str(img_dir), "--out", str(out)]
            if self.s["background"] != "none":
                argv += ["--background", str(self.data / f"cnc_{sensor}" / "background.png")]
            if t3_main(argv) != 0:
                raise SystemExit("t3 attention failed")
            shown += sorted(out.glob("*.png"))
        return shown

    # -- all of it -------------------------------------------------------------------------------------------
    def all(self):
        t0 = time.time()
        self.generate()
        parts = {}
        t = time.time()
        p1, p2 = self.pretraining()
        self.timings["pre-training I + II"] = time.time() - t
        self.timings["total"] = time.time() - t0
        # the floors' experiments first (main arms, zero-shot), the sweeps that cost most last: a run stopped
        # early still leaves the tables that matter most
        for key, fn in (("main", lambda: self.main_arms(p1, p2)), ("zero_shot", lambda: self.zero_shot(p2)),
                        ("attention", lambda: self.attention(p2)), ("labels", lambda: self.label_curve(p2)),
                        ("background", self.background), ("resolution", self.resolution),
                        ("mask", self.mask_sweep), ("sizes", lambda: self.sizes(p1) if self.s["small"] else {})):
            t = time.time()
            parts[key] = fn()
            self.timings[key] = time.time() - t
            self.timings["total"] = time.time() - t0
            write_report(self, parts)         # after every part: an interrupted run still leaves its tables
        say(f"wrote {self.report_path} ({self.timings['total'] / 60:.1f} min)")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", choices=["quick", "default", "gpu"],
                   default="quick" if os.environ.get("QUICK", "0") not in ("", "0") else "default")
    p.add_argument("--plan", default=str(HERE / "plan.yaml"))
    p.add_argument("--out", default=None, help="working folder (default: out/experiments/<scale>)")
    p.add_argument("--report", default=None, help="default: experiments/REPORT.md for the default scale, "
                                                  "experiments/REPORT_<scale>.md for the others")
    args = p.parse_args(argv)
    plan = yaml.safe_load(Path(args.plan).read_text())
    out = Path(args.out or f"out/experiments/{args.scale}")
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("TACSIM_CACHE", str(out / "cache"))
    # before torch loads: spinning OpenMP threads starve the loader worker on 2 cores (bench_t3_train)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # a quick or GPU pass never overwrites the committed default report and its figures
    report = Path(args.report or HERE / ("REPORT.md" if args.scale == "default" else f"REPORT_{args.scale}.md"))
    Experiments(plan, args.scale, out, report).all()
    return 0


if __name__ == "__main__":
    sys.exit(main())
