"""Batches: one split of one configured dataset (samples, labels, pose partners), target statistics, and the
map-style dataset whose items are whole batches, served by one DataLoader for every dataset of a run.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from tacsim.errors import UserError
from tacsim.t3.data.fota import SampleReader, index_split
from tacsim.t3.data.images import decode_image
from tacsim.t3.data.labels import LabelFn, MissingLabel, pose_target


# ----------------------------------------------------------------------------------------------
# one split of one dataset
# ----------------------------------------------------------------------------------------------
class SplitData:
    """One split of one configured dataset: index + reader + label function (+ pairing groups)."""

    def __init__(self, name: str, split_dir: Path, label: LabelFn, pair_within: str | None = None,
                 use_cache: bool = True, limit: int | None = None, seed: int = 0):
        self.name = name
        self.index = index_split(split_dir, use_cache=use_cache)
        if limit is not None and limit < len(self.index):
            # a seeded random subset (the label budget of a few-shot run), kept in shard order
            rows = np.sort(np.random.default_rng([seed, 7]).choice(len(self.index), limit, replace=False))
            self.index = self.index.take(rows)
        self.reader = SampleReader(self.index)
        self.label = label
        self.pair_within = pair_within
        self.n = len(self.index)
        self.is_pair = label.kind in ("pose3", "pose6")
        self.groups = None          # per sample group id (pairing only within a group)
        self.pairable = np.arange(self.n)
        if self.is_pair:
            if self.n < 2:
                raise UserError(f"dataset {name}: {split_dir} has {self.n} sample; pose pairs need at least 2")
            if pair_within:
                values = [self.labels(i).get(pair_within) for i in range(self.n)]
                if any(v is None for v in values):
                    i = next(i for i, v in enumerate(values) if v is None)
                    raise UserError(f"dataset {name}: pair_within key {pair_within!r} missing in "
                                    f"{self.reader.where(i)}")
                _, self.groups = np.unique(np.asarray([str(v) for v in values]), return_inverse=True)
                sizes = np.bincount(self.groups)
                self.pairable = np.flatnonzero(sizes[self.groups] >= 2)
                self._members = [np.flatnonzero(self.groups == g) for g in range(len(sizes))]
                if len(self.pairable) == 0:
                    raise UserError(f"dataset {name}: no two samples share a {pair_within!r} value to pair")

    def __len__(self):
        return self.n

    def labels(self, i: int) -> dict:
        return self.reader.labels(i)

    def label_of(self, i: int, meta: dict | None = None):
        meta = self.labels(i) if meta is None else meta
        try:
            return self.label(meta)
        except MissingLabel as e:
            what = f"label key {e.key!r} " + (e.detail if e.detail else "missing")
            raise UserError(f"dataset {self.name}: {what} in {self.reader.where(i)} "
                            f"(label function {self.label.name} reads {list(self.label.keys)})")

    def field_of(self, i: int, meta: dict | None = None) -> np.ndarray:
        """A dense label's map of sample i: its `--fields` member as float32 [H, W] (tacsim.dataset.fields)."""
        from tacsim.dataset.fields import decode

        meta = self.labels(i) if meta is None else meta
        name = self.label_of(i, meta)
        info = meta["fields"][name]
        ext = f"{name}.npy" if info.get("format") == "npy" else f"{name}.png"
        raw = self.reader.member_bytes(i, ext)
        if raw is None:
            raise UserError(f"dataset {self.name}: {self.reader.where(i)} has no {ext} member (its json lists "
                            f"field {name!r})")
        try:
            return decode({ext: raw}, {"fields": {name: info}})[name]
        except (OSError, ValueError, KeyError) as e:
            raise UserError(f"dataset {self.name}: {self.reader.where(i)}: field {ext} does not decode ({e})")

    def partner(self, i: int, rng: np.random.Generator) -> int:
        """A different sample of the same dataset (and group) to pair with sample i; never i itself."""
        if self.groups is not None:
            members = self._members[self.groups[i]]
            j = int(members[rng.integers(len(members) - 1)])
            return j if j != i else int(members[-1])
        j = int(rng.integers(self.n - 1))
        return j + 1 if j >= i else j

    def check_labels(self, n_classes: int | None = None, n: int = 8):
        """Fail early (naming dataset and key) when the first samples lack the label keys or hold a class id
        outside the decoder's n_classes."""
        if self.label.kind == "none":
            return
        n_classes = n_classes or self.label.out
        for i in np.linspace(0, self.n - 1, min(n, self.n)).astype(int):
            v = self.label_of(int(i))
            if self.label.kind == "cls" and n_classes is not None and not 0 <= v < n_classes:
                raise UserError(f"dataset {self.name}: class {v} out of range 0..{n_classes - 1} in "
                                f"{self.reader.where(int(i))} (label function {self.label.name})")



