"""T3 checkpoints: our format (round trip, atomic writes) and the released component layout (strict import)."""
import json

import numpy as np
import pytest
import torch

from tacsim.errors import UserError
from tacsim.t3 import checkpoint as ckpt
from tacsim.t3.checkpoint import (export_original, import_original, load_checkpoint, load_train_state,
                                  load_weights_into, save_checkpoint)
from tacsim.t3.model import build_t3

IMG = 64
SMALL_DECODERS = {"cls_cnc": {"type": "cls", "out": 6}, "variance_estimation": {"type": "reg", "out": 1},
                  "pose_estimation_3d": {"type": "pose", "out": 3}}


def images(n=2, seed=0, size=IMG):
    return torch.randn(n, 3, size, size, generator=torch.Generator().manual_seed(seed))


def small_model(seed=0, img_size=IMG, decoders=SMALL_DECODERS):
    torch.manual_seed(seed)
    return build_t3("tiny", {"wedge": "wedge", "svelte": "wedge", "mini": "mini"}, decoders, img_size=img_size)


def outputs(model, x):
    model.eval()
    with torch.no_grad():
        return {"cls": model(x, "svelte", "cls_cnc")["pred"], "reg": model(x, "mini", "variance_estimation")["pred"],
                "pose": model((x, x.flip(0)), "wedge", "pose_estimation_3d")["pred"]}


def assert_same_outputs(a, b, x):
    oa, ob = outputs(a, x), outputs(b, x)
    for k in oa:
        assert torch.equal(oa[k], ob[k]), k


def test_round_trip_weights_meta_and_train_state(tmp_path):
    model = small_model()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    model.train()  # one step: moves BatchNorm running statistics and fills the optimizer state
    loss = model((images(4), images(4, 1)), "wedge", "pose_estimation_3d")["pred"].square().mean()
    loss.backward()
    opt.step()
    rng = np.random.default_rng(7)
    meta = {"step": np.int64(12), "label_norm": {"pose_estimation_3d": {"mean": np.zeros(3), "std": np.ones(3)}},
            "config": {"lr": 1e-3}}
    state = {"optimizer": opt.state_dict(), "torch_rng": torch.get_rng_state(), "numpy_rng": rng.bit_generator.state}
    save_checkpoint(tmp_path / "ck", model, meta, state)
    loaded, loaded_meta = load_checkpoint(tmp_path / "ck")
    assert_same_outputs(model, loaded, images(2, 5))
    assert loaded.encoder_map == model.encoder_map and loaded.decoder_specs == model.decoder_specs
    bn = "decoders.pose_estimation_3d.conv_layers.0.bn1.running_mean"
    assert torch.equal(loaded.state_dict()[bn], model.state_dict()[bn]) and model.state_dict()[bn].abs().sum() > 0
    assert loaded_meta == {"step": 12, "label_norm": {"pose_estimation_3d": {"mean": [0.0] * 3, "std": [1.0] * 3}},
                           "config": {"lr": 1e-3}}
    doc = json.loads((tmp_path / "ck" / "checkpoint.json").read_text())
    assert doc["architecture"]["encoders"] == {"wedge": "wedge", "svelte": "wedge", "mini": "mini"}
    back = load_train_state(tmp_path / "ck")
    opt2 = torch.optim.AdamW(loaded.parameters(), lr=1e-3)
    opt2.load_state_dict(back["optimizer"])
    assert opt2.state_dict()["state"][0]["step"] == 1
    rng2 = np.random.default_rng()
    rng2.bit_generator.state = back["numpy_rng"]
    assert rng2.random() == rng.random()
    torch.set_rng_state(back["torch_rng"])
    # no train state -> None
    save_checkpoint(tmp_path / "ck2", model, {})
    assert load_train_state(tmp_path / "ck2") is None


def test_writes_are_atomic(tmp_path, monkeypatch, capsys):
    model = small_model()
    path = tmp_path / "run" / "last"
    save_checkpoint(path, model, {"step": 1})
    save_checkpoint(path, model, {"step": 2})  # replaces the old one
    assert [p.name for p in path.parent.iterdir()] == ["last"]  # no temp or old copies left
    assert load_checkpoint(path)[1] == {"step": 2}

    def crash(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(ckpt, "save_file", crash)  # dies in the middle of writing step 3
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, model, {"step": 3})
    monkeypatch.undo()
    assert [p.name for p in path.parent.iterdir()] == ["last"]
    assert load_checkpoint(path)[1] == {"step": 2}
    # a crash between "old renamed away" and "new renamed in" leaves only the old copy: it is still found
    path.rename(path.parent / ".last.old-1-2")
    assert load_checkpoint(path)[1] == {"step": 2}
    assert "interrupted write" in capsys.readouterr().err
    # never replaces a folder that is not a checkpoint
    other = tmp_path / "data"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(UserError, match="not a checkpoint"):
        save_checkpoint(other, model, {})
    with pytest.raises(TypeError, match="JSON"):
        save_checkpoint(tmp_path / "bad", model, {"obj": object()})
    assert not (tmp_path / "bad").exists()


