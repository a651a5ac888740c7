"""File I/O shared by every part: safe YAML reading, atomic file and folder writes, JSON of numpy data, JPEG.

One implementation each, so that the shard writer, the checkpoints, the caches and the spec/config readers
agree on what "written" and "valid YAML" mean.
"""
import json
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import yaml

from tacsim.errors import UserError

# A spec or config is a few kB; anything far larger is a mistake or an attack (e.g. a YAML alias bomb).
MAX_YAML_BYTES = 1 << 20


# --------------------------------------------------------------------------------------------------- YAML
class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys and anchors/aliases, and reads numbers as YAML 1.2 does."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, "YAML aliases (*name) are not allowed", event.start_mark)
        event = self.peek_event()
        if getattr(event, "anchor", None) is not None:
            raise yaml.composer.ComposerError(None, None, "YAML anchors (&name) are not allowed", event.start_mark)
        return super().compose_node(parent, index)


def _mapping_no_duplicates(loader, node, deep=False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping_no_duplicates)
# YAML 1.1 (PyYAML) reads `1e-3` as a string; people write it meaning a number, as YAML 1.2 does.
_FLOAT_12 = re.compile(r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
                          |[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$""", re.X)
_StrictLoader.yaml_implicit_resolvers = {k: [(t, r) for t, r in v if t != "tag:yaml.org,2002:float"]
                                         for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))


def parse_yaml(text, source):
    """YAML text -> data; any problem -> UserError naming `source` and the line."""
    if isinstance(text, bytes):
        if len(text) > MAX_YAML_BYTES:
            raise UserError(f"{source}: {len(text)} bytes; a YAML file here is at most {MAX_YAML_BYTES} bytes")
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise UserError(f"{source}: not UTF-8 text (byte {e.start})") from None
    try:
        return yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or type(e).__name__
        raise UserError(f"{source}: not valid YAML{where}: {problem}") from None
    except (ValueError, RecursionError) as e:  # e.g. a float the constructor cannot read, absurd nesting
        raise UserError(f"{source}: not valid YAML: {type(e).__name__}: {short_repr(str(e), 160)}") from None


def load_yaml(path, what="file"):
    """Read and parse one YAML file (UserError naming the file on any problem)."""
    path = Path(path)
    try:
        if path.is_file() and path.stat().st_size > MAX_YAML_BYTES:
            raise UserError(f"{path}: {path.stat().st_size} bytes; a {what} is at most {MAX_YAML_BYTES} bytes")
        data = path.read_bytes()
    except OSError as e:
        raise UserError(f"{path}: cannot read {what} ({e.strerror or e})") from None
    return parse_yaml(data, str(path))


MAX_VALUE_CHARS = 4096   # one --set / --vary value (a number, a word, a short list)


def parse_value(text, source):
    """One command-line value: YAML, except that none/None mean null (as in --vary) and the length is bounded."""
    text = str(text)
    if len(text) > MAX_VALUE_CHARS:
        raise UserError(f"{source}: a value of {len(text)} characters; at most {MAX_VALUE_CHARS}")
    if text.strip() in ("none", "None"):
        return None
    return parse_yaml(text, source)


def parse_assignments(items, option="--set"):
    """['a.b=1', 'name=x'] -> {'a.b': 1, 'name': 'x'} (values by parse_value); UserError naming the bad item."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"{option} {short_repr(item)}: expected KEY=VALUE, e.g. gel.thickness_mm=2")
        out[key.strip()] = parse_value(value, f"{option} {key.strip()}")
    return out


def set_dotted(data, dotted, value, option="--set"):
    """data[a][b][c] = value for dotted 'a.b.c': a missing or null section becomes a mapping, a list is indexed by
    a number within its length; anything else (a number where a section is named, an index past the end) is a
    UserError naming the key."""
    keys = dotted.split(".")
    if any(not k for k in keys):
        raise UserError(f"{option} {short_repr(dotted)}: an empty key part (expected e.g. gel.thickness_mm)")
    node = data
    for depth, key in enumerate(keys):
        last = depth == len(keys) - 1
        here = ".".join(keys[:depth + 1])
        if isinstance(node, list):
            if not key.isdigit() or int(key) >= len(node):
                raise UserError(f"{option} {here}: {'.'.join(keys[:depth])} is a list of {len(node)}; allowed "
                                f"indices: 0..{len(node) - 1}" if node else f"{option} {here}: the list is empty")
            key = int(key)
        elif not isinstance(node, dict):
            raise UserError(f"{option} {dotted}: {'.'.join(keys[:depth])} is a value ({short_repr(node, 40)}), "
                            f"not a section")
        if last:
            node[key] = value
        else:
            if isinstance(node, dict) and node.get(key) is None:
                node[key] = {}
            node = node[key]
    return data


def split_values(text):
    """'1,2,[3,4]' -> ['1', '2', '[3,4]']: commas inside brackets or braces belong to the value."""
    out, depth, cur = [], 0, ""
    for ch in str(text):
        depth += ch in "[{"
        depth -= ch in "]}"
        if ch == "," and depth <= 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    return out + [cur]


def short_repr(value, limit=80):
    """repr for error messages, never unbounded."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,127}$")


def safe_name(name, what, dots=True):
    """`name` if it is safe as one path component (letters, digits, _ . + -; no '/', no '..', no leading dot);
    UserError naming `what` otherwise. For names from specs/configs that become file or folder names.
    dots=False: no '.' or '+' either (names that also go into sample keys, which webdataset splits at dots)."""
    text = str(name)
    if not SAFE_NAME.match(text) or ".." in text or (not dots and ("." in text or "+" in text)):
        chars = "'_', '.', '+', '-'" if dots else "'_', '-'"
        raise UserError(f"{what} {short_repr(name)}: not usable as a file name; allowed: letters, digits, "
                        f"{chars} (no '/', no '..', not starting with a dot), at most 128 characters")
    return text


# --------------------------------------------------------------------------------------------------- JSON
def json_default(value):
    """json.dumps fallback: numpy scalars/arrays (and tensors, paths) as plain JSON data."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray) or type(value).__name__ == "Tensor":
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON data")


def canonical_json(obj, what):
    """obj after a JSON round trip (tuples -> lists, numpy -> plain); UserError naming `what` if it is not JSON
    data with finite numbers."""
    try:
        return json.loads(json.dumps(obj, allow_nan=False, sort_keys=True, default=json_default))
    except (TypeError, ValueError) as e:
        raise UserError(f"{what}: not JSON-serialisable with finite numbers ({e})") from None


# ------------------------------------------------------------------------------------------- atomic writes
def fsync_path(path):
    """fsync a file or folder; best effort (some file systems refuse folders)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path, write):
    """write(fileobj) into a temp file beside `path`, fsync, then os.replace: readers and a rerun after a kill
    see either the old file or the complete new one, never a truncated one. `write` may be bytes or str too."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{time.time_ns()}")
    if isinstance(write, str):
        write = write.encode()
    if isinstance(write, bytes):
        data, write = write, (lambda f: f.write(data))
    try:
        # O_EXCL: never write through a file or link someone put at the temp name.
        with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644), "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists() or tmp.is_symlink():
            tmp.unlink()
    fsync_path(path.parent)


