"""Flat-frame (no-contact) detection: score a tactile image against a flat (no-contact) reference.

Two metrics, both "higher = more contact":
- "paper": the T3 paper's sqrt(Var(Laplacian(I - I_flat))), flat below 4.24 (the original code keeps frames
  with variance > 18). Reproduces the original: grey = cv2 RGB2GRAY applied to BGR-ordered pixels, rounded
  to uint8 before the difference, 3x3 Laplacian. Being a high-pass measure it mostly sees pixel noise:
  taxim's real GelSight ball presses score about 2 (flat) while no-contact frames with noise std >= 1.5
  score above 4.24 (contact).
- "robust" (default): the 99.5th percentile over pixels of |Gaussian-blurred (I - I_flat)| (sigma 2 px, the
  per-channel median difference removed first, max over channels), in grey levels 0-255. Flat below 8:
  on taxim's real GelSight / GelSight Mini frames (tests/test_flatfilter.py) the real 2 mm ball presses
  score 44-77 (full and half resolution), the no-contact frame with Gaussian noise of std up to 12 scores
  below 6 (std 8 + JPEG quality 75: below 5), and a press faded to 20% of its contrast still scores ~9.
"""
import json
import sys
from pathlib import Path

import numpy as np

from tacsim.errors import UserError
from tacsim.io import decode_jpeg

METRICS = ("robust", "paper")
THRESHOLDS = {"robust": 8.0, "paper": 4.24}
ROBUST_SIGMA_PX = 2.0
ROBUST_PERCENTILE = 99.5
FLAT_FRAMES_MAX = 50  # no-contact frames whose per-pixel median becomes the reference


def _rgb(img, what):
    arr = np.asarray(img)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise UserError(f"{what}: expected a uint8 [H, W, 3] RGB image, got {arr.dtype} {list(arr.shape)}")
    return arr


def paper_score(img, flat):
    """sqrt(Var(Laplacian(grey(I) - grey(I_flat)))), as the original VisGel filter computed it."""
    import cv2

    img, flat = _rgb(img, "image"), _rgb(flat, "flat frame")
    _same_size(img, flat)
    # The original read BGR with cv2.imread and then applied COLOR_RGB2GRAY: reproduce that channel weighting.
    grey = lambda a: cv2.cvtColor(np.ascontiguousarray(a[..., ::-1]), cv2.COLOR_RGB2GRAY).astype(np.float64)
    return float(np.sqrt(cv2.Laplacian(grey(img) - grey(flat), cv2.CV_64F).var()))


def robust_score(img, flat, sigma_px=ROBUST_SIGMA_PX, percentile=ROBUST_PERCENTILE):
    """High percentile of the blurred absolute difference image (grey levels); robust to pixel/JPEG noise
    (the blur averages it out) and to a global brightness offset (the median difference is removed)."""
    import cv2

    img, flat = _rgb(img, "image"), _rgb(flat, "flat frame")
    _same_size(img, flat)
    diff = img.astype(np.float32) - flat.astype(np.float32)
    diff -= np.median(diff.reshape(-1, 3), axis=0).astype(np.float32)
    size = 2 * int(round(3 * sigma_px)) + 1
    blurred = cv2.GaussianBlur(diff, (size, size), sigma_px, borderType=cv2.BORDER_REFLECT)
    return float(np.percentile(np.abs(blurred).max(axis=2), percentile))


def score(img, flat, metric="robust"):
    if metric not in METRICS:
        raise UserError(f"metric {metric!r}: allowed {', '.join(METRICS)}")
    return robust_score(img, flat) if metric == "robust" else paper_score(img, flat)


def is_flat(img, flat, metric="robust", threshold=None):
    """True when the frame shows no contact (score below the metric's threshold)."""
    return score(img, flat, metric) < (THRESHOLDS[metric] if threshold is None else threshold)


def flat_reference(frames):
    """Per-pixel median of no-contact frames: a low-noise flat reference."""
    stack = np.stack([_rgb(f, "flat frame") for f in frames])
    return np.median(stack, axis=0).round().astype(np.uint8)


def _same_size(img, flat):
    if img.shape != flat.shape:
        raise UserError(f"image is {img.shape[0]}x{img.shape[1]} (HxW) but the flat frame is "
                        f"{flat.shape[0]}x{flat.shape[1]}: they must match")


# -------------------------------------------------------------------------------------------------------- CLI
def add_arguments(p):
    p.add_argument("dir", help="a dataset folder (train/, val/) or a folder of datasets")
    p.add_argument("--flat", help="no-contact reference image (default: the median of the dataset's "
                                  "has_contact=false frames, else its metadata background image)")
    p.add_argument("--metric", choices=METRICS, default="robust", help="score (default robust)")
    p.add_argument("--threshold", type=float, help="flat below this score (default: robust 8, paper 4.24)")
    p.add_argument("--json", action="store_true", help="print every frame's score as JSON")