def _block_tensors(prefix, block):
    """A timm ViT block's tensors under the names of shared/FOTA_FORMAT.md."""
    parts = {"norm1": block.norm1, "attn.qkv": block.attn.qkv, "attn.proj": block.attn.proj, "norm2": block.norm2,
             "mlp.fc1": block.mlp.fc1, "mlp.fc2": block.mlp.fc2}
    return {f"{prefix}.{name}.{w}": getattr(m, w) for name, m in parts.items() for w in ("weight", "bias")}


def _bn(prefix, bn):
    return {f"{prefix}.{w}": getattr(bn, w) for w in ("weight", "bias", "running_mean", "running_var",
                                                      "num_batches_tracked")}


def hand_made_original(root, model):
    """Write `model` as a released t3_{size}/ folder, naming every tensor by hand after FOTA_FORMAT.md."""
    files = {}
    for name, enc in model.encoders.items():
        t = {"cls_token": enc.cls_token, "pos_embed": enc.pos_embed, "patch_embed.proj.weight": enc.patch_embed.proj.weight,
             "patch_embed.proj.bias": enc.patch_embed.proj.bias}
        for i, blk in enumerate(enc.blocks):
            t.update(_block_tensors(f"blocks.{i}", blk))
        files[f"encoders/{name}.pth"] = t
    t = {"norm.weight": model.trunk.norm.weight, "norm.bias": model.trunk.norm.bias}
    for i, blk in enumerate(model.trunk.blocks):
        t.update(_block_tensors(f"blocks.{i}", blk))
    files["trunk.pth"] = t
    for name, dec in model.decoders.items():
        spec = model.decoder_specs[name]
        if spec["type"] in ("cls", "reg"):
            t = {f"model.{i}.{w}": getattr(dec.model[i], w) for i in (0, 2, 5, 8) for w in ("weight", "bias")}
        elif spec["type"] == "pose":
            b0, b1 = dec.conv_layers[0], dec.conv_layers[1]
            t = {"conv_layers.0.conv1.weight": b0.conv1.weight, "conv_layers.0.conv2.weight": b0.conv2.weight,
                 "conv_layers.0.downsample.0.weight": b0.downsample[0].weight,
                 "conv_layers.1.conv1.weight": b1.conv1.weight, "conv_layers.1.conv2.weight": b1.conv2.weight,
                 **_bn("conv_layers.0.bn1", b0.bn1), **_bn("conv_layers.0.bn2", b0.bn2),
                 **_bn("conv_layers.0.downsample.1", b0.downsample[1]), **_bn("conv_layers.1.bn1", b1.bn1),
                 **_bn("conv_layers.1.bn2", b1.bn2),
                 "branch_fc.1.weight": dec.branch_fc[1].weight, "branch_fc.1.bias": dec.branch_fc[1].bias}
            t.update({f"output_fc.{i}.{w}": getattr(dec.output_fc[i], w) for i in (0, 2, 5) for w in ("weight", "bias")})
        else:
            t = {"mask_token": dec.mask_token, "decoder_pos_embed": dec.decoder_pos_embed,
                 "decoder_embed.weight": dec.decoder_embed.weight, "decoder_embed.bias": dec.decoder_embed.bias,
                 "decoder_norm.weight": dec.decoder_norm.weight, "decoder_norm.bias": dec.decoder_norm.bias,
                 "decoder_pred.weight": dec.decoder_pred.weight, "decoder_pred.bias": dec.decoder_pred.bias}
            for i, blk in enumerate(dec.decoder_blocks):
                t.update(_block_tensors(f"decoder_blocks.{i}", blk))
        files[f"decoders/{name}.pth"] = t
    for rel, tensors in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        torch.save({k: v.detach().clone() for k, v in tensors.items()}, root / rel)
    return files


def test_hand_made_released_layout_loads_strictly(tmp_path):
    decoders = dict(SMALL_DECODERS, mae_recon_single={"type": "mae"})
    src = small_model(seed=3, img_size=224, decoders=decoders)
    with torch.no_grad():  # non-trivial BatchNorm statistics, so a missed buffer would show
        for m in src.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-1, 1)
                m.running_var.uniform_(0.5, 2)
                m.num_batches_tracked.fill_(5)
    root = tmp_path / "t3_tiny"
    files = hand_made_original(root, src)
    model, report = import_original(root, "tiny")
    assert report["missing"] == [] and report["unexpected"] == [] and report["interpolated"] == []
    assert report["decoders"] == {"cls_cnc": {"type": "cls", "out": 6}, "variance_estimation": {"type": "reg", "out": 1},
                                  "pose_estimation_3d": {"type": "pose", "out": 3},
                                  "mae_recon_single": {"type": "mae", "norm_pix": True}}
    for rel, tensors in files.items():  # every tensor arrived where it belongs
        comp = ckpt._components(model)[rel].state_dict()
        assert set(comp) == set(tensors), rel
        assert all(torch.equal(comp[k], tensors[k]) for k in tensors), rel
    assert not any(t.is_meta for t in model.state_dict().values())
    assert not model.decoders["mae_recon_single"].decoder_pos_embed.requires_grad  # stays fixed after loading
    x = images(2, size=224)
    with torch.no_grad():
        assert torch.equal(model(x, "wedge", "cls_cnc")["pred"], src.eval()(x, "wedge", "cls_cnc")["pred"])
    # the same 224 weights at 64 px: position embeddings interpolated, the model runs
    small, report = import_original(root, "tiny", img_size=IMG)
    assert sorted(report["interpolated"]) == ["decoders/mae_recon_single.pth:decoder_pos_embed 14x14 -> 4x4 patches",
                                              "encoders/mini.pth:pos_embed 14x14 -> 4x4 patches",
                                              "encoders/wedge.pth:pos_embed 14x14 -> 4x4 patches"]
    assert small.encoders["wedge"].pos_embed.shape == (1, 17, 192)
    assert torch.equal(small.encoders["wedge"].pos_embed[:, 0], src.encoders["wedge"].pos_embed[:, 0])
    assert small(images(1), "wedge", "mae_recon_single")["pred"].shape == (1, 16, 768)


