"""FoTa-layout readers: shard index, random-access samples, label functions, pose pairs, normalisation.

A split folder (`<dataset>/train` or `<dataset>/val`) holds WebDataset shards `data-%06d.tar` (or the
`data_%06d.tar` spelling) and `count.txt`. Instead of streaming shards, we index every tar once (member
offsets, cached on disk) and read samples by `os.pread`: one DataLoader then serves any number of
datasets, every rank/worker reads exactly the samples it is given, pose pairs are drawn from the whole
dataset, and a resumed run replays the same batches.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
import tarfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from tacsim.errors import UserError

SHARD_NAME = re.compile(r"^data[-_](\d{6})\.tar$")
IMAGE_EXTS = ("jpg", "jpeg", "png")


# ----------------------------------------------------------------------------------------------
# shard index
# ----------------------------------------------------------------------------------------------
def find_shards(split_dir: Path) -> list[Path]:
    """The split's shards in order; both `data-000000.tar` and `data_000000.tar` are accepted."""
    if not split_dir.is_dir():
        raise UserError(f"{split_dir}: no such split folder (a FoTa dataset has train/ and val/)")
    shards = sorted((p for p in split_dir.iterdir() if SHARD_NAME.match(p.name)),
                    key=lambda p: int(SHARD_NAME.match(p.name).group(1)))
    if not shards:
        raise UserError(f"{split_dir}: no shards named data-NNNNNN.tar or data_NNNNNN.tar")
    return shards


def read_count(split_dir: Path) -> int | None:
    """First line of count.txt (the number of samples in the split), or None when absent."""
    path = split_dir / "count.txt"
    if not path.exists():
        return None
    try:
        return int(path.read_text().split()[0])
    except (ValueError, IndexError):
        raise UserError(f"{path}: first line must be the number of samples, got {path.read_text()[:40]!r}")


def _split_key(name: str):
    """WebDataset's rule: the key is the path up to the first dot of the basename, the rest is the ext."""
    m = re.match(r"^((?:.*/|)[^.]+)[.]([^/]*)$", name)
    return (m.group(1), m.group(2).lower()) if m else (None, None)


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

    def __len__(self):
        return len(self.shard)


def _fingerprint(shards: list[Path]) -> str:
    h = hashlib.sha1()
    for p in shards:
        st = p.stat()
        h.update(f"{p.resolve()}|{st.st_size}|{int(st.st_mtime_ns)}\n".encode())
    return h.hexdigest()


def cache_dir() -> Path:
    return Path(os.environ.get("TACSIM_CACHE", Path.home() / ".cache" / "tacsim")) / "t3-index"


def _index_tar(path: Path):
    rows = []           # (img_off, img_len, json_off, json_len)
    current_key, current = None, None
    try:
        with tarfile.open(path, "r:") as tf:
            for m in tf:
                if not m.isfile():
                    continue
                key, ext = _split_key(m.name)
                if key is None:
                    continue
                if key != current_key:
                    if current is not None and current[0] >= 0:
                        rows.append(current)
                    current_key, current = key, [-1, 0, -1, 0]
                if ext in IMAGE_EXTS and current[0] < 0:
                    current[0], current[1] = m.offset_data, m.size
                elif ext == "json":
                    current[2], current[3] = m.offset_data, m.size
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
                return SplitIndex(split_dir, shards, z["shard"], z["img_off"], z["img_len"], z["json_off"],
                                  z["json_len"], read_count(split_dir))
        except (OSError, KeyError, ValueError):
            pass  # a stale or broken cache is rebuilt
    cols = [[], [], [], [], []]
    for s, path in enumerate(shards):
        for row in _index_tar(path):
            cols[0].append(s)
            for c, v in zip(cols[1:], row):
                c.append(v)
    idx = SplitIndex(split_dir, shards, np.asarray(cols[0], np.int32), *(np.asarray(c, np.int64) for c in cols[1:]),
                     count_txt=read_count(split_dir))
    if len(idx) == 0:
        raise UserError(f"{split_dir}: the shards hold no samples with an image")
    if use_cache:
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
            tmp = cache.with_suffix(f".tmp{os.getpid()}.npz")
            np.savez(tmp, fingerprint=fp, shard=idx.shard, img_off=idx.img_off, img_len=idx.img_len,
                     json_off=idx.json_off, json_len=idx.json_len)
            os.replace(tmp, cache)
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
            key = _split_key(header.split(b"\0", 1)[0].decode("utf-8", "replace"))[0]
        except OSError:
            key = f"#{i}"
        return f"{ix.shards[int(ix.shard[i])]}:{key}"

    def __getstate__(self):
        return {"index": self.index, "max_open": self.max_open}

    def __setstate__(self, state):
        self.__init__(state["index"], state["max_open"])


