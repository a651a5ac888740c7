"""Label functions (a sample's json -> its training target) and the pose-pair targets.

A LabelFn reads named json keys and says what it makes: kind none|cls|reg|pose3|pose6 and, for regressions and
class lists, how many outputs. Which label a task uses by default is the task registry's business (tasks.py).
Rotations go through scipy's Rotation (quaternions in (x, y, z, w) order, as the Franka labels store them).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from tacsim.errors import UserError


class MissingLabel(Exception):
    """A sample's json lacks a key the label function needs (turned into a UserError naming the dataset)."""

    def __init__(self, key: str, detail: str = ""):
        super().__init__(key)
        self.key, self.detail = key, detail


def _get(meta: dict, key: str):
    if key not in meta:
        raise MissingLabel(key)
    return meta[key]


def _num(meta: dict, key: str) -> float:
    v = _get(meta, key)
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise MissingLabel(key, f"value {v!r} is not a number")
    if not math.isfinite(v):
        raise MissingLabel(key, f"value {v!r} is not finite")
    return v


def _int(meta: dict, key: str) -> int:
    v = _num(meta, key)
    if v != int(v):
        raise MissingLabel(key, f"value {v!r} is not an integer class id")
    return int(v)


@dataclass(frozen=True)
class LabelFn:
    """name: registry name; kind: none|cls|reg|pose3|pose6; keys: json keys read; out: values made (reg, pose) or
    classes of a `classes:` list -- a built-in class id's range is its task's decoder size (tasks.TASKS)."""
    name: str
    kind: str
    out: int | None
    keys: tuple
    fn: object = field(repr=False, compare=False, default=None)
    classes: tuple | None = None

    spec: object = field(compare=False, default=None)    # what get_label_fn was given (for pickling)

    def __call__(self, meta: dict):
        return self.fn(meta)

    def __reduce__(self):
        # loader workers start from a fork server: rebuild the function by name instead of pickling a lambda
        return (get_label_fn, ("label", self.spec if self.spec is not None else self.name))


def _yuan18(prop):
    def f(m):
        if prop == "textile_type" and "textile_type" not in m and "taxtile_type" in m:
            return _int(m, "taxtile_type")      # one part of Yuan'18 spells the key this way
        return _int(m, prop)
    return f


def _calandra17(m):
    if not _get(m, "has_contact"):
        return 0
    name = _get(m, "object_name")
    if name not in CALANDRA17_CLASSES:
        raise MissingLabel("object_name", f"unknown object {name!r} (not one of the 105 Calandra'17 objects)")
    return CALANDRA17_CLASSES.index(name)


def _xyz(m):
    return np.array([_num(m, "x_mm"), _num(m, "y_mm"), _num(m, "z_mm")])


def _pose_quat(m):
    p = np.array([_num(m, k) for k in ("x_mm", "y_mm", "z_mm", "quat_x", "quat_y", "quat_z", "quat_w")])
    n = np.linalg.norm(p[3:])
    if n < 1e-6:
        raise MissingLabel("quat_w", "quaternion has zero norm")
    p[3:] /= n
    return p


def _radius(m):
    if "contact_radius_mm" in m:
        return _num(m, "contact_radius_mm")
    if "contact_area_mm2" not in m:
        raise MissingLabel("contact_radius_mm", "missing (and no contact_area_mm2 to derive it from)")
    return math.sqrt(max(_num(m, "contact_area_mm2"), 0.0) / math.pi)