def output_path(path, option="--out", kind="file"):
    """Check an output path before any work: never a symbolic link (nothing is written through one), a file where
    a folder belongs or a folder where a file belongs. kind: "file" or "dir". Returns the Path; UserError names it."""
    path = Path(path)
    if path.is_symlink():
        raise UserError(f"{option} {path}: is a symbolic link; refusing to write through it (give the real path)")
    if kind == "dir" and path.exists() and not path.is_dir():
        raise UserError(f"{option} {path}: is a file, not a folder")
    if kind == "file" and path.is_dir():
        raise UserError(f"{option} {path}: is a folder, not an image file")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise UserError(f"{option} {path}: {parent} is a file, not a folder")
    return path


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_dir_atomically(path, marker, write, what="checkpoint"):
    """Run write(tmp_dir), then swap tmp_dir in at `path`; a crash at any point leaves the old folder or the new.

    An existing `path` is replaced only if it holds `marker` (a `what` folder, the same kind) or is empty."""
    path = Path(path)
    if path.is_symlink():
        raise UserError(f"{path}: is a symbolic link; refusing to replace it")
    if path.exists():
        if not path.is_dir():
            raise UserError(f"{path}: exists and is not a directory; refusing to replace it with a {what}")
        if any(path.iterdir()) and not (path / marker).exists():
            raise UserError(f"{path}: exists and is not a {what} (no {marker}); refusing to replace it")
    parent = path.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = parent / f".{path.name}.tmp-{os.getpid()}-{time.time_ns()}"
    tmp.mkdir()  # (not tempfile.mkdtemp: its 0700 mode would become the folder's)
    old = None
    try:
        write(tmp)
        umask = _umask()
        for item in sorted(tmp.rglob("*"), key=lambda p: -len(p.parts)):  # files first, then their folders
            if item.is_file():
                os.chmod(item, 0o666 & ~umask)  # some writers create 0600 files; these folders are for sharing
            fsync_path(item)
        fsync_path(tmp)
        if path.exists():
            old = parent / f".{path.name}.old-{os.getpid()}-{time.time_ns()}"
            os.rename(path, old)
        os.rename(tmp, path)
        fsync_path(parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and not path.exists():
            os.rename(old, path)  # put the previous one back
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# --------------------------------------------------------------------------------------------------- images
def write_image(path, image_rgb, option="--out"):
    """Write a uint8 RGB [H, W, 3] image as .png or .jpg at `path`: checked first (output_path: never through a
    link), written atomically; any failure is one UserError naming `option` and the path. Returns the Path."""
    import cv2

    path = output_path(path, option)
    bgr = np.ascontiguousarray(np.asarray(image_rgb)[..., ::-1])
    ok, buf = cv2.imencode(path.suffix.lower() or ".png", bgr)
    if not ok:
        raise UserError(f"{option} {path}: cannot encode the image as {path.suffix or '.png'} (use .png or .jpg)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, buf.tobytes())
    except OSError as e:
        raise UserError(f"{option} {path}: cannot write the image ({e.strerror or e})") from None
    return path


def encode_jpeg(image_rgb, quality):
    """uint8 RGB [H, W, 3] -> JPEG bytes at `quality` (1..100)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image_rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def decode_jpeg(data, reduce=1):
    """JPEG/PNG bytes -> uint8 RGB [H, W, 3], or None when the bytes are not an image (or a degenerate one).
    `reduce` in 1/2/4/8 lets libjpeg decode at 1/reduce scale (much cheaper when only a small view is needed)."""
    import cv2

    flag = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8}[reduce]
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None or img.ndim != 3 or img.shape[0] < 2 or img.shape[1] < 2:
        return None
    return np.ascontiguousarray(img[..., ::-1])
