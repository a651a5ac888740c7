"""Sensor spec files: the schema, YAML loading and validation.

A sensor is one YAML file. Every key is checked on load: an unknown key, a wrong type or a non-physical value is
refused with one `UserError` naming the file, the dotted field and what is allowed. Defaults are filled in, so the
rest of the code reads a complete, plain dict.

Schema (units: mm, MPa, N; colours are RGB in 0..1; the sensor frame has its origin at the apex of the undeformed
gel surface, x right in the image, y down in the image, z out of the gel towards the probe)::

    name: str                      # sensor name (built-ins: the file name)
    encoder: str                   # FoTa encoder name whose data this sensor imitates (mini, wedge, digit, ...)
    description: str               # optional, one line
    gel:
      shape: flat | dome | finger  # dome = spherical cap; finger = curved along x and/or y (cylinders)
      outline: rect | ellipse      # footprint of the gel in x-y (default rect; round domes use ellipse)
      width_mm, height_mm          # footprint along x and y, > 0
      thickness_mm                 # elastomer thickness h at the apex, > 0
      E_MPa                        # Young's modulus, > 0
      nu                           # Poisson's ratio, in [0, 0.5)
      dome_radius_mm               # dome only: radius of the spherical cap (> half the footprint diagonal)
      finger_radius_x_mm           # finger only: radius of curvature across x (the profile varies with x)
      finger_radius_y_mm           # finger only: radius of curvature across y; give one or both
    mechanics:
      dx_mm                        # mechanics grid spacing (square cells), > 0
      solve_stride                 # contact solve on n x n blocks of cells, fine geometry kept (default 2)
      active_area_mm: [w, h]       # centred region the gantry may press (default: the whole footprint)
      force_range_N: [lo, hi]      # gantry force thresholds (default [0.3, 2.1])
    camera:                        # pinhole at (0, 0, -distance_mm) looking along +z
      resolution: [H, W]           # image size in pixels, positive integers
      distance_mm                  # from the camera centre to the gel apex, > gel depth
      fov_deg | view_width_mm      # exactly one: horizontal field of view, or the width seen at z = 0
      k1, k2                       # radial distortion x_d = x_u (1 + k1 r^2 + k2 r^4) (default 0; < 0 = barrel)
    optics:
      leds:                        # one or more light sources
        - colour: [r, g, b]        # 0..1
          intensity: float         # > 0 (scales colour)
          position_mm: [x, y, z]   # a point light (outside the gel, below the membrane) ...
          direction: [x, y, z]     # ... or a distant light: direction towards the light, z < 0 (from below)
          half_distance_mm: float  # point lights: intensity halves at this distance (omit: no falloff)
          strip_end_mm: [x, y, z]  # optional: a strip of `count` point lights from position_mm to here
          count: int               # strip only, >= 2
      albedo: [r, g, b]            # Lambertian reflectance of the membrane (default [1, 1, 1])
      specular: float              # Blinn-Phong specular strength, >= 0 (default 0)
      shininess: float             # Blinn-Phong exponent, >= 1 (default 20)
      ambient: [r, g, b]           # ambient light (default [0, 0, 0])
      vignetting: float            # brightness loss at the image corner, in [0, 1) (default 0)
      shadows: bool                # cast shadows of the deformed membrane (default false)
      noise_std: float             # camera noise, std in grey levels 0..255, >= 0 (default 0)
      jpeg_quality: int            # 1..100: the quality the data writer uses (default 90)
      housing_colour: [r, g, b]    # what the camera sees outside the gel (default [0.03, 0.03, 0.03])
      background: render | taxim:gelsight | taxim:gelsight_mini | PATH
                                   # render = the render of the undeformed gel; otherwise a real no-contact frame
                                   # (an image file, RGB .npy, or taxim's bundled frame); the image is then
                                   # frame + (render(deformed) - render(undeformed))
      calibration: PATH            # optional: a learned shading model (.npz written by `tacsim calibrate`, path
                                   # relative to the spec file) used instead of the LEDs; needs a real background
    markers:                       # omit (or null) for no markers
      pitch_mm: float              # dot grid spacing, > 0
      radius_mm: float             # dot radius, in (0, pitch/2)
      colour: [r, g, b]            # default [0.05, 0.05, 0.05]
      jitter: float                # random offset of each dot as a fraction of the pitch, [0, 0.45] (default 0)
      seed: int                    # seed of that jitter (default 0)
      softness: float              # soft ink edge, width as a fraction of the radius, [0, 2] (default 0.35)
      size_jitter: float           # each dot's radius varies by up to +-this fraction, [0, 0.5] (default 0.12)
      grey_jitter: float           # each dot's ink is up to this fraction less opaque, [0, 1] (default 0.15)

`load_spec(path, overrides)` returns the validated dict; `overrides` maps dotted paths to values
(e.g. {"camera.resolution": [480, 640]}) and is validated like the file.
"""
import copy
import difflib
import math
import os
from pathlib import Path

