"""The batched press path (tacsim.mechanics.batch, `tacsim generate --batch N`; the GPU path, here on the CPU)
agrees with one press at a time within the solver tolerance (issue 19, item 2)."""
import json

import numpy as np
import pytest

from tacsim.cli import main as tacsim


def test_batched_presses_agree_with_single_presses(small_spec):
    import torch

    from tacsim.mechanics.batch import press_batch
    from tacsim.mechanics.engine import press
    from tacsim.probes import gantry_probes
    from tacsim.protocols.gantry import Gantry, GantryParams, probe_heightfield
    from tacsim.sensors import load_sensor

    s = load_sensor(small_spec)
    g = Gantry(s, gantry_probes(), GantryParams(n_probes=6, seed=3))
    zs, fs = [], []
    for seq in range(8):
        pl = g.placement(seq)
        zs.append(probe_heightfield(s.grid, g.probes[pl.probe_index], pl.x, pl.y, pl.rot))
        fs.append(pl.force)
    fs[1] = 0.0  # a zero force: no contact (left to the single-press path)
    single = [press(s, z, force=f) for z, f in zip(zs, fs)]
    batch = press_batch(s, zs, fs)
    for a, b in zip(single, batch):
        assert b.force_N == pytest.approx(a.force_N, rel=1e-5, abs=1e-9)
        assert b.depth_mm == pytest.approx(a.depth_mm, rel=1e-4, abs=1e-7)
        assert b.contact_area_mm2 == pytest.approx(a.contact_area_mm2, rel=0.02, abs=1e-9)
        scale = max(float(a.uz.abs().max()), 1e-9)
        assert float((a.uz - b.uz).abs().max()) / scale < 1e-3
        assert float((a.pressure - b.pressure).abs().max()) <= 0.02 * max(float(a.pressure.max()), 1e-9)
        frames = [s.render(r, noise=False).astype(int) for r in (a, b)]
        assert np.abs(frames[0] - frames[1]).max() <= 2
    assert batch[1].force_N == 0 and batch[1].contact_area_mm2 == 0
    with pytest.raises(ValueError, match="forces"):
        press_batch(s, zs[:2], fs[:1])
    assert torch.is_tensor(batch[0].uz)


def test_generate_batch_gives_the_same_dataset_within_jpeg_noise(small_spec, tmp_path, capsys):
    from tests.test_generate import read_samples

    common = ["generate", "--sensor", str(small_spec), "--probes", "3", "-n", "30", "--seed", "2"]
    assert tacsim(common + ["--batch", "0", "--out", str(tmp_path / "one")]) == 0
    assert tacsim(common + ["--batch", "8", "--out", str(tmp_path / "batched")]) == 0
    # by default a plain gantry run batches its chunks' presses: the same run as an explicit --batch 25
    assert tacsim(common + ["--out", str(tmp_path / "auto")]) == 0
    meta = json.loads((tmp_path / "auto" / "cnc_mini_small" / "metadata.json").read_text())
    assert meta["generation"]["batch"] == 25
    assert "batch" not in json.loads((tmp_path / "one" / "cnc_mini_small" / "metadata.json").read_text())["generation"]
    a = read_samples(tmp_path / "one" / "cnc_mini_small")
    b = read_samples(tmp_path / "batched" / "cnc_mini_small")
    assert a.keys() == b.keys() and len(a) == 30
    for key in a:
        (sa, ia, la), (sb, ib, lb) = a[key], b[key]
        assert sa == sb and la["probe"] == lb["probe"] and la["x_mm"] == lb["x_mm"]
        assert lb["force_N"] == pytest.approx(la["force_N"], rel=1e-5, abs=1e-9)
        assert lb["depth_mm"] == pytest.approx(la["depth_mm"], rel=1e-4, abs=1e-7)
        assert np.abs(ia.astype(int) - ib.astype(int)).mean() < 0.5
    # shear frames are not batched: one clear line, exit 2, nothing written
    capsys.readouterr()
    assert tacsim(common + ["--batch", "8", "--shear", "2", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --batch 8") and "--shear" in err[0]
    assert not (tmp_path / "bad" / "cnc_mini_small").exists()
    # ... and shear runs without --batch are solved one press at a time, without a word
    assert tacsim(common + ["-n", "6", "--shear", "2", "--out", str(tmp_path / "shear")]) == 0
    assert "batch" not in json.loads((tmp_path / "shear" / "cnc_mini_small" / "metadata.json").read_text())["generation"]
