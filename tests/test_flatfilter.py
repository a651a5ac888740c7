"""Flat-frame filter on taxim's real GelSight frames (no-contact frame, real 2 mm ball presses) and on
frames rendered by tacsim's own sensor + contact engine."""
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

import taxim
from tacsim.cli import main
from tacsim.dataset.flatfilter import THRESHOLDS, flat_reference, is_flat, paper_score, robust_score
from tacsim.dataset.shards import DatasetWriter

CALIB = Path(taxim.__file__).parent / "calib"


def real_frames(sensor, scale=1.0):
    """taxim's dataPack.npz: f0 = real no-contact frame, imgs = real ball presses (cv2 BGR -> RGB)."""
    data = np.load(CALIB / sensor / "dataPack.npz")
    resize = (lambda a: cv2.resize(a, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)) if scale != 1 \
        else (lambda a: a)
    flat = resize(np.ascontiguousarray(data["f0"][..., ::-1]))
    presses = [resize(np.ascontiguousarray(im[..., ::-1])) for im in data["imgs"]]
    return flat, presses


def jpeg_roundtrip(img, quality):
    ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])


def noisy(flat, std, rng):
    return np.clip(flat + rng.normal(0, std, flat.shape), 0, 255).round().astype(np.uint8)


@pytest.mark.parametrize("sensor,scale", [("gelsight", 1.0), ("gelsight_mini", 0.5)])
def test_real_frames_robust_metric_separates_and_paper_metric_fails(sensor, scale):
    rng = np.random.default_rng(0)
    flat, presses = real_frames(sensor, scale)
    presses = presses[::4]  # 12 (GelSight) / 6 (Mini) of the real presses keep the test fast
    robust = [robust_score(p, flat) for p in presses]
    assert min(robust) > 40 > THRESHOLDS["robust"]                # every real press is contact, by far
    no_contact = [noisy(flat, std, rng) for std in (0.5, 2, 5, 8, 12)]
    no_contact += [jpeg_roundtrip(noisy(flat, std, rng), 75) for std in (2, 8)]
    assert max(robust_score(f, flat) for f in no_contact) < 0.75 * THRESHOLDS["robust"]
    assert all(is_flat(f, flat) for f in no_contact) and not any(is_flat(p, flat) for p in presses)
    # a press faded to 20% of its contrast is still detected
    faded = [np.clip(flat + 0.2 * (p.astype(float) - flat), 0, 255).round().astype(np.uint8) for p in presses]
    assert min(robust_score(f, flat) for f in faded) > THRESHOLDS["robust"]
    # a global brightness offset (exposure drift) alone is not contact
    assert is_flat(np.clip(flat.astype(int) + 12, 0, 255).astype(np.uint8), flat)
    # the paper's metric: real presses look flat (about 2), pure pixel noise of std 2 looks like contact
    paper = [paper_score(p, flat) for p in presses]
    assert max(paper) < THRESHOLDS["paper"]
    assert paper_score(noisy(flat, 2, rng), flat) > THRESHOLDS["paper"]


def test_paper_metric_value_on_a_known_image():
    """A single grey spot of height a on N pixels: Laplacian values -4a and 4 x a, so var = 20 a^2 / N."""
    flat = np.full((40, 50, 3), 100, np.uint8)
    img = flat.copy()
    img[20, 25] = 130
    n = 40 * 50
    assert paper_score(img, flat) == pytest.approx(np.sqrt(20 * 30 ** 2 / n - (0 / n) ** 2), rel=1e-9)
    assert paper_score(flat, flat) == 0.0


def test_flat_reference_is_the_median():
    rng = np.random.default_rng(1)
    flat, _ = real_frames("gelsight_mini", 0.25)
    frames = [noisy(flat, 4, rng) for _ in range(9)]
    ref = flat_reference(frames)
    assert np.abs(ref.astype(int) - flat).mean() < 0.5 * np.abs(frames[0].astype(int) - flat).mean()