import yaml

from tacsim.errors import UserError

_REQUIRED = object()


class Field:
    """One leaf of the schema: type, allowed range, default and a short description for error messages."""

    def __init__(self, kind, default=_REQUIRED, doc="", lo=None, hi=None, lo_open=False, hi_open=False,
                 choices=None, length=None, allow_none=False):
        self.kind, self.default, self.doc = kind, default, doc
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open
        self.choices, self.length, self.allow_none = choices, length, allow_none

    def allowed(self):
        if self.kind == "enum":
            return "one of " + ", ".join(self.choices)
        if self.kind == "str":
            return "a string"
        if self.kind == "bool":
            return "true or false"
        what = {"float": "a number", "int": "an integer", "vec": f"a list of {self.length} numbers",
                "ivec": f"a list of {self.length} integers"}[self.kind]
        if self.lo is not None or self.hi is not None:
            left = "(" if self.lo_open or self.lo is None else "["
            right = ")" if self.hi_open or self.hi is None else "]"
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            what += (" each" if self.kind in ("vec", "ivec") else "") + f" in {left}{lo}, {hi}{right}"
        return what


class Section:
    """A mapping of named fields/sections; `optional` sections may be omitted or null."""

    def __init__(self, fields, optional=False, doc=""):
        self.fields, self.optional, self.doc = fields, optional, doc


class SectionList:
    """A non-empty list of sections (the LEDs)."""

    def __init__(self, item, doc=""):
        self.item, self.doc = item, doc


def _num(**kw):
    return Field("float", **kw)


RGB = dict(length=3, lo=0.0, hi=1.0)

LED = Section({
    "colour": Field("vec", doc="LED colour", **RGB),
    "intensity": _num(default=1.0, lo=0.0, lo_open=True, doc="LED intensity"),
    "position_mm": Field("vec", default=None, length=3, doc="point light position"),
    "direction": Field("vec", default=None, length=3, doc="direction towards a distant light"),
    "half_distance_mm": _num(default=None, lo=0.0, lo_open=True, doc="distance at which the light halves"),
    "strip_end_mm": Field("vec", default=None, length=3, doc="end of an LED strip"),
    "count": Field("int", default=None, lo=2, hi=64, doc="number of LEDs in the strip"),
})

