"""Posed mesh -> underside height field over the gel grid (a Taichi z-buffer rasteriser).

`heightfield(grid, mesh, pose)[i, j]` is the lowest z (sensor frame, mm) of the posed mesh above the cell
centre (grid.x[j], grid.y[i]), +inf where the mesh does not cover it. The value is the linear interpolation
of the covering triangle's vertices, so for a polyhedral mesh it is exact up to float32 rounding.

For a closed, consistently wound mesh only the triangles facing -z are rasterised: a vertical line enters
a closed solid through a face whose outward normal points down, so that is where its lowest surface point
lies. Open or inconsistently wound meshes (some user files) rasterise every triangle.
Vertex/face arrays are uploaded once per mesh and cached (the gantry presses one mesh thousands of times).
"""
import weakref

import numpy as np
import torch

from tacsim import runtime
from tacsim.errors import UserError

_cache = weakref.WeakKeyDictionary()  # trimesh.Trimesh -> RasterMesh


class RasterMesh:
    """One mesh's vertices (float32 [V, 3]) and faces (int32 [F, 3]) on the Taichi/torch device.

    cull: +1 when the mesh is closed with outward normals (rasterise only faces pointing -z), -1 when closed
    with inward normals, 0 to rasterise every face. Not thread-safe (holds a scratch buffer).
    """

    def __init__(self, vertices, faces, cull=0):
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise UserError(f"mesh vertices must have shape [V, 3], got {list(vertices.shape)}")
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise UserError(f"mesh faces must be integers of shape [F, 3], got {faces.dtype} {list(faces.shape)}")
        if not np.all(np.isfinite(vertices)):
            raise UserError("mesh vertices must be finite")
        if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise UserError(f"mesh faces index vertices 0..{len(vertices) - 1}, got {faces.min()}..{faces.max()}")
        dev = runtime.device()
        self.vertices = torch.as_tensor(vertices, dtype=torch.float32).contiguous().to(dev)
        self.faces = torch.as_tensor(faces.astype(np.int32), dtype=torch.int32).contiguous().to(dev)
        self.cull = int(cull)
        self.scratch = torch.empty_like(self.vertices)  # posed vertices, in grid-index units

    @property
    def n_faces(self):
        return int(self.faces.shape[0])


def prepare(mesh_or_arrays):
    """A RasterMesh for a trimesh.Trimesh (cached while the mesh lives and is unchanged), a (vertices, faces)
    pair (not cached: keep the returned RasterMesh to reuse it), or a RasterMesh (returned as is)."""
    if isinstance(mesh_or_arrays, RasterMesh):
        return mesh_or_arrays
    if isinstance(mesh_or_arrays, (tuple, list)) and len(mesh_or_arrays) == 2:
        return RasterMesh(*mesh_or_arrays)
    if not hasattr(mesh_or_arrays, "vertices") or not hasattr(mesh_or_arrays, "faces"):
        raise UserError(f"heightfield: expected a trimesh.Trimesh, (vertices, faces) or RasterMesh, "
                        f"got {type(mesh_or_arrays).__name__}")
    mesh = mesh_or_arrays
    # TrackedArray hashes are cached by trimesh and only recomputed after a modification: cheap to check.
    stamp = (hash(mesh.vertices), hash(mesh.faces))
    hit = _cache.get(mesh)
    if hit is not None and hit[0] == stamp:
        return hit[1]
    cull = 0
    if len(mesh.faces) and mesh.is_watertight and mesh.is_winding_consistent:
        cull = 1 if mesh.volume > 0 else -1
    prepared = RasterMesh(mesh.vertices, mesh.faces, cull)
    _cache[mesh] = (stamp, prepared)
    return prepared


def heightfield(grid, mesh_or_arrays, pose=None):
    """Underside height field [grid.ny, grid.nx] (torch float32 on runtime.device(); +inf = not covered)
    of the mesh posed by `pose` (4x4 probe->sensor transform, numpy; identity if None)."""
    from tacsim.probes import raster_kernels as rk

    runtime.ti_init()
    rm = prepare(mesh_or_arrays)
    pose = np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise UserError(f"heightfield: pose must be a finite 4x4 matrix, got shape {list(pose.shape)}")
    ny, nx = int(grid.ny), int(grid.nx)
    if rm.n_faces == 0:
        return torch.full((ny, nx), float("inf"), dtype=torch.float32, device=runtime.device())
    zbuf = torch.empty((ny, nx), dtype=torch.float32, device=runtime.device())
    cull = rm.cull * (1 if np.linalg.det(pose[:3, :3]) > 0 else -1)  # a mirroring pose flips the winding
    import taichi as ti

    rk.transform_vertices(rm.vertices, ti.Matrix(pose[:3, :4].tolist(), dt=ti.f32), float(grid.x[0]),
                          float(grid.y[0]), 1.0 / float(grid.dx_mm), rm.scratch, zbuf)
    rk.rasterise(rm.scratch, rm.faces, cull, zbuf)
    return zbuf


def pose_matrix(x=0.0, y=0.0, z=0.0, yaw_deg=0.0):
    """4x4 probe->sensor pose: rotate by yaw about z, then translate (the gantry's x, y, z, in-plane angle)."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = [x, y, z]
    return m