def decode_image(buf: bytes, reduce: int = 1) -> np.ndarray | None:
    """JPEG/PNG bytes -> uint8 [H, W, 3] RGB, or None when the bytes do not decode.
    `reduce` in 1/2/4/8 lets libjpeg decode at 1/reduce scale (much cheaper when the crop is small)."""
    flag = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8}[reduce]
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), flag)
    if img is None or img.ndim != 3 or img.shape[0] < 2 or img.shape[1] < 2:
        return None
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


# ----------------------------------------------------------------------------------------------
# label functions
# ----------------------------------------------------------------------------------------------
class MissingLabel(Exception):
    """A sample's json lacks a key the label function needs (turned into a UserError naming the dataset)."""

    def __init__(self, key: str, detail: str = ""):
        super().__init__(key)
        self.key, self.detail = key, detail


def _get(meta: dict, key: str):
    if key not in meta:
        raise MissingLabel(key)
    return meta[key]


def _num(meta: dict, key: str) -> float:
    v = _get(meta, key)
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise MissingLabel(key, f"value {v!r} is not a number")
    if not math.isfinite(v):
        raise MissingLabel(key, f"value {v!r} is not finite")
    return v


def _int(meta: dict, key: str) -> int:
    v = _num(meta, key)
    if v != int(v):
        raise MissingLabel(key, f"value {v!r} is not an integer class id")
    return int(v)


@dataclass(frozen=True)
class LabelFn:
    """name: registry name; kind: none|cls|reg|pose3|pose6; out: classes / outputs; keys: json keys read."""
    name: str
    kind: str
    out: int | None
    keys: tuple
    fn: object = field(repr=False, compare=False, default=None)
    classes: tuple | None = None

    spec: object = field(compare=False, default=None)    # what get_label_fn was given (for pickling)

    def __call__(self, meta: dict):
        return self.fn(meta)

    def __reduce__(self):
        # loader workers start from a fork server: rebuild the function by name instead of pickling a lambda
        return (get_label_fn, ("label", self.spec if self.spec is not None else self.name))


def _yuan18(prop):
    def f(m):
        if prop == "textile_type" and "textile_type" not in m and "taxtile_type" in m:
            return _int(m, "taxtile_type")      # one part of Yuan'18 spells the key this way
        return _int(m, prop)
    return f


def _calandra17(m):
    if not _get(m, "has_contact"):
        return 0
    name = _get(m, "object_name")
    if name not in CALANDRA17_CLASSES:
        raise MissingLabel("object_name", f"unknown object {name!r} (not one of the 105 Calandra'17 objects)")
    return CALANDRA17_CLASSES.index(name)


def _xyz(m):
    return np.array([_num(m, "x_mm"), _num(m, "y_mm"), _num(m, "z_mm")])


def _pose_quat(m):
    p = np.array([_num(m, k) for k in ("x_mm", "y_mm", "z_mm", "quat_x", "quat_y", "quat_z", "quat_w")])
    n = np.linalg.norm(p[3:])
    if n < 1e-6:
        raise MissingLabel("quat_w", "quaternion has zero norm")
    p[3:] /= n
    return p


