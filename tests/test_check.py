"""`tacsim check`: passes a good dataset, names the shard and key of every kind of problem."""
import io
import json
import tarfile

import numpy as np
from PIL import Image

from tacsim.dataset.check import check_path
from tacsim.cli import main
from tacsim.dataset.shards import DatasetWriter

SCHEMA = {"family": "gantry", "required": ["x_mm", "y_mm", "z_mm", "obj_idx"],
          "keys": {"obj_idx": {"type": "integer"}, "probe": {"type": "string"}}}


def jpeg(rng):
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)).save(buf, format="JPEG")
    return buf.getvalue()


def good_dataset(root, name="cnc_mini", n=12):
    rng = np.random.default_rng(0)
    w = DatasetWriter(root, name, {"seed": 0}, shard_size=5)
    w.write_chunk(0, [(f"k{i:03d}", "val" if i % 4 == 0 else "train", jpeg(rng),
                       {"x_mm": 0.1 * i, "y_mm": -0.2, "z_mm": -1.0, "obj_idx": i % 6, "probe": "dome_a"})
                      for i in range(n)])
    w.finalize({"label_schema": SCHEMA}, progress=False)
    return root / name


def rewrite_shard(path, edit):
    """Rewrite a shard's members through edit(name, bytes) -> (name, bytes) or None (drop)."""
    with tarfile.open(path) as tar:
        members = [(m.name, tar.extractfile(m).read()) for m in tar]
    with tarfile.open(path, "w") as tar:
        for name, data in members:
            out = edit(name, data)
            if out is not None:
                info = tarfile.TarInfo(out[0])
                info.size = len(out[1])
                tar.addfile(info, io.BytesIO(out[1]))


def test_good_dataset_passes(tmp_path, capsys):
    ds = good_dataset(tmp_path)
    assert main(["check", str(ds)]) == 0
    out = capsys.readouterr().out
    assert "cnc_mini" in out and "12x16" in out and "1 dataset(s), 12 samples: OK" in out
    assert main(["check", str(tmp_path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    (r,) = report["datasets"]
    assert report["ok"] and r["splits"]["train"] == {"count": 9, "samples": 9, "shards": 2, "n_problems": 0}
    assert r["family"] == "gantry" and r["image_size"] == [12, 16]


def test_every_problem_is_named(tmp_path, capsys):
    ds = good_dataset(tmp_path)
    shard0, shard1 = ds / "train" / "data-000000.tar", ds / "train" / "data-000001.tar"

    def corrupt(name, data):
        if name == "k001.json":
            labels = json.loads(data)
            del labels["obj_idx"]
            return name, json.dumps(labels).encode()
        if name == "k002.json":
            return name, data.replace(b'"y_mm": -0.2', b'"y_mm": NaN')
        if name == "k003.jpg":
            return name, b"\xff\xd8 not really a jpeg"
        if name == "k005.json":
            return name, data.replace(b'"obj_idx": 5', b'"obj_idx": "five"')
        if name == "k006.jpg":
            return "k006.extra.jpg", data  # a key with a dot splits the sample
        return name, data

    rewrite_shard(shard0, corrupt)
    shard1.write_bytes(shard1.read_bytes()[:700])  # truncated
    (ds / "val" / "count.txt").write_text("7\n")
    assert main(["check", str(ds)]) == 1
    out = capsys.readouterr().out
    assert "FAILED" in out
    for needle in ("train/data-000000.tar: sample 'k001': label key 'obj_idx' missing",
                   "train/data-000000.tar: sample 'k002': label key 'y_mm' = nan is not finite",
                   "train/data-000000.tar: sample 'k003': .jpg does not decode",
                   "train/data-000000.tar: sample 'k005': label key 'obj_idx' = 'five' is not a integer",
                   "train/data-000000.tar: sample 'k006': no .jpg",
                   "train/data-000001.tar: cannot read the tar",
                   "val/count.txt says 7, the shards hold 3"):
        assert needle in out, needle


def test_gaps_missing_split_and_folder_of_datasets(tmp_path, capsys):
    good_dataset(tmp_path, "cnc_a")
    b = good_dataset(tmp_path, "panda_b")
    (b / "train" / "data-000000.tar").unlink()
    report = check_path(tmp_path, progress=False)
    assert [r["dataset"] for r in report["datasets"]] == ["cnc_a", "panda_b"]
    assert report["datasets"][0]["n_problems"] == 0
    problems = " | ".join(report["datasets"][1]["problems"])
    assert "are not 000000, 000001" in problems and "count.txt says 9" in problems
    # a dataset without metadata (e.g. real FoTa) is checked against its family, from the folder name
    real = tmp_path / "real" / "panda_obj_left"
    rng = np.random.default_rng(1)
    for split in ("train", "val"):
        (real / split).mkdir(parents=True)
        with tarfile.open(real / split / "data-000000.tar", "w") as tar:
            for name, data in (("a.jpg", jpeg(rng)), ("a.json", json.dumps({"x_mm": 1.0}).encode())):
                info = tarfile.TarInfo(name)
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
        (real / split / "count.txt").write_text("1")
    (r,) = check_path(real, progress=False)["datasets"]
    assert r["family"] == "franka" and "label key 'quat_w' missing" in " ".join(r["problems"])


def test_unfinished_run_and_bad_dir(tmp_path, capsys):
    w = DatasetWriter(tmp_path, "cnc_x", {"seed": 0})
    w.write_chunk(0, [("a", "train", jpeg(np.random.default_rng(0)), {})])
    (tmp_path / "cnc_x" / "train").mkdir()
    (tmp_path / "cnc_x" / "train" / "count.txt").write_text("0")
    assert main(["check", str(tmp_path / "cnc_x")]) == 1
    assert "unfinished run" in capsys.readouterr().out
    assert main(["check", str(tmp_path / "nothing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["check", str(tmp_path / "empty")]) == 2
    assert "no dataset found" in capsys.readouterr().err