def test_import_checks_size_and_keys(tmp_path):
    src = small_model(seed=1)
    root = tmp_path / "t3_tiny"
    export_original(src, root)
    assert sorted(p.relative_to(root).as_posix() for p in root.rglob("*.pth")) == [
        "decoders/cls_cnc.pth", "decoders/pose_estimation_3d.pth", "decoders/variance_estimation.pth",
        "encoders/mini.pth", "encoders/wedge.pth", "trunk.pth"]
    model, _ = import_original(root, "tiny", img_size=IMG)
    x = images(2, 9)
    with torch.no_grad():
        assert torch.equal(model(x, "wedge", "cls_cnc")["pred"], src.eval()(x, "wedge", "cls_cnc")["pred"])
    with pytest.raises(UserError, match="D=192 \\(that is size tiny\\), but size 'small' has D=384"):
        import_original(root, "small")
    # a missing and an unexpected key: strict refuses naming them, non-strict reports them
    state = torch.load(root / "encoders/mini.pth")
    state.pop("blocks.2.mlp.fc2.bias")
    state["head.weight"] = torch.zeros(3)
    torch.save(state, root / "encoders/mini.pth")
    with pytest.raises(UserError, match="blocks.2.mlp.fc2.bias.*head.weight"):
        import_original(root, "tiny", img_size=IMG)
    _, report = import_original(root, "tiny", img_size=IMG, strict=False)
    assert report["missing"] == ["encoders/mini.pth:blocks.2.mlp.fc2.bias"]
    assert report["unexpected"] == ["encoders/mini.pth:head.weight"]
    (root / "trunk.pth").unlink()
    with pytest.raises(UserError, match="no trunk.pth"):
        import_original(root, "tiny")


def test_decoder_types_inferred_from_tensors(tmp_path):
    src = small_model(decoders={"my_head": {"type": "reg", "out": 4}, "cls_cnc": {"type": "cls", "out": 5}})
    root = tmp_path / "orig"
    export_original(src, root)
    _, report = import_original(root, "tiny", img_size=IMG)
    assert report["decoders"]["my_head"] == {"type": "cls", "out": 4}  # MLP heads cannot say cls from reg
    assert any("my_head" in n and "assumed a classifier" in n for n in report["notes"])
    assert any("cls_cnc" in n and "released one has 6" in n for n in report["notes"])
    model, report = import_original(root, "tiny", img_size=IMG, decoder_specs={"my_head": {"type": "reg", "out": 4}})
    assert model.decoder_specs["my_head"] == {"type": "reg", "out": 4}
    x = images(2)
    with torch.no_grad():
        assert torch.equal(model(x, "wedge", "my_head")["pred"], src.eval()(x, "wedge", "my_head")["pred"])
    with pytest.raises(UserError, match="no decoders/nope.pth"):
        import_original(root, "tiny", decoder_specs={"nope": {"type": "cls", "out": 2}})


def test_load_weights_into_another_model(tmp_path):
    src = small_model(seed=2)
    save_checkpoint(tmp_path / "phase1", src, {"step": 100})
    # fine-tuning model: same trunk/encoders, a new decoder, another input size
    dst = build_t3("tiny", ["wedge"], {"cls_new": {"type": "cls", "out": 3}, "cls_cnc": {"type": "cls", "out": 6}},
                   img_size=96)
    report = load_weights_into(dst, tmp_path / "phase1")
    assert report["loaded"] == ["trunk.pth", "encoders/wedge.pth", "decoders/cls_cnc.pth"]
    assert report["skipped"] == ["decoders/cls_new.pth"]
    assert report["interpolated"] == ["encoders/wedge.pth:pos_embed 4x4 -> 6x6 patches"]
    assert torch.equal(dst.trunk.blocks[4].attn.qkv.weight, src.trunk.blocks[4].attn.qkv.weight)
    with pytest.raises(UserError, match="cls_new"):
        load_weights_into(dst, tmp_path / "phase1", strict=True)
    with pytest.raises(UserError, match="'tiny' checkpoint cannot initialise a 'small' model"):
        load_weights_into(build_t3("small", ["wedge"], {}, img_size=IMG), tmp_path / "phase1")
