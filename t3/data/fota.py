"""Reading a FoTa split (`<dataset>/train` or `<dataset>/val`): shard index, sample bytes, image decoding.

The shard naming, count.txt and the webdataset key rule are tacsim.dataset.shards' (one rule for writer,
checker and reader). Instead of streaming shards, every tar is indexed once (member offsets, cached on disk,
keyed by the shards' sizes and times) and samples are read by `os.pread`: one DataLoader then serves any number
of datasets, every rank/worker reads exactly the samples it is given, and a resumed run replays the same batches.
"""
from __future__ import annotations

import hashlib
import json
import os
import tarfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tacsim.dataset.shards import (image_moments, list_shards, moments_to_stats, pixel_moments, read_count,
                                   split_key)
from tacsim.errors import UserError
from tacsim.io import atomic_write
from tacsim.t3.data.images import decode_image, subtract_background

IMAGE_EXTS = ("jpg", "jpeg", "png")


def find_shards(split_dir: Path) -> list[Path]:
    """The split's shards in order; both `data-000000.tar` and `data_000000.tar` are accepted."""
    split_dir = Path(split_dir)
    if not split_dir.is_dir():
        raise UserError(f"{split_dir}: no such split folder (a FoTa dataset has train/ and val/)")
    shards = list_shards(split_dir)
    if not shards:
        raise UserError(f"{split_dir}: no shards named data-NNNNNN.tar or data_NNNNNN.tar")
    return shards


@dataclass
class SplitIndex:
    """Where every sample of one split lives: shard number and byte ranges of its image and json."""
    split_dir: Path
    shards: list[Path]
    shard: np.ndarray        # int32 [n]
    img_off: np.ndarray      # int64 [n]
    img_len: np.ndarray      # int64 [n]
    json_off: np.ndarray     # int64 [n], -1 when the sample has no json
    json_len: np.ndarray     # int64 [n]
    count_txt: int | None = None
    # other members (dense fields: "uz.npy", ...): {ext: (offsets int64 [n] (-1 = absent), lengths int64 [n])}
    extras: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.shard)

    def take(self, rows) -> "SplitIndex":
        """The index of a subset of the samples (rows in order), e.g. the first labels of a label-count curve."""
        rows = np.asarray(rows, np.int64)
        return SplitIndex(self.split_dir, self.shards, self.shard[rows], self.img_off[rows], self.img_len[rows],
                          self.json_off[rows], self.json_len[rows], len(rows),
                          {k: (o[rows], n[rows]) for k, (o, n) in self.extras.items()})


def _fingerprint(shards: list[Path]) -> str:
    h = hashlib.sha1()
    for p in shards:
        st = p.stat()
        h.update(f"{p.resolve()}|{st.st_size}|{int(st.st_mtime_ns)}\n".encode())
    return h.hexdigest()


def cache_dir() -> Path:
    return Path(os.environ.get("TACSIM_CACHE", Path.home() / ".cache" / "tacsim")) / "t3-index"


def _index_tar(path: Path):
    rows = []           # (img_off, img_len, json_off, json_len, {ext: (off, len)})
    current_key, current = None, None
    try:
        with tarfile.open(path, "r:") as tf:
            for m in tf:
                if not m.isfile():
                    continue
                key, ext = split_key(m.name)
                if key is None:
                    continue
                if key != current_key:
                    if current is not None and current[0] >= 0:
                        rows.append(current)
                    current_key, current = key, [-1, 0, -1, 0, {}]
                if ext in IMAGE_EXTS and current[0] < 0:
                    current[0], current[1] = m.offset_data, m.size
                elif ext == "json":
                    current[2], current[3] = m.offset_data, m.size
                elif ext.endswith((".npy", ".png")):   # a dense field beside the image (tacsim.dataset.fields)
                    current[4][ext] = (m.offset_data, m.size)
        if current is not None and current[0] >= 0:
            rows.append(current)
    except (tarfile.TarError, OSError) as e:
        raise UserError(f"{path}: not a readable tar shard ({e})")
    return rows


