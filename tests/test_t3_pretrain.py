"""Pre-training on tacsim data (issue 17): the print-weighted MAE loss, dense targets in image space, phase II on
simulation labels with its per-task log, `norm_from: init`, and the real-task transfer bench's quick mode."""
import csv
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from tacsim.errors import UserError
from tacsim.t3.model import (PATCH, check_decoder_spec, mae_loss, mae_patch_errors, mae_reconstruction, patchify,
                             print_target)

REPO = Path(__file__).resolve().parents[1]


def one_print_image(seed=0, size=64):
    """A difference image: camera noise everywhere, one print (a smooth dent) filling patch (1, 2)."""
    g = torch.Generator().manual_seed(seed)
    x = 0.05 * torch.randn(1, 3, size, size, generator=g)
    yy, xx = torch.meshgrid(torch.arange(PATCH), torch.arange(PATCH), indexing="ij")
    dent = torch.exp(-((yy - 7.5) ** 2 + (xx - 7.5) ** 2) / 20.0)
    x[0, :, PATCH:2 * PATCH, 2 * PATCH:3 * PATCH] += torch.tensor([1.5, -1.0, 0.8])[:, None, None] * dent
    return x, 1 * (size // PATCH) + 2        # the print's patch index


def test_print_loss_is_dominated_by_the_print_and_the_paper_loss_is_not():
    x, p = one_print_image()
    mask = torch.ones(1, (64 // PATCH) ** 2)
    for loss, target in (("print", print_target(x)[0]), ("paper", None)):
        if target is None:
            t = patchify(x)
            target = (t - t.mean(-1, keepdim=True)) / (t.var(-1, keepdim=True) + 1e-6).sqrt()
        misses_print = target.clone()
        misses_print[:, p] = 0          # every flat patch right, the print predicted flat
        misses_noise = torch.zeros_like(target)
        misses_noise[:, p] = target[:, p]   # the print right, the noise of the flat patches not
        a = float(mae_loss(x, misses_print, mask, norm_pix=True, loss=loss))
        b = float(mae_loss(x, misses_noise, mask, norm_pix=True, loss=loss))
        if loss == "print":
            assert a > 5 * b, (a, b)    # skipping the print costs far more than the noise
            assert a > 0.5              # (1.0 = predicting flat everywhere)
        else:
            assert b > 5 * a, (a, b)    # the old behaviour: 15 noise patches outweigh the one print


def test_print_loss_scale_and_reconstruction():
    x, p = one_print_image(1)
    mask = torch.ones(1, 16)
    target, med = print_target(x)
    assert float(mae_loss(x, torch.zeros_like(target), mask, loss="print")) == pytest.approx(1.0)
    assert float(mae_loss(x, target, mask, loss="print")) == pytest.approx(0.0, abs=1e-9)
    # a perfect print-space prediction reconstructs the image (the median goes back on)
    assert torch.allclose(mae_reconstruction(x, target, mask, norm_pix=False, loss="print"), x, atol=1e-5)
    err = mae_patch_errors(x, torch.zeros_like(target), mask, norm_pix=False, loss="print")
    e, ref = err["pixels_contact"]
    assert ref > 0 and e / ref == pytest.approx(1.0, rel=1e-4)   # flat prediction: none of the print explained
    contact_patches = err["objective_contact"][1] / float(((target[:, p] ** 2).mean()))
    assert contact_patches == pytest.approx(1.0, rel=1e-4)        # the print's patch is the only contact patch


def test_print_masking_shows_part_of_the_print():
    from tacsim.t3.model import print_keep_first, random_masking

    x, p = one_print_image(2)
    g = torch.Generator().manual_seed(0)
    tokens = torch.zeros(1, 16, 4)
    seen = {"print": 0, "random": 0}
    for _ in range(400):
        first = print_keep_first(x, g)
        assert first.sum() <= 1 and (not first.any() or bool(first[0, p]))   # only the print's patch is marked
        _, mask, _ = random_masking(tokens, 0.8, g, first)
        assert int((mask == 0).sum()) == 3                                     # the paper's ratio: 3 of 16 kept
        assert not first.any() or mask[0, p] == 0                              # a marked patch is always kept
        seen["print"] += int(mask[0, p] == 0)
        seen["random"] += int(random_masking(tokens, 0.8, g)[1][0, p] == 0)
    assert 0.45 < seen["print"] / 400 < 0.75      # half marked + the random share of the rest (3/16 of the others)
    assert seen["random"] / 400 < 0.3             # the paper's masking hides the one print 81 % of the time


def test_mae_decoder_spec_keeps_the_paper_default():
    assert check_decoder_spec("m", {"type": "mae"}) == {"type": "mae", "norm_pix": True}   # released weights' spec
    assert check_decoder_spec("m", {"type": "mae", "loss": "print"}) == {"type": "mae", "norm_pix": False,
                                                                         "loss": "print"}
    with pytest.raises(UserError, match="loss 'x' is unknown"):
        check_decoder_spec("m", {"type": "mae", "loss": "x"})
    with pytest.raises(UserError, match="never normalises"):
        check_decoder_spec("m", {"type": "mae", "loss": "print", "norm_pix": True})
    assert check_decoder_spec("d", {"type": "dense", "out": 1}) == {"type": "dense", "out": 1}
    assert check_decoder_spec("m", {"type": "mae", "loss": "print", "masking": "print"})["masking"] == "print"
    with pytest.raises(UserError, match="masking 'x' is unknown"):
        check_decoder_spec("m", {"type": "mae", "masking": "x"})
    assert check_decoder_spec("m", {"type": "mae", "locate": 0}) == {"type": "mae", "norm_pix": True}
    assert check_decoder_spec("m", {"type": "mae", "loss": "print", "locate": 2})["locate"] == 2.0
    with pytest.raises(UserError, match="locate .* must be a number >= 0"):
        check_decoder_spec("m", {"type": "mae", "locate": -1})


def test_locate_targets_put_the_print_where_it_is():
    from tacsim.t3.model import locate_loss, locate_target

    x, p = one_print_image(3)
    t = locate_target(x)                                    # [1, 16, 3]
    g = 64 // PATCH
    pooled = t.mean(dim=1)[0]                               # what a per-token map gives on the mean of the tokens
    assert float(pooled[0]) == pytest.approx(1.0, rel=1e-5)
    centre = ((p % g + 0.5) * 2 / g - 1, (p // g + 0.5) * 2 / g - 1)   # the print's patch centre on [-1, 1]
    assert pooled[1:].tolist() == pytest.approx(centre, abs=0.03)     # the camera noise elsewhere barely moves it
    moved = torch.roll(x, shifts=(PATCH, -PATCH), dims=(2, 3))          # the print one patch down and left
    assert locate_target(moved).mean(1)[0, 1:].tolist() == pytest.approx((centre[0] - 2 / g, centre[1] + 2 / g),
                                                                          abs=0.03)
    assert float(locate_loss(t, t)) == 0 and float(locate_loss(torch.zeros_like(t), t)) == pytest.approx(1.0)


def test_mae_with_locate_trains_its_locator_and_the_paper_layout_has_none(tmp_path):
    from tacsim.t3.model import build_t3

    torch.manual_seed(0)
    model = build_t3("tiny", ["s"], {"m": {"type": "mae", "loss": "print", "locate": 1.0}}, img_size=64)
    assert not any("locator" in k for k in build_t3("tiny", ["s"], {"m": {"type": "mae"}}, 64).state_dict())
    x = torch.cat([one_print_image(i)[0] for i in range(4)])
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    first = None
    for step in range(20):     # the locate loss falls from ~0.8 to ~0.04 by then (seed 0)
        out = model(x, "s", "m", generator=torch.Generator().manual_seed(step))
        loss, locate = float(out["loss"].detach()), float(out["locate_loss"].detach())
        assert loss > locate > 0                            # both objectives in the loss
        first = first if first is not None else locate
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    assert locate < 0.5 * first                             # the per-token locator learns where the print is
    # the released layout has no locator: an export loads back strictly with the same reconstruction
    from tacsim.t3.checkpoint import export_original, import_original

    export_original(model, tmp_path / "orig")
    back, _ = import_original(tmp_path / "orig", "tiny", img_size=64)
    model.eval()
    with torch.no_grad():
        g = [torch.Generator().manual_seed(9) for _ in range(2)]
        assert torch.equal(back(x, "s", "m", generator=g[0])["pred"], model(x, "s", "m", generator=g[1])["pred"])


# ----------------------------------------------------------------------------------------------
# a tiny randomised gantry dataset with the indentation in image space, and the recipe on it
# ----------------------------------------------------------------------------------------------
def tacsim(*args):
    """The command in this process (the test is about the data, not the process): no second torch + Taichi."""
    from tacsim.cli import main

    assert main([str(a) for a in args]) == 0


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    for folder in ("gantry", "spheres", "ball"):     # the recipe's folders: here one small set of spheres
        (root / folder).symlink_to(root / "sim")
    for sensor in ("gelsight_r15", "mini_nomarkers"):
        tacsim("generate", "--sensor", sensor, "-n", 16, "--out", root / "sim", "--probe", "sphere:r=2", "--probe",
               "sphere:r=3", "--randomize", "--fields", "uz", "--fields-view", "image", "--fields-format", "png16",
               "--set", "camera.resolution=[48,64]", "--set", "mechanics.dx_mm=0.2", "--workers", "1", "-q")
    return root


def test_fields_in_image_view_are_the_frames_size_and_the_press(sim_root):
    import tarfile

    from tacsim.dataset.fields import decode

    shard = sorted((sim_root / "sim" / "cnc_gelsight_r15" / "train").glob("*.tar"))[0]
    members = {}
    with tarfile.open(shard) as tf:
        for m in tf:
            key, _, ext = Path(m.name).name.partition(".")
            members.setdefault(key, {})[ext] = tf.extractfile(m).read()
    key, sample = next(iter(members.items()))
    labels = json.loads(sample["json"])
    uz = decode(sample, labels)["uz"]
    assert uz.shape == (48, 64)                               # the camera's H x W, not the mechanics grid
    assert uz.max() == pytest.approx(labels["depth_mm"], rel=0.15)   # the dent's depth seen at the pixels
    meta = json.loads((sim_root / "sim" / "cnc_gelsight_r15" / "metadata.json").read_text())
    assert meta["generation"]["fields_view"] == "image"


def recipe(name, root, out, **sets):
    raw = yaml.safe_load((REPO / "configs" / "pretrain" / name).read_text())
    raw["data"]["root"] = str(root)
    keep = {"gelsight_r15", "mini_nomarkers"}
    raw["data"]["datasets"] = [d for d in raw["data"]["datasets"]
                               if d["sensor"] in keep and not d["folder"].startswith("franka/")]
    raw["data"]["workers"] = 0
    raw["run"]["out_dir"] = str(out)
    raw["train"].update(steps=2, warmup_steps=1, log_every=1, eval_every=0, eval_batches=1, threads=1, **sets)
    raw["model"]["img_size"] = 32
    return raw


@pytest.fixture(scope="module")
def checkpoints(sim_root, tmp_path_factory):
    """Phase I and II of configs/pretrain/ for 2 steps each on the tiny data (their datasets, tasks, losses)."""
    from tacsim.t3.config import validate
    from tacsim.t3.train import train

    out = tmp_path_factory.mktemp("runs")
    p1 = recipe("phase1_mae.yaml", sim_root, out / "p1")
    train(validate(p1, source="phase1"), quiet=True)
    p2 = recipe("phase2_multitask.yaml", sim_root, out / "p2")
    p2["model"]["init"] = str(out / "p1" / "final")
    train(validate(p2, source="phase2"), quiet=True)
    return out


def test_phase2_trains_dense_and_logs_every_task_against_its_baseline(checkpoints):
    rows = list(csv.reader(open(checkpoints / "p2" / "metrics.csv")))
    val = {(r[3], r[4], r[5]) for r in rows[1:] if r[2] == "val"}
    tasks = {t for _, t, _ in val}
    assert {"contact_xyr", "force", "depth", "cls_cnc", "dense_uz"} <= tasks
    for ds in ("spheres_gelsight_r15_uz", "spheres_mini_nomarkers_uz"):
        assert (ds, "dense_uz", "rmse") in val and (ds, "dense_uz", "baseline_rmse") in val
    train_rows = [r for r in rows[1:] if r[2] == "train"]
    assert train_rows and all(np.isfinite(float(r[6])) for r in train_rows)
    ev = json.loads((checkpoints / "p1" / "final" / ".." / "eval.json").read_text())
    # phase I: where it reconstructs, and how well its tokens locate the print
    assert all("objective_contact" in r and "pixels_flat" in r and np.isfinite(r["locate"]) for r in ev)
    spec = json.loads((checkpoints / "p1" / "final" / "checkpoint.json").read_text())
    assert spec["architecture"]["decoders"]["mae_recon_single"] == {"type": "mae", "norm_pix": False, "loss": "print",
                                                                    "masking": "print", "locate": 3.0}


def test_resume_refuses_a_recipe_whose_decoders_changed(checkpoints, sim_root):
    """`make pretrain` resumes a run dir it finds: an old phase I (no locate) must not go on as the new recipe."""
    from tacsim.t3.config import validate
    from tacsim.t3.train import Trainer

    p1 = recipe("phase1_mae.yaml", sim_root, checkpoints / "p1")
    p1["model"]["decoders"]["mae_recon_single"].pop("locate")
    with pytest.raises(UserError, match="--resume: .* was trained with decoder 'mae_recon_single'.*locate"):
        Trainer(validate(p1, source="phase1"), resume=True, quiet=True)


def test_not_learnt_names_tasks_at_their_baseline():
    from tacsim.t3.train.evaluate import not_learnt

    rows = [{"dataset": "a", "task": "force", "rmse": 1.0, "baseline_rmse": 0.9},
            {"dataset": "b", "task": "force", "rmse": 0.5, "baseline_rmse": 0.9},
            {"dataset": "c", "task": "cls_cnc", "top1": 0.1}]
    out = not_learnt(rows, {"cls_cnc": {"type": "cls", "out": 6}})
    assert len(out) == 2 and out[0].startswith("a force") and out[1].startswith("c cls_cnc")


def test_norm_from_init_takes_the_pretrained_heads_normalisation(checkpoints, sim_root):
    from tacsim.t3.config import validate
    from tacsim.t3.data.setup import DataSetup

    meta = json.loads((checkpoints / "p2" / "final" / "checkpoint.json").read_text())["meta"]
    raw = {"run": {"name": "ft", "out_dir": str(checkpoints / "ft")},
           "model": {"size": "tiny", "img_size": 32, "init": str(checkpoints / "p2" / "final")},
           "data": {"root": str(sim_root), "background": "none", "workers": 0, "batch_size": 4, "datasets": [
               {"folder": "sim/cnc_gelsight_r15", "sensor": "gelsight_r15", "task": "contact_xyr",
                "label": "contact_xyr", "name": "mine", "norm_from": "init", "train_limit": 4}]},
           "train": {"phase": "finetune", "steps": 2, "warmup_steps": 1}}
    data = DataSetup(validate(raw, command="finetune"), norms=meta, log=lambda m: None)
    t = data.targets[("mine", "contact_xyr")]
    ref = meta["targets"]["spheres_gelsight_r15_xyr"]["contact_xyr"]
    assert t["mean"] == ref["mean"] and t["std"] == ref["std"]          # not refitted on 4 presses
    assert data.image_norm["mine"]["mean"] == meta["image_norm"]["spheres_gelsight_r15_xyr"]["mean"] or \
        data.image_norm["mine"]["mean"] == meta["image_norm"]["gantry_gelsight_r15_xyr"]["mean"]
    with pytest.raises(UserError, match="norm_from"):
        validate({**raw, "model": {"size": "tiny", "img_size": 32}}, command="finetune")


def test_transfer_bench_quick_mode(checkpoints, tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("bench_transfer", REPO / "bench" / "bench_transfer.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--quick", "--img-size", "32", "--threads", "1", "--out", str(tmp_path), "--json",
                "--phase1", str(checkpoints / "p1" / "final"), "--phase2", str(checkpoints / "p2" / "final")])
    res = json.loads(capsys.readouterr().out)["results"]
    assert {r["arm"] for r in res} == {"scratch", "phase1", "phase2"}
    assert all(r["sensor"] == "r15" and r["count"] == 4 and np.isfinite(r["location_rmse_mm"]) for r in res)
    # the mean baseline is the real labels' spread, as bench_sim2real measured it (4.4 mm on the R1.5 half)
    assert 3.0 < res[0]["mean_location_rmse_mm"] < 6.0
    # the detected print sits on the R1.5's labels (0.13 mm rms with the whole training half)
    assert res[0]["detected_location_rmse_mm"] < 0.3


def test_the_minis_labels_sit_off_its_prints(tmp_path):
    """Why the Mini's transfer floor (30 % under scratch's 0.39 mm at 8 presses: 0.27) is out of reach: taxim's
    Mini labels sit ~0.3 mm rms from the prints, so even the detected print, shifted by the training half's mean
    offset, scores ~0.32 mm against them on the held-out half."""
    from tacsim.t3.studies.transfer import detected_baseline, import_real

    real = import_real("mini", tmp_path)
    assert 0.28 < detected_baseline(real, None, 0) < 0.4


def test_transfer_cells_take_their_checkpoints_input_and_a_small_lr(checkpoints, tmp_path):
    from tacsim.t3.studies.transfer import cell_config

    real = {"sensor": "gelsight_r15", "train": list(range(8))}
    cells = {arm: cell_config(arm, init and str(checkpoints / init / "final"), "r15", real, 4, 0, tmp_path)
             for arm, init in (("scratch", None), ("phase1", "p1"), ("phase2", "p2"))}
    # each pre-trained arm sees the input its checkpoint learnt on (phase I: the median frame subtracted)
    assert cells["phase1"]["data"]["background"] == "median" and cells["phase2"]["data"]["background"] == "none"
    assert cells["phase2"]["train"]["lr"] < cells["scratch"]["train"]["lr"]   # the pre-trained head is kept
    # phase I's new head learns on its frozen features; the other arms train every weight
    assert cells["phase1"]["train"]["freeze_encoder"] and cells["phase1"]["train"]["freeze_trunk"]
    assert not any(cells[a]["train"][k] for a in ("scratch", "phase2") for k in ("freeze_encoder", "freeze_trunk"))


def test_the_recipes_data_plan_expands(tmp_path):
    from tacsim.dataset.plan import expand, load_plan

    path = REPO / "configs" / "pretrain" / "data_plan.yaml"
    jobs = expand(load_plan(path), path, tmp_path)
    gantry = [p for p, _, _ in jobs if p.protocol == "gantry"]
    # 5 sensors x (6 probes, spheres) + the calibration ball on the R1.5 and the Mini + 2 Franka sensors
    assert len(gantry) == 12 and len(jobs) == 14
    dense = [p for p in gantry if p.frames != 1200]
    assert len(dense) == 10 and all(p.randomize and p.fields == ("uz",) and p.fields_view == "image" for p in dense)
    assert all(dict(p.overrides)["camera.resolution"] in ([120, 160], [160, 120]) for p, _, _ in jobs)


def test_demo_says_how_to_get_the_pretrained_checkpoint(tmp_path):
    from tacsim.t3.studies.transfer import demo_verdict

    lines = []
    verdict = demo_verdict(tmp_path / "none", tmp_path / "out", say=lines.append)
    assert "make pretrain" in verdict and lines == [verdict] and not (tmp_path / "out").exists()