SCHEMA = Section({
    "name": Field("str", doc="sensor name"),
    "encoder": Field("str", doc="FoTa encoder name"),
    "description": Field("str", default=""),
    "gel": Section({
        "shape": Field("enum", choices=["flat", "dome", "finger"], doc="gel geometry"),
        "outline": Field("enum", default="rect", choices=["rect", "ellipse"], doc="gel footprint"),
        "width_mm": _num(lo=0.0, lo_open=True, hi=500.0, doc="gel width along x"),
        "height_mm": _num(lo=0.0, lo_open=True, hi=500.0, doc="gel height along y"),
        "thickness_mm": _num(lo=0.0, lo_open=True, hi=100.0, doc="gel thickness h"),
        "E_MPa": _num(lo=0.0, lo_open=True, hi=1000.0, doc="Young's modulus"),
        "nu": _num(lo=0.0, hi=0.5, hi_open=True, doc="Poisson's ratio"),
        "dome_radius_mm": _num(default=None, lo=0.0, lo_open=True, doc="dome radius"),
        "finger_radius_x_mm": _num(default=None, lo=0.0, lo_open=True, doc="finger radius across x"),
        "finger_radius_y_mm": _num(default=None, lo=0.0, lo_open=True, doc="finger radius across y"),
    }),
    "mechanics": Section({
        "dx_mm": _num(lo=0.001, hi=5.0, doc="mechanics grid spacing"),
        "solve_stride": Field("int", default=2, lo=1, hi=8, doc="contact solve on n x n blocks of grid cells"),
        "active_area_mm": Field("vec", default=None, length=2, lo=0.0, lo_open=True, doc="gantry area [w, h]"),
        "force_range_N": Field("vec", default=[0.3, 2.1], length=2, lo=0.0, lo_open=True,
                               doc="gantry force range [lo, hi]"),
    }),
    "camera": Section({
        "resolution": Field("ivec", length=2, lo=1, hi=8192, doc="image size [H, W]"),
        "distance_mm": _num(lo=0.0, lo_open=True, hi=1000.0, doc="camera distance below the gel apex"),
        "fov_deg": _num(default=None, lo=0.0, lo_open=True, hi=170.0, doc="horizontal field of view"),
        "view_width_mm": _num(default=None, lo=0.0, lo_open=True, doc="width seen at z = 0"),
        "k1": _num(default=0.0, lo=-2.0, hi=2.0, doc="radial distortion r^2 term"),
        "k2": _num(default=0.0, lo=-2.0, hi=2.0, doc="radial distortion r^4 term"),
    }),
    "optics": Section({
        "leds": SectionList(LED, doc="light sources"),
        "albedo": Field("vec", default=[1.0, 1.0, 1.0], doc="membrane albedo", **RGB),
        "specular": _num(default=0.0, lo=0.0, hi=10.0, doc="specular strength"),
        "shininess": _num(default=20.0, lo=1.0, hi=1000.0, doc="specular exponent"),
        "ambient": Field("vec", default=[0.0, 0.0, 0.0], doc="ambient light", **RGB),
        "vignetting": _num(default=0.0, lo=0.0, hi=1.0, hi_open=True, doc="corner brightness loss"),
        "shadows": Field("bool", default=False, doc="cast shadows"),
        "noise_std": _num(default=0.0, lo=0.0, hi=50.0, doc="camera noise std (grey levels)"),
        "jpeg_quality": Field("int", default=90, lo=1, hi=100, doc="JPEG quality"),
        "housing_colour": Field("vec", default=[0.03, 0.03, 0.03], doc="colour outside the gel", **RGB),
        "background": Field("str", default="render", doc="background"),
        "calibration": Field("str", default=None, doc="learned shading model (.npz from tacsim calibrate)"),
    }),
    "markers": Section({
        "pitch_mm": _num(lo=0.0, lo_open=True, hi=50.0, doc="marker spacing"),
        "radius_mm": _num(lo=0.0, lo_open=True, doc="marker radius"),
        "colour": Field("vec", default=[0.05, 0.05, 0.05], doc="marker colour", **RGB),
        "jitter": _num(default=0.0, lo=0.0, hi=0.45, doc="marker position jitter (fraction of pitch)"),
        "seed": Field("int", default=0, lo=0, hi=2**31 - 1, doc="marker jitter seed"),
        "softness": _num(default=0.35, lo=0.0, hi=2.0, doc="soft ink edge width (fraction of the radius)"),
        "size_jitter": _num(default=0.12, lo=0.0, hi=0.5, doc="per-dot radius variation (fraction)"),
        "grey_jitter": _num(default=0.15, lo=0.0, hi=1.0, doc="per-dot ink opacity variation (fraction)"),
    }, optional=True),
})