def index_split(split_dir: Path, use_cache: bool = True) -> SplitIndex:
    """Index every sample of a split (cached under $TACSIM_CACHE/t3-index, keyed by shard sizes and times)."""
    split_dir = Path(split_dir)
    shards = find_shards(split_dir)
    fp = _fingerprint(shards)
    cache = cache_dir() / f"{hashlib.sha1(str(split_dir.resolve()).encode()).hexdigest()}.npz"
    if use_cache and cache.exists():
        try:
            z = np.load(cache, allow_pickle=False)
            if str(z["fingerprint"]) == fp:
                extras = {str(k): (z["extra_off"][:, j], z["extra_len"][:, j]) for j, k in enumerate(z["extra_names"])}
                return SplitIndex(split_dir, shards, z["shard"], z["img_off"], z["img_len"], z["json_off"],
                                  z["json_len"], read_count(split_dir), extras)
        except (OSError, KeyError, ValueError):
            pass  # a stale or broken cache is rebuilt
    cols, extra_rows = [[], [], [], [], []], []
    for s, path in enumerate(shards):
        for row in _index_tar(path):
            cols[0].append(s)
            for c, v in zip(cols[1:], row[:4]):
                c.append(v)
            extra_rows.append(row[4])
    names = sorted({k for r in extra_rows for k in r})
    off = np.full((len(extra_rows), len(names)), -1, np.int64)
    size = np.zeros((len(extra_rows), len(names)), np.int64)
    for i, r in enumerate(extra_rows):
        for j, k in enumerate(names):
            if k in r:
                off[i, j], size[i, j] = r[k]
    idx = SplitIndex(split_dir, shards, np.asarray(cols[0], np.int32), *(np.asarray(c, np.int64) for c in cols[1:]),
                     count_txt=read_count(split_dir), extras={k: (off[:, j], size[:, j]) for j, k in enumerate(names)})
    if len(idx) == 0:
        raise UserError(f"{split_dir}: the shards hold no samples with an image")
    if use_cache:
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(cache, lambda f: np.savez(f, fingerprint=fp, shard=idx.shard, img_off=idx.img_off,
                                                   img_len=idx.img_len, json_off=idx.json_off, json_len=idx.json_len,
                                                   extra_names=np.asarray(names, dtype=str), extra_off=off,
                                                   extra_len=size))
        except OSError:
            pass  # a read-only home only costs re-indexing
    return idx


class SampleReader:
    """Reads sample bytes with os.pread; keeps a bounded set of open shard files (per process)."""

    def __init__(self, index: SplitIndex, max_open: int = 16):
        self.index = index
        self.max_open = max_open
        self._fds: dict[int, int] = {}
        self._pid = os.getpid()

    def _fd(self, shard: int) -> int:
        if self._pid != os.getpid():          # forked into a worker: the parent's descriptors are not ours
            self._fds, self._pid = {}, os.getpid()
        fd = self._fds.get(shard)
        if fd is None:
            if len(self._fds) >= self.max_open:
                os.close(self._fds.pop(next(iter(self._fds))))
            fd = os.open(self.index.shards[shard], os.O_RDONLY)
            self._fds[shard] = fd
        return fd

    def image_bytes(self, i: int) -> bytes:
        ix = self.index
        return os.pread(self._fd(int(ix.shard[i])), int(ix.img_len[i]), int(ix.img_off[i]))

    def member_bytes(self, i: int, ext: str) -> bytes | None:
        """Sample i's member `<key>.<ext>` (e.g. "uz.npy"), None when the sample has none."""
        ix = self.index
        if ext not in ix.extras or ix.extras[ext][0][i] < 0:
            return None
        off, size = ix.extras[ext]
        return os.pread(self._fd(int(ix.shard[i])), int(size[i]), int(off[i]))

    def labels(self, i: int) -> dict:
        ix = self.index
        if ix.json_off[i] < 0:
            return {}
        raw = os.pread(self._fd(int(ix.shard[i])), int(ix.json_len[i]), int(ix.json_off[i]))
        try:
            return json.loads(raw)
        except ValueError:
            raise UserError(f"{self.where(i)}: the .json is not valid JSON")

    def where(self, i: int) -> str:
        """`shard.tar:key` of sample i (read from its tar header), for messages."""
        ix = self.index
        try:
            header = os.pread(self._fd(int(ix.shard[i])), 100, int(ix.img_off[i]) - 512)
            key = split_key(header.split(b"\0", 1)[0].decode("utf-8", "replace"))[0]
        except OSError:
            key = f"#{i}"
        return f"{ix.shards[int(ix.shard[i])]}:{key}"

    def __getstate__(self):
        return {"index": self.index, "max_open": self.max_open}

    def __setstate__(self, state):
        self.__init__(state["index"], state["max_open"])



