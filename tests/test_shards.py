"""FoTa shard writer: layout, the original T3 webdataset pipeline, determinism, resume after kill -9."""
import io
import json
import os
import signal
import subprocess
import sys
import tarfile
import time

import numpy as np
import pytest
import webdataset as wds
from PIL import Image

from tacsim.errors import UserError
from tacsim.dataset.shards import DatasetWriter, assign_split, list_shards, read_count, shard_url

META = {"sensor": "mini", "protocol": "gantry", "seed": 7, "n": 23, "tool_version": "0.1.0"}


def jpeg(rng, h=24, w=32):
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)).save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def make_chunks(n_chunks=5, per_chunk=5, seed=0):
    rng = np.random.default_rng(seed)
    chunks = {}
    for c in range(n_chunks):
        samples = []
        for k in range(per_chunk):
            seq = c * per_chunk + k
            labels = {"x_mm": float(rng.normal()), "y_mm": float(rng.normal()), "z_mm": -0.5, "obj_idx": seq % 6,
                      "force_N": np.float32(1.5), "sequence": seq}
            samples.append((f"gantry_{seq:06d}", assign_split(seq, 7, 0.25), jpeg(rng), labels))
        chunks[c] = samples
    return chunks


@pytest.mark.filterwarnings("ignore:WebDataset\\(shardshuffle")  # the original T3 loader leaves it unset
def test_layout_and_the_original_t3_pipeline(tmp_path):
    chunks = make_chunks()
    w = DatasetWriter(tmp_path, "cnc_mini", META, shard_size=4)
    for c in (3, 0, 4, 2, 1):  # out of order, as parallel workers finish
        w.write_chunk(c, chunks[c])
    assert w.done_chunks() == {0, 1, 2, 3, 4}
    background = np.full((24, 32, 3), 90, np.uint8)
    meta = w.finalize({"label_schema": {"family": "gantry", "required": ["x_mm", "y_mm", "z_mm", "obj_idx"]}},
                      background=background, expected_chunks=5, progress=False)
    ds = tmp_path / "cnc_mini"
    assert sorted(p.name for p in ds.iterdir()) == ["background.png", "metadata.json", "train", "val"]
    expected = {s: [smp for c in range(5) for smp in chunks[c] if smp[1] == s] for s in ("train", "val")}
    assert expected["val"] and expected["train"]
    for split, samples in expected.items():
        shards = list_shards(ds / split)
        assert [p.name for p in shards] == [f"data-{i:06d}.tar" for i in range(-(-len(samples) // 4))]
        assert (ds / split / "count.txt").read_text().splitlines()[0] == str(len(samples))
        assert read_count(ds / split) == len(samples)
        # exactly what the original T3 loader does: brace-expanded URL, .decode("pil"), tuples
        url = str(ds / split / f"data-{{000000..{len(shards) - 1:06d}}}.tar")
        assert shard_url(ds / split) == url
        got = list(wds.WebDataset(url).decode("pil").to_tuple("__key__", "jpg", "json"))
        assert [g[0] for g in got] == [s[0] for s in samples]  # chunk-id order, then order within the chunk
        for (key, img, labels), (_, _, jpg, want) in zip(got, samples):
            assert isinstance(img, Image.Image) and img.size == (32, 24)
            assert labels == json.loads(json.dumps(want, default=float))
            assert "." not in key
    assert meta["splits"]["train"]["count"] == len(expected["train"])
    assert meta["generation"] == META and meta["label_schema"]["family"] == "gantry"
    # per-channel mean/std over the (here: all) train images, 0-1 scale
    px = np.concatenate([np.asarray(Image.open(io.BytesIO(s[2])), np.float64).reshape(-1, 3) / 255
                         for s in expected["train"]])
    assert meta["img_norm"]["images"] == len(expected["train"])
    assert np.allclose(meta["img_norm"]["mean"], px.mean(0), atol=1e-5)
    assert np.allclose(meta["img_norm"]["std"], px.std(0), atol=1e-5)
    assert meta["image_size"] == [24, 32] and meta["background_image"] == "background.png"
    assert np.array_equal(np.asarray(Image.open(ds / "background.png")), background)
    assert json.loads((ds / "metadata.json").read_text()) == meta
    with pytest.raises(UserError, match="complete; use --overwrite or another --out"):
        DatasetWriter(tmp_path, "cnc_mini", META)
    DatasetWriter(tmp_path, "cnc_mini", META, overwrite=True)  # explicit overwrite starts afresh
    assert not (ds / "train").exists()


def test_same_chunks_in_any_order_give_identical_bytes(tmp_path):
    chunks = make_chunks(4, 3)
    digests = []
    for run, order in enumerate(([0, 1, 2, 3], [3, 1, 0, 2])):
        w = DatasetWriter(tmp_path / f"run{run}", "ds", META, shard_size=5)
        for c in order:
            w.write_chunk(c, chunks[c])
        w.finalize(progress=False)
        files = sorted(p for p in (tmp_path / f"run{run}" / "ds").rglob("*") if p.is_file())
        digests.append({str(p.relative_to(tmp_path / f"run{run}")): p.read_bytes() for p in files})
    assert digests[0] == digests[1]


def test_resume_rules(tmp_path):
    chunks = make_chunks(3, 2)
    w = DatasetWriter(tmp_path, "ds", META)
    w.write_chunk(0, chunks[0])
    (w.parts / ".chunk-00000001.tar.tmp-999").write_bytes(b"truncated")  # what a kill mid-write leaves
    again = DatasetWriter(tmp_path, "ds", dict(META))
    assert again.done_chunks() == {0} and not list(w.parts.glob(".chunk-*"))  # the partial file is cleared
    with pytest.raises(UserError, match=r"different arguments \(n, seed\)") as err:
        DatasetWriter(tmp_path, "ds", dict(META, seed=8, n=5))
    assert str(tmp_path / "ds") in str(err.value)
    with pytest.raises(UserError, match="shard_size"):
        DatasetWriter(tmp_path, "ds", META, shard_size=3)
    for c in (1, 2):
        again.write_chunk(c, chunks[c])
    with pytest.raises(ValueError, match="not written yet"):
        again.finalize(expected_chunks=4, progress=False)
    again.finalize(expected_chunks=3, progress=False)
    assert not (tmp_path / "ds" / ".parts").exists()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="not empty"):
        DatasetWriter(tmp_path, "other", META)
    with pytest.raises(UserError, match="refusing to delete"):
        DatasetWriter(tmp_path, "other", META, overwrite=True)


def test_bad_samples_are_refused(tmp_path):
    rng = np.random.default_rng(0)
    w = DatasetWriter(tmp_path, "ds", META)
    for sample, why in (((("a.b", "train", jpeg(rng), {})), "no dots"),
                        (("a", "test", jpeg(rng), {}), "split"),
                        (("a", "train", b"PNG", {}), "JPEG"),
                        (("a", "train", jpeg(rng), {"x_mm": float("nan")}), "finite")):
        with pytest.raises(ValueError, match=why):
            w.write_chunk(0, [sample])
    assert w.done_chunks() == set()
    with pytest.raises(UserError, match="meta"):
        DatasetWriter(tmp_path, "ds2", {"seed": object()})


def test_assign_split_is_deterministic_and_by_group():
    splits = [assign_split(g, 1, 0.2) for g in range(5000)]
    assert splits == [assign_split(g, 1, 0.2) for g in range(5000)]
    assert 0.18 < splits.count("val") / 5000 < 0.22
    assert splits != [assign_split(g, 2, 0.2) for g in range(5000)]
    assert {assign_split(g, 1, 0.0) for g in range(100)} == {"train"}
    assert {assign_split(g, 1, 1.0) for g in range(100)} == {"val"}
    with pytest.raises(UserError):
        assign_split(0, 1, 1.5)


CHILD = r"""
import sys, io, numpy as np
from PIL import Image
from tacsim.dataset.shards import DatasetWriter
root = sys.argv[1]
w = DatasetWriter(root, "ds", {"seed": 1})
rng = np.random.default_rng(0)
for c in range(10_000):
    if c in w.done_chunks():
        continue
    samples = []
    for k in range(20):
        buf = io.BytesIO()
        Image.fromarray(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(buf, format="JPEG")
        samples.append((f"s{c:05d}_{k:02d}", "train" if k % 5 else "val", buf.getvalue(), {"c": c, "k": k}))
    w.write_chunk(c, samples)
    print(c, flush=True)
"""


def test_kill_9_loses_only_chunks_in_flight(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)], stdout=subprocess.PIPE, env=env)
    try:
        for _ in range(4):  # let a few chunks commit, then kill without warning
            proc.stdout.readline()
        time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    w = DatasetWriter(tmp_path, "ds", {"seed": 1})
    done = sorted(w.done_chunks())
    assert len(done) >= 4 and done == list(range(len(done)))
    for c in done:  # every committed chunk is complete
        with tarfile.open(w.chunk_path(c)) as tar:
            assert len(tar.getnames()) == 40
    w.finalize(progress=False)
    keys = [k for split in ("train", "val") for k, _, _ in
            wds.WebDataset(shard_url(tmp_path / "ds" / split), shardshuffle=False).to_tuple("__key__", "jpg", "json")]
    assert len(keys) == len(set(keys)) == 20 * len(done)
