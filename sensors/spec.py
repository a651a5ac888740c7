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
      interface                    # probe-gel contact: frictionless | no_slip | coulomb (default frictionless)
      friction                     # Coulomb friction coefficient mu, > 0 (default 1.0; used by coulomb and --shear)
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
      light_spread_deg: float      # 0..60: angular radius of each light as the membrane sees it through the
                                   # scattering gel (default 25; 0 = point lights with hard terminators)
      response_exponent: float     # 0.2..8: the coating's response to each light's irradiance E, E^k (Minnaert's
                                   # exponent; default 1 = Lambertian; < 1 a response that saturates towards the
                                   # light, > 1 a steeper one; bench/bench_fidelity.py --fit fits it to real presses)
      noise_std: float             # camera noise, std in grey levels 0..255, >= 0 (default 0)
      jpeg_quality: int            # 1..100: the quality the data writer uses (default 90)
      housing_colour: [r, g, b]    # what the camera sees outside the gel (default [0.03, 0.03, 0.03])
      background: render | taxim:gelsight | taxim:gelsight_mini | PATH
                                   # render = the render of the undeformed gel; otherwise a real no-contact frame
                                   # (an image file, RGB .npy, or taxim's bundled frame); the image is then
                                   # frame + (render(deformed) - render(undeformed))
      calibration: PATH | tacsim:gelsight_r15 | tacsim:mini
                                   # optional: a learned shading model (.npz written by `tacsim calibrate`, path
                                   # relative to the spec file; tacsim:NAME = the fit a built-in ships,
                                   # sensors/calibrate_builtins.py) used instead of the LEDs; needs a real background
    randomize:                     # ranges `tacsim generate --randomize` draws from per press sequence; every key
                                   # optional, the defaults suit every built-in sensor (see class Randomize)
      led_intensity, led_colour, led_position_mm, albedo, specular, ambient, vignetting   # optics
      stiffness, thickness                                                                 # gel
      camera_shift_px, camera_rotate_deg, blur_px                                          # camera pose, focus
      background_gain, background_shift_px, background_pool, coating, dust                 # background
      shot_noise, read_noise, row_noise, column_noise                                      # camera noise
      marker_radius, marker_grey                                                           # markers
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
import math
import os
from pathlib import Path
from typing import Annotated, Literal, Optional

from tacsim.errors import UserError
from tacsim.io import load_yaml, set_dotted
from tacsim.schema import RGB, Field, Schema, Vec3, check

# the LED model's fields: unused while optics.calibration names a learned model
LED_MODEL_KEYS = ("leds", "albedo", "specular", "shininess", "ambient", "light_spread_deg", "response_exponent",
                  "shadows")
LIGHT_SPREAD_DEG = 25.0  # choice: smooth shading across a 2 mm-ball dent on every built-in (tests/test_optics_render)
LIGHT_SPREAD_MAX_DEG = 60.0
RESPONSE_EXPONENT_RANGE = (0.2, 8.0)

Pos = Annotated[float, Field(gt=0.0)]
Pos2 = Annotated[list[Pos], Field(min_length=2, max_length=2)]


class LED(Schema):
    colour: RGB = Field(description="LED colour")
    intensity: float = Field(1.0, gt=0.0, description="LED intensity")
    position_mm: Optional[Vec3] = Field(None, description="point light position")
    direction: Optional[Vec3] = Field(None, description="direction towards a distant light")
    half_distance_mm: Optional[float] = Field(None, gt=0.0, description="distance at which the light halves")
    strip_end_mm: Optional[Vec3] = Field(None, description="end of an LED strip")
    count: Optional[int] = Field(None, ge=2, le=64, description="number of LEDs in the strip")


class Gel(Schema):
    shape: Literal["flat", "dome", "finger"] = Field(description="gel geometry")
    outline: Literal["rect", "ellipse"] = Field("rect", description="gel footprint")
    width_mm: float = Field(gt=0.0, le=500.0, description="gel width along x")
    height_mm: float = Field(gt=0.0, le=500.0, description="gel height along y")
    thickness_mm: float = Field(gt=0.0, le=100.0, description="gel thickness h")
    E_MPa: float = Field(gt=0.0, le=1000.0, description="Young's modulus")
    nu: float = Field(ge=0.0, lt=0.5, description="Poisson's ratio")
    dome_radius_mm: Optional[float] = Field(None, gt=0.0, description="dome radius")
    finger_radius_x_mm: Optional[float] = Field(None, gt=0.0, description="finger radius across x")
    finger_radius_y_mm: Optional[float] = Field(None, gt=0.0, description="finger radius across y")


