"""FoTa-format WebDataset shards, written resumably and atomically.

Layout (see shared/FOTA_FORMAT.md): OUT/<dataset>/{train,val}/data-%06d.tar (<= shard_size samples each),
{train,val}/count.txt (first line = samples in the split), one <key>.jpg + <key>.json per sample, keys
without dots; OUT/<dataset>/metadata.json beside the splits (written last: it marks the dataset complete).

Work arrives in numbered chunks (`write_chunk`), each committed atomically to OUT/<dataset>/.parts/ (temp file,
fsync, os.replace), so a run killed at any point loses at most the chunks in flight. `finalize` assembles the
shards in chunk-id order, so the result does not depend on the order (or the worker) that finished a chunk.
"""
import hashlib
import io
import json
import math
import os
import re
import shutil
import tarfile
from pathlib import Path

import numpy as np

from tacsim.errors import UserError
from tacsim.io import atomic_write, canonical_json, fsync_path, json_default, safe_name

SPLITS = ("train", "val")
MAX_SHARD_SIZE = 10_000  # FoTa's limit per shard
META_FILE = "metadata.json"
BACKGROUND_FILE = "background.png"
PARTS_DIR = ".parts"
RUN_FILE = "run.json"
MIN_SHARDS = 8  # auto shard size: every split in >= this many shards (>= the loader worker counts people use)
STATS_IMAGES = 2000  # train images sampled (evenly over the split) for the per-channel mean/std
KEY_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
EXTRA_RE = re.compile(r"^[a-z0-9_]+\.(npy|png)$")  # extra per-sample entries (dense fields)
SHARD_RE = re.compile(r"^data[-_](\d{6})\.tar$")  # the hub card once spelled data_000000.tar: read both
RESERVED_META = {"format", "tacsim_version", "dataset", "splits", "shard_size", "img_norm", "image_size",
                 "background_image", "generation", "strain_warnings"}

# Label keys a family's samples must carry (tacsim check falls back to these without a label_schema).
FAMILY_KEYS = {
    "gantry": ["x_mm", "y_mm", "z_mm", "obj_idx"],
    "franka": ["x_mm", "y_mm", "z_mm", "quat_x", "quat_y", "quat_z", "quat_w"],
}


def assign_split(group_id, seed, val_fraction=0.2):
    """'train' or 'val' for every sample of one press sequence / trajectory `group_id` (any str/int).

    A hash of (seed, group_id), so it is deterministic across processes, workers and resumed runs, and keeps
    near-identical frames of one sequence on the same side.
    """
    if not 0.0 <= float(val_fraction) <= 1.0:
        raise UserError(f"val_fraction {val_fraction!r}: allowed 0..1")
    digest = hashlib.sha256(f"tacsim-split:{seed}:{group_id}".encode()).digest()
    u = int.from_bytes(digest[:8], "big") / 2.0 ** 64
    return "val" if u < float(val_fraction) else "train"


def differing_keys(old, new, prefix=""):
    """Dotted paths where two JSON trees differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            path = f"{prefix}{k}"
            if k not in old or k not in new:
                out.append(path)
            else:
                out += differing_keys(old[k], new[k], path + ".")
        return out
    return [] if old == new else [prefix.rstrip(".") or "(root)"]


# ------------------------------------------------------------------------------------------------ shard files
def tar_add(tar, name, data):
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = 0  # fixed metadata: the same samples give the same bytes
    info.mode = 0o644
    tar.addfile(info, io.BytesIO(data))


class ShardSink:
    """One shard streamed into a temp file, renamed into place (after fsync) only when complete."""

    def __init__(self, path):
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.file = open(self.tmp, "wb")
        self.tar = tarfile.open(fileobj=self.file, mode="w", format=tarfile.PAX_FORMAT)
        self.count = 0

    def add(self, key, jpg, js, extras=None):
        tar_add(self.tar, f"{key}.jpg", jpg)
        tar_add(self.tar, f"{key}.json", js)
        for ext, data in sorted((extras or {}).items()):  # dense fields (tacsim.dataset.fields)
            tar_add(self.tar, f"{key}.{ext}", data)
        self.count += 1

    def commit(self):
        self.tar.close()
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()
        os.replace(self.tmp, self.path)
        fsync_path(self.path.parent)


# -------------------------------------------------------------------------------------------- shard reading
def list_shards(split_dir):
    """Shard paths of a split folder in index order (data-%06d.tar or data_%06d.tar)."""
    split_dir = Path(split_dir)
    if not split_dir.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in split_dir.iterdir() if (m := SHARD_RE.match(p.name))]
    return [p for _, p in sorted(found)]


def split_key(member_name):
    """(key, extension) of a tar member by webdataset's rule: the key is the path up to the first dot of the
    basename, the extension the rest (lower-cased); (None, None) for a name without a dot."""
    head, _, base = member_name.rpartition("/")
    k, dot, ext = base.partition(".")
    if not dot or not k:
        return None, None
    return (f"{head}/{k}" if head else k), ext.lower()


def image_moments(jpg):
    """Per-channel [pixels, sum, sum of squares] (RGB, 0-1 scale) of one encoded image, shape [3, 3]; the
    dataset's img_norm is moments_to_stats of their sum."""
    from PIL import Image

    return pixel_moments(np.asarray(Image.open(io.BytesIO(jpg)).convert("RGB")))


