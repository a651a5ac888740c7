"""T3 data: shard index, label functions, pose pairs/targets, augmentation, mixture sampler, loader."""
import numpy as np
import pytest
import webdataset as wds
import torch

from t3_shards import draw, encode, write_dataset
from tacsim.errors import UserError
from tacsim.t3.data import augment as A
from tacsim.t3.data.batches import BatchDataset, LoaderEntry, SplitData, make_loader
from tacsim.t3.data.fota import index_split
from tacsim.t3.data.labels import LABELS, MissingLabel, d6_to_matrix, geodesic_deg, get_label_fn, pose_target, quat_to_matrix
from tacsim.t3.data.sampler import MixtureSampler, eval_specs, mixture_weights, roll_partners


# ---------------------------------------------------------------------------------------------- index
@pytest.mark.parametrize("sep", ["-", "_"])
def test_index_reads_every_sample_of_both_shard_namings(tmp_path, sep):
    folder = write_dataset(tmp_path, "d", n_train=23, n_val=5, shard_size=10, sep=sep)
    idx = index_split(folder / "train")
    assert len(idx) == 23 and len(idx.shards) == 3 and idx.count_txt == 23
    split = SplitData("d", folder / "train", LABELS["obj_idx"])
    assert [split.label_of(i) for i in range(23)] == [i % 6 for i in range(23)]
    assert split.reader.where(12).endswith(f"data{sep}000001.tar:train00012")
    # the cached index gives the same offsets
    again = index_split(folder / "train")
    assert np.array_equal(again.img_off, idx.img_off)


