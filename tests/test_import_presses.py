"""Real presses into the FoTa layout (bench/bench_sim2real.import_presses): shards `tacsim check` accepts, labels
in the sensor frame that match the pixel centres, and the difference-centroid baseline on real frames."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import webdataset as wds

from tacsim.dataset.check import check_path
from tacsim.errors import UserError
from tacsim.sensors import calibrate as cal
from tacsim.sensors import load_sensor

REPO = Path(__file__).resolve().parents[1]


def bench():
    spec = importlib.util.spec_from_file_location("bench_sim2real", REPO / "bench" / "bench_sim2real.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_real_presses_in_fota_layout(tmp_path):
    b = bench()
    presses = cal.load_presses("taxim:gelsight_mini")
    with pytest.raises(UserError, match="480x640 px but sensor 'mini_nomarkers' has a 240x320 camera"):
        b.import_presses(presses, load_sensor("mini_nomarkers"), tmp_path, "real_mini", [0], [1])
    sensor = load_sensor("mini_nomarkers", {"camera.resolution": list(presses.frame.shape[:2])})
    xy = b.import_presses(presses, sensor, tmp_path, "real_mini", [0, 2, 4, 6], [1, 3], (120, 160))
    report = check_path(str(tmp_path))
    assert report["ok"], report
    labels = {}
    for split in ("train", "val"):
        for shard in sorted((tmp_path / "real_mini" / split).glob("*.tar")):
            for s in wds.WebDataset(str(shard), shardshuffle=False):
                labels[json.loads(s["json"])["press"]] = (split, json.loads(s["json"]))
    assert sorted(labels) == [0, 1, 2, 3, 4, 6] and labels[1][0] == "val" and labels[0][0] == "train"
    for k, (_, lab) in labels.items():
        u, v = sensor.sensor_to_pixel(np.array([lab["x_mm"], lab["y_mm"], 0.0]))
        assert abs(u - presses.centres[k, 0]) < 1.0 and abs(v - presses.centres[k, 1]) < 1.0
        # taxim's own scale, 0.0295 mm per pixel of these frames, and the frame's middle at the sensor's origin
        assert abs(lab["contact_radius_mm"] - presses.radii[k] * 0.0295) < 0.05
        assert abs(lab["x_mm"] - (presses.centres[k, 0] - 319.5) * 0.0295) < 0.1
    # the hand-made baseline localises real presses to about a millimetre or better
    err = np.hypot(*(b.centroid_baseline(presses, sensor, [1, 3]) - xy[[1, 3]]).T)
    assert err.max() < 1.5


def _real_folder(tmp_path, n=8, size=(120, 160)):
    """n of taxim's real Mini presses as a user's folder: frames, background.png and labels.csv (pixel centres at
    the frames' size, a contact radius, a text column and a split column)."""
    import csv

    import cv2

    presses = cal.load_presses("taxim:gelsight_mini")
    folder = tmp_path / "frames"
    folder.mkdir()
    s = size[0] / presses.frame.shape[0]
    cv2.imwrite(str(folder / "background.png"), cv2.resize(presses.frame[..., ::-1], size[::-1]).astype(np.uint8))
    with open(folder / "labels.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["file", "u", "v", "radius_px", "material", "split"])
        for k in range(n):
            small = cv2.resize(presses.images[k][..., ::-1], size[::-1]).astype(np.uint8)
            cv2.imwrite(str(folder / f"press_{k}.png"), small)
            w.writerow([f"press_{k}.png", presses.centres[k, 0] * s, presses.centres[k, 1] * s, presses.radii[k] * s,
                        "steel" if k % 2 else "glass", "val" if k >= n - 2 else "train"])
    return folder, presses, s


def test_tacsim_import_folder_checks_and_finetunes(tmp_path):
    from tacsim.cli import main
    from tacsim.t3.config import validate
    from tacsim.t3.train import train

    folder, presses, s = _real_folder(tmp_path)
    assert main(["import", str(folder), "--sensor", "mini_nomarkers", "--out", str(tmp_path / "data")]) == 0
    assert check_path(str(tmp_path / "data"))["ok"]
    meta = json.loads((tmp_path / "data" / "real_frames" / "metadata.json").read_text())
    keys = meta["label_schema"]["keys"]
    assert keys["material"] == {"type": "string", "classes": ["glass", "steel"]}
    assert {"x_mm", "y_mm", "contact_radius_mm", "u", "v", "radius_px"} <= set(keys)
    rows = {}
    for split in ("train", "val"):
        for shard in sorted((tmp_path / "data" / "real_frames" / split).glob("*.tar")):
            for smp in wds.WebDataset(str(shard), shardshuffle=False):
                lab = json.loads(smp["json"])
                rows[lab["file"]] = (split, lab)
    assert [rows[f"press_{k}.png"][0] for k in range(8)] == ["train"] * 6 + ["val"] * 2
    # pixel labels go through the spec's camera at the frames' size: the same gel point as at full size
    full = load_sensor("mini_nomarkers", {"camera.resolution": list(presses.frame.shape[:2])})
    for k in range(8):
        lab = rows[f"press_{k}.png"][1]
        u, v = full.sensor_to_pixel(np.array([lab["x_mm"], lab["y_mm"], 0.0]))
        assert abs(u - presses.centres[k, 0]) < 2.0 and abs(v - presses.centres[k, 1]) < 2.0
        assert abs(lab["contact_radius_mm"] - presses.radii[k] * 0.0295) < 0.05
    # a T3 config reads it beside anything else: two fine-tuning steps on the text column as classes
    run = tmp_path / "run"
    cfg = {"run": {"name": "imp", "out_dir": str(run), "seed": 0},
           "model": {"size": "tiny", "img_size": 32, "decoders": {"material": {"type": "cls", "out": 2}}},
           "data": {"root": str(tmp_path / "data"), "batch_size": 2, "workers": 0, "background": "median",
                    "datasets": [{"folder": "real_frames", "sensor": "mini_nomarkers", "task": "material",
                                  "label": {"key": "material", "kind": "cls", "classes": ["glass", "steel"]}}]},
           "train": {"phase": "finetune", "steps": 2, "warmup_steps": 1, "eval_every": 0, "log_every": 1,
                     "checkpoint_every": 2, "threads": 1}}
    train(validate(cfg, command="finetune", source="test"), quiet=True)
    row = [r for r in json.loads((run / "eval.json").read_text()) if r["task"] == "material"][0]
    assert row["n"] == 2


def test_tacsim_import_refuses_bad_rows_naming_them(tmp_path, capsys):
    from tacsim.cli import main

    folder, _, _ = _real_folder(tmp_path, n=3)
    table = (folder / "labels.csv").read_text().splitlines()
    cases = {
        "row 3: column 'u' = 'abc'": [table[0], table[1], "press_1.png,abc,1,1,glass,train"],
        "row 3: file 'missing.png'": [table[0], table[1], "missing.png,1,1,1,glass,train"],
        "row 2: split 'test'": [table[0], table[1].replace(",train", ",test")],
        "row 3: 3 cells where the header has 6": [table[0], table[1], "press_1.png,1,1"],
        "row 3: column 'material' is empty": [table[0], table[1], "press_1.png,1,1,1,,train"],
        "row 3: file 'press_0.png' is also on row 2": [table[0], table[1], table[1]],
    }
    for expected, lines in cases.items():
        (folder / "labels.csv").write_text("\n".join(lines) + "\n")
        assert main(["import", str(folder), "--sensor", "mini", "--out", str(tmp_path / "data")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], (expected, err)
    assert not (tmp_path / "data").exists()   # nothing written for a bad table


def test_sim2real_bench_sizes_its_frames_for_any_sensor_and_refuses_a_bad_folder(tmp_path, capsys):
    """`bench_sim2real --real FOLDER`: the training spec keeps the sensor's aspect (portrait too) with one mechanics
    cell per pixel, and bad arguments are one line, exit 2, before any work."""
    b = bench()
    assert b.fitted_size((480, 640), 160) == (120, 160) and b.fitted_size((320, 240), 160) == (160, 120)
    assert b.fitted_size((100, 80), 160) == (100, 80)  # never enlarged
    sensor = load_sensor("gelsight_r15")
    spec = b.training_spec(sensor.spec, sensor)
    assert spec["camera"]["resolution"] == [120, 160] and abs(spec["mechanics"]["dx_mm"] - 0.118) < 1e-3
    assert sensor.spec["camera"]["resolution"] == [480, 640]  # the sensor's own spec is left as it was
    for argv, expected in ((["--real", str(tmp_path / "none"), "--ball-radius", "2", "--base", "mini"], "not a folder"),
                           (["--real", str(tmp_path)], "--ball-radius"),
                           (["--real", str(tmp_path), "--ball-radius", "0", "--base", "mini"], "must be > 0")):
        assert b.main(argv + ["--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and expected in err[0], err
    assert not (tmp_path / "out").exists()