def run(args):
    from tacsim.dataset.shards import find_datasets

    root = Path(args.dir)
    if not root.exists():
        raise UserError(f"{root}: no such folder")
    datasets = find_datasets(root)
    if not datasets:
        raise UserError(f"{root}: no dataset found (expected train/ or val/ with data-000000.tar)")
    threshold = THRESHOLDS[args.metric] if args.threshold is None else args.threshold
    flat_given = load_image(args.flat) if args.flat else None
    results = [score_dataset(d, args.metric, threshold, flat_given, args.flat, progress=not args.json)
               for d in datasets]
    if args.json:
        print(json.dumps(results if len(results) > 1 else results[0], indent=1))
    else:
        for r in results:
            print_summary(r)
    return 0


def load_image(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"{path}: not a readable image (--flat)")
    return np.ascontiguousarray(img[..., ::-1])


def iter_dataset(ds):
    """(split, shard name, key, jpg bytes, labels dict) for every sample of a dataset."""
    from tacsim.dataset.shards import SPLITS, iter_samples, list_shards

    import tarfile
    import zlib

    for split in SPLITS:
        for shard in list_shards(ds / split):
            try:
                for key, members in iter_samples(shard):
                    try:
                        labels = json.loads(members.get("json", b"{}"))
                    except (ValueError, UnicodeDecodeError):
                        labels = {}
                    yield split, shard.name, key, members.get("jpg"), labels if isinstance(labels, dict) else {}
            except (tarfile.TarError, EOFError, OSError, zlib.error) as e:
                raise UserError(f"{shard}: cannot read the shard ({type(e).__name__}: {str(e)[:120]}); "
                                f"run tacsim check on {ds}") from None


def find_flat(ds, flat_given, flat_path):
    """The reference image and where it came from."""
    from tacsim.dataset.shards import META_FILE

    if flat_given is not None:
        return flat_given, f"--flat {flat_path}"
    frames = []
    for _, _, _, jpg, labels in iter_dataset(ds):
        if labels.get("has_contact") is False and jpg is not None:
            img = decode_jpeg(jpg)
            if img is not None:
                frames.append(img)
            if len(frames) >= FLAT_FRAMES_MAX:
                break
    if frames:
        return flat_reference(frames), f"median of {len(frames)} has_contact=false frames"
    try:
        meta = json.loads((ds / META_FILE).read_text())
    except (OSError, ValueError):
        meta = {}
    if meta.get("background_image"):
        path = ds / meta["background_image"]
        return load_image(path), f"metadata background {path.name}"
    raise UserError(f"{ds}: no flat frame: no has_contact=false frames and no background_image in "
                    f"{META_FILE}; pass --flat IMG")


def score_dataset(ds, metric, threshold, flat_given=None, flat_path=None, progress=True):
    from tacsim.progress import tqdm

    flat, source = find_flat(ds, flat_given, flat_path)
    frames, per_split = [], {}
    for split, shard, key, jpg, labels in tqdm(iter_dataset(ds), desc=f"flat-filter {ds.name}", unit="img",
                                               disable=not progress, leave=False):
        img = decode_jpeg(jpg) if jpg is not None else None
        if img is None:
            raise UserError(f"{ds}/{split}/{shard}: sample {key!r} has no decodable .jpg (run tacsim check)")
        if img.shape != flat.shape:
            raise UserError(f"{ds}/{split}/{shard}: sample {key!r} is {img.shape[0]}x{img.shape[1]} (HxW) but the flat "
                            f"frame ({source}) is {flat.shape[0]}x{flat.shape[1]}")
        s = score(img, flat, metric)
        flat_frame = s < threshold
        entry = {"split": split, "shard": shard, "key": key, "score": round(s, 4), "flat": flat_frame}
        if isinstance(labels.get("has_contact"), bool):
            entry["has_contact"] = labels["has_contact"]
        frames.append(entry)
        st = per_split.setdefault(split, {"frames": 0, "flat": 0, "contact": 0, "labelled": 0, "agree": 0})
        st["frames"] += 1
        st["flat" if flat_frame else "contact"] += 1
        if "has_contact" in entry:
            st["labelled"] += 1
            st["agree"] += int(entry["has_contact"] != flat_frame)
    return {"dataset": str(ds), "metric": metric, "threshold": threshold, "flat_source": source,
            "splits": per_split, "frames": frames}


def print_summary(result, out=None):
    out = out or sys.stdout
    print(f"{result['dataset']}: metric {result['metric']}, flat below {result['threshold']}, "
          f"reference: {result['flat_source']}", file=out)
    for split, st in result["splits"].items():
        scores = [f["score"] for f in result["frames"] if f["split"] == split]
        line = (f"  {split}: {st['frames']} frames, {st['flat']} flat, {st['contact']} contact; "
                f"score median {np.median(scores):.2f}, min {min(scores):.2f}, max {max(scores):.2f}")
        if st["labelled"]:
            line += f"; agrees with has_contact on {st['agree']}/{st['labelled']}"
        print(line, file=out)