def pixel_moments(rgb: np.ndarray):
    """image_moments of decoded uint8 RGB pixels [..., 3]."""
    px = rgb.reshape(-1, 3).astype(np.float64) / 255.0
    return np.array([[len(px)] * 3, px.sum(0), (px * px).sum(0)])


def moments_to_stats(acc):
    """(mean, std) per channel from summed image_moments."""
    mean = acc[1] / acc[0]
    return mean, np.sqrt(np.maximum(acc[2] / acc[0] - mean * mean, 0.0))


def iter_samples(shard_path):
    """(key, {extension: bytes}) for each sample of a shard, in tar order (webdataset's grouping rule:
    a sample is a run of members sharing the name before the first dot)."""
    with tarfile.open(shard_path, "r") as tar:
        key, members = None, {}
        for info in tar:
            if not info.isfile():
                continue
            base = info.name.rsplit("/", 1)[-1]
            k, _, ext = base.partition(".")
            if k != key and key is not None:
                yield key, members
                members = {}
            key = k
            members[ext] = tar.extractfile(info).read()
        if key is not None:
            yield key, members


def read_count(split_dir):
    """The first line of count.txt as an int, or None when missing/unreadable."""
    try:
        with open(Path(split_dir) / "count.txt") as f:
            return int(f.readline().strip())
    except (OSError, ValueError):
        return None


def find_datasets(root):
    """Dataset folders under (or at) root: those holding a train/ or val/ split with shards or count.txt."""
    root = Path(root)
    out = []
    for d in sorted([root] + [p for p in root.rglob("*") if p.is_dir() and PARTS_DIR not in p.parts]):
        if any((d / s).is_dir() and (list_shards(d / s) or (d / s / "count.txt").exists()) for s in SPLITS):
            out.append(d)
    return out


def shard_url(split_dir):
    """A brace-expanded webdataset URL for a split (what the original T3 loader builds)."""
    shards = list_shards(split_dir)
    if not shards:
        return None
    first, last = (SHARD_RE.match(p.name).group(1) for p in (shards[0], shards[-1]))
    sep = shards[0].name[4]
    return str(Path(split_dir) / f"data{sep}{{{first}..{last}}}.tar")


