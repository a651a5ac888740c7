"""The probe library: Probe objects built from YAML descriptions (gantry.yaml, tools.yaml, or a user's file)."""
import functools
from pathlib import Path

import numpy as np

from tacsim.errors import UserError
from tacsim.io import load_yaml, short_repr

from . import PROBE_FORMS
from .build import build_gantry_mesh, build_tool_mesh
from .probe import Probe

GANTRY_FILE = Path(__file__).with_name("gantry.yaml")
TOOLS_FILE = Path(__file__).with_name("tools.yaml")
SECTIONS = {"probes": ("gantry", build_gantry_mesh), "tools": ("tool", build_tool_mesh)}


def read_yaml(path):
    path = Path(path)
    data = load_yaml(path, "probe library")
    if not isinstance(data, dict) or not any(k in data for k in SECTIONS):
        raise UserError(f"{path}: a probe library needs a top-level list 'probes' (gantry) or 'tools'")
    return data


def load_library(path):
    """All probes described in a YAML file (same format as gantry.yaml / tools.yaml), in file order."""
    path = Path(path)
    data = read_yaml(path)
    out = []
    for section, (kind, builder) in SECTIONS.items():
        entries = data.get(section) or []
        if not isinstance(entries, list):
            raise UserError(f"{path}: '{section}' must be a list")
        seen = set()
        for idx, entry in enumerate(entries):
            where = f"{path} {section}[{idx}]"
            if not isinstance(entry, dict) or not isinstance(entry.get("name"), str) or not entry["name"]:
                raise UserError(f"{where}: each entry needs a 'name' (string)")
            name = entry["name"]
            if name in seen:
                raise UserError(f"{where}: duplicate name {name!r}")
            seen.add(name)
            where = f"{path} {section}[{idx}] ({name})"
            out.append(Probe(name=name, obj_idx=idx, mesh=builder(entry, where), kind=kind,
                             description=str(entry.get("description", "")), spec=entry, source=str(path)))
    return out


@functools.lru_cache(maxsize=None)
def _builtin(path):
    return tuple(load_library(path))


def gantry_probes():
    """The six built-in gantry probes, obj_idx 0-5 (`--probes N` takes the first N)."""
    return list(_builtin(GANTRY_FILE))


def tool_objects():
    """The built-in Franka tool objects, obj_idx 0..len-1."""
    return list(_builtin(TOOLS_FILE))


def get_probe(name_or_idx, units="mm"):
    """A gantry probe by obj_idx (int or digit string) or name (or "gantry:<name|idx>"), a tool object by name
    (or "tool:<name>"), or a user mesh file (STL/OBJ/PLY/...; `units` applies, recentred into the probe frame)."""
    from .user import MESH_SUFFIXES, user_probe

    if isinstance(name_or_idx, (int, np.integer)) and not isinstance(name_or_idx, bool):
        probes = gantry_probes()
        if not 0 <= int(name_or_idx) < len(probes):
            raise UserError(f"probe index {name_or_idx}: allowed 0..{len(probes) - 1}")
        return probes[int(name_or_idx)]
    key = str(name_or_idx)
    if key.startswith("gantry:"):
        rest = key[7:]
        if rest.isdigit():
            return get_probe(int(rest))
        for probe in gantry_probes():
            if probe.name == rest:
                return probe
        raise UserError(f"unknown gantry probe {short_repr(key)}; allowed: gantry:0-{len(gantry_probes()) - 1} or "
                        f"gantry:{'|'.join(p.name for p in gantry_probes())}")
    if key.isdigit():
        return get_probe(int(key))
    if Path(key).suffix.lower() in MESH_SUFFIXES:
        return user_probe(key, units=units)
    wanted = key[5:] if key.startswith("tool:") else key
    for probe in gantry_probes() + tool_objects():
        if probe.name == wanted and (not key.startswith("tool:") or probe.kind == "tool"):
            return probe
    names = [p.name for p in gantry_probes()] + [p.name for p in tool_objects()]
    raise UserError(f"unknown probe {short_repr(key)}; allowed: 0-{len(gantry_probes()) - 1}, {', '.join(names)}, "
                    f"or a mesh file ({', '.join(sorted(MESH_SUFFIXES))})")




def resolve_probe(text, units="mm"):
    """("shape", spec string) for an analytic shape or ("probe", Probe) for a library probe or mesh file, by
    PROBE_FORMS. A bare name several forms share (dimples: shape and gantry probe; punch: shape and tool) is
    refused, naming the spellings."""
    from tacsim.mechanics.shapes import SHAPES

    from .user import MESH_SUFFIXES, user_probe

    text = str(text)
    if Path(text).suffix.lower() in MESH_SUFFIXES:
        return "probe", user_probe(text, units=units)
    prefix, colon, _ = text.partition(":")
    if colon:
        if prefix in ("gantry", "tool"):
            return "probe", get_probe(text)
        if prefix in SHAPES:
            return "shape", text
        raise UserError(f"--probe {short_repr(text)}: unknown form {prefix!r}:...; allowed: {PROBE_FORMS}")
    matches = []
    if text in SHAPES:
        matches.append(("shape", text, f"{text}:PARAMS (analytic)"))
    gantry = gantry_probes()
    for probe in gantry:
        if text == probe.name or (text.isdigit() and int(text) == probe.obj_idx):
            matches.append(("probe", probe, f"gantry:{text}"))
    for probe in tool_objects():
        if text == probe.name:
            matches.append(("probe", probe, f"tool:{text}"))
    if len(matches) == 1:
        return matches[0][:2]
    if matches:
        raise UserError(f"--probe {short_repr(text)} is ambiguous: write {' or '.join(m[2] for m in matches)}")
    raise UserError(f"--probe {short_repr(text)}: not a probe; allowed: {PROBE_FORMS}")
