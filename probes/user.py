"""User meshes: any STL/OBJ/PLY/OFF/GLB that trimesh reads, converted to mm."""
from pathlib import Path

import numpy as np
import trimesh

from tacsim.errors import UserError
from tacsim.progress import note

from .probe import Probe

UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
MESH_SUFFIXES = {".stl", ".obj", ".ply", ".off", ".glb", ".gltf"}


def load_mesh(path, units="mm"):
    """Read a mesh file into a trimesh.Trimesh in mm (its own frame, unchanged otherwise).

    Raises UserError naming the file for a missing, unreadable, empty or degenerate mesh, or unknown units.
    """
    if units not in UNITS_TO_MM:
        raise UserError(f"units {units!r} for {path}: allowed {', '.join(UNITS_TO_MM)}")
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: mesh file not found")
    try:
        # unprocessed first: trimesh's processing drops the triangles of non-finite vertices without a word
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many kinds of errors for bad files
        # trimesh reaches for an optional text-encoding detector (charset_normalizer) on bytes that are neither a
        # valid binary file nor UTF-8 text: that is a garbage file, not a missing dependency of ours
        why = "neither a valid binary file nor UTF-8 text" if isinstance(e, ImportError) else \
            f"{type(e).__name__}: {str(e).splitlines()[0][:120] if str(e) else ''}"
        raise UserError(f"{path}: unreadable {path.suffix.lower() or 'mesh'} mesh ({why}); "
                        f"formats: {', '.join(sorted(MESH_SUFFIXES))}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise UserError(f"{path}: the file holds no triangles (empty mesh)")
    bad = int((~np.isfinite(mesh.vertices)).any(axis=1).sum())
    if bad:
        raise UserError(f"{path}: {bad} vertex(es) with non-finite coordinates (NaN or inf); every vertex must be "
                        f"a finite point")
    mesh.process()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    extent = np.ptp(mesh.vertices, axis=0) if len(mesh.vertices) else np.zeros(3)
    if len(mesh.faces) == 0 or mesh.area <= 1e-12 * max(float(extent.max()), 1e-30) ** 2:
        raise UserError(f"{path}: degenerate mesh (all triangles have zero area)")
    if not mesh.is_watertight:
        open_edges = int(len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)))
        note(f"warning: {path}: the mesh is not closed ({open_edges} open edge(s)); it is pressed as the surface "
             f"it has, seen from below")
    mesh.apply_scale(UNITS_TO_MM[units])
    return mesh


def user_probe(path, units="mm", name=None, obj_idx=None, recentre=True):
    """A Probe from a mesh file. recentre=True moves it into the probe frame: bounding-box centre on the
    z axis, lowest point at z = 0 (so it presses with its -z side, like the gantry probes)."""
    mesh = load_mesh(path, units)
    if recentre:
        lo, hi = mesh.bounds
        mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return Probe(name=name or Path(path).stem.replace(".", "_"), obj_idx=obj_idx, mesh=mesh, kind="user",
                 description=f"user mesh {Path(path).name} ({units})",
                 spec={"path": str(path), "units": units, "recentre": recentre}, source=str(path))
