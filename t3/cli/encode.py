"""`t3 encode`: embed tactile images with a checkpoint's encoder + trunk, for a downstream policy.

Images are preprocessed as the paper's evaluation: resize the short side to 256/224 of the model's input size,
centre crop, per-channel normalisation with the checkpoint's per-dataset mean/std (ImageNet's when it has none);
for a checkpoint trained with data.background: median, the --background frame is subtracted first.
Writes OUT (.npy, float32 [N, D] for cls/mean, [N, 2D] for both: cls first) and OUT's `.paths.txt` (row order)."""
import io
import os
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError
from torchvision import transforms
from tacsim.progress import tqdm

from tacsim.errors import UserError
from tacsim.io import atomic_write, output_path
from tacsim.t3.data.images import subtract_background
from tacsim.t3.checkpoint import load_any
from tacsim.t3.model import POOLS, SIZES

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff"}
IMAGENET_MEAN = (0.485, 0.456, 0.406)  # the original code's fallback normalisation
IMAGENET_STD = (0.229, 0.224, 0.225)


def add_arguments(p, name):
    p.add_argument("--checkpoint", required=True, help="checkpoint directory (ours, or the original t3 layout)")
    p.add_argument("--sensor", required=True, help="sensor (or encoder) name whose encoder embeds the images")
    p.add_argument("images", nargs="+", help="image files and/or folders (their image files, sorted by name)")
    p.add_argument("--out", required=True, help="output .npy file")
    p.add_argument("--pool", choices=POOLS, default="cls",
                   help="cls token, mean of the patch tokens, or both concatenated (default: cls)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--dataset", help="which of the checkpoint's per-dataset mean/std to use (default: the "
                                     "entries for --sensor, averaged when several)")
    add_background_argument(p)
    p.add_argument("--size", choices=list(SIZES), help="original layout only: the size of the weights")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default=os.environ.get("TACSIM_ARCH", "auto"),
                   help="where to run (default: $TACSIM_ARCH, else auto)")


def add_background_argument(p):
    p.add_argument("--background", help="the sensor's no-contact frame (e.g. a tacsim dataset's background.png), "
                                        "subtracted from every image; needed by checkpoints trained with "
                                        "data.background: median")