LABELS = {
    "none": LabelFn("none", "none", None, (), lambda m: 0),
    "obj_idx": LabelFn("obj_idx", "cls", 6, ("obj_idx",), lambda m: _int(m, "obj_idx")),
    "xyz": LabelFn("xyz", "pose3", 3, ("x_mm", "y_mm", "z_mm"), _xyz),
    "pose_quat": LabelFn("pose_quat", "pose6", 9, ("x_mm", "y_mm", "z_mm", "quat_x", "quat_y", "quat_z", "quat_w"),
                         _pose_quat),
    "visgel_vars": LabelFn("visgel_vars", "reg", 1, ("vars",), lambda m: [_num(m, "vars")]),
    "touch_and_go": LabelFn("touch_and_go", "cls", 22, ("contact_class",), lambda m: _int(m, "contact_class") + 2),
    "calandra17": LabelFn("calandra17", "cls", 106, ("has_contact", "object_name"), _calandra17),
    "yuan18_textile_type": LabelFn("yuan18_textile_type", "cls", 20, ("textile_type",), _yuan18("textile_type")),
    "yuan18_smoothness": LabelFn("yuan18_smoothness", "cls", 5, ("smoothness",), _yuan18("smoothness")),
    "yuan18_fuzziness": LabelFn("yuan18_fuzziness", "cls", 4, ("fuzziness",), _yuan18("fuzziness")),
    "objectfolder_material": LabelFn("objectfolder_material", "cls", 100, ("material_idx",),
                                     lambda m: _int(m, "material_idx")),
    # tacsim gantry extras
    "force": LabelFn("force", "reg", 1, ("force_N",), lambda m: [_num(m, "force_N")]),
    "contact_area": LabelFn("contact_area", "reg", 1, ("contact_area_mm2",), lambda m: [_num(m, "contact_area_mm2")]),
    "depth": LabelFn("depth", "reg", 1, ("depth_mm",), lambda m: [_num(m, "depth_mm")]),
}
LABEL_ALIASES = {"cnc_cls": "obj_idx", "cnc_pose": "xyz", "panda_pose": "pose_quat", "mae": "none"}

# task (decoder) name -> default label function name
TASK_LABELS = {
    "mae_recon_single": "none", "cls_cnc": "obj_idx", "pose_estimation_3d": "xyz",
    "variance_estimation": "visgel_vars", "cls_touch_and_go": "touch_and_go", "cls_calandra17": "calandra17",
    "cls_yuan18_textile_type": "yuan18_textile_type", "cls_yuan18_smoothness": "yuan18_smoothness",
    "cls_yuan18_fuzziness": "yuan18_fuzziness", "cls_objectfolder": "objectfolder_material",
}


def default_label(task: str) -> str | None:
    if task.startswith("pose_estimation_6d"):
        return "pose_quat"
    return TASK_LABELS.get(task)


def generic_label(where: str, spec: dict) -> LabelFn:
    """`{key: K, kind: cls|reg, classes: [...]}`: a label read from one json key (classes map strings to ids);
    `{keys: [K1, K2, ...], kind: reg}`: a regression with one output per key (e.g. contact location x_mm, y_mm)."""
    allowed = {"key", "keys", "kind", "classes"}
    unknown = set(spec) - allowed
    if unknown:
        raise UserError(f"{where}.{sorted(unknown)[0]}: unknown key; allowed: {sorted(allowed)}")
    kind = spec.get("kind", "cls" if "keys" not in spec else "reg")
    if kind not in ("cls", "reg"):
        raise UserError(f"{where}.kind: {kind!r}; allowed: cls, reg")
    if "keys" in spec:
        keys = spec["keys"]
        if "key" in spec:
            raise UserError(f"{where}: give key (one) or keys (a list), not both")
        if not isinstance(keys, list) or not keys or not all(isinstance(k, str) and k for k in keys) \
                or len(set(keys)) != len(keys):
            raise UserError(f"{where}.keys: a non-empty list of distinct json keys (strings), got {keys!r}")
        if kind != "reg":
            raise UserError(f"{where}.kind: keys (several outputs) needs kind reg, got {kind!r}")
        keys = tuple(keys)
        return LabelFn(f"keys:{','.join(keys)}", "reg", len(keys), keys,
                       lambda m, keys=keys: [_num(m, k) for k in keys])
    key = spec.get("key")
    if not isinstance(key, str) or not key:
        raise UserError(f"{where}.key: required, the json key to read (a string); or keys: [a list] for kind reg")
    classes = spec.get("classes")
    if classes is not None:
        if kind != "cls" or not isinstance(classes, list) or not classes:
            raise UserError(f"{where}.classes: a non-empty list of class values (kind cls only)")
        classes = tuple(classes)

        def f(m, key=key, classes=classes):
            v = _get(m, key)
            if v not in classes:
                raise MissingLabel(key, f"value {v!r} is not one of classes {list(classes)[:10]}")
            return classes.index(v)
        return LabelFn(f"key:{key}", "cls", len(classes), (key,), f, classes)
    if kind == "reg":
        return LabelFn(f"key:{key}", "reg", 1, (key,), lambda m, key=key: [_num(m, key)])
    return LabelFn(f"key:{key}", "cls", None, (key,), lambda m, key=key: _int(m, key))


