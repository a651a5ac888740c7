"""T3 model: sizes, parameter names, decoders, MAE loss, pose towers, zero-shot encoder maps, input sizes."""
import math

import pytest
import torch
import torch.nn.functional as F

from tacsim.errors import UserError
from tacsim.t3.model import (SIZES, build_t3, mae_loss, mae_reconstruction, param_counts, patchify, resize_pos_embed,
                             sincos_pos_embed, unpatchify)

IMG = 64  # 4x4 patches: cheap on CPU
DECODERS = {"mae_recon_single": {"type": "mae"}, "cls_cnc": {"type": "cls", "out": 6},
            "variance_estimation": {"type": "reg", "out": 1}, "pose_estimation_3d": {"type": "pose", "out": 3},
            "pose_estimation_6d_wedge": {"type": "pose", "out": 9}}


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_t3("tiny", {"wedge": "wedge", "mini": "mini", "svelte": "wedge"}, DECODERS, img_size=IMG).eval()


def images(n=2, seed=0, size=IMG):
    return torch.randn(n, 3, size, size, generator=torch.Generator().manual_seed(seed))


def test_paper_parameter_totals():
    # five encoders + trunk at 224 reproduce the paper's 12/45/174/308M as 11.6/44.4/173.8/307.3M
    paper = {"tiny": 11.6, "small": 44.4, "medium": 173.8, "large": 307.3}
    for size, (width, heads) in SIZES.items():
        with torch.device("meta"):  # shapes only
            m = build_t3(size, ["gs_green", "digit", "mini", "wedge", "svelte"], {})
        counts = param_counts(m)
        assert abs(counts["total"] / 1e6 - paper[size]) <= 0.1, (size, counts["total"])
        assert counts["total"] == sum(counts["encoders"].values()) + counts["trunk"]
        assert m.embed_dim == width and m.trunk.blocks[0].attn.num_heads == heads
        assert len(m.trunk.blocks) == 9 and all(len(e.blocks) == 3 for e in m.encoders.values())


def _keys(module):
    return set(module.state_dict())


def _block_keys(prefix, n):
    parts = ["norm1", "attn.qkv", "attn.proj", "norm2", "mlp.fc1", "mlp.fc2"]
    return {f"{prefix}.{i}.{p}.{w}" for i in range(n) for p in parts for w in ("weight", "bias")}


def test_parameter_names_match_released_layout(model):
    # the key lists written out from shared/FOTA_FORMAT.md
    enc = {"cls_token", "pos_embed", "patch_embed.proj.weight", "patch_embed.proj.bias"} | _block_keys("blocks", 3)
    assert _keys(model.encoders["wedge"]) == enc
    assert model.encoders["wedge"].pos_embed.shape == (1, 17, 192)
    assert _keys(model.trunk) == _block_keys("blocks", 9) | {"norm.weight", "norm.bias"}
    mlp = {f"model.{i}.{w}" for i in (0, 2, 5, 8) for w in ("weight", "bias")}
    assert _keys(model.decoders["cls_cnc"]) == mlp
    assert [model.decoders["cls_cnc"].model[i].out_features for i in (0, 2, 5, 8)] == [256, 128, 64, 6]
    bn = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
    pose = {f"conv_layers.0.{c}.weight" for c in ("conv1", "conv2", "downsample.0")}
    pose |= {f"conv_layers.0.{b}.{w}" for b in ("bn1", "bn2", "downsample.1") for w in bn}
    pose |= {f"conv_layers.1.{c}.weight" for c in ("conv1", "conv2")}
    pose |= {f"conv_layers.1.{b}.{w}" for b in ("bn1", "bn2") for w in bn}
    pose |= {f"branch_fc.1.{w}" for w in ("weight", "bias")}
    pose |= {f"output_fc.{i}.{w}" for i in (0, 2, 5) for w in ("weight", "bias")}
    head = model.decoders["pose_estimation_6d_wedge"]
    assert _keys(head) == pose
    assert head.conv_layers[0].conv1.stride == (2, 2) and head.branch_fc[1].out_features == 96
    assert [head.output_fc[i].out_features for i in (0, 2, 5)] == [256, 64, 9]
    mae = {"mask_token", "decoder_pos_embed", "decoder_embed.weight", "decoder_embed.bias", "decoder_norm.weight",
           "decoder_norm.bias", "decoder_pred.weight", "decoder_pred.bias"} | _block_keys("decoder_blocks", 8)
    dec = model.decoders["mae_recon_single"]
    assert _keys(dec) == mae
    assert dec.decoder_embed.weight.shape == (512, 192) and dec.decoder_pred.weight.shape == (768, 512)
    assert dec.decoder_blocks[0].attn.num_heads == 16 and not dec.decoder_pos_embed.requires_grad


