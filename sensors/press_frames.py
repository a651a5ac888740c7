"""Real calibration frames (`tacsim calibrate`'s input): reading them (taxim's packs, a dataPack-style .npz, a
folder of frames + presses.csv), and finding what is in them: the ball (`detect_ball`, `with_detected`) and a
marker sensor's dots (`marker_dots`, `without_markers`)."""
import csv
import dataclasses
from pathlib import Path

import numpy as np

from tacsim.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
MARKER_CONTRAST = 20.0  # a marker dot: this many grey levels darker than the median around it


@dataclasses.dataclass
class RealPresses:
    """Real calibration frames (float32 RGB 0..255) and where the ball touched."""

    frame: np.ndarray            # [H, W, 3] no-contact frame
    images: np.ndarray           # [N, H, W, 3]
    centres: np.ndarray          # [N, 2] (u, v) pixels
    radii: np.ndarray            # [N] contact radius, pixels
    names: list
    source: str
    detected: bool = False       # centres/radii found by detect_ball rather than read
    dots: np.ndarray = None      # [N, H, W] bool: marker-dot pixels of each press image, left out of the fit


def _read_image(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"{path}: cannot decode the image")
    return img[..., ::-1].astype(np.float32)


def load_presses(source):
    """Real presses from `taxim:gelsight` / `taxim:gelsight_mini`, a dataPack-style .npz (keys f0, imgs,
    touch_center, touch_radius; BGR as taxim stores them) or a folder: `background.png` (or .jpg; the no-contact
    frame), the press images, and optionally `presses.csv` (columns file, u, v, radius_px) - centres and radii
    missing from it are detected."""
    if source.startswith("taxim:"):
        from tacsim.sensors.sensor import taxim_calib_dir

        source = str(taxim_calib_dir(source.split(":", 1)[1]) / "dataPack.npz")
    path = Path(source)
    if path.suffix == ".npz":
        if not path.is_file():
            raise UserError(f"{source}: no such file")
        try:
            with np.load(path, allow_pickle=False) as d:
                frame, images = d["f0"][..., ::-1].astype(np.float32), d["imgs"][..., ::-1].astype(np.float32)
                centres, radii = d["touch_center"].astype(np.float64), d["touch_radius"].astype(np.float64)
        except (KeyError, ValueError, OSError) as e:
            raise UserError(f"{source}: not a press data pack (needs f0, imgs, touch_center, touch_radius): {e}")
        return RealPresses(frame, images, centres, radii, [f"{path.name}[{k}]" for k in range(len(images))], source)
    if not path.is_dir():
        raise UserError(f"{source}: not a folder, a .npz data pack or taxim:gelsight / taxim:gelsight_mini")
    backgrounds = [p for p in path.iterdir() if p.stem == "background" and p.suffix.lower() in IMAGE_SUFFIXES]
    if not backgrounds:
        raise UserError(f"{source}: no background.png / background.jpg (the no-contact frame) in the folder")
    frame = _read_image(backgrounds[0])
    labels = {}
    table = path / "presses.csv"
    if table.is_file():
        with open(table, newline="") as f:
            for k, row in enumerate(csv.DictReader(f)):
                try:
                    labels[row["file"]] = (float(row["u"]), float(row["v"]), float(row["radius_px"]))
                except (KeyError, ValueError, TypeError):
                    raise UserError(f"{table}: row {k + 2}: needs columns file, u, v, radius_px (numbers)") from None
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.stem != "background")
    if not files:
        raise UserError(f"{source}: no press images (.png/.jpg) beside the background")
    images, centres, radii, detected = [], [], [], False
    for p in files:
        img = _read_image(p)
        if img.shape != frame.shape:
            raise UserError(f"{p}: size {img.shape[:2]} differs from the background's {frame.shape[:2]}")
        if p.name in labels:
            u, v, r = labels[p.name]
        else:
            u, v, r = detect_ball(img, frame)
            detected = True
        images.append(img)
        centres.append((u, v))
        radii.append(r)
    return RealPresses(frame, np.stack(images), np.array(centres), np.array(radii), [p.name for p in files],
                       source, detected)