def get_label_fn(where: str, spec) -> LabelFn:
    if isinstance(spec, dict):
        import dataclasses

        return dataclasses.replace(generic_label(where, spec), spec=dict(spec))
    name = LABEL_ALIASES.get(spec, spec)
    if name not in LABELS:
        raise UserError(f"{where}: unknown label function {spec!r}; allowed: {sorted(LABELS)} "
                        f"or {{key: <json key>, kind: cls|reg}}")
    return LABELS[name]


# ----------------------------------------------------------------------------------------------
# pose targets
# ----------------------------------------------------------------------------------------------
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """[..., 4] (x, y, z, w) unit quaternions -> [..., 3, 3] rotation matrices."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def pose_target(kind: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Target for the pair (first image a, second image b).
    pose3: b - a (xyz, mm). pose6: T_a^-1 T_b as xyz + first two rotation-matrix columns (9 numbers)."""
    if kind == "pose3":
        return b - a
    ra, rb = quat_to_matrix(a[..., 3:]), quat_to_matrix(b[..., 3:])
    rat = np.swapaxes(ra, -1, -2)
    t = np.einsum("...ij,...j->...i", rat, b[..., :3] - a[..., :3])
    r = rat @ rb
    return np.concatenate([t, r[..., :, 0], r[..., :, 1]], -1)


def d6_to_matrix(d6):
    """[..., 6] two rotation columns -> [..., 3, 3] by Gram-Schmidt (torch or numpy)."""
    import torch

    d6 = torch.as_tensor(d6, dtype=torch.float64)
    a1, a2 = d6[..., :3], d6[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], -1)


def geodesic_deg(r1, r2):
    """Angle (degrees) of r1^T r2 for batches of rotation matrices."""
    import torch

    cos = ((r1.transpose(-1, -2) @ r2).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))


# ----------------------------------------------------------------------------------------------
# one split of one dataset
# ----------------------------------------------------------------------------------------------
class SplitData:
    """One split of one configured dataset: index + reader + label function (+ pairing groups)."""

    def __init__(self, name: str, split_dir: Path, label: LabelFn, pair_within: str | None = None,
                 use_cache: bool = True):
        self.name = name
        self.index = index_split(split_dir, use_cache=use_cache)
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

    def partner(self, i: int, rng: np.random.Generator) -> int:
        """A different sample of the same dataset (and group) to pair with sample i; never i itself."""
        if self.groups is not None:
            members = self._members[self.groups[i]]
            j = int(members[rng.integers(len(members) - 1)])
            return j if j != i else int(members[-1])
        j = int(rng.integers(self.n - 1))
        return j + 1 if j >= i else j

    def check_labels(self, n: int = 8):
        """Fail early (naming dataset and key) when the first samples lack the label keys."""
        if self.label.kind == "none":
            return
        for i in np.linspace(0, self.n - 1, min(n, self.n)).astype(int):
            v = self.label_of(int(i))
            if self.label.kind == "cls" and self.label.out is not None and not 0 <= v < self.label.out:
                raise UserError(f"dataset {self.name}: class {v} out of range 0..{self.label.out - 1} in "
                                f"{self.reader.where(int(i))} (label function {self.label.name})")


# ----------------------------------------------------------------------------------------------
# normalisation
# ----------------------------------------------------------------------------------------------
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


def compute_image_stats(split: SplitData, n: int = 100):
    """Per-channel mean/std (0-1 scale) over n evenly spread decodable train images."""
    s1 = np.zeros(3)
    s2 = np.zeros(3)
    count = 0
    for i in np.linspace(0, split.n - 1, min(n, split.n)).astype(int):
        img = decode_image(split.reader.image_bytes(int(i)), reduce=2)
        if img is None:
            continue
        x = img.reshape(-1, 3).astype(np.float64) / 255.0
        s1 += x.sum(0)
        s2 += (x * x).sum(0)
        count += len(x)
    if count == 0:
        raise UserError(f"dataset {split.name}: none of the sampled images decode")
    mean = s1 / count
    std = np.sqrt(np.maximum(s2 / count - mean * mean, 0))
    return mean.tolist(), np.maximum(std, 1e-3).tolist()