LABELS = {
    "none": LabelFn("none", "none", None, (), lambda m: 0),
    "obj_idx": LabelFn("obj_idx", "cls", None, ("obj_idx",), lambda m: _int(m, "obj_idx")),
    "xyz": LabelFn("xyz", "pose3", 3, ("x_mm", "y_mm", "z_mm"), _xyz),
    "pose_quat": LabelFn("pose_quat", "pose6", 9, ("x_mm", "y_mm", "z_mm", "quat_x", "quat_y", "quat_z", "quat_w"),
                         _pose_quat),
    "visgel_vars": LabelFn("visgel_vars", "reg", 1, ("vars",), lambda m: [_num(m, "vars")]),
    "touch_and_go": LabelFn("touch_and_go", "cls", None, ("contact_class",), lambda m: _int(m, "contact_class") + 2),
    "calandra17": LabelFn("calandra17", "cls", None, ("has_contact", "object_name"), _calandra17),
    "yuan18_textile_type": LabelFn("yuan18_textile_type", "cls", None, ("textile_type",), _yuan18("textile_type")),
    "yuan18_smoothness": LabelFn("yuan18_smoothness", "cls", None, ("smoothness",), _yuan18("smoothness")),
    "yuan18_fuzziness": LabelFn("yuan18_fuzziness", "cls", None, ("fuzziness",), _yuan18("fuzziness")),
    "objectfolder_material": LabelFn("objectfolder_material", "cls", None, ("material_idx",),
                                     lambda m: _int(m, "material_idx")),
    # tacsim gantry extras
    "force": LabelFn("force", "reg", 1, ("force_N",), lambda m: [_num(m, "force_N")]),
    "contact_area": LabelFn("contact_area", "reg", 1, ("contact_area_mm2",), lambda m: [_num(m, "contact_area_mm2")]),
    "depth": LabelFn("depth", "reg", 1, ("depth_mm",), lambda m: [_num(m, "depth_mm")]),
    # contact location and radius: the real presses' labels (x_mm, y_mm, contact_radius_mm); a tacsim gantry
    # sample's radius is that of a disc of its contact area
    "contact_xyr": LabelFn("contact_xyr", "reg", 3, ("x_mm", "y_mm", "contact_radius_mm"),
                           lambda m: [_num(m, "x_mm"), _num(m, "y_mm"), _radius(m)]),
}
LABEL_ALIASES = {"cnc_cls": "obj_idx", "cnc_pose": "xyz", "panda_pose": "pose_quat", "mae": "none"}


def _field_of(name):
    def f(m):
        if name not in (m.get("fields") or {}):
            raise MissingLabel("fields", f"has no field {name!r} (generate with --fields {name} --fields-view image)")
        return name
    return f


def generic_label(where: str, spec: dict) -> LabelFn:
    """`{key: K, kind: cls|reg, classes: [...]}`: a label read from one json key (classes map strings to ids);
    `{keys: [K1, K2, ...], kind: reg}`: a regression with one output per key (e.g. contact location x_mm, y_mm);
    `{field: F, kind: dense}`: a dense map, the sample's `--fields` entry F in image space (the loader reads it)."""
    allowed = {"key", "keys", "kind", "classes", "field"}
    unknown = set(spec) - allowed
    if unknown:
        raise UserError(f"{where}.{sorted(unknown)[0]}: unknown key; allowed: {sorted(allowed)}")
    if "field" in spec:
        from tacsim.dataset.fields import FIELDS

        name = spec["field"]
        if set(spec) - {"field", "kind"} or spec.get("kind", "dense") != "dense":
            raise UserError(f"{where}: a field label is {{field: <name>, kind: dense}} only")
        if name not in FIELDS:
            raise UserError(f"{where}.field: {name!r}; allowed: {', '.join(FIELDS)}")
        return LabelFn(f"field:{name}", "dense", 1, ("fields",), _field_of(name))
    kind = spec.get("kind", "cls" if "keys" not in spec else "reg")
    if kind not in ("cls", "reg"):
        raise UserError(f"{where}.kind: {kind!r}; allowed: cls, reg (dense with field:)")
    if "keys" in spec:
        keys = spec["keys"]
        if "key" in spec:
            raise UserError(f"{where}: give key (one) or keys (a list), not both")
        if not isinstance(keys, list) or not keys or not all(isinstance(k, str) and k for k in keys) \
                or len(set(keys)) != len(keys):
            raise UserError(f"{where}.keys: a non-empty list of distinct json keys (strings), got {keys!r}")
        if kind != "reg":
            raise UserError(f"{where}.kind: keys (several outputs) needs kind reg, got {kind!r}")
        keys = tuple(keys)
        return LabelFn(f"keys:{','.join(keys)}", "reg", len(keys), keys,
                       lambda m, keys=keys: [_num(m, k) for k in keys])
    key = spec.get("key")
    if not isinstance(key, str) or not key:
        raise UserError(f"{where}.key: required, the json key to read (a string); or keys: [a list] for kind reg")
    classes = spec.get("classes")
    if classes is not None:
        if kind != "cls" or not isinstance(classes, list) or not classes:
            raise UserError(f"{where}.classes: a non-empty list of class values (kind cls only)")
        classes = tuple(classes)

        def f(m, key=key, classes=classes):
            v = _get(m, key)
            if v not in classes:
                raise MissingLabel(key, f"value {v!r} is not one of classes {list(classes)[:10]}")
            return classes.index(v)
        return LabelFn(f"key:{key}", "cls", len(classes), (key,), f, classes)
    if kind == "reg":
        return LabelFn(f"key:{key}", "reg", 1, (key,), lambda m, key=key: [_num(m, key)])
    return LabelFn(f"key:{key}", "cls", None, (key,), lambda m, key=key: _int(m, key))