def write_dataset(root, name, frames, with_has_contact=True, background=None):
    w = DatasetWriter(root, name, {"seed": 0})
    samples = []
    for i, (img, contact) in enumerate(frames):
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="JPEG", quality=90)
        labels = {"has_contact": contact} if with_has_contact else {"i": i}
        samples.append((f"f{i:03d}", "val" if i % 3 == 0 else "train", buf.getvalue(), labels))
    w.write_chunk(0, samples)
    w.finalize(background=background, progress=False)
    return root / name


def test_flat_filter_command(tmp_path, capsys):
    rng = np.random.default_rng(2)
    flat, presses = real_frames("gelsight", 0.5)
    frames = [(p, True) for p in presses[:6]] + [(noisy(flat, 2, rng), False) for _ in range(6)]
    ds = write_dataset(tmp_path, "real", frames)
    assert main(["flat-filter", str(ds), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["flat_source"] == "median of 6 has_contact=false frames"
    assert all(f["flat"] != f["has_contact"] for f in result["frames"])   # robust: every frame right
    assert main(["flat-filter", str(ds), "--json", "--metric", "paper"]) == 0
    paper = json.loads(capsys.readouterr().out)
    assert all(f["flat"] for f in paper["frames"] if f["has_contact"])  # paper: presses all called flat
    assert main(["flat-filter", str(ds)]) == 0
    out = capsys.readouterr().out
    assert "agrees with has_contact on" in out and "train:" in out

    # no has_contact labels: the metadata background, or --flat, is the reference
    ds2 = write_dataset(tmp_path, "bg", frames, with_has_contact=False, background=flat)
    assert main(["flat-filter", str(ds2), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["flat_source"] == "metadata background background.png"
    assert {f["key"]: f["flat"] for f in result["frames"]} == {f"f{i:03d}": not c for i, (_, c) in enumerate(frames)}
    flat_png = tmp_path / "flat.png"
    cv2.imwrite(str(flat_png), flat[..., ::-1])
    assert main(["flat-filter", str(ds2), "--flat", str(flat_png), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["flat_source"].startswith("--flat")
    assert main(["flat-filter", str(ds2), "--flat", str(tmp_path / "nope.png")]) == 2
    assert "not a readable image" in capsys.readouterr().err
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), flat[:10, :10])
    assert main(["flat-filter", str(ds2), "--flat", str(small)]) == 2
    assert "is 240x320 (HxW) but the flat frame (--flat" in capsys.readouterr().err


def test_rendered_contact_and_no_contact_frames():
    """tacsim's own frames: the mini sensor pressed by gantry probes at its lowest gantry force vs noise-only."""
    from tacsim.sensors import load_sensor

    from tacsim.mechanics.engine import press
    from tacsim.probes import get_probe
    from tacsim.probes.raster import heightfield, pose_matrix

    sensor = load_sensor("mini")
    rng = np.random.default_rng(0)
    background = sensor.background()
    force = sensor.force_range_N[0]
    contact = []
    for name, x, y in (("dome_a", -3.0, 2.0), ("letters_t3", 2.0, -1.0)):
        res = press(sensor, heightfield(sensor.grid, get_probe(name).mesh, pose_matrix(x, y, 0.0, 30.0)), force=force)
        assert res.force_N == pytest.approx(force, rel=0.05)
        contact.append(sensor.render(res, rng=rng))
    no_contact = [sensor.render(None, rng=rng) for _ in range(3)]
    robust_c = [robust_score(im, background) for im in contact]
    robust_n = [robust_score(im, background) for im in no_contact]
    assert min(robust_c) > THRESHOLDS["robust"] > 2 * max(robust_n)
    # the paper's metric calls the rendered noise-only frames contact too
    assert min(paper_score(im, background) for im in no_contact) > THRESHOLDS["paper"]
