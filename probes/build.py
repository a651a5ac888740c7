"""Procedural meshes from the probe/tool descriptions in gantry.yaml and tools.yaml (mm).

Gantry probe = a `body` (cylinder, dome, pyramid, box) whose pressing face is at z = 0 facing -z, plus
`features` engraved into or raised onto that face. Feature depth is measured vertically from the current
surface (the shell between the body and a copy shifted up by `depth`), so lettering follows a curved tip.
Tool object = the union of `parts` (primitives and extruded 2D profiles) minus the parts marked `cut`.
All booleans go through manifold3d, which keeps the results watertight.
"""
import math

import numpy as np
import trimesh
from shapely import affinity
from shapely.geometry import Point, Polygon, box as shapely_box
from shapely.ops import unary_union

from tacsim.errors import UserError

from .letters import text_outline

OVERLAP = 0.5  # mm a feature's cutting shell reaches beyond the surface it is cut from
SECTIONS = 128  # facets around a revolved body: 8 mm diameter -> 1.2 um chord error


# ----------------------------------------------------------------------------------------------- field readers
def number(entry, key, where, default=None, positive=True, minimum=None):
    value = entry.get(key, default)
    if value is None:
        raise UserError(f"{where}: missing field {key!r}")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise UserError(f"{where}: field {key!r} must be a number, got {value!r}")
    if positive and value <= 0:
        raise UserError(f"{where}: field {key!r} must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise UserError(f"{where}: field {key!r} must be >= {minimum}, got {value!r}")
    return float(value)


def choice(entry, key, allowed, where, default=None):
    value = entry.get(key, default)
    if value not in allowed:
        raise UserError(f"{where}: field {key!r} is {value!r}; allowed: {', '.join(map(str, allowed))}")
    return value


def vector(entry, key, n, where, default=None):
    value = entry.get(key, default)
    if (not isinstance(value, (list, tuple)) or len(value) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise UserError(f"{where}: field {key!r} must be a list of {n} numbers, got {value!r}")
    return [float(v) for v in value]


def boolean(op, meshes):
    fn = {"union": trimesh.boolean.union, "difference": trimesh.boolean.difference,
          "intersection": trimesh.boolean.intersection}[op]
    return fn(meshes, engine="manifold")


def prism(shape2d, z0, z1):
    """Vertical prism over a shapely (Multi)Polygon between z0 and z1."""
    polys = list(shape2d.geoms) if hasattr(shape2d, "geoms") else [shape2d]
    parts = []
    for poly in polys:
        if poly.is_empty or poly.area <= 0:
            continue
        m = trimesh.creation.extrude_polygon(poly, z1 - z0)
        m.apply_translation([0, 0, z0])
        parts.append(m)
    return trimesh.util.concatenate(parts) if parts else None


# ------------------------------------------------------------------------------------------------------ bodies
class Body:
    """A gantry probe body: mesh, the analytic z of its pressing surface, and its footprint (for clipping)."""

    def __init__(self, mesh, surface_z, footprint, top_z):
        self.mesh, self.surface_z, self.footprint, self.top_z = mesh, surface_z, footprint, top_z


def make_body(entry, where):
    shape = choice(entry, "shape", ("cylinder", "dome", "pyramid", "box"), where)
    length = number(entry, "length", where, default=12.0)
    if shape == "cylinder":
        r = number(entry, "diameter", where) / 2
        mesh = trimesh.creation.revolve(np.array([[0, 0], [r, 0], [r, length], [0, length]]), sections=SECTIONS)
        return Body(mesh, lambda x, y: np.zeros_like(np.asarray(x, float)), Point(0, 0).buffer(r, 64), length)
    if shape == "dome":
        r = number(entry, "diameter", where) / 2
        radius = number(entry, "radius", where)
        if radius < r:
            raise UserError(f"{where}: dome 'radius' ({radius}) must be >= diameter/2 ({r})")
        cap = radius - math.sqrt(radius * radius - r * r)
        if cap >= length:
            raise UserError(f"{where}: dome cap height {cap:.3f} mm exceeds 'length' {length}")
        angles = np.linspace(0.0, math.asin(r / radius), 64)
        arc = np.stack([radius * np.sin(angles), radius - radius * np.cos(angles)], axis=1)
        profile = np.vstack([arc, [[r, length], [0, length]]])
        mesh = trimesh.creation.revolve(profile, sections=SECTIONS)

        def surface(x, y):
            rho2 = np.minimum(np.asarray(x, float) ** 2 + np.asarray(y, float) ** 2, r * r)
            return radius - np.sqrt(radius * radius - rho2)

        return Body(mesh, surface, Point(0, 0).buffer(r, 64), length)
    if shape == "pyramid":
        base = number(entry, "base", where)
        height = number(entry, "height", where)
        tip = number(entry, "tip", where, default=0.0, positive=False, minimum=0.0)
        if tip >= base:
            raise UserError(f"{where}: pyramid 'tip' ({tip}) must be smaller than 'base' ({base})")
        h_tip, h_base = tip / 2, base / 2
        ring = lambda h, z: [[sx * h, sy * h, z] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        pts = (ring(h_tip, 0.0) if tip > 0 else [[0.0, 0.0, 0.0]]) + ring(h_base, height) + ring(h_base, height + length)
        mesh = trimesh.convex.convex_hull(np.array(pts))
        slope = height / (h_base - h_tip)

        def surface(x, y):
            d = np.maximum(np.abs(np.asarray(x, float)), np.abs(np.asarray(y, float)))
            return np.clip((d - h_tip) * slope, 0.0, height)

        return Body(mesh, surface, shapely_box(-h_base, -h_base, h_base, h_base), height + length)
    size = vector(entry, "size", 2, where)
    mesh = trimesh.creation.box(extents=[size[0], size[1], length])
    mesh.apply_translation([0, 0, length / 2])
    return Body(mesh, lambda x, y: np.zeros_like(np.asarray(x, float)),
                shapely_box(-size[0] / 2, -size[1] / 2, size[0] / 2, size[1] / 2), length)


# ---------------------------------------------------------------------------------------------------- features
def pattern_shape(entry, footprint, where):
    """The 2D region a feature occupies, clipped to the face (minus `margin`)."""
    pattern = choice(entry, "pattern", ("text", "dots", "lines", "rings"), where)
    margin = number(entry, "margin", where, default=0.4, positive=False, minimum=0.0)
    # margin 0: let the pattern run off the face (clipping it to the rim polygon would make coincident edges)
    region = footprint.buffer(-margin) if margin > 0 else footprint.buffer(1.0)
    if pattern == "text":
        shape = text_outline(entry.get("text", ""), number(entry, "height", where), number(entry, "stroke", where),
                             number(entry, "spacing", where, default=0.35, positive=False, minimum=0.0),
                             where=f"{where} field 'text'")
    elif pattern == "dots":
        pitch, diameter = number(entry, "pitch", where), number(entry, "diameter", where)
        if diameter >= pitch:
            raise UserError(f"{where}: dots 'diameter' ({diameter}) must be smaller than 'pitch' ({pitch})")
        shape = unary_union([Point(x, y).buffer(diameter / 2, 16) for x, y in dot_centres(entry, region, where)])
        return shape, pattern  # dots are kept whole (inside the region), never clipped
    elif pattern == "lines":
        pitch, width = number(entry, "pitch", where), number(entry, "width", where)
        if width >= pitch:
            raise UserError(f"{where}: lines 'width' ({width}) must be smaller than 'pitch' ({pitch})")
        reach = math.hypot(*np.ptp(np.array(region.bounds).reshape(2, 2), axis=0)) + pitch
        n = int(reach / pitch) + 1
        bars = [shapely_box(-reach, k * pitch - width / 2, reach, k * pitch + width / 2) for k in range(-n, n + 1)]
        shape = affinity.rotate(unary_union(bars), number(entry, "angle_deg", where, default=0.0, positive=False),
                                origin=(0, 0))
    else:  # rings: concentric grooves/ridges
        pitch, width = number(entry, "pitch", where), number(entry, "width", where)
        if width >= pitch:
            raise UserError(f"{where}: rings 'width' ({width}) must be smaller than 'pitch' ({pitch})")
        reach = math.hypot(*np.ptp(np.array(region.bounds).reshape(2, 2), axis=0))
        shape = unary_union([Point(0, 0).buffer(k * pitch + width / 2, 64).difference(
            Point(0, 0).buffer(max(k * pitch - width / 2, 0.0), 64)) for k in range(1, int(reach / pitch) + 2)])
    offset = entry.get("offset", [0.0, 0.0])
    shape = affinity.translate(affinity.rotate(shape, float(entry.get("rotate_deg", 0.0)), origin=(0, 0)),
                               *vector({"offset": offset}, "offset", 2, where))
    return shape.intersection(region), pattern


def dot_centres(entry, region, where):
    pitch = number(entry, "pitch", where)
    diameter = number(entry, "diameter", where)
    layout = choice(entry, "layout", ("square", "hex"), where, default="hex")
    minx, miny, maxx, maxy = region.bounds
    row_step = pitch * (math.sqrt(3) / 2 if layout == "hex" else 1.0)
    centres = []
    for row in range(-int(maxy / row_step) - 2, int(-miny / row_step) + 3):
        y = row * row_step
        shift = pitch / 2 if (layout == "hex" and row % 2) else 0.0
        for col in range(-int(maxx / pitch) - 2, int(-minx / pitch) + 3):
            x = col * pitch + shift
            if region.contains(Point(x, y).buffer(diameter / 2, 8)):
                centres.append((x, y))
    if not centres:
        raise UserError(f"{where}: no dot of diameter {diameter} fits the face with pitch {pitch}")
    return centres


def apply_feature(mesh, body, entry, where):
    """Engrave (cut `depth` into) or raise (add `depth` onto) one feature on the pressing face."""
    mode = choice(entry, "mode", ("engrave", "raise"), where)
    depth = number(entry, "depth", where)
    shape, pattern = pattern_shape(entry, body.footprint, where)
    if shape.is_empty:
        raise UserError(f"{where}: the pattern does not overlap the probe face")
    if pattern == "dots" and entry.get("profile", "flat") == "round":
        if mode != "engrave":
            raise UserError(f"{where}: profile 'round' is only available with mode 'engrave'")
        return engrave_round_dots(mesh, body, entry, depth, where)
    choice(entry, "profile", ("flat", "round"), where, default="flat")
    cutter = prism(shape, -2.0, body.top_z + depth + 2.0)
    # The shells reach past the surface they are cut from / merged with (by OVERLAP), so no boolean below
    # sees coincident faces, which manifold resolves arbitrarily on sloped faces.
    shifted = lambda dz: mesh.copy().apply_translation([0, 0, dz])
    if mode == "engrave":
        shell = boolean("difference", [shifted(-OVERLAP), shifted(depth)])  # from below the surface to depth
        return boolean("difference", [mesh, boolean("intersection", [cutter, shell])])
    lifted = shifted(depth)
    shell = boolean("difference", [mesh, shifted(depth + OVERLAP)])  # surface up into the lifted body
    body.surface_z = (lambda f: (lambda x, y: f(x, y) + depth))(body.surface_z)
    return boolean("union", [lifted, boolean("intersection", [cutter, shell])])


def engrave_round_dots(mesh, body, entry, depth, where):
    """Spherical dimples: each a sphere cap of chord `diameter` and depth `depth` below the local surface."""
    r = number(entry, "diameter", where) / 2
    region = body.footprint.buffer(-number(entry, "margin", where, default=0.4, positive=False, minimum=0.0))
    sphere_r = (r * r + depth * depth) / (2 * depth)
    spheres = []
    for x, y in dot_centres(entry, region, where):
        s = trimesh.creation.icosphere(subdivisions=3, radius=sphere_r)
        s.apply_translation([x, y, float(body.surface_z(x, y)) + depth - sphere_r])
        spheres.append(s)
    return boolean("difference", [mesh, trimesh.util.concatenate(spheres)])


def build_gantry_mesh(entry, where):
    if not isinstance(entry.get("body"), dict):
        raise UserError(f"{where}: missing mapping 'body' (shape: cylinder|dome|pyramid|box, ...)")
    body = make_body(entry["body"], f"{where} body")
    mesh = body.mesh
    features = entry.get("features", []) or []
    if not isinstance(features, list):
        raise UserError(f"{where}: 'features' must be a list")
    for k, feature in enumerate(features):
        if not isinstance(feature, dict):
            raise UserError(f"{where} feature {k}: must be a mapping")
        mesh = apply_feature(mesh, body, feature, f"{where} feature {k}")
    mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])  # pressing face / tip exactly at z = 0
    return finish(mesh, where)


# ------------------------------------------------------------------------------------------------ tool objects
AXES = {"x": trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]),
        "y": trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]),
        "z": np.eye(4)}