# ----------------------------------------------------------------------------------------------
# target statistics
# ----------------------------------------------------------------------------------------------
def fit_target_norm(split: SplitData, n: int = 2000, seed: int = 0):
    """Mean/std of the training targets (pose pairs or regression values) from up to n train samples."""
    rng = np.random.default_rng(seed)
    kind = split.label.kind
    if kind == "dense":   # one mean/std over the pixels of up to 64 maps
        picks = rng.choice(split.n, size=min(64, split.n), replace=False)
        v = np.concatenate([split.field_of(int(i)).ravel() for i in picks]).astype(np.float64)
        return [float(v.mean())], [float(v.std()) if v.std() > 1e-12 else 1.0]
    values = []
    picks = rng.choice(split.pairable, size=min(n, len(split.pairable)), replace=False)
    for i in picks:
        i = int(i)
        if kind in ("pose3", "pose6"):
            j = split.partner(i, rng)
            values.append(pose_target(kind, np.asarray(split.label_of(i)), np.asarray(split.label_of(j))))
        else:
            values.append(np.asarray(split.label_of(i), float))
    v = np.stack(values)
    std = v.std(0)
    std = np.where(std < 1e-6, 1.0, std)  # a constant output is left unscaled
    return v.mean(0).tolist(), std.tolist()


# ----------------------------------------------------------------------------------------------
# whole batches for the DataLoader
# ----------------------------------------------------------------------------------------------
@dataclass
class LoaderEntry:
    """Everything a worker needs to turn a BatchSpec of one dataset into tensors."""
    split: SplitData
    geometry: object                 # augment.Geometry
    jitter: dict | None              # jitter ranges, None = off
    jitter_on_loader: bool           # colour jitter in the worker (cv2) instead of on the device
    size_hint: tuple                 # (H, W) of the dataset's images
    target_mean: list | None = None  # target normalisation (reg/pose)
    target_std: list | None = None
    background: np.ndarray | None = None   # float32 [H, W, 3] frame subtracted from every image (data.background)
    _fixed_background_view: np.ndarray | None = field(default=None, init=False, repr=False)

    def load(self, i: int, rng: np.random.Generator, jitter=None, k: int = 0, want_view: bool = False):
        """Sample i as the model's uint8 [S, S, 3] view (None when its image does not decode): crop/resize/flip,
        the loader's colour jitter (image k of the batch's factors), then the background's same view subtracted.
        want_view: (image, the ViewBox it was cut with), so a dense target can be cut alike."""
        from tacsim.t3.data.augment import jitter_uint8, load_view, view_box
        from tacsim.t3.data.images import subtract_background

        view = view_box(self.size_hint, self.geometry, rng)
        img = load_view(self.split.reader.image_bytes(i), self.size_hint, self.geometry, view=view)
        if img is None:
            return (None, view) if want_view else None
        if self.jitter_on_loader and jitter is not None:
            img = jitter_uint8(img, jitter, k)
        if self.background is not None:
            img = subtract_background(img, self._background_view(view))
        return (img, view) if want_view else img

    def dense_target(self, i: int, view) -> np.ndarray:
        """Sample i's dense map cut with its image's view: float32 [S, S], normalised like the other targets."""
        from tacsim.t3.data.augment import cut_view

        f = self.split.field_of(i)
        if tuple(f.shape) != tuple(self.size_hint):
            raise UserError(f"dataset {self.split.name}: {self.split.reader.where(i)}: its field is "
                            f"{f.shape[0]}x{f.shape[1]}, the images {self.size_hint[0]}x{self.size_hint[1]}: a dense "
                            f"target needs the image view (tacsim generate --fields-view image)")
        f = cut_view(f, self.size_hint, view, self.geometry.img_size)
        return ((f - self.target_mean[0]) / self.target_std[0]).astype(np.float32)

    def _background_view(self, view):
        """The background frame cut like the image; computed once when every view is the same (evaluation, pose,
        training without crops or flips)."""
        from tacsim.t3.data.augment import cut_view

        geo = self.geometry
        fixed = not geo.random_crop and not geo.hflip and not geo.vflip
        if fixed and self._fixed_background_view is not None:
            return self._fixed_background_view
        out = cut_view(self.background, self.size_hint, view, geo.img_size)
        if fixed:
            self._fixed_background_view = out
        return out


def image_size_of(split: SplitData) -> tuple:
    for i in range(min(split.n, 20)):
        img = decode_image(split.reader.image_bytes(i))
        if img is not None:
            return img.shape[:2]
    raise UserError(f"dataset {split.name}: none of the first {min(split.n, 20)} images decode")