class Mechanics(Schema):
    dx_mm: float = Field(ge=0.001, le=5.0, description="mechanics grid spacing")
    solve_stride: int = Field(2, ge=1, le=8, description="contact solve on n x n blocks of grid cells")
    active_area_mm: Optional[Pos2] = Field(None, description="gantry area [w, h]")
    force_range_N: Pos2 = Field([0.3, 2.1], description="gantry force range [lo, hi]")
    interface: Literal["frictionless", "no_slip", "coulomb"] = Field("frictionless",
                                                                    description="probe-gel contact interface")
    friction: float = Field(1.0, gt=0.0, le=100.0, description="Coulomb friction coefficient")


class Camera(Schema):
    resolution: Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=2, max_length=2)] = Field(
        description="image size [H, W]")
    distance_mm: float = Field(gt=0.0, le=1000.0, description="camera distance below the gel apex")
    fov_deg: Optional[float] = Field(None, gt=0.0, le=170.0, description="horizontal field of view")
    view_width_mm: Optional[float] = Field(None, gt=0.0, description="width seen at z = 0")
    k1: float = Field(0.0, ge=-2.0, le=2.0, description="radial distortion r^2 term")
    k2: float = Field(0.0, ge=-2.0, le=2.0, description="radial distortion r^4 term")


class Optics(Schema):
    leds: Annotated[list[LED], Field(min_length=1)] = Field(description="light sources, a non-empty list")
    albedo: RGB = Field([1.0, 1.0, 1.0], description="membrane albedo")
    specular: float = Field(0.0, ge=0.0, le=10.0, description="specular strength")
    shininess: float = Field(20.0, ge=1.0, le=1000.0, description="specular exponent")
    ambient: RGB = Field([0.0, 0.0, 0.0], description="ambient light")
    vignetting: float = Field(0.0, ge=0.0, lt=1.0, description="corner brightness loss")
    shadows: bool = Field(False, description="cast shadows")
    light_spread_deg: float = Field(LIGHT_SPREAD_DEG, ge=0.0, le=LIGHT_SPREAD_MAX_DEG,
                                    description="angular radius of each light as the membrane sees it, degrees")
    response_exponent: float = Field(1.0, ge=RESPONSE_EXPONENT_RANGE[0], le=RESPONSE_EXPONENT_RANGE[1],
                                     description="the coating's response E^k to each light's irradiance E")
    noise_std: float = Field(0.0, ge=0.0, le=50.0, description="camera noise std (grey levels)")
    jpeg_quality: int = Field(90, ge=1, le=100, description="JPEG quality")
    housing_colour: RGB = Field([0.03, 0.03, 0.03], description="colour outside the gel")
    background: str = Field("render", description="background")
    calibration: Optional[str] = Field(None, description="learned shading model (.npz from tacsim calibrate)")


class Markers(Schema):
    pitch_mm: float = Field(gt=0.0, le=50.0, description="marker spacing")
    radius_mm: float = Field(gt=0.0, description="marker radius")
    colour: RGB = Field([0.05, 0.05, 0.05], description="marker colour")
    jitter: float = Field(0.0, ge=0.0, le=0.45, description="marker position jitter (fraction of pitch)")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="marker jitter seed")
    softness: float = Field(0.35, ge=0.0, le=2.0, description="soft ink edge width (fraction of the radius)")
    size_jitter: float = Field(0.12, ge=0.0, le=0.5, description="per-dot radius variation (fraction)")
    grey_jitter: float = Field(0.15, ge=0.0, le=1.0, description="per-dot ink opacity variation (fraction)")