def get_label_fn(where: str, spec) -> LabelFn:
    if isinstance(spec, dict):
        return dataclasses.replace(generic_label(where, spec), spec=dict(spec))
    name = LABEL_ALIASES.get(spec, spec)
    if name not in LABELS:
        raise UserError(f"{where}: unknown label function {spec!r}; allowed: {sorted(LABELS)} "
                        f"or {{key: <json key>, kind: cls|reg}}")
    return LABELS[name]


# ----------------------------------------------------------------------------------------------
# pose targets
# ----------------------------------------------------------------------------------------------
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """[..., 4] (x, y, z, w) unit quaternions -> [..., 3, 3] rotation matrices."""
    q = np.asarray(q, float)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def pose_target(kind: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Target for the pair (first image a, second image b).
    pose3: b - a (xyz, mm). pose6: T_a^-1 T_b as xyz + first two rotation-matrix columns (9 numbers)."""
    if kind == "pose3":
        return b - a
    ra, rb = quat_to_matrix(a[..., 3:]), quat_to_matrix(b[..., 3:])
    rat = np.swapaxes(ra, -1, -2)
    t = np.einsum("...ij,...j->...i", rat, b[..., :3] - a[..., :3])
    r = rat @ rb
    return np.concatenate([t, r[..., :, 0], r[..., :, 1]], -1)


def d6_to_matrix(d6):
    """[..., 6] two rotation columns -> [..., 3, 3] by Gram-Schmidt (the 6D rotation representation; torch)."""
    import torch

    d6 = torch.as_tensor(d6, dtype=torch.float64)
    a1, a2 = d6[..., :3], d6[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], -1)


def geodesic_deg(r1, r2):
    """Angle (degrees) of r1^T r2 for batches of rotation matrices."""
    import torch

    cos = ((r1.transpose(-1, -2) @ r2).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))


# The Calandra'17 object classes in the order the released T3 decoder `cls_calandra17` uses (0 = no contact).
CALANDRA17_CLASSES = (
    "no_contact", "soft_blue_cylinder", "metal_can", "3d_printed_blue_connector", "green_and_black_sphere",
    "lemon", "cow", "wiry_sphere", "rubics_cube", "plastic_cow", "black_beans_bag", "fake_flower_in_pot",
    "sheep", "3d_printed_blue_vase", "cinnamon", "brown_paper_cup", "3d_printed_white_ball", "candle_in_glass",
    "calcium_antacid", "ogx_shampoo", "fox_head", "bandaid_box", "webcam_box", "spam", "axe_body_spray",
    "plastic_duck", "red_turtle", "bag_pack", "small_coffe_cup", "mesh_container", "dark_blue_sphere",
    "set_small_plastic_men_blue_guy", "onion", "hair_dryer_spiky_nozzle", "french_dip", "muffin",
    "plastic_watering_can", "moroccan_mint_tea_box", "yellow_wooden_robot", "peppermint_altoids_box",
    "creamy_petroleum_jelly", "soft_blue_hexagon", "glass_candle_holder", "tomato_paste_in_metal_can",
    "green_plastic_cup", "board_eraser", "plastic_sheep", "stuffed_beachball", "red_apple",
    "set_small_plastic_men_green_guy", "edge_shave_gel", "egg_crate_foam", "brown_paper_cup_2_upside",
    "isopropyl_alcohol", "plastic_mushroom", "monster_truck", "fake_plastic_transformer_toy", "soft_red_cube",
    "mentos_gum_can", "aspirin", "angry_bird", "red_bull", "lime", "orange_plastic_castle",
    "3d_printed_blue_house", "set_small_plastic_men_red_racer", "pino_silvestre", "soft_zebra",
    "white_mini_american_hat", "emergency_stop_button_for_sawyer", "pink_glass_glass", "soft_beer_bottle_holder",
    "kong_dog_toy", "happy_fall_stone", "set_small_plastic_men_police_man", "blue_painted_glass", "soda_can",
    "set_small_plastic_men_yellow_construction_worker", "3d_printed_black_cylinder_gear", "monofilament_line",
    "construction_worker", "blue_bottle_fuel_treatment", "pig", "plastic_chicken", "peanut_butter", "tuna_can",
    "durabuilt_measuring_tape", "metal_cylinder_with_holes", "peptobismol", "coffee_cup", "plastic_whale",
    "soft_toy_dragon", "ponds_dry_skin_cream", "baby_cup", "international_travel_adapter", "potato",
    "translucent_turquoise_cup", "black_metallic_candle_cage", "black_plastic_half_cylinder", "feathered_ball",
    "dog_toy_ice_cream_cone", "purple_small_plastic_fruit", "chocolate_shake", "playdoh_container",
    "pencil_case", "pink_blue_coke_bottle",
)
assert len(CALANDRA17_CLASSES) == 106