# 2D profile (a, b) extruded along c -> object axes; each a proper rotation (det +1).
PLANES = {"xy": np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]], float),
          "xz": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float),
          "yz": np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float)}


def shape2d(items, where):
    shapes = []
    for k, item in enumerate(items or []):
        w = f"{where}[{k}]"
        if not isinstance(item, dict) or len(item) != 1:
            raise UserError(f"{w}: must be one of {{circle: [cx, cy, r]}}, {{rect: [cx, cy, w, h]}}, "
                            f"{{polygon: [[x, y], ...]}}")
        (kind, value), = item.items()
        if kind == "circle":
            cx, cy, r = vector(item, "circle", 3, w)
            shapes.append(Point(cx, cy).buffer(r, 48))
        elif kind == "rect":
            cx, cy, sw, sh = vector(item, "rect", 4, w)
            shapes.append(shapely_box(cx - sw / 2, cy - sh / 2, cx + sw / 2, cy + sh / 2))
        elif kind == "polygon":
            if not isinstance(value, list) or len(value) < 3:
                raise UserError(f"{w}: polygon needs at least 3 [x, y] points")
            poly = Polygon([vector({"p": p}, "p", 2, w) for p in value])
            shapes.append(poly if poly.is_valid else poly.buffer(0))
        else:
            raise UserError(f"{w}: unknown 2D shape {kind!r}; allowed: circle, rect, polygon")
    return unary_union(shapes) if shapes else None