def collect_images(items) -> list[Path]:
    paths = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise UserError(f"{p}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
            paths += found
        elif p.is_file():
            paths.append(p)
        else:
            raise UserError(f"{p}: no such image file or folder")
    return paths


def image_norm_for(meta: dict, sensor: str, dataset: str | None = None):
    """(mean, std, where from, background mode) for a sensor, from meta["image_norm"] = {dataset: {"sensor",
    "mean", "std"[, "background"]}}."""
    table = meta.get("image_norm") or {}
    if not isinstance(table, dict):
        raise UserError("checkpoint meta 'image_norm' must map dataset names to {sensor, mean, std}")
    for name, entry in table.items():
        ok = isinstance(entry, dict) and all(isinstance(entry.get(k), (list, tuple)) and len(entry[k]) == 3
                                             for k in ("mean", "std"))
        if not ok or min(entry["std"]) <= 0:
            raise UserError(f"checkpoint meta image_norm[{name!r}]: needs 'mean' and 'std' lists of 3 numbers (std > 0)")
    if dataset is not None:
        if dataset not in table:
            raise UserError(f"--dataset {dataset!r}: the checkpoint has image normalisation for "
                            f"{', '.join(sorted(table)) or '(no dataset)'}")
        chosen = [dataset]
    else:
        chosen = sorted(k for k, e in table.items() if e.get("sensor") == sensor)
    if not chosen:
        return IMAGENET_MEAN, IMAGENET_STD, "ImageNet mean/std (the checkpoint has none for this sensor)", "none"
    modes = {table[k].get("background", "none") for k in chosen}
    if len(modes) > 1:
        raise UserError(f"checkpoint image_norm entries {', '.join(chosen)} of sensor {sensor!r} differ in "
                        f"background; pick one with --dataset")
    mean = tuple(float(np.mean([table[k]["mean"][c] for k in chosen])) for c in range(3))
    std = tuple(float(np.mean([table[k]["std"][c] for k in chosen])) for c in range(3))
    return mean, std, ("mean/std of " + ", ".join(chosen) + (" (averaged)" if len(chosen) > 1 else "")), modes.pop()


def background_for(mode: str, path: str | None) -> np.ndarray | None:
    """The float32 frame to subtract (--background), checked against how the checkpoint was trained."""
    if mode == "none":
        if path is not None:
            raise UserError(f"--background {path}: this checkpoint was trained on images without a background "
                            f"subtracted; leave --background out")
        return None
    if path is None:
        raise UserError(f"this checkpoint was trained with data.background: {mode} (a frame subtracted from every "
                        f"image); give --background FILE, the sensor's no-contact frame (a tacsim dataset's "
                        f"background.png)")
    return np.asarray(_load_image(Path(path)), np.float32)


def load_input(path: Path, background: np.ndarray | None) -> Image.Image:
    """An image file as the model's input image: with a background frame, the difference as training made it."""
    img = _load_image(path)
    if background is None:
        return img
    arr = np.asarray(img)
    if arr.shape != background.shape:
        raise UserError(f"{path}: {arr.shape[1]}x{arr.shape[0]} px, but --background is "
                        f"{background.shape[1]}x{background.shape[0]} px; they must be the same size")
    return Image.fromarray(subtract_background(arr, background))


def preprocess(img_size: int, mean, std):
    """Evaluation transform: resize (256 for 224, same ratio otherwise), centre crop, tensor, normalise."""
    return transforms.Compose([
        transforms.Resize(round(img_size * 256 / 224), interpolation=transforms.InterpolationMode.BILINEAR,
                          antialias=True),
        transforms.CenterCrop(img_size),
        transforms.ToTensor(),
        transforms.Normalize(mean, std),
    ])


def _load_image(path: Path) -> Image.Image:
    try:
        with Image.open(path) as img:
            return img.convert("RGB")
    except (UnidentifiedImageError, OSError) as e:
        raise UserError(f"{path}: cannot read this image ({e})") from None


def load_for_images(args, map_location=None):
    """The checkpoint and what its --sensor images need: (model, encoder name, (mean, std, where they come from),
    background frame or None, the evaluation transform). The checkpoint's notes go to stderr."""
    model, meta, report = load_any(args.checkpoint, size=args.size, map_location=map_location)
    for note in report.get("notes", []):
        print(f"note: {note}", file=sys.stderr)
    mean, std, source, mode = image_norm_for(meta, args.sensor, args.dataset)
    return (model, model.encoder_name(args.sensor), (mean, std, source), background_for(mode, args.background),
            preprocess(model.img_size, mean, std))


def run(args):
    if args.batch_size < 1:
        raise UserError(f"--batch-size {args.batch_size}: must be at least 1")
    out = output_path(args.out)
    if out.suffix != ".npy":
        raise UserError(f"--out {out}: must be a .npy file")
    output_path(out.with_suffix(".paths.txt"), "--out (its .paths.txt)")
    paths = collect_images(args.images)
    if args.device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available")
    device = torch.device("cuda" if args.device == "cuda" or (args.device == "auto" and torch.cuda.is_available())
                          else "cpu")
    model, encoder, (mean, std, source), background, transform = load_for_images(args, device)
    print(f"encoding {len(paths)} images with encoder {encoder!r} ({model.size}, {model.img_size}px, "
          f"pool {args.pool}); normalisation: {source}")
    chunks = []
    with torch.inference_mode(), tqdm(total=len(paths), unit="img", desc="encode") as bar:
        for start in range(0, len(paths), args.batch_size):
            batch = torch.stack([transform(load_input(p, background)) for p in paths[start:start + args.batch_size]])
            chunks.append(model.embed(batch.to(device), encoder, pool=args.pool).float().cpu().numpy())
            bar.update(len(batch))
    emb = np.concatenate(chunks, axis=0).astype(np.float32)
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.save(buf, emb)
    atomic_write(out, buf.getvalue())
    listing = out.with_suffix(".paths.txt")
    atomic_write(listing, "".join(f"{p}\n" for p in paths))
    print(f"wrote {out} {list(emb.shape)} and {listing} (row order)")
    return 0
