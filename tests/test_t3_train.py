"""T3 trainer: the three phases end to end, resume, export/import, eval CLI, bad data during training."""
import copy
import csv
import json
import time

import numpy as np
import pytest
import torch
import yaml

from t3_shards import config, write_dataset
from tacsim.errors import UserError
from tacsim.t3 import checkpoint as ckpt
from tacsim.t3.cli import main as t3_main
from tacsim.t3.config import validate
from tacsim.t3.train import Trainer, train


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("t3data")
    write_dataset(r, "gantry_svelte", "svelte", n_train=48, n_val=24, seed=1)
    write_dataset(r, "gantry_mini", "mini", n_train=48, n_val=24, seed=2)
    return r


SVELTE_MAE = {"folder": "gantry_svelte", "sensor": "svelte"}
MINI_MAE = {"folder": "gantry_mini", "sensor": "mini"}


def test_three_phases_end_to_end(root, tmp_path):
    # phase I: MAE over both sensors
    raw = config(root, tmp_path / "p1", [SVELTE_MAE, MINI_MAE], steps=3, eval_every=0)
    s1 = train(validate(raw), quiet=True)
    assert s1["finished"] and (tmp_path / "p1" / "final" / "model.safetensors").exists()
    assert {r["dataset"] for r in s1["eval"]} == {"gantry_svelte", "gantry_mini"}
    assert len(list((tmp_path / "p1" / "recon").glob("*.png"))) == 2
    assert (tmp_path / "p1" / "metrics.csv").exists() and list((tmp_path / "p1" / "tb").glob("events.*"))
    assert (tmp_path / "p1" / "loss_curve.png").stat().st_size > 1000
    tags = _tb_image_tags(tmp_path / "p1" / "tb")
    assert {"recon/gantry_svelte", "recon/gantry_mini", "attention/gantry_svelte", "attention/gantry_mini"} <= tags

    # phase II: multi-task from I (classification, 3D pose within probe, a force regressor)
    raw = config(root, tmp_path / "p2", [
        {"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"},
        {"folder": "gantry_mini", "sensor": "mini", "task": "pose_estimation_3d", "pair_within": "obj_idx"},
        {"folder": "gantry_mini", "sensor": "mini", "task": "force_reg", "label": "force"}], phase="multitask", steps=4)
    raw["model"]["init"] = str(tmp_path / "p1" / "final")
    raw["model"]["decoders"] = {"force_reg": {"type": "reg", "out": 1}}
    s2 = train(validate(raw), quiet=True)
    model, meta = ckpt.load_checkpoint(tmp_path / "p2" / "final")
    assert set(model.decoders) == {"mae_recon_single", "cls_cnc", "pose_estimation_3d", "force_reg"}
    assert set(meta["targets"]["gantry_mini"]) == {"pose_estimation_3d", "force_reg"}
    rows = {r["task"]: r for r in s2["eval"]}
    assert 0 <= rows["cls_cnc"]["top1"] <= rows["cls_cnc"]["top5"] <= 1
    assert rows["pose_estimation_3d"]["rmse_mm"] > 0 and "baseline_rmse_mm" in rows["pose_estimation_3d"]
    assert rows["force_reg"]["rmse"] > 0

    # fine-tuning one sensor-task from II: trunk+encoder frozen, unfrozen at step 2, non-trunk lr scaled
    raw = config(root, tmp_path / "ft", [{"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="finetune", steps=4, freeze_encoder=True, freeze_trunk=True, unfreeze_at=2,
                 nontrunk_lr_scale=0.5, export_original=True)
    raw["model"]["init"] = str(tmp_path / "p2" / "final")
    trainer = Trainer(validate(raw), quiet=True)
    before = {k: v.clone() for k, v in trainer.model.trunk.state_dict().items()}
    assert not any(p.requires_grad for p in trainer.model.trunk.parameters())
    lrs = {g["name"]: g["lr"] for g in trainer.optimizer.param_groups}
    assert lrs["nontrunk_decay"] == pytest.approx(0.5 * lrs["trunk_decay"])
    trainer.run(stop_at=2)
    frozen_trunk = trainer.model.trunk.state_dict()
    assert all(torch.equal(before[k], frozen_trunk[k]) for k in before)     # frozen for steps 0-1
    s3 = Trainer(validate(raw), resume=True, quiet=True).run()
    assert s3["finished"]
    ft, _ = ckpt.load_checkpoint(tmp_path / "ft" / "final")
    assert set(ft.encoders) == {"svelte"} and set(ft.decoders) == {"cls_cnc"}
    assert not all(torch.equal(before[k], ft.trunk.state_dict()[k]) for k in before)   # trained after unfreeze
    # the original component layout written at the end loads strictly
    imported, report = ckpt.import_original(tmp_path / "ft" / "final_original", "tiny", img_size=32)
    assert report["missing"] == [] and report["unexpected"] == []
    for k, v in ft.state_dict().items():
        assert torch.equal(v, imported.state_dict()[k])


def test_loss_falls_on_a_learnable_task(root, tmp_path):
    raw = config(root, tmp_path / "cls", [{"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="finetune", steps=30, lr=1e-3, warmup_steps=3)
    raw["augment"] = {"jitter": None, "random_crop": False, "flips": False}
    raw["data"]["batch_size"] = 12
    s = train(validate(raw), quiet=True)
    first, last = np.mean(s["losses"][:4]), np.mean(s["losses"][-4:])
    assert last < 0.8 * first, (first, last)


def test_resume_continues_the_same_trajectory(root, tmp_path):
    datasets = [{"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"},
                {"folder": "gantry_mini", "sensor": "mini", "task": "pose_estimation_3d"}]
    full = config(root, tmp_path / "full", datasets, phase="multitask", steps=4)
    part = copy.deepcopy(full)
    part["run"]["out_dir"] = str(tmp_path / "part")
    a = train(validate(full), quiet=True)
    b1 = Trainer(validate(part), quiet=True).run(stop_at=2)
    assert not b1["finished"] and (tmp_path / "part" / "checkpoints" / "step_0000002").exists()
    b2 = train(validate(part), resume=True, quiet=True)
    assert b2["finished"]
    assert np.allclose(a["losses"], b1["losses"] + b2["losses"], rtol=1e-4, atol=1e-6)
    ma, _ = ckpt.load_checkpoint(tmp_path / "full" / "final")
    mb, _ = ckpt.load_checkpoint(tmp_path / "part" / "final")
    for k, v in ma.state_dict().items():
        assert torch.allclose(v, mb.state_dict()[k], atol=1e-5), k
    with pytest.raises(UserError, match="already holds a run"):
        Trainer(validate(full), quiet=True)
    fresh = copy.deepcopy(full)
    fresh["run"]["out_dir"] = str(tmp_path / "nothing")
    with pytest.raises(UserError, match="--resume: no checkpoint"):
        Trainer(validate(fresh), resume=True, quiet=True)


def test_bad_data_during_training(tmp_path):
    write_dataset(tmp_path, "cnc_corrupt", n_train=16, n_val=4, corrupt_keys={"train00002", "train00005"})
    write_dataset(tmp_path, "cnc_nolabel", n_train=16, n_val=4, drop_key="obj_idx", drop_at={3})
    raw = config(tmp_path, tmp_path / "c", [{"folder": "cnc_corrupt", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="finetune", steps=4)
    s = train(validate(raw), quiet=True)
    assert s["finished"] and len(s["corrupt_images"]) >= 2
    assert {w.rsplit(":", 1)[1] for w in s["corrupt_images"]} == {"train00002", "train00005"}
    raw = config(tmp_path, tmp_path / "l", [{"folder": "cnc_nolabel", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="finetune", steps=8)
    with pytest.raises(UserError, match=r"dataset cnc_nolabel: label key 'obj_idx' missing in .*train00003"):
        train(validate(raw), quiet=True)


def test_python_dash_m_runs_the_t3_command(monkeypatch, capsys):
    """`python -m tacsim.t3.cli` (what the benches run in subprocesses) is the `t3` command."""
    import runpy

    monkeypatch.setattr("sys.argv", ["t3", "--version"])
    with pytest.raises(SystemExit) as e:
        runpy.run_module("tacsim.t3.cli", run_name="__main__")
    assert e.value.code == 0 and capsys.readouterr().out.startswith("t3 (tacsim)")


def test_cli_pretrain_eval_json_and_config_errors(root, tmp_path, capsys):
    raw = config(root, tmp_path / "cli", [{"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"},
                                          {"folder": "gantry_mini", "sensor": "mini", "task": "cls_cnc"}],
                 phase="multitask", steps=2)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(raw))
    assert t3_main(["pretrain", "--config", str(path), "--quiet"]) == 0
    capsys.readouterr()
    # zero-shot: the svelte data through the mini encoder of the checkpoint
    zs = copy.deepcopy(raw)
    zs["model"]["sensor_map"] = {"svelte": "mini"}
    zpath = tmp_path / "z.yaml"
    zpath.write_text(yaml.safe_dump(zs))
    assert t3_main(["eval", "--config", str(zpath), "--checkpoint", str(tmp_path / "cli" / "final"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [(r["dataset"], r["encoder"]) for r in out["results"]] == [("gantry_svelte", "mini"), ("gantry_mini", "mini")]
    assert all(0 <= r["top1"] <= 1 and r["n"] == 24 for r in out["results"])
    # metrics.csv has train and val rows
    rows = list(csv.DictReader(open(tmp_path / "cli" / "metrics.csv")))
    assert {"train", "val"} <= {r["split"] for r in rows}
    # a bad config fails before training with exit code 2 and one line naming the key
    raw["train"]["lr"] = "fast"
    path.write_text(yaml.safe_dump(raw))
    assert t3_main(["pretrain", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "field 'train.lr': 'fast' has the wrong type; allowed: a number" in err and "\n" not in err
    assert t3_main(["finetune", "--config", str(zpath)]) == 2
    assert "is run by `t3 pretrain`" in capsys.readouterr().err


def _split_labels(folder, split="train"):
    """Every sample's json of one split, read straight from the tars (independent of the t3 reader)."""
    import tarfile

    out = []
    for shard in sorted((folder / split).glob("data-*.tar")):
        with tarfile.open(shard) as tf:
            out += [json.loads(tf.extractfile(m).read()) for m in tf if m.name.endswith(".json")]
    return out


def test_target_norm_is_per_dataset_and_task(root, tmp_path):
    """One dataset feeding two tasks: each task keeps its own target mean/std (training, checkpoint, eval)."""
    from tacsim.t3.cli.eval import evaluate_checkpoint

    raw = config(root, tmp_path / "two", [
        {"folder": "gantry_mini", "sensor": "mini", "task": "force_reg", "label": "force"},
        {"folder": "gantry_mini", "sensor": "mini", "task": "pose_estimation_3d", "pair_within": "obj_idx"}],
        phase="multitask", steps=2, eval_batches=None)
    raw["model"]["decoders"] = {"force_reg": {"type": "reg", "out": 1}}
    s = train(validate(raw), quiet=True)
    force_tr = np.array([m["force_N"] for m in _split_labels(root / "gantry_mini")])
    force_va = np.array([m["force_N"] for m in _split_labels(root / "gantry_mini", "val")])
    # evaluation de-normalises each task with its own entry: the mean predictor's error is exactly this
    expect = np.sqrt(np.mean((force_va - force_tr.mean()) ** 2))
    rows = {r["task"]: r for r in s["eval"]}
    assert rows["force_reg"]["n"] == 24
    assert rows["force_reg"]["baseline_rmse"] == pytest.approx(expect, rel=1e-5)
    assert rows["force_reg"]["unit"] == "N"
    _, meta = ckpt.load_checkpoint(tmp_path / "two" / "final")
    stored = meta["targets"]["gantry_mini"]
    assert stored["force_reg"]["mean"] == pytest.approx([force_tr.mean()], abs=1e-9)
    assert stored["force_reg"]["std"] == pytest.approx([force_tr.std()], abs=1e-9)
    assert len(stored["pose_estimation_3d"]["mean"]) == 3
    # a dataset the checkpoint never saw: fine-tuning fits its own train split; evaluation alone (zero-shot)
    # borrows the checkpoint's entry of the same task
    from tacsim.t3.data.setup import DataSetup

    other = validate(config(root, tmp_path / "o", [{"folder": "gantry_svelte", "sensor": "svelte",
                                                   "task": "pose_estimation_3d"}], phase="finetune"))
    assert DataSetup(other, norms=meta, log=lambda m: None).targets[("gantry_svelte", "pose_estimation_3d")][
        "from"] == "train split"
    borrowed = DataSetup(other, norms=meta, splits=("val",), log=lambda m: None)
    assert borrowed.targets[("gantry_svelte", "pose_estimation_3d")]["from"] == "checkpoint (gantry_mini)"
    again, _ = evaluate_checkpoint(validate(raw), tmp_path / "two" / "final", log=lambda m: None)
    again = {r["task"]: r for r in again}
    assert again["force_reg"]["baseline_rmse"] == pytest.approx(expect, rel=1e-5)
    assert again["force_reg"]["rmse"] == pytest.approx(rows["force_reg"]["rmse"], rel=1e-5)


def test_norm_from_shares_one_normalisation(root, tmp_path):
    """norm_from: a second dataset of the same task uses the first one's image and target normalisation (one
    decoder, one mapping), not its own; a name that is not an earlier dataset of the task is refused."""
    from tacsim.errors import UserError
    from tacsim.t3.data.setup import DataSetup

    entries = [{"folder": "gantry_svelte", "name": "sim", "sensor": "svelte", "task": "force_reg", "label": "force"},
               {"folder": "gantry_mini", "name": "other", "sensor": "svelte", "task": "force_reg", "label": "force"}]
    raw = config(root, tmp_path / "n", entries, phase="finetune")
    raw["model"]["decoders"] = {"force_reg": {"type": "reg", "out": 1}}
    own = DataSetup(validate(raw), log=lambda m: None)
    assert own.targets[("other", "force_reg")]["mean"] != own.targets[("sim", "force_reg")]["mean"]
    raw["data"]["datasets"][1]["norm_from"] = "sim"
    shared = DataSetup(validate(raw), log=lambda m: None)
    assert shared.targets[("other", "force_reg")]["mean"] == own.targets[("sim", "force_reg")]["mean"]
    assert shared.targets[("other", "force_reg")]["std"] == own.targets[("sim", "force_reg")]["std"]
    assert shared.image_norm["other"]["mean"] == own.image_norm["sim"]["mean"] != own.image_norm["other"]["mean"]
    raw["data"]["datasets"][1]["norm_from"] = "nosuch"
    with pytest.raises(UserError, match=r"datasets\[1\]\.norm_from.*'nosuch' is not an earlier dataset"):
        validate(raw)


def test_multi_output_regression_label(root, tmp_path, capsys):
    """label {keys: [x_mm, y_mm], kind: reg}: a 2-output regressor (decoder inferred), RMSE in mm per key."""
    raw = config(root, tmp_path / "loc", [{"folder": "gantry_svelte", "sensor": "svelte", "task": "contact_xy",
                                           "label": {"keys": ["x_mm", "y_mm"], "kind": "reg"}}],
                 phase="finetune", steps=2, eval_batches=None)
    cfg = validate(raw)
    assert cfg.decoders["contact_xy"] == {"type": "reg", "out": 2}
    train(cfg, quiet=True)
    tr = np.array([[m["x_mm"], m["y_mm"]] for m in _split_labels(root / "gantry_svelte")])
    va = np.array([[m["x_mm"], m["y_mm"]] for m in _split_labels(root / "gantry_svelte", "val")])
    _, meta = ckpt.load_checkpoint(tmp_path / "loc" / "final")
    assert meta["targets"]["gantry_svelte"]["contact_xy"]["mean"] == pytest.approx(tr.mean(0).tolist(), abs=1e-9)
    path = tmp_path / "loc.yaml"
    path.write_text(yaml.safe_dump(raw))
    assert t3_main(["eval", "--config", str(path), "--checkpoint", str(tmp_path / "loc" / "final"), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["results"]
    err = va - tr.mean(0)
    assert row["unit"] == "mm" and row["n"] == 24
    assert row["baseline_rmse_x_mm"] == pytest.approx(np.sqrt(np.mean(err[:, 0] ** 2)), rel=1e-5)
    assert row["baseline_rmse_y_mm"] == pytest.approx(np.sqrt(np.mean(err[:, 1] ** 2)), rel=1e-5)
    assert row["baseline_rmse"] == pytest.approx(np.sqrt(np.mean((err ** 2).sum(1))), rel=1e-5)
    assert row["rmse"] > 0 and {"rmse_x_mm", "rmse_y_mm"} <= set(row)
    # bad forms are one clear line
    for bad, msg in (({"keys": [], "kind": "reg"}, "keys: a non-empty list"),
                     ({"keys": ["x_mm"], "kind": "cls"}, "needs kind reg"),
                     ({"keys": ["x_mm"], "key": "y_mm"}, "not both")):
        raw2 = copy.deepcopy(raw)
        raw2["data"]["datasets"][0]["label"] = bad
        with pytest.raises(UserError, match=msg):
            validate(raw2)


def _tb_image_tags(tb_dir) -> set:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tb_dir), size_guidance={"images": 0})
    acc.Reload()
    return set(acc.Tags()["images"])


def test_train_limit_trains_on_a_seeded_subset(root, tmp_path):
    from tacsim.t3.data.setup import DataSetup

    ds = {"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc", "train_limit": 10}
    a = DataSetup(validate(config(root, tmp_path / "a", [ds], phase="finetune")), log=lambda m: None)
    b = DataSetup(validate(config(root, tmp_path / "b", [ds], phase="finetune")), log=lambda m: None)
    (tr,), (va,) = a.train, a.val
    assert tr.split.n == 10 and va.split.n == 24
    assert np.array_equal(tr.split.index.img_off, b.train[0].split.index.img_off)      # same seed, same subset
    full = DataSetup(validate(config(root, tmp_path / "c", [{**ds, "train_limit": None}], phase="finetune")),
                     log=lambda m: None).train[0].split
    assert set(tr.split.index.img_off) < set(full.index.img_off)
    assert [tr.split.label_of(i) for i in range(10)] == [
        full.label_of(int(np.flatnonzero(full.index.img_off == o)[0])) for o in tr.split.index.img_off]


def test_checkpoint_targets_of_either_layout_are_read_per_dataset_and_task():
    from tacsim.t3.data.setup import target_table

    new = {"d": {"pose_estimation_3d": {"mean": [0, 0, 0], "std": [1, 1, 1]}, "force_reg": {"mean": [2], "std": [3]}}}
    old = {"d": {"task": "force_reg", "mean": [2], "std": [3]}}          # one task per dataset (before the fix)
    assert set(target_table(new)) == {("d", "pose_estimation_3d"), ("d", "force_reg")}
    assert target_table(old) == {("d", "force_reg"): old["d"]}


def test_demo_ends_with_scratch_vs_pretrained(capsys):
    from tacsim.t3.studies.demo import scratch_vs_pretrained

    def runs(scratch, pre):
        row = lambda v: {"eval": [{"rmse_mm": v, "baseline_rmse_mm": 16.3}]}  # noqa: E731
        return {"finetune_from_scratch": row(scratch), "finetune_from_mae": row(pre)}

    target = {"folder": "cnc_svelte"}
    assert scratch_vs_pretrained(runs(10.0, 8.0), target, 150).startswith("pre-training helped: 8.00 mm")
    out = capsys.readouterr().out
    assert "from scratch" in out and "16.30" in out
    assert "does not help yet" in scratch_vs_pretrained(runs(8.0, 9.0), target, 150)


def _experiments_module():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "run.py"
    spec = importlib.util.spec_from_file_location("experiments_run", path)
    experiments = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(experiments)
    return experiments


def test_experiments_resume_a_run_stopped_midway(root, tmp_path):
    """experiments/run.py reruns every run without eval.json: one stopped after a checkpoint continues from it
    (the trainer refuses to start over a checkpoint, so without --resume `make experiments` failed there)."""
    experiments = _experiments_module()
    run_dir = tmp_path / "runs" / "stopped"
    raw = config(root, run_dir, [{"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="multitask", steps=4)
    cfg_path = tmp_path / "stopped.yaml"
    cfg_path.write_text(yaml.safe_dump(raw))
    assert "--resume" not in experiments.train_args("pretrain", cfg_path, run_dir)  # nothing there yet
    assert not Trainer(validate(raw), quiet=True).run(stop_at=2)["finished"]
    args = experiments.train_args("pretrain", cfg_path, run_dir)
    assert args[-1] == "--resume"
    assert t3_main(args) == 0 and (run_dir / "eval.json").exists()



def test_threads_follow_what_other_processes_use_now(monkeypatch):
    """default_threads: all cores when the machine is idle now, however busy it was a minute ago (the load
    average had every run of `make pretrain` / `make experiments` on 1 thread: their own previous work), and
    1 thread while other processes keep half the cores busy (measured: real busy processes)."""
    import os
    import subprocess
    import sys

    from tacsim.t3.train import loop
    from tacsim.t3.train.loop import busy_cores, default_threads

    cores = os.cpu_count()
    with monkeypatch.context() as m:
        m.setattr(os, "getloadavg", lambda: (9.0, 9.0, 9.0))
        m.setattr(loop, "busy_cores", lambda: 0.0)
        assert default_threads() == cores
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(max(1, cores // 2 + 1))]
    try:
        time.sleep(0.3)
        assert busy_cores() > 0.5 * cores and default_threads() == 1
    finally:
        for s in spinners:
            s.kill()
            s.wait()