def make_part(part, where):
    shape = choice(part, "shape", ("box", "cylinder", "cone", "sphere", "profile"), where)
    at = vector(part, "at", 3, where, default=[0.0, 0.0, 0.0])
    if shape == "box":
        mesh = trimesh.creation.box(extents=vector(part, "size", 3, where))
    elif shape == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=4, radius=number(part, "radius", where))
    elif shape in ("cylinder", "cone"):
        length = number(part, "length", where)
        if shape == "cylinder":
            r0 = r1 = number(part, "radius", where)
        else:
            r0 = number(part, "radius0", where, positive=False, minimum=0.0)
            r1 = number(part, "radius1", where, positive=False, minimum=0.0)
            if r0 == 0 and r1 == 0:
                raise UserError(f"{where}: a cone needs radius0 or radius1 > 0")
        # profile from the axis at -length/2 to the axis at +length/2 (points on the axis are dropped by revolve)
        profile = np.array([[0, -length / 2], [r0, -length / 2], [r1, length / 2], [0, length / 2]])
        profile = profile[[0] + [i for i in (1, 2) if profile[i, 0] > 0] + [3]]
        mesh = trimesh.creation.revolve(profile, sections=96)
        mesh.apply_transform(AXES[choice(part, "axis", tuple(AXES), where, default="z")])
    else:
        outline = shape2d(part.get("add"), f"{where} add")
        if outline is None:
            raise UserError(f"{where}: a profile needs 'add' shapes")
        cut = shape2d(part.get("cut"), f"{where} cut")
        if cut is not None:
            outline = outline.difference(cut)
        rounding = number(part, "round", where, default=0.0, positive=False, minimum=0.0)
        if rounding > 0:  # round convex and concave corners alike
            outline = outline.buffer(-rounding, 8).buffer(2 * rounding, 8).buffer(-rounding, 8)
        thickness = number(part, "thickness", where)
        mesh = prism(outline, -thickness / 2, thickness / 2)
        if mesh is None:
            raise UserError(f"{where}: the profile is empty")
        rot = np.eye(4)
        rot[:3, :3] = PLANES[choice(part, "plane", tuple(PLANES), where, default="xy")]
        mesh.apply_transform(rot)
    mesh.apply_translation(at)
    return mesh


def build_tool_mesh(entry, where):
    parts = entry.get("parts")
    if not isinstance(parts, list) or not parts:
        raise UserError(f"{where}: missing list 'parts'")
    solids, cuts = [], []
    for k, part in enumerate(parts):
        if not isinstance(part, dict):
            raise UserError(f"{where} part {k}: must be a mapping")
        (cuts if part.get("cut") is True else solids).append(make_part(part, f"{where} part {k}"))
    if not solids:
        raise UserError(f"{where}: every part is a cut")
    mesh = boolean("union", solids) if len(solids) > 1 else solids[0]
    if cuts:
        mesh = boolean("difference", [mesh] + cuts)
    return finish(mesh, where)


def finish(mesh, where):
    # manifold3d's output is already a clean closed manifold: merging/cleaning here could only break it
    if len(mesh.faces) == 0 or not mesh.is_watertight or mesh.volume <= 0:
        raise UserError(f"{where}: the description gives an empty or broken solid (check overlapping sizes)")
    return mesh
