"""`tacsim generate --probe ... [--depth-range]`: any probes in the given order, depth-controlled presses."""
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
import webdataset as wds
import yaml

from tacsim.cli import main as tacsim



def samples(root):
    ds = root / "cnc_mini_small"
    out = []
    for split in ("train", "val"):
        for shard in sorted((ds / split).glob("*.tar")):
            out += [json.loads(s["json"]) for s in wds.WebDataset(str(shard), shardshuffle=False)]
    return out


def test_any_probes_in_order_with_a_depth_range(small_spec, tmp_path):
    mesh = tmp_path / "box.stl"
    trimesh.creation.box(extents=(3, 3, 2)).export(mesh)
    out = tmp_path / "out"
    assert tacsim(["generate", "--sensor", str(small_spec), "--probe", "sphere:r=2", "--probe", "ridges",
                   "--probe", str(mesh), "-n", "12", "--depth-range", "0.3", "0.6", "--out", str(out)]) == 0
    meta = json.loads((out / "cnc_mini_small" / "metadata.json").read_text())
    assert [(p["obj_idx"], p["name"]) for p in meta["generation"]["probes"]] == [(0, "sphere_r2"), (1, "ridges"),
                                                                                   (2, "box")]
    labels = samples(out)
    assert len(labels) == 12 and {lab["obj_idx"] for lab in labels} == {0, 1, 2}
    for lab in labels:
        assert lab["probe"] == ["sphere_r2", "ridges", "box"][lab["obj_idx"]]
        assert 0.3 - 1e-6 <= lab["depth_mm"] <= 0.6 + 1e-6 and lab["force_N"] > 0


def test_bad_probe_and_range_are_one_line(small_spec, tmp_path, capsys):
    assert tacsim(["generate", "--sensor", str(small_spec), "--probe", "sphere:q=2", "--out", str(tmp_path)]) == 2
    assert "sphere" in capsys.readouterr().err
    assert tacsim(["generate", "--sensor", str(small_spec), "--probe", "nosuch", "--out", str(tmp_path)]) == 2
    assert "--probe 'nosuch'" in capsys.readouterr().err
    assert tacsim(["generate", "--sensor", str(small_spec), "--depth-range", "0.5", "0.2",
                   "--out", str(tmp_path)]) == 2
    assert "--depth-range" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def shard_bytes(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*.tar"))}


def test_randomize_same_seed_same_bytes_and_draws_recorded(small_spec, tmp_path):
    args = ["generate", "--sensor", str(small_spec), "--probe", "sphere:r=2", "-n", "8", "--seed", "5"]
    assert tacsim(args + ["--randomize", "--out", str(tmp_path / "a")]) == 0
    assert tacsim(args + ["--randomize", "--out", str(tmp_path / "b")]) == 0
    assert tacsim(args + ["--out", str(tmp_path / "plain")]) == 0
    a, b = shard_bytes(tmp_path / "a"), shard_bytes(tmp_path / "b")
    assert a and a == b
    assert a != shard_bytes(tmp_path / "plain")
    meta = json.loads((tmp_path / "a" / "cnc_mini_small" / "metadata.json").read_text())
    assert meta["generation"]["randomize"]["stiffness"] == 0.3  # the spec's ranges (defaults)
    labels = samples(tmp_path / "a")
    draws = [lab["randomization"] for lab in labels]
    assert len({json.dumps(d, sort_keys=True) for d in draws}) == len(labels)  # one draw per sequence
    for lab, d in zip(labels, draws):
        assert 0.7 <= d["stiffness"] <= 1.3 and d["thickness"] in (0.9, 1.0, 1.1)
        assert len(d["led_intensity"]) == 3 and lab["force_N"] > 0
    # the drawn stiffness acts: the same placement pressed to the same force goes deeper in a softer gel
    plain = {lab["sequence"]: lab for lab in samples(tmp_path / "plain")}
    for lab in labels:
        p = plain[lab["sequence"]]
        assert lab["force_N"] == pytest.approx(p["force_N"], rel=1e-3)
        if lab["randomization"]["thickness"] == 1.0:
            assert (lab["depth_mm"] > p["depth_mm"]) == (lab["randomization"]["stiffness"] < 1.0)


def test_randomize_ranges_are_validated(small_spec, tmp_path, capsys):
    spec = yaml.safe_load(small_spec.read_text())
    spec["randomize"] = {"stiffness": 1.5}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(spec))
    assert tacsim(["generate", "--sensor", str(bad), "--randomize", "--out", str(tmp_path / "o")]) == 2
    assert "randomize.stiffness" in capsys.readouterr().err


def test_randomized_camera_noise_is_standard_normal():
    from scipy import stats

    from tacsim.sensors.randomize import standard_normal

    z = standard_normal(np.random.default_rng(0), (301, 333, 3))   # an odd count: one Box-Muller pair trimmed
    assert z.shape == (301, 333, 3) and z.dtype == np.float32 and np.isfinite(z).all()
    assert np.array_equal(z, standard_normal(np.random.default_rng(0), (301, 333, 3)))
    assert abs(float(z.mean())) < 0.01 and abs(float(z.std()) - 1) < 0.01
    assert abs(float((np.abs(z) > 3).mean()) / (2 * stats.norm.sf(3)) - 1) < 0.15   # the tails, not only the width
    assert stats.kstest(z.ravel()[::7], "norm").pvalue > 0.01
