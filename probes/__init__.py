"""Probe library: six gantry probes (obj_idx 0-5), the Franka tool objects, and user meshes.

Built-ins are described as data in gantry.yaml and tools.yaml (see the comments there) and built
procedurally with trimesh + manifold3d, in mm. The names below load their module (and trimesh) when first used:
a command that only names the probe forms in its help does not pay for trimesh.
"""
# One naming scheme for every --probe: each form is unambiguous; a bare name is accepted when only one form has it.
PROBE_FORMS = ("SHAPE:PARAMS analytic (sphere:r=2, paraboloid:r=6, cylinder:r=3,l=10, punch:r=2, cone:r=3,angle=60, "
               "edge:l=10, dimples:r=4), gantry:NAME|IDX a gantry probe (gantry:letters_t3, gantry:1), tool:NAME a "
               "Franka tool object (tool:punch), or a mesh file (.stl .obj .ply ...; --units); a bare name or index "
               "works when only one of these has it")

_MODULE_OF = {"Probe": "probe", "gantry_probes": "library", "get_probe": "library", "load_library": "library",
              "resolve_probe": "library", "tool_objects": "library", "MESH_SUFFIXES": "user", "UNITS_TO_MM": "user",
              "load_mesh": "user", "user_probe": "user"}

__all__ = ["PROBE_FORMS", "resolve_probe", "Probe", "gantry_probes", "tool_objects", "get_probe", "load_library",
           "load_mesh", "user_probe", "MESH_SUFFIXES", "UNITS_TO_MM"]


def __getattr__(name):
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f"{__name__}.{_MODULE_OF[name]}"), name)
    globals()[name] = value
    return value
