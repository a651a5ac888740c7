"""Probe library: six gantry probes (obj_idx 0-5), the Franka tool objects, and user meshes.

Built-ins are described as data in gantry.yaml and tools.yaml (see the comments there) and built
procedurally with trimesh + manifold3d, in mm.
"""
from .library import PROBE_FORMS, Probe, gantry_probes, get_probe, load_library, resolve_probe, tool_objects
from .user import MESH_SUFFIXES, UNITS_TO_MM, load_mesh, user_probe

__all__ = ["PROBE_FORMS", "resolve_probe", "Probe", "gantry_probes", "tool_objects", "get_probe", "load_library", "load_mesh", "user_probe",
           "MESH_SUFFIXES", "UNITS_TO_MM"]
