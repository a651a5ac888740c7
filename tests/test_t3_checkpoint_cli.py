"""`t3 info` and `t3 encode` on our checkpoints and on the original component layout."""
import json

import numpy as np
import pytest
import torch
from PIL import Image

from tacsim.t3.checkpoint import export_original, save_checkpoint
from tacsim.t3.cli import main
from tacsim.t3.cli.encode import preprocess
from tacsim.t3.model import build_t3, param_counts

IMG = 64
NORM = {"cnc_mini": {"sensor": "mini", "mean": [0.3, 0.4, 0.5], "std": [0.2, 0.25, 0.3]},
        "panda_mini": {"sensor": "mini", "mean": [0.5, 0.4, 0.3], "std": [0.3, 0.25, 0.2]}}


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("t3cli")
    torch.manual_seed(0)
    model = build_t3("tiny", {"mini": "mini", "svelte": "mini", "wedge": "wedge"},
                     {"cls_cnc": {"type": "cls", "out": 6}, "pose_estimation_3d": {"type": "pose", "out": 3}},
                     img_size=IMG).eval()
    save_checkpoint(root / "ours", model, {"step": 42, "image_norm": NORM})
    export_original(model, root / "t3_tiny")
    rng = np.random.default_rng(0)
    (root / "imgs").mkdir()
    for i in range(3):  # non-square, like real sensor frames
        Image.fromarray(rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)).save(root / "imgs" / f"f{i}.png")
    (root / "bad.jpg").write_bytes(b"not a jpeg")
    return root, model


def test_info_on_our_checkpoint(checkpoints, capsys):
    root, model = checkpoints
    assert main(["info", str(root / "ours")]) == 0
    out = capsys.readouterr().out
    assert "tacsim T3 checkpoint" in out and "size: tiny  (D=192, 3 heads" in out and "img_size: 64" in out
    assert "svelte         -> mini   (zero-shot" in out
    assert "cls_cnc                      cls   6" in out and "pose_estimation_3d           pose  3" in out
    assert "weights: model.safetensors" in out and "match the architecture" in out and "step=42" in out
    assert main(["info", str(root / "ours"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["params"] == param_counts(model)
    assert info["encoders"] == {"mini": "mini", "svelte": "mini", "wedge": "wedge"}


def test_info_on_original_layout(checkpoints, capsys):
    root, model = checkpoints
    assert main(["info", str(root / "t3_tiny")]) == 0
    out = capsys.readouterr().out
    assert "original t3 layout" in out and "size: tiny" in out and "inferred from the tensor widths (D=192)" in out
    assert "img_size: 64" in out and "cls_cnc" in out
    assert f"{param_counts(model)['total'] / 1e6:.2f}M" in out
    assert main(["info", str(root / "t3_tiny"), "--size", "tiny"]) == 0
    assert "named with --size" in capsys.readouterr().out
    assert main(["info", str(root / "t3_tiny"), "--size", "large"]) == 2
    assert "D=192 (that is size tiny), but size 'large' has D=1024" in capsys.readouterr().err


def test_encode_matches_model_embed(checkpoints, capsys):
    root, model = checkpoints
    out = root / "emb.npy"
    assert main(["encode", "--checkpoint", str(root / "ours"), "--sensor", "svelte", str(root / "imgs"),
                 str(root / "imgs" / "f0.png"), "--out", str(out), "--pool", "both", "--batch-size", "2"]) == 0
    emb = np.load(out)
    assert emb.shape == (4, 384) and emb.dtype == np.float32
    names = (root / "emb.paths.txt").read_text().split()
    assert [n.rsplit("/", 1)[-1] for n in names] == ["f0.png", "f1.png", "f2.png", "f0.png"]
    # svelte has no normalisation of its own: ImageNet's; by hand: 73 px resize, 64 px centre crop
    transform = preprocess(IMG, (0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
    x = torch.stack([transform(Image.open(n).convert("RGB")) for n in names])
    assert x.shape == (4, 3, 64, 64)
    with torch.no_grad():
        expect = model.embed(x, "mini", pool="both").numpy()
    np.testing.assert_allclose(emb, expect, atol=1e-5)
    assert np.array_equal(emb[0], emb[3])
    assert "ImageNet" in capsys.readouterr().out


def test_encode_uses_checkpoint_normalisation(checkpoints, capsys):
    root, model = checkpoints
    out = root / "emb_mini.npy"
    assert main(["encode", "--checkpoint", str(root / "ours"), "--sensor", "mini", str(root / "imgs" / "f1.png"),
                 "--out", str(out)]) == 0
    assert "cnc_mini, panda_mini (averaged)" in capsys.readouterr().out
    transform = preprocess(IMG, (0.4, 0.4, 0.4), (0.25, 0.25, 0.25))  # the two datasets' mean/std averaged
    x = transform(Image.open(root / "imgs" / "f1.png").convert("RGB"))[None]
    with torch.no_grad():
        np.testing.assert_allclose(np.load(out), model.embed(x, "mini", "cls").numpy(), atol=1e-5)
    assert main(["encode", "--checkpoint", str(root / "ours"), "--sensor", "mini", "--dataset", "cnc_mini",
                 str(root / "imgs" / "f1.png"), "--out", str(out)]) == 0
    transform = preprocess(IMG, NORM["cnc_mini"]["mean"], NORM["cnc_mini"]["std"])
    with torch.no_grad():
        expect = model.embed(transform(Image.open(root / "imgs" / "f1.png").convert("RGB"))[None], "mini", "cls")
    np.testing.assert_allclose(np.load(out), expect.numpy(), atol=1e-5)
    # the original layout works too (size inferred), mean pooling
    assert main(["encode", "--checkpoint", str(root / "t3_tiny"), "--sensor", "wedge", str(root / "imgs"),
                 "--out", str(root / "emb_orig.npy"), "--pool", "mean"]) == 0
    assert np.load(root / "emb_orig.npy").shape == (3, 192)


def test_encode_bad_input(checkpoints, capsys):
    root, _ = checkpoints
    base = ["encode", "--checkpoint", str(root / "ours")]
    cases = [(["--sensor", "digit", str(root / "imgs"), "--out", str(root / "e.npy")],
              "sensor/encoder 'digit' is not in this model; allowed: mini, svelte, wedge"),
             (["--sensor", "mini", str(root / "bad.jpg"), "--out", str(root / "e.npy")], "bad.jpg: cannot read"),
             (["--sensor", "mini", str(root / "missing.png"), "--out", str(root / "e.npy")], "no such image"),
             (["--sensor", "mini", str(root / "imgs"), "--out", str(root / "e.txt")], "must be a .npy file"),
             (["--sensor", "mini", "--dataset", "visgel", str(root / "imgs"), "--out", str(root / "e.npy")],
              "--dataset 'visgel'")]
    for args, message in cases:
        assert main(base + args) == 2
        assert message in capsys.readouterr().err
    assert main(["encode", "--checkpoint", str(root / "nowhere"), "--sensor", "mini", str(root / "imgs"),
                 "--out", str(root / "e.npy")]) == 2
    assert "checkpoint directory not found" in capsys.readouterr().err
