"""Augmentation as in the T3 paper, split where it is cheapest.

Geometry (per image, in the loader workers, with OpenCV): evaluation = resize the short side to
round(S*256/224) and centre-crop S (224 -> 256/224 as in the paper); training = random resized crop to S
plus horizontal/vertical flips, except for pose tasks, which keep the evaluation geometry. The crop box is
computed first and only the crop is resized, so there is one resize per image, and libjpeg decodes at a
reduced scale whenever the crop is large enough.

Colour: brightness, contrast, saturation and hue jitter with per-image random factors (torchvision's
ColorJitter semantics, one random order per batch). Where it runs is `augment.jitter_on`: on a CPU in the loader
workers on uint8 images (OpenCV, `jitter_uint8`, ~18x cheaper here), on a GPU on the training device (torch ops
on [B,3,S,S], `apply_jitter`; hue is an exact HSV rotation in closed form); then the dataset's mean/std
normalisation (`to_model_input`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from tacsim.t3.data.images import decode_image

JITTER_KEYS = ("brightness", "contrast", "saturation", "hue")
PAPER_JITTER = {"brightness": 0.4, "contrast": 0.4, "saturation": 0.5, "hue": 0.3}


def resize_size(img_size: int) -> int:
    """Short side before the centre crop: 256 for 224, scaled for other sizes."""
    return int(round(img_size * 256 / 224))


@dataclass(frozen=True)
class Geometry:
    img_size: int
    random_crop: bool = False                 # random resized crop (training, not pose)
    crop_scale: tuple = (0.08, 1.0)           # torchvision RandomResizedCrop defaults (as the original code)
    crop_ratio: tuple = (3 / 4, 4 / 3)
    hflip: float = 0.0
    vflip: float = 0.0


def centre_box(h: int, w: int, img_size: int):
    """Box (y0, x0, bh, bw) in pixels equal to short-side resize to round(S*256/224) + centre crop S."""
    side = min(h, w) * img_size / resize_size(img_size)
    return (h - side) / 2, (w - side) / 2, side, side


def random_box(h: int, w: int, geo: Geometry, rng: np.random.Generator):
    """torchvision RandomResizedCrop's box rule (10 tries, then the centre crop within the ratio range)."""
    area = h * w
    log_r = (math.log(geo.crop_ratio[0]), math.log(geo.crop_ratio[1]))
    for _ in range(10):
        target = area * rng.uniform(*geo.crop_scale)
        ratio = math.exp(rng.uniform(*log_r))
        bw = math.sqrt(target * ratio)
        bh = math.sqrt(target / ratio)
        if 0 < bw <= w and 0 < bh <= h:
            return rng.uniform(0, h - bh), rng.uniform(0, w - bw), bh, bw
    in_ratio = w / h
    if in_ratio < geo.crop_ratio[0]:
        bw, bh = w, w / geo.crop_ratio[0]
    elif in_ratio > geo.crop_ratio[1]:
        bh, bw = h, h * geo.crop_ratio[1]
    else:
        bh, bw = h, w
    return (h - bh) / 2, (w - bw) / 2, bh, bw


@dataclass(frozen=True)
class ViewBox:
    """Where one view comes from: a box (y0, x0, bh, bw) in pixels of the dataset's (H, W), and its flips."""
    box: tuple
    flip_h: bool = False
    flip_v: bool = False


def view_box(size_hint, geo: Geometry, rng: np.random.Generator) -> ViewBox:
    h, w = size_hint
    box = random_box(h, w, geo, rng) if geo.random_crop else centre_box(h, w, geo.img_size)
    flip_h = geo.hflip > 0 and rng.random() < geo.hflip
    flip_v = geo.vflip > 0 and rng.random() < geo.vflip
    return ViewBox(box, flip_h, flip_v)


def cut_view(img: np.ndarray, size_hint, view: ViewBox, img_size: int) -> np.ndarray:
    """Crop view's box out of img (any resolution of the dataset's (H, W): a reduced JPEG decode, or a float
    background frame), resize it to img_size x img_size and flip it."""
    h, w = size_hint
    sy, sx = img.shape[0] / h, img.shape[1] / w      # exact also when the hint was off
    y0, x0, bh, bw = view.box[0] * sy, view.box[1] * sx, view.box[2] * sy, view.box[3] * sx
    r0, c0 = int(math.floor(y0)), int(math.floor(x0))
    r1, c1 = max(r0 + 1, int(math.ceil(y0 + bh))), max(c0 + 1, int(math.ceil(x0 + bw)))
    crop = img[r0:min(r1, img.shape[0]), c0:min(c1, img.shape[1])]
    s = img_size
    interp = cv2.INTER_AREA if min(crop.shape[:2]) > s else cv2.INTER_LINEAR
    out = cv2.resize(crop, (s, s), interpolation=interp)
    if view.flip_h:
        out = out[:, ::-1]
    if view.flip_v:
        out = out[::-1]
    return np.ascontiguousarray(out)


def load_view(buf: bytes, size_hint, geo: Geometry, rng: np.random.Generator | None = None,
              view: ViewBox | None = None):
    """Decode + crop + resize one image to uint8 [S, S, 3] RGB (None when it does not decode); the view is
    drawn from rng unless given. size_hint: the dataset's (H, W), used to pick a reduced JPEG decode scale."""
    view = view or view_box(size_hint, geo, rng)
    reduce = 1
    while reduce < 8 and min(view.box[2], view.box[3]) / (reduce * 2) >= geo.img_size:
        reduce *= 2
    img = decode_image(buf, reduce)
    if img is None:
        return None
    return cut_view(img, size_hint, view, geo.img_size)