class Randomize(Schema):
    """Ranges `tacsim generate --randomize` draws from, once per press sequence (a = the value given)."""
    led_intensity: float = Field(0.25, ge=0.0, le=0.9, description="each LED's intensity x U(1-a, 1+a)")
    led_colour: float = Field(0.1, ge=0.0, le=0.5, description="each LED colour channel x U(1-a, 1+a)")
    led_position_mm: float = Field(1.0, ge=0.0, le=20.0, description="each point LED moved by U(-a, a) in x, y")
    albedo: float = Field(0.1, ge=0.0, le=0.5, description="membrane albedo per channel x U(1-a, 1+a)")
    specular: float = Field(0.5, ge=0.0, le=1.0, description="specular strength x U(1-a, 1+a)")
    ambient: float = Field(0.05, ge=0.0, le=0.5, description="ambient light per channel + U(0, a)")
    vignetting: float = Field(0.2, ge=0.0, le=0.9, description="vignetting + U(0, a) (at most 0.95)")
    stiffness: float = Field(0.3, ge=0.0, le=0.9, description="gel Young's modulus x U(1-a, 1+a)")
    thickness: float = Field(0.1, ge=0.0, le=0.5, description="gel thickness x one of (1-a, 1, 1+a)")
    camera_shift_px: float = Field(2.0, ge=0.0, le=50.0, description="camera pose: image shift U(-a, a) px")
    camera_rotate_deg: float = Field(1.0, ge=0.0, le=30.0, description="camera pose: image rotation U(-a, a)")
    blur_px: float = Field(0.8, ge=0.0, le=10.0, description="focus: Gaussian blur sigma U(0, a) px")
    background_gain: float = Field(0.1, ge=0.0, le=0.5, description="background per channel x U(1-a, 1+a)")
    background_shift_px: float = Field(3.0, ge=0.0, le=50.0, description="real background frame shift U(-a, a)")
    background_pool: list[str] = Field([], description="more no-contact frames (paths) to draw the background from")
    coating: float = Field(0.04, ge=0.0, le=0.5, description="uneven coating: smooth gain field of amplitude U(0, a)")
    dust: int = Field(6, ge=0, le=500, description="up to this many dust specks")
    shot_noise: float = Field(0.3, ge=0.0, le=10.0, description="shot-noise variance per grey level U(0, a)")
    read_noise: float = Field(3.0, ge=0.0, le=50.0, description="read-noise std U(0, a) grey levels")
    row_noise: float = Field(1.0, ge=0.0, le=50.0, description="per-row offset std U(0, a)")
    column_noise: float = Field(0.5, ge=0.0, le=50.0, description="per-column offset std U(0, a)")
    marker_radius: float = Field(0.15, ge=0.0, le=0.4, description="marker radius x U(1-a, 1+a)")
    marker_grey: float = Field(0.3, ge=0.0, le=1.0, description="marker opacity jitter U(0, a), colour + U(0, a/3)")


class SensorSpec(Schema):
    name: str = Field(description="sensor name")
    encoder: str = Field(description="FoTa encoder name")
    description: str = ""
    gel: Gel
    mechanics: Mechanics
    camera: Camera
    optics: Optics
    markers: Optional[Markers] = None
    randomize: Randomize = Field(default_factory=Randomize, description="domain-randomisation ranges")


TAXIM_FRAMES = ("taxim:gelsight", "taxim:gelsight_mini")


def _fail(src, path, msg):
    where = f"field '{path}'" if path else "top level"
    raise UserError(f"{src}: {where}: {msg}")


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
        specs = Path(__file__).parent / "specs"   # the built-ins' folder (tacsim.sensors.SPEC_DIR)
        shipped = sorted(p.name.removesuffix(".calib.npz") for p in specs.glob("*.calib.npz"))
        if cal.startswith("tacsim:"):
            path = specs / f"{cal.removeprefix('tacsim:')}.calib.npz"
        else:
            path = Path(cal) if os.path.isabs(cal) else base / cal
        if not path.is_file() or path.suffix.lower() != ".npz":
            _fail(src, "optics.calibration", f"{cal!r}: no such .npz file; allowed: the path (relative to the spec "
                                             f"file) of a calibration written by `tacsim calibrate`, or "
                                             f"{', '.join('tacsim:' + n for n in shipped)}")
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
        set_dotted(data, dotted, value)
    return data


def validate(data, src="<spec>", overrides=None):
    """Validate a parsed spec (plus dotted overrides); returns the complete spec dict or raises UserError."""
    data = _apply_overrides(copy.deepcopy(data), overrides)
    spec = check(SensorSpec, data, src).model_dump()
    _cross_checks(src, spec)
    led_keys = [k for k in (overrides or {}) if k.split(".")[:2] in (["optics", f] for f in LED_MODEL_KEYS)]
    if led_keys and spec["optics"]["calibration"] is not None:
        from tacsim.progress import note

        note(f"note: {src}: {', '.join(led_keys)} set, but the sensor renders with its learned shading "
             f"(optics.calibration); add --set optics.calibration=none for the LED model")
    return spec


def load_spec(path, overrides=None):
    """Read and validate one spec YAML file."""
    path = Path(path)
    data = load_yaml(path, "sensor spec")
    if not isinstance(data, dict):
        raise UserError(f"{path}: a sensor spec must be a YAML mapping with keys {', '.join(SensorSpec.model_fields)}")
    return validate(data, str(path), overrides)