def test_missing_split_and_empty_folder_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="no such split folder"):
        index_split(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no shards named data-NNNNNN.tar or data_NNNNNN.tar"):
        index_split(tmp_path / "empty")


# ---------------------------------------------------------------------------------------------- labels
def test_label_functions_for_every_fota_family():
    assert LABELS["obj_idx"]({"obj_idx": 4}) == 4
    assert np.allclose(LABELS["xyz"]({"x_mm": 1, "y_mm": 2, "z_mm": -3}), [1, 2, -3])
    p = LABELS["pose_quat"]({"x_mm": 1, "y_mm": 2, "z_mm": 3, "quat_x": 0, "quat_y": 0, "quat_z": 0, "quat_w": 2})
    assert np.allclose(p, [1, 2, 3, 0, 0, 0, 1])            # quaternion normalised
    assert LABELS["visgel_vars"]({"vars": 7.5}) == [7.5]
    assert LABELS["touch_and_go"]({"contact_class": -2}) == 0 and LABELS["touch_and_go"]({"contact_class": 19}) == 21
    assert LABELS["calandra17"]({"has_contact": False, "object_name": "lemon"}) == 0
    assert LABELS["calandra17"]({"has_contact": True, "object_name": "lemon"}) == 5
    assert LABELS["yuan18_textile_type"]({"taxtile_type": 7}) == 7          # the dataset's misspelling
    assert LABELS["yuan18_textile_type"]({"textile_type": 3, "taxtile_type": 7}) == 3
    assert LABELS["yuan18_smoothness"]({"smoothness": 2}) == 2 and LABELS["yuan18_fuzziness"]({"fuzziness": 1}) == 1
    assert LABELS["objectfolder_material"]({"material_idx": 42}) == 42
    assert LABELS["force"]({"force_N": 1.25}) == [1.25]
    assert get_label_fn("x", {"key": "probe", "kind": "cls", "classes": ["a", "b"]})({"probe": "b"}) == 1
    with pytest.raises(MissingLabel) as e:
        LABELS["obj_idx"]({"x_mm": 0})
    assert e.value.key == "obj_idx"
    with pytest.raises(UserError, match="unknown label function 'nope'"):
        get_label_fn("data.datasets[0].label", "nope")


def test_missing_label_key_names_dataset_and_key(tmp_path):
    folder = write_dataset(tmp_path, "cnc_bad", n_train=12, n_val=4, drop_key="obj_idx")
    split = SplitData("cnc_bad", folder / "train", LABELS["obj_idx"])
    with pytest.raises(UserError, match=r"dataset cnc_bad: label key 'obj_idx' missing in .*data-000000.tar:train00000"):
        split.check_labels()


# ---------------------------------------------------------------------------------------------- pose
def _quat(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    h = np.deg2rad(deg) / 2
    return np.concatenate([axis * np.sin(h), [np.cos(h)]])


def test_pose_targets_3d_difference_and_6d_relative_transform():
    a, b = np.array([1.0, 2, 3]), np.array([4.0, 0, 3])
    assert np.allclose(pose_target("pose3", a, b), [3, -2, 0])
    pa = np.concatenate([[1.0, 2, 3], _quat([0, 0, 1], 30)])
    pb = np.concatenate([[2.0, 2, 5], _quat([1, 1, 0], 20)])
    t = pose_target("pose6", pa, pb)
    assert t.shape == (9,)
    # T_a @ delta == T_b
    ra, rb = quat_to_matrix(pa[3:]), quat_to_matrix(pb[3:])
    rd = d6_to_matrix(torch.tensor(t[3:])).numpy()
    assert np.allclose(ra @ rd, rb, atol=1e-9)
    assert np.allclose(ra @ t[:3] + pa[:3], pb[:3])
    same = pose_target("pose6", pa, pa)
    assert np.allclose(same, [0, 0, 0, 1, 0, 0, 0, 1, 0])
    # geodesic error of a known 25 degree rotation
    r1 = torch.tensor(quat_to_matrix(_quat([0, 1, 0], 0)))
    r2 = torch.tensor(quat_to_matrix(_quat([0.3, 1, 0.2], 25)))
    assert abs(float(geodesic_deg(r1[None], r2[None])[0]) - 25) < 1e-6


def test_pose_partner_is_never_the_sample_itself_and_stays_in_its_group(tmp_path):
    folder = write_dataset(tmp_path, "p", n_train=30, n_val=4)
    rng = np.random.default_rng(0)
    split = SplitData("p", folder / "train", LABELS["xyz"])
    assert all(split.partner(i, rng) != i for i in range(30) for _ in range(5))
    grouped = SplitData("p", folder / "train", LABELS["xyz"], pair_within="obj_idx")
    for i in range(30):
        for _ in range(5):
            j = grouped.partner(i, rng)
            assert j != i and j % 6 == i % 6


# ---------------------------------------------------------------------------------------------- augment
def test_eval_geometry_equals_resize_then_centre_crop():
    import torchvision.transforms as T
    from PIL import Image

    rng = np.random.default_rng(0)
    img = draw(0, 0.1, -0.2, 0.5, (240, 320), "svelte", rng)
    jpg = encode(img)
    ours = A.load_view(jpg, (240, 320), A.Geometry(224), rng).astype(float)
    decoded = np.asarray(Image.open(__import__("io").BytesIO(jpg)).convert("RGB"))
    ref = np.asarray(T.Compose([T.Resize(256), T.CenterCrop(224)])(Image.fromarray(decoded))).astype(float)
    assert ours.shape == (224, 224, 3)
    assert np.abs(ours - ref).mean() < 2.0          # interpolation details only
    small = A.load_view(jpg, (240, 320), A.Geometry(64), rng)
    assert small.shape == (64, 64, 3) and A.resize_size(64) == 73


def test_random_crop_boxes_stay_inside_and_cover_the_scale_range():
    rng = np.random.default_rng(0)
    geo = A.Geometry(32, random_crop=True, crop_scale=(0.2, 1.0))
    areas = []
    for _ in range(300):
        y0, x0, bh, bw = A.random_box(48, 64, geo, rng)
        assert 0 <= y0 and 0 <= x0 and y0 + bh <= 48 + 1e-9 and x0 + bw <= 64 + 1e-9
        areas.append(bh * bw / (48 * 64))
    assert min(areas) < 0.35 and max(areas) > 0.8


def test_batched_jitter_matches_torchvision_and_the_opencv_path():
    import torchvision.transforms.functional as TF

    torch.manual_seed(0)
    x = torch.rand(3, 3, 16, 16)
    shift = torch.tensor([0.2, -0.3, 0.05])
    ref = torch.stack([TF.adjust_hue(x[i], float(shift[i])) for i in range(3)])
    assert (A._adjust_hue(x, shift) - ref).abs().max() < 1e-5
    params = A.sample_jitter(3, A.PAPER_JITTER, np.random.default_rng(1))
    u8 = (x * 255).round().to(torch.uint8)
    dev = A.apply_jitter(u8.float() / 255, params)
    cv = torch.stack([torch.from_numpy(A.jitter_uint8(np.ascontiguousarray(u8[i].permute(1, 2, 0).numpy()), params, i))
                      for i in range(3)]).permute(0, 3, 1, 2).float() / 255
    assert (dev - cv).abs().mean() < 3 / 255         # 8-bit rounding of the OpenCV path
    assert not torch.allclose(dev, u8.float() / 255)  # it did change the colours


# ---------------------------------------------------------------------------------------------- sampler
def test_mixture_weights():
    assert np.allclose(mixture_weights([100, 400], "sqrt"), [1 / 3, 2 / 3])
    assert np.allclose(mixture_weights([100, 400], "equal"), [0.5, 0.5])
    assert np.allclose(mixture_weights([100, 400], "inverse"), [0.8, 0.2])
    with pytest.raises(UserError, match="data.weighting"):
        mixture_weights([1], "linear")


def test_sampler_is_deterministic_resumable_and_ranks_are_disjoint():
    pools = [np.arange(50), np.arange(500), np.arange(7)]
    w = mixture_weights([50, 500, 7], "sqrt")
    a = MixtureSampler(pools, w, 8, seed=3)
    specs = [a.next_spec() for _ in range(40)]
    counts = np.bincount([s.dataset for s in specs], minlength=3)
    assert counts[1] > counts[0] > 0                      # sqrt weighting: the big dataset most often
    for s in specs:
        assert len(s.indices) == 8 and set(s.indices) <= set(pools[s.dataset])
    # resume from the state stored with batch 19: the same batches follow
    b = MixtureSampler(pools, w, 8, seed=3, state=specs[19].state)
    for s in specs[20:]:
        t = b.next_spec()
        assert t.dataset == s.dataset and np.array_equal(t.indices, s.indices)
    # two ranks: same dataset each step, disjoint halves of one global batch
    r0 = MixtureSampler(pools, w, 4, seed=5, rank=0, world_size=2)
    r1 = MixtureSampler(pools, w, 4, seed=5, rank=1, world_size=2)
    for _ in range(20):
        s0, s1 = r0.next_spec(), r1.next_spec()
        assert s0.dataset == s1.dataset
        if s0.dataset != 2:       # (dataset 2 is smaller than the global batch: it repeats)
            assert not set(s0.indices) & set(s1.indices)


# ---------------------------------------------------------------------------------------------- loader
def _entries(folder, label="obj_idx", jitter=None, on_loader=True):
    split = SplitData("d", folder / "train", LABELS[label])
    geo = A.Geometry(32, random_crop=True, hflip=0.5, vflip=0.5)
    return [LoaderEntry(split, geo, jitter, on_loader, (48, 64))]


def test_loader_batches_are_identical_with_0_and_2_workers(tmp_path):
    folder = write_dataset(tmp_path, "d", n_train=40, n_val=4, shard_size=10)
    ds = BatchDataset(_entries(folder, jitter=A.PAPER_JITTER))
    sampler_args = ([np.arange(40)], [1.0], 8)

    def batches(workers):
        it = iter(make_loader(ds, MixtureSampler(*sampler_args, seed=1), workers))
        return [next(it) for _ in range(4)]

    b0, b2 = batches(0), batches(2)
    for x, y in zip(b0, b2):
        assert x["images"].shape == (8, 3, 32, 32) and x["images"].dtype == torch.uint8
        assert torch.equal(x["images"], y["images"]) and torch.equal(x["target"], y["target"])


def test_corrupt_jpeg_is_skipped_counted_and_replaced(tmp_path):
    folder = write_dataset(tmp_path, "d", n_train=20, n_val=4, corrupt_keys={"train00003", "train00007"})
    ds = BatchDataset(_entries(folder))
    spec = eval_specs([np.arange(20)], [False], None, 20, None, 0)[0]
    batch = ds[spec]
    assert batch["error"] is None and len(batch["images"]) == 20
    assert sorted(w.rsplit(":", 1)[1] for w in batch["corrupt"]) == ["train00003", "train00007"]


def test_bad_label_inside_a_batch_comes_back_as_an_error_message(tmp_path):
    folder = write_dataset(tmp_path, "d", n_train=20, n_val=4, drop_key="obj_idx", drop_at={9})
    ds = BatchDataset(_entries(folder))
    batch = ds[eval_specs([np.arange(20)], [False], None, 20, None, 0)[0]]
    assert "dataset d: label key 'obj_idx' missing" in batch["error"] and "train00009" in batch["error"]


def test_pose_batches_hold_two_images_and_normalised_targets(tmp_path):
    folder = write_dataset(tmp_path, "p", n_train=20, n_val=4)
    split = SplitData("p", folder / "train", LABELS["xyz"])
    entry = LoaderEntry(split, A.Geometry(32), None, True, (48, 64), [0.0, 0.0, 0.0], [2.0, 2.0, 2.0])
    spec = eval_specs([split.pairable], [True], lambda d, i, rng: split.partner(i, rng), 6, 1, 0)[0]
    batch = BatchDataset([entry])[spec]
    distinct = list(dict.fromkeys([*spec.indices.tolist(), *spec.partners.tolist()]))
    assert batch["images"].shape == (len(distinct), 3, 32, 32) and batch["pairs"].shape == (2, 6)
    first, second = batch["pairs"].numpy()
    assert [distinct[k] for k in first] == spec.indices.tolist()
    assert [distinct[k] for k in second] == spec.partners.tolist()
    want = np.stack([pose_target("pose3", np.asarray(split.label_of(int(i))), np.asarray(split.label_of(int(j))))
                     for i, j in zip(spec.indices, spec.partners)]) / 2.0
    assert np.allclose(batch["target"].numpy(), want, atol=1e-5)
    assert all(i != j for i, j in zip(spec.indices, spec.partners))


def test_roll_pairing_is_the_batch_against_a_roll_of_itself(tmp_path):
    """roll (the pose default): each image is decoded once, pairs are (image b, image b-k); with pair_within the
    roll stays within each group, and a sample alone in its group gets a partner from outside the batch."""
    folder = write_dataset(tmp_path, "p", n_train=24, n_val=4)
    split = SplitData("p", folder / "train", LABELS["xyz"])
    partner = lambda d, i, rng: split.partner(i, rng)  # noqa: E731
    sampler = MixtureSampler([split.pairable], [1.0], 8, seed=2, partner=partner, pair=[True], pairing=["roll"])
    entry = LoaderEntry(split, A.Geometry(32), None, True, (48, 64), [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    for _ in range(3):
        spec = sampler.next_spec()
        k = (np.flatnonzero(spec.indices == spec.partners[0])[0] * -1) % 8
        assert 1 <= k <= 7 and np.array_equal(spec.partners, np.roll(spec.indices, k))
        batch = BatchDataset([entry])[spec]
        assert batch["images"].shape[0] == 8          # 8 pairs from 8 decoded images
        assert batch["pairs"][0].tolist() == list(range(8))
        assert batch["pairs"][1].tolist() == np.roll(np.arange(8), k).tolist()
    # grouped: split.groups from a pair_within key; every pair within one group, never a sample with itself
    groups = np.arange(24) % 5
    grouped = SplitData("p", folder / "train", LABELS["xyz"])
    grouped.groups, grouped._members = groups, [np.flatnonzero(groups == g) for g in range(5)]
    rng = np.random.default_rng(0)
    idx = np.asarray([0, 5, 10, 1, 6, 2, 3])     # groups 0,0,0,1,1,2,3: groups 2 and 3 alone
    parts = roll_partners(idx, groups, rng, lambda i, r: grouped.partner(i, r))
    assert all(groups[i] == groups[j] and i != j for i, j in zip(idx, parts))
    assert set(parts[:3]) == {0, 5, 10} and set(parts[3:5]) == {1, 6}
    assert parts[5] not in idx and parts[6] not in idx   # the lone ones: partners from outside the batch


def test_helper_shards_decode_with_plain_webdataset(tmp_path):
    """The self-made shards are FoTa layout: the original loader's brace-expanded webdataset pipeline reads them."""
    folder = write_dataset(tmp_path, "cnc_x", n_train=12, n_val=4, shard_size=5)
    assert (folder / "train" / "count.txt").read_text().split()[0] == "12"
    url = str(folder / "train" / "data-{000000..000002}.tar")
    items = list(wds.WebDataset(url, shardshuffle=False).decode("rgb8").to_tuple("jpg", "json"))
    assert len(items) == 12
    img, lab = items[0]
    assert img.shape == (48, 64, 3) and lab["obj_idx"] == 0 and lab["sensor"] == "svelte"