def _sample_rows(index: SplitIndex, n: int) -> np.ndarray:
    return np.linspace(0, len(index) - 1, min(n, len(index))).astype(int)


def image_stats(index: SplitIndex, n: int = 100, background: np.ndarray | None = None):
    """Per-channel mean/std (RGB, 0-1 scale) over n evenly spread decodable images of a split, the same
    computation as a tacsim dataset's img_norm; with a background frame, of the images the model sees (the
    frame subtracted, images.subtract_background). Cached beside the split's index (same fingerprint)."""
    tag = "" if background is None else hashlib.sha1(np.ascontiguousarray(background).tobytes()).hexdigest()
    key = hashlib.sha1(f"{index.split_dir.resolve()}|{_fingerprint(index.shards)}|{n}|{tag}".encode())
    path = cache_dir() / f"stats-{key.hexdigest()}.json"
    if path.exists():
        try:
            d = json.loads(path.read_text())
            return d["mean"], d["std"]
        except (OSError, ValueError, KeyError):
            pass
    reader = SampleReader(index)
    acc = np.zeros((3, 3))
    for i in _sample_rows(index, n):
        buf = reader.image_bytes(int(i))
        if background is None:
            try:
                acc += image_moments(buf)
            except OSError:
                pass   # an undecodable image is skipped here (and reported by the loader)
            continue
        img = decode_image(buf)
        if img is None or img.shape != background.shape:
            continue
        acc += pixel_moments(subtract_background(img, background))
    if acc[0, 0] == 0:
        raise UserError(f"{index.split_dir}: none of the sampled images decode")
    mean, std = moments_to_stats(acc)
    mean, std = mean.tolist(), np.maximum(std, 1e-3).tolist()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, json.dumps({"mean": mean, "std": std}))
    except OSError:
        pass
    return mean, std


def background_frame(index: SplitIndex, n: int = 100) -> np.ndarray:
    """The split's background: per-pixel median of n evenly spread images, float32 [H, W, 3] (0-255). A probe
    print covers each pixel in few frames, so the median is the sensor's no-contact look, with the split's
    average illumination; the same rule for tacsim and real FoTa data. Cached beside the split's index."""
    key = hashlib.sha1(f"{index.split_dir.resolve()}|{_fingerprint(index.shards)}|{n}|median".encode())
    path = cache_dir() / f"background-{key.hexdigest()}.npy"
    if path.exists():
        try:
            return np.load(path)
        except (OSError, ValueError):
            pass
    reader = SampleReader(index)
    imgs = [decode_image(reader.image_bytes(int(i))) for i in _sample_rows(index, n)]
    imgs = [im for im in imgs if im is not None]
    if not imgs:
        raise UserError(f"{index.split_dir}: none of the sampled images decode")
    shape = Counter(im.shape for im in imgs).most_common(1)[0][0]   # the common size
    frame = np.median(np.stack([im for im in imgs if im.shape == shape]), axis=0).astype(np.float32)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda f: np.save(f, frame))
    except OSError:
        pass
    return frame


def tacsim_image_stats(dataset_dir: Path):
    """Per-channel mean/std (RGB, 0-1 scale) from the `img_norm` of a tacsim metadata.json beside the splits
    (see ARCHITECTURE.md, Shards), or None for datasets without one (real FoTa)."""
    path = Path(dataset_dir) / "metadata.json"
    if not path.exists():
        return None
    try:
        norm = json.loads(path.read_text()).get("img_norm") or {}
        mean, std = np.asarray(norm["mean"], float), np.asarray(norm["std"], float)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    if mean.shape != (3,) or std.shape != (3,):
        return None
    return mean.tolist(), np.maximum(std, 1e-3).tolist()
