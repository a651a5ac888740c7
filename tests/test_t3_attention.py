"""t3 attention: the rollout uses the model's own attention, the CLI writes one panel per image."""
import cv2
import numpy as np
import pytest
import torch

from t3_shards import draw, encode
from tacsim.t3.train.attention import attention_rollout, block_attention
from tacsim.t3.checkpoint import save_checkpoint
from tacsim.t3.cli import main as t3_main
from tacsim.t3.model import build_t3

NORM = {"gantry_svelte": {"sensor": "svelte", "mean": [0.3, 0.35, 0.5], "std": [0.2, 0.2, 0.2]}}


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_t3("tiny", {"svelte": "svelte"}, {"cls_cnc": {"type": "cls", "out": 6}}, img_size=32).eval()


def test_block_attention_is_the_attention_the_block_applies(model):
    block = model.encoders["svelte"].blocks[1]
    x = torch.randn(2, 5, 192)
    probs = block_attention(block, x, per_head=True)                      # [B, heads, N, N]
    assert torch.allclose(probs.sum(-1), torch.ones(2, 3, 5), atol=1e-6)
    attn = block.attn
    v = attn.qkv(block.norm1(x)).reshape(2, 5, 3, attn.num_heads, attn.head_dim).permute(2, 0, 3, 1, 4)[2]
    mixed = attn.proj((probs @ v).transpose(1, 2).reshape(2, 5, 192))
    with torch.no_grad():
        assert torch.allclose(mixed, attn(block.norm1(x)), atol=1e-5)     # the block's own (fused) attention


def test_rollout_maps_are_normalised_and_follow_the_image(model):
    x = torch.randn(3, 3, 32, 32)
    maps = attention_rollout(model, x, "svelte")
    for k in ("encoder", "trunk"):
        m = maps[k]
        assert m.shape == (3, 2, 2)
        assert torch.allclose(m.amax(dim=(1, 2)), torch.ones(3)) and torch.allclose(m.amin(dim=(1, 2)), torch.zeros(3))
    assert not torch.allclose(maps["encoder"][0], maps["encoder"][1])    # depends on the input


def test_cli_writes_one_panel_per_image(model, tmp_path, capsys):
    save_checkpoint(tmp_path / "ck", model, {"image_norm": NORM})
    files = []
    for i in range(2):
        f = tmp_path / "img" / f"press{i}.jpg"
        f.parent.mkdir(exist_ok=True)
        f.write_bytes(encode(draw(i, 0.2 * i, -0.1, 0.5, (48, 64), "svelte", np.random.default_rng(i))))
        files.append(f)
    out = tmp_path / "att"
    assert t3_main(["attention", "--checkpoint", str(tmp_path / "ck"), "--sensor", "svelte",
                    str(tmp_path / "img"), "--out", str(out)]) == 0
    assert "gantry_svelte" in capsys.readouterr().out
    pngs = sorted(out.glob("*.png"))
    assert [p.name for p in pngs] == ["press0_attention.png", "press1_attention.png"]
    panel = cv2.imread(str(pngs[0]))
    assert panel.shape == (192, 576, 3)                                  # 32 px input enlarged 6x
    assert np.array_equal(panel[::6, ::6], cv2.resize(panel, (96, 32), interpolation=cv2.INTER_NEAREST))
    assert not np.array_equal(panel[:, :192], panel[:, 192:384])         # the overlay changes the image
    assert t3_main(["attention", "--checkpoint", str(tmp_path / "ck"), "--sensor", "wedge",
                    str(files[0]), "--out", str(out)]) == 2
    assert "sensor/encoder 'wedge' is not in this model" in capsys.readouterr().err
