"""data.background: median: the split's median frame is subtracted from every view, aligned under crops and
flips, reflected in the image statistics and the checkpoint, and asked for again by t3 attention / encode."""
import numpy as np
import pytest
import torch

from t3_shards import SENSOR_BG, config, draw, encode, write_dataset
from tacsim.errors import UserError
from tacsim.t3.data import augment as A
from tacsim.t3.data.batches import BatchDataset, LoaderEntry, SplitData
from tacsim.t3.checkpoint import save_checkpoint
from tacsim.t3.cli import main as t3_main
from tacsim.t3.config import validate
from tacsim.t3.data.fota import background_frame
from tacsim.t3.data.images import decode_image
from tacsim.t3.data.labels import LABELS
from tacsim.t3.model import build_t3
from tacsim.t3.data.sampler import eval_specs
from tacsim.t3.data.setup import DataSetup


def test_view_minus_background_stays_aligned_under_random_crops_and_flips(tmp_path):
    folder = write_dataset(tmp_path, "d", n_train=8, n_val=2)
    split = SplitData("d", folder / "train", LABELS["obj_idx"])
    # a background equal to sample 0's own (structured) image minus 20 grey levels: every aligned view of
    # sample 0 is then 128 + 20 everywhere; a box or flip that differed would show the print and the edges
    img0 = decode_image(split.reader.image_bytes(0)).astype(np.float32)
    geo = A.Geometry(32, random_crop=True, crop_scale=(0.3, 1.0), hflip=0.5, vflip=0.5)
    entry = LoaderEntry(split, geo, None, True, (48, 64), background=img0 - 20)
    rng = np.random.default_rng(0)
    for _ in range(20):
        view = entry.load(0, rng)
        assert view.shape == (32, 32, 3) and np.abs(view.astype(int) - 148).max() <= 1
    flipped = LoaderEntry(split, geo, None, True, (48, 64), background=img0[::-1] - 20)
    assert max(np.abs(flipped.load(0, rng).astype(int) - 148).max() for _ in range(5)) > 20


def test_background_frame_is_the_no_contact_look_not_the_prints(tmp_path):
    folder = write_dataset(tmp_path, "d", sensor="wedge", n_train=40, n_val=2)
    split = SplitData("d", folder / "train", LABELS["obj_idx"])
    frame = background_frame(split.index, 40)
    assert frame.shape == (48, 64, 3) and frame.dtype == np.float32
    err = np.abs(frame - np.asarray(SENSOR_BG["wedge"], np.float32))
    assert np.quantile(err, 0.99) < 6          # prints (+30..130 grey levels) move the mean, not the median
    mean = np.mean([decode_image(split.reader.image_bytes(i)) for i in range(split.n)], axis=0)
    assert np.abs(mean - np.asarray(SENSOR_BG["wedge"])).max() > 15


def test_setup_subtracts_the_median_frame_and_records_it(tmp_path):
    folder = write_dataset(tmp_path, "d", sensor="wedge", n_train=40, n_val=12)
    raw = config(tmp_path, tmp_path / "run", [{"folder": "d", "sensor": "wedge", "task": "cls_cnc"}], "finetune")
    raw["data"]["background"] = "median"
    data = DataSetup(validate(raw), log=lambda *_: None)
    norm = data.image_norm["d"]
    assert norm["background"] == "median"
    assert all(abs(m - 128 / 255) < 0.03 for m in norm["mean"]) and all(s < 0.15 for s in norm["std"])
    # the val split subtracts the train split's frame (training and `t3 eval` see the same input)
    assert np.array_equal(data.val[0].background, background_frame(SplitData("d", folder / "train",
                                                                             LABELS["obj_idx"]).index, 100))
    batch = BatchDataset(data.val)[eval_specs([np.arange(12)], [False], None, 12, None, 0)[0]]
    x = batch["images"].float()
    assert (x - 128).abs().median() <= 3 and (x - 128).abs().amax() > 25     # grey, but for the prints
    # a checkpoint normalised the other way is refused, naming the field
    with pytest.raises(UserError, match=r"data.datasets\[0\].background: 'none', but the checkpoint .*'median'"):
        raw["data"]["background"] = "none"
        DataSetup(validate(raw), norms={"image_norm": data.image_norm}, log=lambda *_: None)


def test_bad_background_value_names_the_field(tmp_path):
    write_dataset(tmp_path, "d", n_train=4, n_val=2)
    raw = config(tmp_path, tmp_path / "run", [{"folder": "d", "sensor": "svelte", "task": "cls_cnc",
                                               "background": "mean"}], "finetune")
    with pytest.raises(UserError, match=r"background.*'none'.*'median'"):
        validate(raw)


def test_attention_and_encode_ask_for_the_background_frame(tmp_path, capsys):
    torch.manual_seed(0)
    model = build_t3("tiny", {"svelte": "svelte"}, {"cls_cnc": {"type": "cls", "out": 6}}, img_size=32).eval()
    norm = {"d": {"sensor": "svelte", "mean": [0.5] * 3, "std": [0.1] * 3, "background": "median"}}
    save_checkpoint(tmp_path / "ck", model, {"image_norm": norm})
    img = tmp_path / "img" / "press.jpg"
    img.parent.mkdir()
    img.write_bytes(encode(draw(1, 0.1, 0.0, 0.8, (48, 64), "svelte")))
    bg = tmp_path / "background.png"
    bg.write_bytes(encode(draw(0, 0.0, 0.0, 0.0, (48, 64), "svelte")))
    base = ["--checkpoint", str(tmp_path / "ck"), "--sensor", "svelte", str(img)]
    assert t3_main(["attention", *base, "--out", str(tmp_path / "att")]) == 2
    assert "give --background FILE" in capsys.readouterr().err
    assert t3_main(["attention", *base, "--out", str(tmp_path / "att"), "--background", str(bg)]) == 0
    assert (tmp_path / "att" / "press_attention.png").exists()
    small = tmp_path / "small.png"
    small.write_bytes(encode(draw(0, 0.0, 0.0, 0.0, (24, 32), "svelte")))
    assert t3_main(["encode", *base, "--out", str(tmp_path / "e.npy"), "--background", str(small)]) == 2
    assert "must be the same size" in capsys.readouterr().err
    assert t3_main(["encode", *base, "--out", str(tmp_path / "e.npy"), "--background", str(bg)]) == 0
    assert np.load(tmp_path / "e.npy").shape == (1, 192)