TAXIM_FRAMES = ("taxim:gelsight", "taxim:gelsight_mini")


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys (otherwise the first value would be silently ignored)."""


def _mapping_no_duplicates(loader, node, deep=False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping_no_duplicates)


def _fail(src, path, msg):
    where = f"field '{path}'" if path else "top level"
    raise UserError(f"{src}: {where}: {msg}")


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_range(src, path, f, v):
    bad = (f.lo is not None and (v < f.lo or (f.lo_open and v == f.lo))) or \
          (f.hi is not None and (v > f.hi or (f.hi_open and v == f.hi)))
    if bad:
        _fail(src, path, f"{v!r} is out of range; allowed: {f.allowed()}" + (f" ({f.doc})" if f.doc else ""))


def _check_leaf(src, path, f, v):
    if v is None:
        if f.default is None or f.allow_none:
            return None
        _fail(src, path, f"null is not allowed; allowed: {f.allowed()}")
    if f.kind == "str":
        if not isinstance(v, str):
            _fail(src, path, f"{v!r} has the wrong type; allowed: {f.allowed()}")
        return v
    if f.kind == "enum":
        if v not in f.choices:
            _fail(src, path, f"{v!r} is not allowed; allowed: {f.allowed()}")
        return v
    if f.kind == "bool":
        if not isinstance(v, bool):
            _fail(src, path, f"{v!r} has the wrong type; allowed: {f.allowed()}")
        return v
    if f.kind in ("float", "int"):
        if not _is_number(v) or (f.kind == "int" and not float(v).is_integer()):
            _fail(src, path, f"{v!r} has the wrong type; allowed: {f.allowed()}")
        v = int(v) if f.kind == "int" else float(v)
        _check_range(src, path, f, v)
        return v
    # vec / ivec
    if not isinstance(v, (list, tuple)) or len(v) != f.length or not all(_is_number(x) for x in v) or \
            (f.kind == "ivec" and not all(float(x).is_integer() for x in v)):
        _fail(src, path, f"{v!r} has the wrong type; allowed: {f.allowed()}")
    out = [int(x) if f.kind == "ivec" else float(x) for x in v]
    for k, x in enumerate(out):
        _check_range(src, f"{path}[{k}]", f, x)
    return out


def _validate_section(src, path, sec, data):
    if data is None and sec.optional:
        return None
    if not isinstance(data, dict):
        _fail(src, path, f"expected a mapping of keys ({', '.join(sec.fields)}), got {type(data).__name__}")
    out = {}
    for key in data:
        if key not in sec.fields:
            hint = difflib.get_close_matches(str(key), list(sec.fields), n=1)
            where = f"in '{path}'" if path else "at the top level"
            raise UserError(f"{src}: unknown key '{(path + '.') if path else ''}{key}'"
                            + (f" (did you mean '{hint[0]}'?)" if hint else "")
                            + f"; allowed keys {where}: {', '.join(sec.fields)}")
    for key, f in sec.fields.items():
        sub = f"{path}.{key}" if path else key
        if isinstance(f, Section):
            if key not in data and f.optional:
                out[key] = None
                continue
            out[key] = _validate_section(src, sub, f, data.get(key, {} if not f.optional else None))
        elif isinstance(f, SectionList):
            items = data.get(key)
            if not isinstance(items, list) or not items:
                _fail(src, sub, f"expected a non-empty list ({f.doc})")
            out[key] = [_validate_section(src, f"{sub}[{k}]", f.item, it) for k, it in enumerate(items)]
        elif key in data:
            out[key] = _check_leaf(src, sub, f, data[key])
        elif f.default is _REQUIRED:
            _fail(src, sub, f"missing; required: {f.allowed()}" + (f" ({f.doc})" if f.doc else ""))
        else:
            out[key] = copy.deepcopy(f.default)
    return out


def cap_depth(gel, x, y):
    """Undeformed surface height z(x, y) <= 0 of the gel (numpy arrays or floats; the same formula as geometry)."""
    import numpy as np

    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if gel["shape"] == "dome":
        r = gel["dome_radius_mm"]
        return np.sqrt(np.maximum(r * r - x * x - y * y, 0.0)) - r
    if gel["shape"] == "finger":
        z = np.zeros(np.broadcast(x, y).shape)
        for radius, c in ((gel["finger_radius_x_mm"], x), (gel["finger_radius_y_mm"], y)):
            if radius is not None:
                z = z + np.sqrt(np.maximum(radius * radius - c * c, 0.0)) - radius
        return z
    return np.zeros(np.broadcast(x, y).shape)


def in_footprint(gel, x, y):
    import numpy as np

    hx, hy = gel["width_mm"] / 2, gel["height_mm"] / 2
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if gel["outline"] == "ellipse":
        return (x / hx) ** 2 + (y / hy) ** 2 <= 1.0
    return (np.abs(x) <= hx) & (np.abs(y) <= hy)


def _cross_checks(src, s):
    """Checks that involve several fields (geometry that exists, a camera that sees the gel, LEDs outside it)."""
    gel, cam, mech, opt, mk = s["gel"], s["camera"], s["mechanics"], s["optics"], s["markers"]
    hx, hy = gel["width_mm"] / 2, gel["height_mm"] / 2
    half_extent = math.hypot(hx, hy) if gel["outline"] == "rect" else max(hx, hy)
    if gel["shape"] == "dome":
        if gel["dome_radius_mm"] is None:
            _fail(src, "gel.dome_radius_mm", "missing; required for shape: dome (a number > 0)")
        if gel["dome_radius_mm"] <= half_extent:
            _fail(src, "gel.dome_radius_mm", f"{gel['dome_radius_mm']:g} is too small for the footprint; allowed: "
                                             f"> {half_extent:g} (the half-extent of the gel outline)")
    elif gel["dome_radius_mm"] is not None:
        _fail(src, "gel.dome_radius_mm", "only allowed with shape: dome")
    if gel["shape"] == "finger":
        if gel["finger_radius_x_mm"] is None and gel["finger_radius_y_mm"] is None:
            _fail(src, "gel.finger_radius_x_mm", "shape: finger needs finger_radius_x_mm and/or finger_radius_y_mm")
        for key, half in (("finger_radius_x_mm", hx), ("finger_radius_y_mm", hy)):
            if gel[key] is not None and gel[key] <= half:
                _fail(src, f"gel.{key}", f"{gel[key]:g} is too small; allowed: > {half:g} (half the gel size)")
    else:
        for key in ("finger_radius_x_mm", "finger_radius_y_mm"):
            if gel[key] is not None:
                _fail(src, f"gel.{key}", "only allowed with shape: finger")

    n = max(gel["width_mm"], gel["height_mm"]) / mech["dx_mm"]
    if n < 8 or n > 4096:
        _fail(src, "mechanics.dx_mm", f"{mech['dx_mm']:g} gives {n:.0f} cells across the gel; allowed: a spacing "
                                      f"that gives 8..4096 cells")
    if mech["active_area_mm"] is None:
        mech["active_area_mm"] = [gel["width_mm"], gel["height_mm"]]
    for k, (a, full) in enumerate(zip(mech["active_area_mm"], (gel["width_mm"], gel["height_mm"]))):
        if a > full + 1e-9:
            _fail(src, f"mechanics.active_area_mm[{k}]", f"{a:g} exceeds the gel size; allowed: (0, {full:g}]")
    lo, hi = mech["force_range_N"]
    if not lo < hi:
        _fail(src, "mechanics.force_range_N", f"[{lo:g}, {hi:g}]: allowed: [lo, hi] with 0 < lo < hi")

    if (cam["fov_deg"] is None) == (cam["view_width_mm"] is None):
        _fail(src, "camera.fov_deg", "give exactly one of camera.fov_deg and camera.view_width_mm")
    depth = gel["thickness_mm"] - float(cap_depth(gel, hx if gel["outline"] == "rect" else 0, hy))
    if cam["distance_mm"] <= depth:
        _fail(src, "camera.distance_mm", f"{cam['distance_mm']:g} puts the camera inside the gel; allowed: > "
                                         f"{depth:g} (the gel's depth below the apex)")

    for k, led in enumerate(opt["leds"]):
        p = f"optics.leds[{k}]"
        if (led["position_mm"] is None) == (led["direction"] is None):
            _fail(src, f"{p}.position_mm", "give exactly one of position_mm (point light) and direction")
        if led["direction"] is not None:
            d = led["direction"]
            if d[2] >= 0 or math.hypot(*d) == 0:
                _fail(src, f"{p}.direction", f"{d}: the light shines on the membrane from inside the sensor; "
                                             "allowed: a vector with z < 0")
            for key in ("strip_end_mm", "count", "half_distance_mm"):
                if led[key] is not None:
                    _fail(src, f"{p}.{key}", "only allowed for point lights (position_mm)")
            continue
        if (led["strip_end_mm"] is None) != (led["count"] is None):
            _fail(src, f"{p}.count", "an LED strip needs both strip_end_mm and count")
        points = [led["position_mm"]]
        if led["count"] is not None:
            a, b = led["position_mm"], led["strip_end_mm"]
            points = [[a[i] + (b[i] - a[i]) * t / (led["count"] - 1) for i in range(3)] for t in range(led["count"])]
        for q in points:
            x, y, z = q
            if bool(in_footprint(gel, x, y)):
                top = float(cap_depth(gel, x, y))
                if top - gel["thickness_mm"] < z < top:
                    _fail(src, f"{p}.position_mm", f"{q} is inside the gel; allowed: outside the elastomer "
                                                   f"(at this x, y: z <= {top - gel['thickness_mm']:g} or beside it)")
                if z >= top:
                    _fail(src, f"{p}.position_mm", f"{q} is above the membrane; allowed: below it "
                                                   f"(z <= {top - gel['thickness_mm']:g} at this x, y)")
            elif z > 0:
                _fail(src, f"{p}.position_mm", f"{q}: lights must sit below the gel apex; allowed: z <= 0")

    bg = opt["background"]
    if bg != "render" and bg not in TAXIM_FRAMES:
        base = Path(src).parent if Path(src).is_file() else Path.cwd()
        path = Path(bg) if os.path.isabs(bg) else base / bg
        if not path.is_file():
            _fail(src, "optics.background", f"{bg!r}: no such file; allowed: render, {', '.join(TAXIM_FRAMES)} "
                                            "or a path (relative to the spec file) to a .png/.jpg/.npy frame")
        if path.suffix.lower() not in (".png", ".jpg", ".jpeg", ".npy"):
            _fail(src, "optics.background", f"{bg!r}: allowed file types: .png, .jpg, .jpeg, .npy")
        opt["background"] = str(path.resolve())

    cal = opt.get("calibration")
    if cal is not None:
        base = Path(src).parent if Path(src).is_file() else Path.cwd()
        path = Path(cal) if os.path.isabs(cal) else base / cal
        if not path.is_file() or path.suffix.lower() != ".npz":
            _fail(src, "optics.calibration", f"{cal!r}: no such .npz file; allowed: the path (relative to the spec "
                                             "file) of a calibration written by `tacsim calibrate`")
        if opt["background"] == "render":
            _fail(src, "optics.calibration", "a learned shading model needs a real no-contact frame; allowed: "
                                             "optics.background set to an image file or taxim frame")
        opt["calibration"] = str(path.resolve())

    if mk is not None and mk["radius_mm"] >= mk["pitch_mm"] / 2:
        _fail(src, "markers.radius_mm", f"{mk['radius_mm']:g}: dots would touch; allowed: (0, {mk['pitch_mm'] / 2:g})")
    if mk is not None and mk["radius_mm"] * (1 + mk["size_jitter"]) >= mk["pitch_mm"] / 2:
        _fail(src, "markers.size_jitter", f"{mk['size_jitter']:g}: the largest dots would touch; allowed: "
                                          f"[0, {mk['pitch_mm'] / (2 * mk['radius_mm']) - 1:.3g})")


def _apply_overrides(data, overrides):
    for dotted, value in (overrides or {}).items():
        node = data
        keys = dotted.split(".")
        for key in keys[:-1]:
            if not isinstance(node.get(key), dict):
                node[key] = {}
            node = node[key]
        node[keys[-1]] = value
    return data


def validate(data, src="<spec>", overrides=None):
    """Validate a parsed spec (plus dotted overrides); returns the complete spec dict or raises UserError."""
    data = _apply_overrides(copy.deepcopy(data), overrides)
    spec = _validate_section(src, "", SCHEMA, data)
    _cross_checks(src, spec)
    return spec


def load_spec(path, overrides=None):
    """Read and validate one spec YAML file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise UserError(f"{path}: cannot read sensor spec ({e.strerror})")
    try:
        data = yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e)
        raise UserError(f"{path}: not valid YAML{where}: {problem}")
    if not isinstance(data, dict):
        raise UserError(f"{path}: a sensor spec must be a YAML mapping with keys {', '.join(SCHEMA.fields)}")
    return validate(data, str(path), overrides)