def fit_target_norm(split: SplitData, n: int = 2000, seed: int = 0):
    """Mean/std of the training targets (pose pairs or regression values) from up to n train samples."""
    rng = np.random.default_rng(seed)
    kind = split.label.kind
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


def progress_note(msg: str):
    print(msg, file=sys.stderr, flush=True)


# The Calandra'17 object classes in the order the released T3 decoder `cls_calandra17` uses (0 = no contact).
CALANDRA17_CLASSES = (
    "no_contact", "soft_blue_cylinder", "metal_can", "3d_printed_blue_connector", "green_and_black_sphere",
    "lemon", "cow", "wiry_sphere", "rubics_cube", "plastic_cow", "black_beans_bag", "fake_flower_in_pot",
    "sheep", "3d_printed_blue_vase", "cinnamon", "brown_paper_cup", "3d_printed_white_ball", "candle_in_glass",
    "calcium_antacid", "ogx_shampoo", "fox_head", "bandaid_box", "webcam_box", "spam", "axe_body_spray",
    "plastic_duck", "red_turtle", "bag_pack", "small_coffe_cup", "mesh_container", "dark_blue_sphere",
    "set_small_plastic_men_blue_guy", "onion", "hair_dryer_spiky_nozzle", "french_dip", "muffin",
    "plastic_watering_can", "moroccan_mint_tea_box", "yellow_wooden_robot", "peppermint_altoids_box",
    "creamy_petroleum_jelly", "soft_blue_hexagon", "glass_candle_holder", "tomato_paste_in_metal_can",
    "green_plastic_cup", "board_eraser", "plastic_sheep", "stuffed_beachball", "red_apple",
    "set_small_plastic_men_green_guy", "edge_shave_gel", "egg_crate_foam", "brown_paper_cup_2_upside",
    "isopropyl_alcohol", "plastic_mushroom", "monster_truck", "fake_plastic_transformer_toy", "soft_red_cube",
    "mentos_gum_can", "aspirin", "angry_bird", "red_bull", "lime", "orange_plastic_castle",
    "3d_printed_blue_house", "set_small_plastic_men_red_racer", "pino_silvestre", "soft_zebra",
    "white_mini_american_hat", "emergency_stop_button_for_sawyer", "pink_glass_glass", "soft_beer_bottle_holder",
    "kong_dog_toy", "happy_fall_stone", "set_small_plastic_men_police_man", "blue_painted_glass", "soda_can",
    "set_small_plastic_men_yellow_construction_worker", "3d_printed_black_cylinder_gear", "monofilament_line",
    "construction_worker", "blue_bottle_fuel_treatment", "pig", "plastic_chicken", "peanut_butter", "tuna_can",
    "durabuilt_measuring_tape", "metal_cylinder_with_holes", "peptobismol", "coffee_cup", "plastic_whale",
    "soft_toy_dragon", "ponds_dry_skin_cream", "baby_cup", "international_travel_adapter", "potato",
    "translucent_turquoise_cup", "black_metallic_candle_cage", "black_plastic_half_cylinder", "feathered_ball",
    "dog_toy_ice_cream_cone", "purple_small_plastic_fruit", "chocolate_shake", "playdoh_container",
    "pencil_case", "pink_blue_coke_bottle",
)
assert len(CALANDRA17_CLASSES) == 106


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


def image_size_of(split: SplitData) -> tuple:
    for i in range(min(split.n, 20)):
        img = decode_image(split.reader.image_bytes(i))
        if img is not None:
            return img.shape[:2]
    raise UserError(f"dataset {split.name}: none of the first {min(split.n, 20)} images decode")