# -------------------------------------------------------------------------------------------------- writing
class DatasetWriter:
    """Writes one FoTa dataset OUT/<dataset_name>/ resumably.

    meta: the generation arguments (sensor, probes, seed, n, tool version, ...). On open, a previous unfinished
    run with the same meta is resumed (done_chunks() says what to skip); different meta or a finished dataset
    is a UserError unless overwrite=True. The object holds only paths, so worker processes may receive it
    and call write_chunk concurrently (each chunk is its own file).
    """

    def __init__(self, root, dataset_name, meta, shard_size=MAX_SHARD_SIZE, overwrite=False):
        name = safe_name(dataset_name, "dataset name")  # it becomes a folder under --out
        if shard_size is not None and (isinstance(shard_size, bool) or not isinstance(shard_size, int)
                                       or not 1 <= shard_size <= MAX_SHARD_SIZE):
            raise UserError(f"shard_size {shard_size!r}: allowed 1..{MAX_SHARD_SIZE}, or None (auto)")
        self.name = name
        self.dir = Path(root) / name
        self.parts = self.dir / PARTS_DIR
        self.shard_size = shard_size
        self.run = {"meta": canonical_json(meta, f"{self.dir}: meta"), "shard_size": shard_size}
        refuse_links(self.dir)
        if overwrite and self.dir.exists():
            self._remove_previous()
        self._open()

    @staticmethod
    def complete_with(root, dataset_name, meta):
        """True when OUT/<dataset_name> is a finished dataset made with exactly these generation arguments (a
        rerun of the same command, e.g. a plan resumed after its third dataset, has nothing left to do)."""
        path = Path(root) / dataset_name / META_FILE
        if not path.is_file() or (Path(root) / dataset_name / PARTS_DIR).exists():
            return False
        try:
            done = json.loads(path.read_text()).get("generation")
        except (OSError, ValueError, AttributeError):
            return False
        return done == canonical_json(meta, f"{path.parent}: meta")

    # ---- opening / resuming
    def _remove_previous(self):
        ours = (self.dir / META_FILE).exists() or (self.parts / RUN_FILE).exists()
        if not ours and any(self.dir.iterdir()):
            raise UserError(f"{self.dir}: not a tacsim dataset (no {META_FILE} or {PARTS_DIR}/{RUN_FILE}); "
                            f"refusing to delete it for --overwrite; choose another --out")
        shutil.rmtree(self.dir)

    def _open(self):
        if (self.dir / META_FILE).exists():
            if self.parts.exists():  # a finalize killed while removing its parts: the dataset is complete
                shutil.rmtree(self.parts, ignore_errors=True)
            raise UserError(f"{self.dir}: dataset is complete; use --overwrite or another --out")
        run_file = self.parts / RUN_FILE
        if run_file.exists():
            try:
                previous = json.loads(run_file.read_text())
            except (OSError, ValueError):
                raise UserError(f"{run_file}: unreadable record of a previous run; remove {self.dir} "
                                f"or use --overwrite") from None
            diff = differing_keys(previous, self.run)
            if diff:
                shown = ", ".join(k.removeprefix("meta.") for k in diff[:12]) + (" ..." if len(diff) > 12 else "")
                raise UserError(f"{self.dir}: holds an unfinished run with different arguments ({shown}); "
                                f"rerun with the same arguments to resume, or use --overwrite or another --out")
            for stale in self.parts.glob(".chunk-*.tmp-*"):  # chunks that were in flight when the run died
                stale.unlink(missing_ok=True)
            return
        if self.parts.is_dir() and not (self.dir / "train").exists() and not (self.dir / "val").exists():
            shutil.rmtree(self.parts)  # killed before run.json was committed: no chunk can exist yet
        if self.dir.exists() and any(self.dir.iterdir()):
            raise UserError(f"{self.dir}: folder is not empty and holds no tacsim run; choose another --out "
                            f"or use --overwrite")
        self.parts.mkdir(parents=True, exist_ok=True)
        atomic_write(run_file, lambda f: f.write(json.dumps(self.run, indent=1, sort_keys=True).encode()))

    # ---- chunks
    def chunk_path(self, chunk_id):
        return self.parts / f"chunk-{int(chunk_id):08d}.tar"

    def done_chunks(self):
        """Ids of the chunks already committed (to be skipped by a resumed generator)."""
        if not self.parts.is_dir():
            return set()
        return {int(p.name[6:14]) for p in self.parts.glob("chunk-*.tar") if re.fullmatch(r"chunk-\d{8}\.tar", p.name)}

    def write_chunk(self, chunk_id, samples):
        """Commit one chunk atomically. samples: iterable of (key, split, jpg_bytes, labels_dict[, extras]);
        extras: {ext: bytes} entries stored beside the jpg and json (ext like 'uz.npy', see EXTRA_RE)."""
        if isinstance(chunk_id, bool) or not isinstance(chunk_id, (int, np.integer)) or chunk_id < 0:
            raise ValueError(f"chunk_id must be an int >= 0, got {chunk_id!r}")
        encoded = []
        for key, split, jpg, labels, *more in samples:
            extras = more[0] if more else {}
            for ext in extras:
                if not isinstance(ext, str) or not EXTRA_RE.match(ext):
                    raise ValueError(f"sample {key}: extra entry {ext!r}: expected NAME.npy or NAME.png")
            if not isinstance(key, str) or not KEY_RE.match(key):
                raise ValueError(f"sample key {key!r}: use letters, digits, '_' and '-' only (no dots)")
            if split not in SPLITS:
                raise ValueError(f"sample {key}: split {split!r}, allowed {SPLITS}")
            if not isinstance(jpg, (bytes, bytearray)) or bytes(jpg[:2]) != b"\xff\xd8":
                raise ValueError(f"sample {key}: image is not JPEG bytes")
            if not isinstance(labels, dict):
                raise ValueError(f"sample {key}: labels must be a dict")
            try:
                text = json.dumps(labels, allow_nan=False, default=json_default)
            except (TypeError, ValueError) as e:
                raise ValueError(f"sample {key}: labels not JSON with finite numbers ({e})") from None
            encoded.append((key, split, bytes(jpg), text.encode(), extras))

        def write(f):
            with tarfile.open(fileobj=f, mode="w", format=tarfile.PAX_FORMAT) as tar:
                for key, split, jpg, js, extras in encoded:
                    tar_add(tar, f"{split}/{key}.jpg", jpg)
                    tar_add(tar, f"{split}/{key}.json", js)
                    for ext, data in sorted(extras.items()):
                        tar_add(tar, f"{split}/{key}.{ext}", bytes(data))

        atomic_write(self.chunk_path(chunk_id), write)

    def _iter_chunk(self, chunk_id):
        """(key, split, jpg, json, extras) per sample, in the order written (members grouped by key)."""
        with tarfile.open(self.chunk_path(chunk_id), "r") as tar:
            current, pending = None, {}
            for info in tar:
                split, _, base = info.name.partition("/")
                key, _, ext = base.partition(".")
                if current is not None and (key, split) != current:
                    yield current[0], current[1], pending.pop("jpg"), pending.pop("json"), pending
                    pending = {}
                current = (key, split)
                pending[ext] = tar.extractfile(info).read()
            if current is not None:
                yield current[0], current[1], pending.pop("jpg"), pending.pop("json"), pending

    # ---- finishing
    def finalize(self, extra_meta=None, background=None, expected_chunks=None, stats_images=STATS_IMAGES,
                 progress=True):
        """Assemble the shards (chunk-id order), count.txt, metadata.json (+ background.png), then remove
        the parts. extra_meta: sensor spec, probes, protocol parameters, label_schema, ... (JSON data).
        background: optional uint8 [H, W, 3] RGB no-contact image (used by `tacsim flat-filter`).
        expected_chunks: when given, every id in range(expected_chunks) must be done. Returns the metadata."""
        from PIL import Image
        from tacsim.progress import tqdm

        extra = canonical_json(extra_meta or {}, f"{self.dir}: extra_meta")
        clash = RESERVED_META & set(extra)
        if clash:
            raise ValueError(f"extra_meta keys {sorted(clash)} are reserved for the writer")
        chunks = sorted(self.done_chunks())
        if expected_chunks is not None:
            missing = sorted(set(range(int(expected_chunks))) - set(chunks))
            if missing:
                raise ValueError(f"{self.dir}: chunks not written yet: {missing[:10]}{' ...' if len(missing) > 10 else ''}")
        counts = self._count_samples(chunks)
        stats_every = set(np.linspace(0, counts["train"] - 1, min(stats_images, counts["train"])).round().astype(int)
                          .tolist()) if counts["train"] else set()
        acc = np.zeros((3, 3))  # per channel: pixels, sum, sum of squares (0-1 scale)
        sizes = set()
        shards_per_split, sizes_per_split, seen = {}, {}, set()
        flagged = dict.fromkeys(SPLITS, 0)  # samples labelled strain_warning (beyond the validated mechanics)
        bar = tqdm(total=sum(counts.values()), desc=f"shards {self.name}", unit="img", disable=not progress,
                   leave=False)
        for split in SPLITS:
            split_dir = self.dir / split
            split_dir.mkdir(parents=True, exist_ok=True)
            for stale in split_dir.glob(".data-*.tmp-*"):  # shards in flight when an earlier finalize died
                stale.unlink(missing_ok=True)
            written, index = 0, 0
            sink = None
            per_shard = self.shard_size or auto_shard_size(counts[split])
            for chunk_id in chunks:
                for key, s, jpg, js, extras in self._iter_chunk(chunk_id):
                    if s != split:
                        continue
                    if key in seen:
                        raise ValueError(f"{self.dir}: duplicate sample key {key!r} (chunk {chunk_id})")
                    seen.add(key)
                    if json.loads(js).get("strain_warning") is True:
                        flagged[split] += 1
                    if split == "train" and index in stats_every:
                        sizes.add(Image.open(io.BytesIO(jpg)).size[::-1])
                        acc += image_moments(jpg)
                    index += 1
                    if sink is None:
                        sink = ShardSink(split_dir / f"data-{written:06d}.tar")
                    sink.add(key, jpg, js, extras)
                    if sink.count == per_shard:
                        sink.commit()
                        written, sink = written + 1, None
                    bar.update(1)
            if sink is not None:
                sink.commit()
                written += 1
            for stale in list_shards(split_dir)[written:]:  # left by an earlier finalize with other sizes
                stale.unlink()
            atomic_write(split_dir / "count.txt", lambda f, n=counts[split]: f.write(f"{n}\n".encode()))
            shards_per_split[split] = written
            sizes_per_split[split] = per_shard
        bar.close()
        metadata = self._metadata(extra, counts, shards_per_split, acc, sizes, stats_every, background,
                                  sizes_per_split)
        metadata["strain_warnings"] = flagged
        atomic_write(self.dir / META_FILE, lambda f: f.write(json.dumps(metadata, indent=1).encode()))
        shutil.rmtree(self.parts, ignore_errors=True)
        return metadata

    def _count_samples(self, chunks):
        counts = dict.fromkeys(SPLITS, 0)
        for chunk_id in chunks:
            for _, split, *_ in self._iter_chunk(chunk_id):
                counts[split] += 1
        return counts

    def _metadata(self, extra, counts, shards_per_split, acc, sizes, stats_every, background, sizes_per_split):
        import tacsim

        meta = {"format": "FoTa webdataset (tacsim)", "tacsim_version": tacsim.__version__, "dataset": self.name,
                "splits": {s: {"count": counts[s], "shards": shards_per_split[s]} for s in SPLITS},
                "shard_size": self.shard_size or {s: sizes_per_split[s] for s in SPLITS}}
        if acc[0, 0] > 0:
            mean, std = moments_to_stats(acc)
            meta["img_norm"] = {"mean": [round(float(v), 5) for v in mean], "std": [round(float(v), 5) for v in std],
                                "images": len(stats_every), "split": "train", "scale": "RGB, 0-1 (ToTensor)",
                                "sampling": f"evenly spaced over the split, up to {STATS_IMAGES}"}
        else:
            meta["img_norm"] = None
        meta["image_size"] = list(next(iter(sizes))) if len(sizes) == 1 else None
        if background is not None:
            self._write_background(background)
            meta["background_image"] = BACKGROUND_FILE
        meta["generation"] = self.run["meta"]
        meta.update(extra)
        return meta

    def _write_background(self, background):
        from PIL import Image

        arr = np.asarray(background)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError(f"background must be uint8 [H, W, 3] RGB, got {arr.dtype} {list(arr.shape)}")
        buf = io.BytesIO()
        Image.fromarray(arr).save(buf, format="PNG")
        atomic_write(self.dir / BACKGROUND_FILE, lambda f: f.write(buf.getvalue()))


def auto_shard_size(n_samples, min_shards=MIN_SHARDS):
    """Samples per shard so a split of n_samples has >= min_shards shards (when it has that many samples), at most
    FoTa's 10,000: webdataset's loader gives each worker whole shards and fails with fewer shards than workers."""
    return max(1, min(MAX_SHARD_SIZE, -(-int(n_samples) // min_shards)))


def refuse_links(dataset_dir):
    """UserError if the dataset folder, or anything in it, is a symbolic link: resuming or --overwrite deletes
    and replaces files there, and must never do that through a link it did not make (to someone's data)."""
    dataset_dir = Path(dataset_dir)
    if dataset_dir.is_symlink():
        raise UserError(f"{dataset_dir}: is a symbolic link; refusing to write or delete through it "
                        f"(give the real folder as --out, or another --out)")
    if not dataset_dir.is_dir():
        return
    for folder, dirs, files in os.walk(dataset_dir):  # walk does not descend into linked folders
        for name in dirs + files:
            if os.path.islink(os.path.join(folder, name)):
                raise UserError(f"{os.path.join(folder, name)}: is a symbolic link inside a dataset folder; "
                                f"refusing to write or delete through it (remove the link or use another --out)")


def is_finite_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