def test_heads_output_shapes_and_pooling(model):
    x = images(3)
    with torch.no_grad():
        tokens = model.tokens(x, "wedge")
        assert tokens.shape == (3, 17, 192)
        cls = model(x, "wedge", "cls_cnc")["pred"]
        reg = model(x, "wedge", "variance_estimation")["pred"]
        assert cls.shape == (3, 6) and reg.shape == (3, 1)
        # cls head reads the cls token, reg head the mean of the patch tokens
        assert torch.allclose(cls, model.decoders["cls_cnc"].model(tokens[:, 0]), atol=1e-6)
        assert torch.allclose(reg, model.decoders["variance_estimation"].model(tokens[:, 1:].mean(1)), atol=1e-6)
        both = model.embed(x, "wedge", pool="both")
        assert both.shape == (3, 384)
        assert torch.allclose(both[:, :192], model.embed(x, "wedge", "cls"), atol=1e-6)
        assert torch.allclose(both[:, 192:], tokens[:, 1:].mean(1), atol=1e-6)


def test_pose_towers_run_separately_and_order_matters(model):
    x1, x2 = images(2, seed=1), images(2, seed=2)
    head = model.decoders["pose_estimation_6d_wedge"]
    with torch.no_grad():
        pred = model((x1, x2), "wedge", "pose_estimation_6d_wedge")["pred"]
        # by hand: each image through encoder + trunk on its own, the shared conv branch per tower, then the MLP
        f1 = head.branch(model.tokens(x1, "wedge"))
        f2 = head.branch(model.tokens(x2, "wedge"))
        by_hand = head.output_fc(torch.cat([f1, f2], dim=1))
        swapped = model((x2, x1), "wedge", "pose_estimation_6d_wedge")["pred"]
    assert pred.shape == (2, 9)
    assert torch.allclose(pred, by_hand, atol=1e-5)
    assert not torch.allclose(pred, swapped, atol=1e-4)
    with pytest.raises(UserError, match="pair"):
        model(x1, "wedge", "pose_estimation_3d")


def test_pose_pairs_by_index_equal_the_two_batches(model):
    """images + pairs [2, B] (each image encoded once, e.g. a batch against a roll of itself) gives what the
    two image batches give, in eval and in train mode (BatchNorm sees each tower's batch)."""
    x = images(4, seed=3)
    pairs = torch.stack([torch.arange(4), torch.arange(4).roll(1)])
    try:
        for train in (False, True):
            model.train(train)
            torch.manual_seed(0)
            by_index = model(x, "wedge", "pose_estimation_3d", pairs=pairs)["pred"]
            torch.manual_seed(0)
            by_batches = model((x, x.roll(1, 0)), "wedge", "pose_estimation_3d")["pred"]
            assert torch.allclose(by_index, by_batches, atol=1e-5)
    finally:
        model.eval()
    with pytest.raises(UserError, match="pairs"):
        model(x, "wedge", "cls_cnc", pairs=pairs)