class BatchDataset:
    """Map-style dataset whose items are whole batches: dataset[BatchSpec] -> dict of tensors.
    A corrupt image is replaced by another sample of the same dataset and reported in `corrupt`;
    bad labels come back as `error` (re-raised as UserError by the trainer, without a worker traceback)."""

    MAX_REPLACE = 20

    def __init__(self, entries: list[LoaderEntry]):
        self.entries = entries

    def _view(self, e: LoaderEntry, i: int, rng, corrupt: list):
        from tacsim.t3.augment import load_view

        img = load_view(e.split.reader.image_bytes(i), e.size_hint, e.geometry, rng)
        if img is None:
            corrupt.append(e.split.reader.where(i))
        return img

    def _load_one(self, e: LoaderEntry, i: int, j, rng, corrupt: list):
        """(image, image2 or None, label) of sample i (paired with j), replacing corrupt images."""
        split = e.split
        for _ in range(self.MAX_REPLACE):
            img = self._view(e, i, rng, corrupt)
            img2 = None
            if img is not None and j is not None:
                img2 = self._view(e, j, rng, corrupt)
            if img is not None and (j is None or img2 is not None):
                if j is None:
                    return img, None, split.label_of(i)
                return img, img2, pose_target(split.label.kind, np.asarray(split.label_of(i)),
                                              np.asarray(split.label_of(j)))
            i = int(split.pairable[rng.integers(len(split.pairable))])
            j = split.partner(i, rng) if j is not None else None
        raise UserError(f"dataset {split.name}: {self.MAX_REPLACE} corrupt images in a row "
                        f"(last: {corrupt[-1]}); check the dataset with `tacsim check`")

    def __getitem__(self, spec):
        import torch

        from tacsim.t3.augment import jitter_uint8, sample_jitter

        e = self.entries[spec.dataset]
        rng = np.random.default_rng(list(spec.aug_seed))
        n = len(spec.indices)
        jitter = sample_jitter(n, e.jitter, rng)
        corrupt: list = []
        imgs, imgs2, labels = [], [], []
        try:
            for b in range(n):
                j = None if spec.partners is None else int(spec.partners[b])
                img, img2, label = self._load_one(e, int(spec.indices[b]), j, rng, corrupt)
                if e.jitter_on_loader:
                    img = jitter_uint8(img, jitter, b)
                    img2 = None if img2 is None else jitter_uint8(img2, jitter, b)
                imgs.append(img)
                if img2 is not None:
                    imgs2.append(img2)
                labels.append(label)
        except UserError as err:
            return {"error": str(err), "dataset": spec.dataset, "state": spec.state, "batch": spec.batch}

        def stack(lst):
            return torch.from_numpy(np.stack(lst)).permute(0, 3, 1, 2).contiguous()

        out = {"dataset": spec.dataset, "images": stack(imgs), "state": spec.state, "batch": spec.batch,
               "corrupt": corrupt, "jitter": None if e.jitter_on_loader else jitter, "error": None}
        if imgs2:
            out["images2"] = stack(imgs2)
        kind = e.split.label.kind
        if kind == "cls":
            out["target"] = torch.as_tensor(labels, dtype=torch.long)
        elif kind in ("reg", "pose3", "pose6"):
            y = np.asarray(labels, np.float64).reshape(n, -1)
            if e.target_mean is not None:
                y = (y - np.asarray(e.target_mean)) / np.asarray(e.target_std)
            out["target"] = torch.as_tensor(y, dtype=torch.float32)
        return out


def cached_image_stats(split: SplitData, n: int = 100):
    """compute_image_stats, cached beside the split's index (same fingerprint)."""
    key = hashlib.sha1(f"{split.index.split_dir.resolve()}|{_fingerprint(split.index.shards)}|{n}".encode())
    path = cache_dir() / f"stats-{key.hexdigest()}.json"
    if path.exists():
        try:
            d = json.loads(path.read_text())
            return d["mean"], d["std"]
        except (OSError, ValueError, KeyError):
            pass
    mean, std = compute_image_stats(split, n)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"mean": mean, "std": std}))
        os.replace(tmp, path)
    except OSError:
        pass
    return mean, std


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
        ctx.set_forkserver_preload(["torch", "cv2", "tacsim.t3.data", "tacsim.t3.augment"])
        kw.update(prefetch_factor=prefetch, worker_init_fn=_worker_init, persistent_workers=False,
                  multiprocessing_context=ctx)
    return torch.utils.data.DataLoader(dataset, **kw)
