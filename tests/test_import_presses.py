"""Real presses into the FoTa layout (bench/bench_sim2real.import_presses): shards `tacsim check` accepts, labels
in the sensor frame that match the pixel centres, and the difference-centroid baseline on real frames."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import webdataset as wds

from tacsim.dataset.check import check_path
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
    sensor = load_sensor("mini_nomarkers")  # 480 x 640 like the frames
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
    # the hand-made baseline localises real presses to about a millimetre or better
    err = np.hypot(*(b.centroid_baseline(presses, sensor, [1, 3]) - xy[[1, 3]]).T)
    assert err.max() < 1.5
