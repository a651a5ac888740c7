"""Analytic probe shapes as underside height fields over a sensor's surface grid.

A shape is named by a short spec string, e.g. "sphere:r=2", "cylinder:r=3,l=10", "punch:r=2", "cone:r=4,angle=60",
"edge:l=12,angle=90", "paraboloid:r=6", "dimples:r=4,pitch=1,depth=0.2". The probe's lowest point is at z = 0
(sensor frame) above (x, y); `rot` turns it about z (degrees). Cells the probe does not cover are +inf.
"""
import math

import torch

from tacsim.errors import UserError
from tacsim.io import short_repr

# shape -> (required params, optional params with defaults), all in mm / degrees
SHAPES = {
    "sphere": ({"r"}, {}),
    "paraboloid": ({"r"}, {}),
    "cylinder": ({"r"}, {"l": 10.0}),            # lying on its side, axis along x (before rot)
    "punch": ({"r"}, {}),                         # flat-ended cylinder pressed face-on
    "cone": ({"r"}, {"angle": 60.0}),             # angle = half-angle at the tip
    "edge": (set(), {"l": 10.0, "angle": 90.0, "w": 6.0}),  # a box edge along y: included angle, length, width
    "dimples": ({"r"}, {"pitch": 1.0, "depth": 0.2, "dimple_r": 0.3}),  # punch with a dimple grid
}


MAX_SIZE_MM = 1000.0   # any length parameter: beyond this float32 heights lose the print (r=1e300: a flat plane)


def parse(spec):
    """'sphere:r=2' -> ('sphere', {'r': 2.0}); raises UserError naming what is allowed."""
    if isinstance(spec, dict):
        spec = dict(spec)
        name = spec.pop("shape", None)
        params = spec
    else:
        name, _, rest = str(spec).partition(":")
        params = {}
        for item in filter(None, (s.strip() for s in rest.split(","))):
            key, eq, val = item.partition("=")
            if not eq:
                raise UserError(f"probe {spec!r}: parameter {item!r} must look like key=value")
            if key.strip() in params:
                raise UserError(f"probe {short_repr(spec)}: parameter {key.strip()!r} given twice")
            try:
                params[key.strip()] = float(val)
            except ValueError:
                raise UserError(f"probe {spec!r}: parameter {key.strip()!r} must be a number, got {val!r}") from None
    if name not in SHAPES:
        raise UserError(f"probe {spec!r}: unknown shape {name!r}; allowed: {', '.join(SHAPES)}")
    required, optional = SHAPES[name]
    unknown = set(params) - required - set(optional)
    if unknown:
        allowed = sorted(required | set(optional))
        raise UserError(f"probe {spec!r}: unknown parameter(s) {sorted(unknown)}; allowed for {name}: {allowed}")
    missing = required - set(params)
    if missing:
        raise UserError(f"probe {spec!r}: missing parameter(s) {sorted(missing)} (mm)")
    out = dict(optional)
    out.update(params)
    for key, val in out.items():
        if not (val > 0 and math.isfinite(val)):
            raise UserError(f"probe {spec!r}: parameter {key!r} must be a positive number, got {val}")
        if key != "angle" and val > MAX_SIZE_MM:
            raise UserError(f"probe {short_repr(spec)}: parameter {key!r} = {val:g} mm; allowed: at most "
                            f"{MAX_SIZE_MM:g} mm (a gel is tens of mm across)")
    if name == "cone" and not out["angle"] < 90:
        raise UserError(f"probe {spec!r}: cone angle (half-angle) must be < 90 degrees")
    if name == "edge" and not out["angle"] < 180:
        raise UserError(f"probe {spec!r}: edge angle must be < 180 degrees")
    return name, out


def heightfield(grid, spec, x=0.0, y=0.0, rot=0.0):
    """Underside height field [ny, nx] (torch float32 on the grid's device) of an analytic probe at (x, y)."""
    name, prm = parse(spec)
    gx = grid.x.double()
    gy = grid.y.double()
    Y, X = torch.meshgrid(gy - y, gx - x, indexing="ij")
    c, s = math.cos(math.radians(rot)), math.sin(math.radians(rot))
    u = c * X + s * Y      # probe-frame coordinates
    v = -s * X + c * Y
    inf = torch.full_like(X, math.inf)
    r2 = u * u + v * v
    if name == "sphere":
        R = prm["r"]
        z = torch.where(r2 < R * R, R - torch.sqrt((R * R - r2).clamp(min=0)), inf)
    elif name == "paraboloid":
        z = r2 / (2 * prm["r"])
    elif name == "cylinder":
        R, L = prm["r"], prm["l"]
        z = torch.where((v.abs() < R) & (u.abs() <= L / 2), R - torch.sqrt((R * R - v * v).clamp(min=0)), inf)
    elif name == "punch":
        z = torch.where(r2 <= prm["r"] ** 2, torch.zeros_like(X), inf)
    elif name == "cone":
        R = prm["r"]
        z = torch.where(r2 <= R * R, torch.sqrt(r2) / math.tan(math.radians(prm["angle"])), inf)
    elif name == "edge":
        half = math.radians(prm["angle"]) / 2
        z = torch.where((u.abs() <= prm["w"] / 2) & (v.abs() <= prm["l"] / 2), u.abs() / math.tan(half), inf)
    else:  # dimples: flat punch with a square grid of spherical dimples
        R, pitch, depth, rd = prm["r"], prm["pitch"], prm["depth"], prm["dimple_r"]
        du = torch.remainder(u + pitch / 2, pitch) - pitch / 2
        dv = torch.remainder(v + pitch / 2, pitch) - pitch / 2
        d2 = du * du + dv * dv
        dimple = torch.where(d2 < rd * rd, depth * (1 - d2 / (rd * rd)), torch.zeros_like(d2))
        z = torch.where(r2 <= R * R, dimple, inf)
    return z.float()
