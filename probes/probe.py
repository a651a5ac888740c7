"""Probe: a rigid object to press (a mesh in mm in its own frame, with the description it was built from)."""
import hashlib
from dataclasses import dataclass, field

import numpy as np
import trimesh


@dataclass
class Probe:
    """A rigid object to press: `mesh` in mm, in its own frame (see gantry.yaml / tools.yaml for the frames).

    Meshes returned by the library are shared (built once, cached): copy before modifying.
    """
    name: str
    obj_idx: int | None
    mesh: trimesh.Trimesh
    kind: str  # "gantry" | "tool" | "user"
    description: str = ""
    spec: dict = field(default_factory=dict)  # the description it was built from
    source: str = ""  # the file it came from

    def describe(self):
        """JSON-ready summary for dataset metadata (enough to rebuild or recognise the mesh)."""
        return {"name": self.name, "obj_idx": self.obj_idx, "kind": self.kind, "description": self.description,
                "source": self.source, "spec": self.spec, "faces": int(len(self.mesh.faces)),
                "bounds_mm": np.round(self.mesh.bounds, 4).tolist(), "mesh_sha1": mesh_digest(self.mesh)}

    @property
    def grasp_width_mm(self):
        """Extent along y of the mesh's cross-section at x = 0 (what the Franka jaws close on)."""
        section = self.mesh.section(plane_origin=[0, 0, 0], plane_normal=[1, 0, 0])
        if section is None:
            return None
        return float(np.ptp(section.vertices[:, 1]))


def mesh_digest(mesh):
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(np.round(mesh.vertices, 6), dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()