class BatchDataset:
    """Map-style dataset whose items are whole batches: dataset[BatchSpec] -> dict of tensors.
    A corrupt image is replaced by another sample of the same dataset (training) or dropped from its batch
    (drop_corrupt: evaluation, where a replacement would count one sample twice; pose pairs are still replaced
    within their group), and reported in `corrupt`; bad labels come back as `error` (re-raised as UserError by the
    trainer, without a worker traceback)."""

    MAX_REPLACE = 20

    def __init__(self, entries: list[LoaderEntry], drop_corrupt: bool = False):
        self.entries = entries
        self.drop_corrupt = drop_corrupt

    def _load(self, e: LoaderEntry, i: int, rng, corrupt: list, same_group: bool, jitter, k: int):
        """(image, sample) of sample i; a corrupt image is replaced by another sample (of i's pairing group
        when same_group) and reported."""
        split = e.split
        for _ in range(self.MAX_REPLACE):
            img, view = e.load(i, rng, jitter, k, want_view=True)
            if img is not None:
                return img, i, view
            corrupt.append(e.split.reader.where(i))
            if self.drop_corrupt and not same_group:
                return None
            i = split.partner(i, rng) if same_group else int(split.pairable[rng.integers(len(split.pairable))])
        raise UserError(f"dataset {split.name}: {self.MAX_REPLACE} corrupt images in a row "
                        f"(last: {corrupt[-1]}); check the dataset with `tacsim check`")

    def __getitem__(self, spec):
        import torch

        from tacsim.t3.data.augment import sample_jitter

        e = self.entries[spec.dataset]
        rng = np.random.default_rng(list(spec.aug_seed))
        n = len(spec.indices)
        pose = spec.partners is not None
        # pose: every sample of the batch's pairs is decoded once (a rolled batch holds B images for B pairs)
        samples = [int(i) for i in spec.indices]
        if pose:
            samples = list(dict.fromkeys(samples + [int(j) for j in spec.partners]))
        slot = {s: k for k, s in enumerate(samples)}
        jitter = sample_jitter(len(samples), e.jitter, rng)
        corrupt: list = []
        imgs, labels = [], []
        dense = e.split.label.kind == "dense"
        try:
            for k, s in enumerate(samples):
                got = self._load(e, s, rng, corrupt, pose, jitter, k)
                if got is None:   # dropped (drop_corrupt)
                    continue
                img, s, view = got
                imgs.append(img)
                labels.append(e.dense_target(s, view) if dense else e.split.label_of(s))
            if pose:
                first = [slot[int(i)] for i in spec.indices]
                second = [slot[int(j)] for j in spec.partners]
                labels = [pose_target(e.split.label.kind, np.asarray(labels[a]), np.asarray(labels[b]))
                          for a, b in zip(first, second)]
        except UserError as err:
            return {"error": str(err), "dataset": spec.dataset, "state": spec.state, "batch": spec.batch}
        if not imgs:
            return {"error": f"dataset {e.split.name}: every image of a batch is corrupt (last: {corrupt[-1]}); check "
                             f"the dataset with `tacsim check`", "dataset": spec.dataset, "state": spec.state,
                    "batch": spec.batch}
        n = n if pose else len(imgs)

        out = {"dataset": spec.dataset, "images": torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).contiguous(),
               "state": spec.state, "batch": spec.batch, "corrupt": corrupt,
               "jitter": None if e.jitter_on_loader else jitter, "error": None}
        if pose:   # pair b = (images[pairs[0, b]], images[pairs[1, b]])
            out["pairs"] = torch.as_tensor([first, second], dtype=torch.long)
        kind = e.split.label.kind
        if kind == "cls":
            out["target"] = torch.as_tensor(labels, dtype=torch.long)
        elif kind == "dense":
            out["target"] = torch.from_numpy(np.stack(labels))
        elif kind in ("reg", "pose3", "pose6"):
            y = np.asarray(labels, np.float64).reshape(n, -1)
            if e.target_mean is not None:
                y = (y - np.asarray(e.target_mean)) / np.asarray(e.target_std)
            out["target"] = torch.as_tensor(y, dtype=torch.float32)
        return out


def _identity(batch):
    return batch


def _worker_init(_):
    cv2.setNumThreads(1)   # one decode thread per worker; the workers are the parallelism


def make_loader(dataset: BatchDataset, specs, workers: int, prefetch: int = 2, pin_memory: bool = False):
    """One DataLoader for all datasets: items are whole batches, so batch_size=None."""
    import torch

    kw = {"num_workers": workers, "batch_size": None, "sampler": specs, "pin_memory": pin_memory,
          "collate_fn": _identity}
    if workers > 0:
        # workers come from a fork server, not a fork of this process: forking after torch's OpenMP pool ran
        # (a second loader in one process, e.g. fine-tuning right after pre-training) hung the workers
        import multiprocessing as mp

        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["torch", "cv2", "tacsim.t3.data.batches", "tacsim.t3.data.augment"])
        kw.update(prefetch_factor=prefetch, worker_init_fn=_worker_init, persistent_workers=False,
                  multiprocessing_context=ctx)
    return torch.utils.data.DataLoader(dataset, **kw)