def test_mae_loss_masking_and_reconstruction(model):
    x = images(2)
    g = torch.Generator().manual_seed(0)
    out = model(x, "mini", "mae_recon_single", mask_ratio=0.75, generator=g)
    L = (IMG // 16) ** 2
    assert out["pred"].shape == (2, L, 768) and out["mask"].shape == (2, L)
    assert (out["mask"].sum(1) == L - int(L * 0.25)).all()  # 12 of 16 patches hidden per image
    # the loss by hand: per-patch normalised targets (unbiased variance + 1e-6), mean over hidden patches only
    patches = patchify(x)
    target = (patches - patches.mean(-1, keepdim=True)) / (patches.var(-1, keepdim=True) + 1e-6).sqrt()
    hidden = out["mask"].bool()
    expect = ((out["pred"] - target) ** 2)[hidden].mean()
    assert torch.allclose(out["loss"], expect, rtol=1e-5)
    # the same generator seed gives the same mask; another seed another mask
    again = model(x, "mini", "mae_recon_single", mask_ratio=0.75, generator=torch.Generator().manual_seed(0))
    other = model(x, "mini", "mae_recon_single", mask_ratio=0.75, generator=torch.Generator().manual_seed(1))
    assert torch.equal(again["mask"], out["mask"]) and not torch.equal(other["mask"], out["mask"])
    # a perfect prediction reconstructs the input exactly; visible patches are always the input's
    recon = mae_reconstruction(x, target, out["mask"])
    assert torch.allclose(recon, x, atol=1e-4)
    recon0 = mae_reconstruction(x, torch.zeros_like(target), out["mask"])
    keep = (1 - out["mask"])[..., None].bool().expand_as(patches)
    assert torch.allclose(patchify(recon0)[keep], patches[keep])
    assert torch.allclose(unpatchify(patches), x)
    assert mae_loss(x, target, out["mask"]).item() < 1e-10
    with pytest.raises(UserError, match="mask_ratio"):
        model(x, "mini", "mae_recon_single", mask_ratio=1.0)


def test_training_steps_reduce_loss():
    torch.manual_seed(0)
    m = build_t3("tiny", ["wedge"], {"cls": {"type": "cls", "out": 3}, "mae": {"type": "mae"}}, img_size=IMG)
    x = images(8, seed=3)
    y = torch.arange(8) % 3
    # the classification path only (AdamW over the idle 26M-parameter MAE decoder would cost most of the time)
    opt = torch.optim.AdamW([p for n, p in m.named_parameters() if not n.startswith("decoders.mae")], lr=1e-3)
    losses = []
    for _ in range(8):
        loss = F.cross_entropy(m(x, "wedge", "cls")["pred"], y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses
    # the MAE step trains encoder, trunk and decoder (not the fixed sin-cos decoder positions)
    m.zero_grad()
    m(x, "wedge", "mae", generator=torch.Generator().manual_seed(0))["loss"].backward()
    assert m.encoders["wedge"].patch_embed.proj.weight.grad.abs().sum() > 0
    assert m.trunk.blocks[8].mlp.fc2.weight.grad.abs().sum() > 0
    assert m.decoders["mae"].decoder_pred.weight.grad.abs().sum() > 0
    assert m.decoders["mae"].decoder_pos_embed.grad is None


def test_zero_shot_encoder_map(model):
    assert set(model.encoders) == {"wedge", "mini"}  # svelte borrows wedge's encoder, no third copy
    x = images(2)
    with torch.no_grad():
        a = model(x, "svelte", "cls_cnc")["pred"]
        b = model(x, "wedge", "cls_cnc")["pred"]
        c = model(x, "mini", "cls_cnc")["pred"]
    assert torch.equal(a, b) and not torch.allclose(a, c)
    with pytest.raises(UserError, match="digit.*allowed: mini, svelte, wedge"):
        model(x, "digit", "cls_cnc")
    with pytest.raises(UserError, match="cls_yuan"):
        model(x, "wedge", "cls_yuan18_smoothness")


def test_other_input_sizes_and_position_interpolation():
    m96 = build_t3("tiny", ["wedge"], {"c": {"type": "cls", "out": 2}}, img_size=96)
    assert m96.encoders["wedge"].pos_embed.shape == (1, 37, 192)
    assert m96(images(1, size=96), "wedge", "c")["pred"].shape == (1, 2)
    with pytest.raises(UserError, match=r"\[B, 3, 96, 96\]"):
        m96(images(1, size=64), "wedge", "c")
    # interpolation keeps the cls row, keeps a constant field constant and matches bicubic on the grid
    pe = sincos_pos_embed(192, 14)[None]
    small = resize_pos_embed(pe, 4)
    assert small.shape == (1, 17, 192) and torch.equal(small[:, 0], pe[:, 0])
    grid = pe[:, 1:].reshape(1, 14, 14, 192).permute(0, 3, 1, 2)
    ref = F.interpolate(grid, size=(4, 4), mode="bicubic", align_corners=False).permute(0, 2, 3, 1).reshape(1, 16, 192)
    assert torch.allclose(small[:, 1:], ref)
    const = torch.full((1, 197, 8), 0.5)
    assert torch.allclose(resize_pos_embed(const, 6), torch.full((1, 37, 8), 0.5), atol=1e-6)


def test_bad_specs_fail_with_clear_messages():
    cases = [({"d": {"type": "seg"}}, "type 'seg' is unknown"), ({"d": {"type": "cls"}}, "'out'"),
             ({"d": {"type": "pose", "out": 6}}, "out 3 .* or 9"), ({"d": {"type": "reg", "out": 1, "pool": 1}},
                                                                   "unknown key"), ({"d": "cls"}, "mapping")]
    for decoders, message in cases:
        with pytest.raises(UserError, match=message):
            build_t3("tiny", ["wedge"], decoders, img_size=IMG)
    with pytest.raises(UserError, match="size 'huge' is unknown"):
        build_t3("huge", ["wedge"], {})
    with pytest.raises(UserError, match="multiple of the patch size"):
        build_t3("tiny", ["wedge"], {}, img_size=100)
    with pytest.raises(UserError, match="pool"):
        build_t3("tiny", ["wedge"], {}, img_size=IMG).embed(images(1), "wedge", pool="max")


def test_sincos_table_shape_and_cls_row():
    pe = sincos_pos_embed(64, 4)
    assert pe.shape == (17, 64) and torch.equal(pe[0], torch.zeros(64))
    table = pe[1:].reshape(4, 4, 64)  # [row, column, channel]
    # first half encodes the column (constant down a column), second half the row (constant along a row)
    assert torch.allclose(table[:, :, :32], table[:1, :, :32].expand(4, 4, 32))
    assert torch.allclose(table[:, :, 32:], table[:, :1, 32:].expand(4, 4, 32))
    assert math.isclose(float(table[0, 0, 16]), 1.0)  # cos(0) of the column part
    assert len({tuple(r.tolist()) for r in pe[1:]}) == 16  # every position distinct


def test_attention_fp32_is_timms_and_bf16_cpu_matmuls_match_the_fused_kernel():
    from timm.layers import Attention as TimmAttention

    from tacsim.t3.model import Attention

    torch.manual_seed(0)
    attn = Attention(192, 3, qkv_bias=True)
    x = torch.randn(4, 17, 192, requires_grad=True)
    # fp32: exactly timm's forward (the fused kernel), so weights and outputs match the released code bit for bit
    assert torch.equal(attn(x), TimmAttention.forward(attn, x))
    # bf16 autocast on the CPU: explicit matmuls, same function as the fused kernel to bf16 rounding, with gradients
    with torch.autocast("cpu", dtype=torch.bfloat16):
        ours = attn(x)
        Attention.matmul_on_cpu_bf16 = False
        try:
            fused = attn(x)
        finally:
            Attention.matmul_on_cpu_bf16 = True
    ref = TimmAttention.forward(attn, x)
    assert ours.dtype == torch.bfloat16
    assert torch.allclose(ours.float(), ref, atol=3e-2) and torch.allclose(fused.float(), ref, atol=3e-2)
    assert (ours.float() - ref).abs().mean() < 5e-3
    g_ours, = torch.autograd.grad(ours.float().sum(), x)
    g_ref, = torch.autograd.grad(ref.sum(), x)
    assert torch.allclose(g_ours, g_ref, atol=5e-2, rtol=5e-2)
