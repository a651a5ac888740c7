"""Dense ground truth beside each image (`tacsim generate --fields uz,pressure,ux,uy`).

Each field is the press's array on the sensor's mechanics grid ([ny, nx], row = y, spacing mechanics.dx_mm,
as ARCHITECTURE.md's grid convention; the grid is in metadata.json's generation.sensor_spec): `uz` normal
displacement into the gel (mm), `ux`, `uy` in-plane surface displacement (mm), `pressure` contact pressure (MPa).
A no-contact frame has zero fields. Stored per sample as a shard entry `<key>.<field>.npy` (float32, lossless;
webdataset decodes it to an array) or `<key>.<field>.png` (16-bit greyscale; value = offset + scale * pixel,
offset and scale in the sample's json under `fields`), so a plain webdataset pipeline and
`tacsim.dataset.fields.decode` both read them.
"""
import io

import numpy as np

from tacsim.errors import UserError

FIELDS = ("uz", "pressure", "ux", "uy")
FORMATS = ("npy", "png16")
VIEWS = ("grid", "image")


def parse_fields(text):
    """'uz,pressure' -> ('uz', 'pressure'); UserError naming an unknown field."""
    names = tuple(n.strip() for n in str(text).split(",") if n.strip())
    for n in names:
        if n not in FIELDS:
            raise UserError(f"--fields {n!r}: unknown field; allowed: {', '.join(FIELDS)}")
    if len(set(names)) != len(names) or not names:
        raise UserError(f"--fields {text!r}: give each field once (allowed: {', '.join(FIELDS)})")
    return names


def arrays(res, names, grid_shape, to_image=None):
    """{name: float32 [ny, nx] numpy} of a PressResult (None: no contact, zeros); with to_image (a Sensor's
    grid_to_pixels) each field as the camera sees it, [H, W] (0 where a pixel sees no gel)."""
    out = {}
    for n in names:
        if res is None:
            out[n] = np.zeros(grid_shape, np.float32)
        else:
            out[n] = getattr(res, n).detach().float().cpu().numpy().astype(np.float32)
        if to_image is not None:
            out[n] = to_image(out[n])
    return out


def encode(res, names, fmt, grid_shape, to_image=None):
    """({'<field>.npy' | '<field>.png': bytes}, json info {field: {...}}) for one sample."""
    entries, info = {}, {}
    for n, a in arrays(res, names, grid_shape, to_image).items():
        if fmt == "npy":
            buf = io.BytesIO()
            np.save(buf, a, allow_pickle=False)
            entries[f"{n}.npy"] = buf.getvalue()
            info[n] = {"format": "npy", "unit": unit(n)}
        else:
            from PIL import Image

            lo, hi = float(a.min()), float(a.max())
            scale = (hi - lo) / 65535.0 if hi > lo else 1.0
            q = np.round((a - lo) / scale).clip(0, 65535).astype(np.uint16)
            buf = io.BytesIO()
            Image.fromarray(q).save(buf, format="PNG")
            entries[f"{n}.png"] = buf.getvalue()
            info[n] = {"format": "png16", "unit": unit(n), "offset": lo, "scale": scale}
    return entries, info


def unit(name):
    return "MPa" if name == "pressure" else "mm"


def decode(members, labels):
    """{field: float32 array} from one sample's shard members ({ext: bytes}) and its labels dict."""
    from PIL import Image

    out = {}
    for n, meta in (labels.get("fields") or {}).items():
        if meta["format"] == "npy":
            out[n] = np.load(io.BytesIO(members[f"{n}.npy"]), allow_pickle=False)
        else:
            q = np.asarray(Image.open(io.BytesIO(members[f"{n}.png"])), dtype=np.float64)
            out[n] = (meta["offset"] + meta["scale"] * q).astype(np.float32)
    return out
