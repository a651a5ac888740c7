"""Issue 10 on the t3 side: resume after a kill keeps metrics.csv whole (18), a finished run resumed says so (18),
non-finite weights and results are caught (18), bad configs and checkpoints are one line (10, 16, 17)."""
import csv
import json

import pytest
import torch
import yaml

from t3_shards import config, write_dataset
from tacsim.errors import UserError
from tacsim.t3 import checkpoint as ckpt
from tacsim.t3.cli import main as t3
from tacsim.t3.config import load_config, validate
from tacsim.t3.train import Trainer, train


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("t3rob")
    write_dataset(r, "cnc_svelte", "svelte", n_train=24, n_val=8, seed=1)
    return r


MAE = [{"folder": "cnc_svelte", "sensor": "svelte"}]
# the resume tests are about metrics.csv and checkpoints, not the task: a classifier fine-tune writes 66 MB per
# checkpoint (weights + optimizer state) where phase I's MAE decoder (the paper's, 26 M parameters) writes 360 MB
CLS = [{"folder": "cnc_svelte", "sensor": "svelte", "task": "cls_cnc"}]


def loss_steps(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["step", "time_s", "split", "dataset", "task", "metric", "value"]
    return [int(r[0]) for r in rows[1:] if r[2] == "train" and r[5] == "loss" and not r[3]]


def test_resume_after_a_kill_rewrites_metrics_from_the_checkpoint(root, tmp_path):
    raw = config(root, tmp_path / "run", CLS, phase="finetune", steps=5, checkpoint_every=2)
    Trainer(validate(raw), quiet=True).run(stop_at=3)  # checkpoints at steps 2 and 3
    run = tmp_path / "run"
    assert loss_steps(run / "metrics.csv") == [1, 2, 3]  # on disk with the checkpoints
    # a kill -9 after step 3's rows but before its checkpoint: the checkpoint is gone, the rows are not
    import shutil

    shutil.rmtree(run / "checkpoints" / "step_0000003")
    with open(run / "metrics.csv", "a") as f:
        f.write("3,9.9,train,,,loss,1.0\n4,9.9,tr")  # and a line cut mid-write
    train(validate(raw), resume=True, quiet=True)
    assert loss_steps(run / "metrics.csv") == [1, 2, 3, 4, 5]


def test_resume_with_an_empty_metrics_file_gets_its_header_back(root, tmp_path):
    raw = config(root, tmp_path / "run", CLS, phase="finetune", steps=3, checkpoint_every=1)
    Trainer(validate(raw), quiet=True).run(stop_at=1)
    (tmp_path / "run" / "metrics.csv").write_text("")  # what the issue saw after a kill
    train(validate(raw), resume=True, quiet=True)
    assert loss_steps(tmp_path / "run" / "metrics.csv") == [2, 3]


def test_resume_quiet_of_a_finished_run_exits_0_with_a_message(root, tmp_path, capsys):
    raw = config(root, tmp_path / "run", CLS, phase="finetune", steps=2)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    assert t3(["finetune", "--config", str(cfg), "--quiet"]) == 0
    capsys.readouterr()
    assert t3(["finetune", "--config", str(cfg), "--resume", "--quiet"]) == 0
    assert "already trained to step 2 of 2" in capsys.readouterr().err


def _nan_checkpoint(path):
    from tacsim.t3.model import build_t3

    torch.manual_seed(0)
    model = build_t3("tiny", ["svelte"], {"cls_cnc": {"type": "cls", "out": 6}}, img_size=32)
    with torch.no_grad():
        model.trunk.norm.weight[0] = float("nan")
    ckpt.save_checkpoint(path, model, {"step": 1})
    return model


def test_non_finite_weights_are_refused_on_load_and_by_info(root, tmp_path, capsys):
    _nan_checkpoint(tmp_path / "nan")
    raw = config(root, tmp_path / "ev", [{"folder": "cnc_svelte", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="finetune", steps=2)
    cfg = tmp_path / "ev.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    assert t3(["eval", "--config", str(cfg), "--checkpoint", str(tmp_path / "nan"), "--json"]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and "hold NaN or inf" in cap.err
    with pytest.raises(UserError, match="hold NaN or inf"):
        ckpt.load_checkpoint(tmp_path / "nan")
    assert t3(["info", str(tmp_path / "nan")]) == 1
    assert "NaN or inf" in capsys.readouterr().err
    assert t3(["info", str(tmp_path / "nan"), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["weights"]["non_finite"] == ["trunk.norm.weight"]


def test_truncated_weights_are_one_line(root, tmp_path, capsys):
    model = _nan_checkpoint(tmp_path / "ok")
    with torch.no_grad():
        model.trunk.norm.weight[0] = 1.0
    ckpt.save_checkpoint(tmp_path / "ok", model, {"step": 1})
    f = tmp_path / "ok" / "model.safetensors"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(UserError, match="cannot read the weights"):
        ckpt.load_checkpoint(tmp_path / "ok")
    raw = config(root, tmp_path / "ft", [{"folder": "cnc_svelte", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="finetune", steps=2)
    raw["model"]["init"] = str(tmp_path / "ok")
    with pytest.raises(UserError, match="cannot read the weights"):
        train(validate(raw), quiet=True)


def test_configs_read_numbers_as_written_and_refuse_bad_ones(root, tmp_path):
    raw = config(root, tmp_path / "run", MAE, steps=2)
    text = yaml.safe_dump(raw).replace("lr: 0.001", "lr: 1e-3")
    assert "lr: 1e-3" in text
    p = tmp_path / "c.yaml"
    p.write_text(text)
    assert load_config(p).train["lr"] == pytest.approx(1e-3)  # YAML 1.1 would read a string (item 17)
    for bad, what in (("lr: .nan", "train.lr"), ("lr: .inf", "train.lr")):
        p.write_text(text.replace("lr: 1e-3", bad))
        with pytest.raises(UserError, match=what):
            load_config(p)
    p.write_bytes(b"\xff\xfe\x00garbage\x80\x81")
    with pytest.raises(UserError, match="not UTF-8"):
        load_config(p)
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p_}, *{p_}, *{p_}, *{p_}, *{p_}, *{p_}, *{p_}, *{p_}, *{p_}]\n"
        for p_, c in zip("abcdefgh", "bcdefghi"))
    p.write_text(bomb + "run: {name: x}\n")
    with pytest.raises(UserError, match="anchors") as e:
        load_config(p)
    assert len(str(e.value)) < 300  # never the expanded value


def test_label_outside_the_task_classes_is_one_line(tmp_path):
    write_dataset(tmp_path, "cnc_bad", n_train=12, n_val=4)
    import tarfile

    shard = tmp_path / "cnc_bad" / "train" / "data-000000.tar"
    with tarfile.open(shard) as tar:
        members = [(m, tar.extractfile(m).read()) for m in tar]
    with tarfile.open(shard, "w") as tar:
        import io

        for m, data in members:
            if m.name == "train00003.json":
                lab = json.loads(data)
                lab["obj_idx"] = 99
                data = json.dumps(lab).encode()
                m.size = len(data)
            tar.addfile(m, io.BytesIO(data))
    raw = config(tmp_path, tmp_path / "run", [{"folder": "cnc_bad", "sensor": "svelte", "task": "cls_cnc"}],
                 phase="finetune", steps=2)
    with pytest.raises(UserError, match="99"):
        train(validate(raw), quiet=True)