# ----------------------------------------------------------------------------------------------
# colour jitter (batched torch)
# ----------------------------------------------------------------------------------------------
def sample_jitter(n: int, jitter: dict | None, rng: np.random.Generator):
    """Per-image factors as float32 arrays, plus one random order of the four operations."""
    if not jitter or not any(jitter.get(k, 0) for k in JITTER_KEYS):
        return None
    params = {}
    for k in ("brightness", "contrast", "saturation"):
        a = float(jitter.get(k, 0) or 0)
        if a > 0:
            params[k] = rng.uniform(max(0.0, 1 - a), 1 + a, n).astype(np.float32)
    h = float(jitter.get("hue", 0) or 0)
    if h > 0:
        params["hue"] = rng.uniform(-h, h, n).astype(np.float32)
    params["order"] = rng.permutation(len(JITTER_KEYS)).astype(np.int64)
    return params


def _gray(x):
    return (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)


def _adjust_hue(x, shift):
    """Rotate HSV hue by shift (fraction of a turn) per image; x [B,3,H,W] in [0,1].
    Closed form: value (max) and chroma (max - min) stay, so channel n is max - c * clamp(min(k, 4-k), 0, 1)
    with k = (n + 6h) mod 6, n = 5, 3, 1 (element-wise max/min: reductions with indices are slow on CPU)."""
    r, g, b = x.unbind(1)
    maxc = torch.maximum(torch.maximum(r, g), b)
    c = maxc - torch.minimum(torch.minimum(r, g), b)
    inv_c = torch.where(c > 0, 1.0 / c, torch.zeros_like(c))   # grey pixels: c = 0, hue irrelevant
    h = torch.where(maxc == r, (g - b) * inv_c, torch.where(maxc == g, (b - r) * inv_c + 2, (r - g) * inv_c + 4))
    h = h + (6 * shift).view(-1, 1, 1)
    out = []
    for n in (5.0, 3.0, 1.0):
        k = torch.remainder(h + n, 6)
        out.append(maxc - c * torch.clamp(torch.minimum(k, 4 - k), 0, 1))
    return torch.stack(out, 1)


def apply_jitter(x: torch.Tensor, params) -> torch.Tensor:
    """x float [B,3,H,W] in [0,1] -> jittered, clamped to [0,1]."""
    if params is None:
        return x
    dev = x.device

    def col(k):
        v = params[k]
        return torch.as_tensor(v, device=dev, dtype=x.dtype).view(-1, 1, 1, 1)

    for op in params["order"].tolist():
        k = JITTER_KEYS[op]
        if k not in params:
            continue
        if k == "brightness":
            x = (x * col(k)).clamp_(0, 1)
        elif k == "contrast":
            m = _gray(x).mean((1, 2, 3), keepdim=True)
            x = (m + col(k) * (x - m)).clamp_(0, 1)
        elif k == "saturation":
            g = _gray(x)
            x = (g + col(k) * (x - g)).clamp_(0, 1)
        else:
            x = _adjust_hue(x, torch.as_tensor(params[k], device=dev, dtype=x.dtype))
    return x


def jitter_uint8(img: np.ndarray, params, i: int) -> np.ndarray:
    """The same jitter for image i of a batch on uint8 [S,S,3] RGB with OpenCV (SIMD, saturating): the
    loader-side alternative to apply_jitter. Hue goes through 8-bit HSV (hue step 1/256 of a turn)."""
    if params is None:
        return img
    for op in params["order"].tolist():
        k = JITTER_KEYS[op]
        if k not in params:
            continue
        f = float(params[k][i])
        if k == "brightness":
            img = cv2.addWeighted(img, f, img, 0.0, 0.0)
        elif k == "contrast":
            m = float(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).mean())
            img = cv2.addWeighted(img, f, img, 0.0, (1.0 - f) * m)
        elif k == "saturation":
            gray = cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
            img = cv2.addWeighted(img, f, gray, 1.0 - f, 0.0)
        else:
            hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL)
            hsv[..., 0] += np.uint8(int(round(f * 256)) % 256)    # uint8 wrap-around = hue modulo one turn
            img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB_FULL)
    return img


def to_model_input(images_u8: torch.Tensor, jitter_params, mean, std, device, dtype=torch.float32):
    """uint8 [B,3,S,S] -> normalised float on `device`: (jitter(x/255) - mean) / std."""
    x = images_u8.to(device, non_blocking=True).to(dtype).div_(255.0)
    x = apply_jitter(x, jitter_params)
    m = torch.as_tensor(mean, device=device, dtype=dtype).view(1, 3, 1, 1)
    s = torch.as_tensor(std, device=device, dtype=dtype).view(1, 3, 1, 1)
    return x.sub_(m).div_(s)   # in place: the same values as (x - m) / s without two more batch-sized tensors


def denormalise(x: torch.Tensor, mean, std) -> torch.Tensor:
    m = torch.as_tensor(mean, device=x.device, dtype=x.dtype).view(1, 3, 1, 1)
    s = torch.as_tensor(std, device=x.device, dtype=x.dtype).view(1, 3, 1, 1)
    return (x * s + m).clamp(0, 1)