def downscaled(presses, factor):
    """The presses at 1/factor of the pixels (area-averaged frames, centres and radii scaled): cheap fits and
    checks at a lower camera resolution."""
    import cv2

    H, W = presses.frame.shape[:2]
    size = (W // factor, H // factor)

    def shrink(img):
        return cv2.resize(img, size, interpolation=cv2.INTER_AREA)

    dots = None if presses.dots is None else np.stack([cv2.resize(d.astype(np.uint8), size) > 0 for d in presses.dots])
    return dataclasses.replace(presses, frame=shrink(presses.frame), images=np.stack([shrink(im) for im in presses.images]),
                               centres=presses.centres / factor, radii=presses.radii / factor, dots=dots)


def marker_dots(image, dot_px):
    """Pixels of dark marker dots in a frame (bool [H, W]): darker by MARKER_CONTRAST than the median of a window
    three dots wide, grown by a pixel (the soft ink edge)."""
    import cv2

    grey = np.clip(image.mean(axis=2), 0, 255).astype(np.uint8)
    k = max(3, int(round(6 * dot_px)) | 1)   # odd, about three dot diameters
    dots = grey.astype(np.float32) < cv2.medianBlur(grey, k).astype(np.float32) - MARKER_CONTRAST
    return cv2.dilate(dots.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


def without_markers(presses, dot_px):
    """The presses of a marker sensor made ready for the fit: every frame's dots found (`dots`, left out of the
    fit) and filled in from around them (cv2.inpaint), so the background the spec shows carries no dots of its
    own and the spec's marker model paints them over every render."""
    import cv2

    def fill(img, mask):
        return cv2.inpaint(np.clip(np.round(img), 0, 255).astype(np.uint8), mask.astype(np.uint8), 3,
                           cv2.INPAINT_TELEA).astype(np.float32)

    frame_dots = marker_dots(presses.frame, dot_px)
    dots = np.stack([marker_dots(img, dot_px) for img in presses.images])
    return dataclasses.replace(presses, frame=fill(presses.frame, frame_dots),
                               images=np.stack([fill(img, m) for img, m in zip(presses.images, dots)]), dots=dots)


def ready_for_fit(presses, sensor):
    """The presses as the fit (and the spec's background pool) use them: for a marker sensor, its dots found and
    filled in (`without_markers`); the same presses otherwise."""
    mk = sensor.spec["markers"]
    if mk is None or presses.dots is not None:
        return presses
    return without_markers(presses, mk["radius_mm"] / float(np.median(sensor.view.footprint_mm[sensor.view.valid])))


def with_detected(presses, idx=None):
    """The presses with each centre and contact radius in `idx` (default all) found by `detect_ball` instead of
    read: a fit that uses the frames but none of their labels."""
    idx = range(len(presses.images)) if idx is None else idx
    centres, radii = presses.centres.copy(), presses.radii.copy()
    for k in idx:
        u, v, r = detect_ball(presses.images[k], presses.frame)
        centres[k], radii[k] = (u, v), r
    return dataclasses.replace(presses, centres=centres, radii=radii, detected=True)


def detect_ball(image, frame, fraction=0.4):
    """Pixel centre (u, v) and contact radius of a ball press: the largest blob (holes filled: a ball's apex
    looks like the background) where the blurred colour change exceeds `fraction` of its range, its centroid
    and its equal-area radius. On taxim's real R1.5 / Mini presses (the even halves): centres 5.8 / 9.6 px
    on average from the data's own labels, radii +14 / -10 px (about 0.4 / 0.3 mm) off."""
    import cv2
    from scipy import ndimage

    diff = cv2.GaussianBlur(np.abs(image - frame).sum(axis=2), (0, 0), 2)
    base = float(np.median(diff))
    mask = diff > base + fraction * (float(np.percentile(diff, 99.9)) - base)
    mask = ndimage.binary_fill_holes(ndimage.binary_opening(mask, iterations=2))
    lab, n = ndimage.label(mask)
    if n == 0:
        raise UserError("no contact found in a press image (is it a no-contact frame?)")
    sizes = ndimage.sum(mask, lab, range(1, n + 1))
    blob = lab == (int(np.argmax(sizes)) + 1)
    v, u = ndimage.center_of_mass(blob)
    return float(u), float(v), float(np.sqrt(blob.sum() / np.pi))
