"""Mesh rasteriser: exact underside heights against closed forms and a brute-force reference."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import trimesh

from tacsim.errors import UserError
from tacsim.probes.raster import RasterMesh, heightfield, pose_matrix, prepare


def grid(ny, nx, dx):
    # the five SurfaceGrid attributes the rasteriser reads (tacsim.sensors builds the real one)
    x = (torch.arange(nx, dtype=torch.float32) - (nx - 1) / 2) * dx
    y = (torch.arange(ny, dtype=torch.float32) - (ny - 1) / 2) * dx
    return SimpleNamespace(ny=ny, nx=nx, dx_mm=dx, x=x, y=y)


def cell_xy(g):
    return np.meshgrid(g.x.numpy().astype(np.float64), g.y.numpy().astype(np.float64))


def brute_force(g, vertices, faces, pose):
    """Lowest z over all triangles (no culling) at every cell centre, float64 numpy."""
    v = (np.c_[vertices, np.ones(len(vertices))] @ np.asarray(pose).T)[:, :3]
    xx, yy = cell_xy(g)
    px, py = xx.ravel()[:, None], yy.ravel()[:, None]
    out = np.full(px.shape[0], np.inf)
    for start in range(0, len(faces), 512):
        f = faces[start:start + 512]
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        ok = np.abs(area) > 1e-12
        a, b, c, area = a[ok], b[ok], c[ok], area[ok]
        wa = ((c[:, 0] - b[:, 0]) * (py - b[:, 1]) - (c[:, 1] - b[:, 1]) * (px - b[:, 0])) / area
        wb = ((a[:, 0] - c[:, 0]) * (py - c[:, 1]) - (a[:, 1] - c[:, 1]) * (px - c[:, 0])) / area
        wc = 1.0 - wa - wb
        inside = (wa >= 0) & (wb >= 0) & (wc >= 0)
        z = np.where(inside, wa * a[:, 2] + wb * b[:, 2] + wc * c[:, 2], np.inf)
        out = np.minimum(out, z.min(axis=1))
    return out.reshape(xx.shape)


def test_sphere_matches_the_exact_underside():
    g = grid(100, 120, 0.05)
    r, cx, cy, cz = 2.0, 0.3, -0.2, 2.5
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=r)
    h = heightfield(g, mesh, pose_matrix(cx, cy, cz)).cpu().numpy()
    xx, yy = cell_xy(g)
    rho2 = (xx - cx) ** 2 + (yy - cy) ** 2
    exact = cz - np.sqrt(np.clip(r * r - rho2, 0, None))
    inner = rho2 < (0.9 * r) ** 2
    # the inscribed polyhedron lies at most `sag` inside the sphere (face circumradius e/sqrt(3)); seen
    # vertically at 0.9 R that is sag / cos(theta), with cos(theta) = sqrt(1 - 0.81)
    e = mesh.edges_unique_length.max()
    sag = r - np.sqrt(r * r - e * e / 3)
    err = np.abs(h[inner] - exact[inner]).max()
    assert err <= sag / np.sqrt(1 - 0.81) + 1e-5 and err < 0.03 * g.dx_mm
    assert np.all(np.isfinite(h[rho2 < (r - 0.01) ** 2]))
    assert np.all(np.isinf(h[rho2 > r * r * (1 + 1e-6)]))


def test_flat_cylinder_and_rotated_box_are_exact():
    g = grid(90, 110, 0.05)
    cyl = trimesh.creation.cylinder(radius=1.5, height=4.0, sections=256)  # spans z -2..2
    h = heightfield(g, cyl, pose_matrix(0.4, 0.1, 2.0 + 0.25)).cpu().numpy()
    xx, yy = cell_xy(g)
    rho = np.hypot(xx - 0.4, yy - 0.1)
    covered = rho < 1.5 * np.cos(np.pi / 256) - 1e-4
    assert np.allclose(h[covered], 0.25, atol=1e-6) and np.all(np.isinf(h[rho > 1.5 + 1e-6]))

    box = trimesh.creation.box(extents=[3.0, 1.0, 2.0])
    h = heightfield(g, box, pose_matrix(-0.2, 0.3, 1.0 + 0.1, yaw_deg=30.0)).cpu().numpy()
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    u = c * (xx + 0.2) + s * (yy - 0.3)   # box frame coordinates of each cell centre
    v = -s * (xx + 0.2) + c * (yy - 0.3)
    inside = (np.abs(u) < 1.5 - 1e-4) & (np.abs(v) < 0.5 - 1e-4)
    outside = (np.abs(u) > 1.5 + 1e-4) | (np.abs(v) > 0.5 + 1e-4)
    assert np.allclose(h[inside], 0.1, atol=1e-6) and np.all(np.isinf(h[outside]))


def test_tilted_nonconvex_mesh_matches_brute_force():
    rng = np.random.default_rng(3)
    g = grid(48, 64, 0.1)
    mesh = trimesh.creation.torus(major_radius=1.6, minor_radius=0.5, major_sections=48, minor_sections=24)
    for _ in range(3):
        rot = trimesh.transformations.random_rotation_matrix(rng.random(3))
        pose = rot.copy()
        pose[:3, 3] = [rng.uniform(-1, 1), rng.uniform(-1, 1), 3.0]
        h = heightfield(g, mesh, pose).cpu().numpy()
        ref = brute_force(g, mesh.vertices, mesh.faces, pose)
        both = np.isfinite(h) & np.isfinite(ref)
        assert np.abs(h[both] - ref[both]).max() < 1e-4
        assert (np.isfinite(h) != np.isfinite(ref)).sum() <= 2  # only cells within float32 rounding of an edge


def test_culling_equals_rasterising_every_face_and_mirror_poses():
    from tacsim.probes import get_probe

    g = grid(120, 120, 0.07)
    mesh = get_probe("knurl").mesh
    assert prepare(mesh).cull == 1
    everything = RasterMesh(mesh.vertices, mesh.faces, cull=0)
    for pose in (pose_matrix(0.3, -0.5, 0.0, 17.0), np.diag([-1.0, 1.0, 1.0, 1.0])):  # a mirror flips winding
        a = heightfield(g, mesh, pose)
        b = heightfield(g, everything, pose)
        assert torch.equal(a, b)
        assert torch.isfinite(a).sum() > 5000


def test_shared_edges_leave_no_holes():
    """Vertices exactly on cell centres and on the diagonals: every covered cell is found (watertight)."""
    g = grid(41, 41, 0.1)
    n = 20
    xs = np.arange(-n, n + 1) * 0.1
    vx, vy = np.meshgrid(xs, xs)
    vertices = np.c_[vx.ravel(), vy.ravel(), np.full(vx.size, 0.5)]
    idx = np.arange(vx.size).reshape(vx.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.r_[np.c_[a, c, b], np.c_[a, d, c]]  # open sheet, facing -z
    h = heightfield(g, (vertices, faces)).cpu().numpy()
    assert np.all(np.abs(h - 0.5) < 1e-6)


def test_cache_determinism_and_empty_results():
    g = grid(30, 40, 0.1)
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    first = prepare(mesh)
    assert prepare(mesh) is first                       # uploaded once
    a = heightfield(g, mesh, pose_matrix(0, 0, 1.0))
    assert torch.equal(a, heightfield(g, mesh, pose_matrix(0, 0, 1.0)))
    mesh.apply_translation([0, 0, 0.5])                # a changed mesh is uploaded again
    assert prepare(mesh) is not first
    assert torch.allclose(heightfield(g, mesh, pose_matrix(0, 0, 1.0))[torch.isfinite(a)], a[torch.isfinite(a)] + 0.5)
    assert torch.isinf(heightfield(g, mesh, pose_matrix(50.0, 0, 0))).all()   # off the grid
    assert torch.isinf(heightfield(g, (np.zeros((0, 3)), np.zeros((0, 3), int)))).all()
    with pytest.raises(UserError, match="4x4"):
        heightfield(g, mesh, np.eye(3))


def test_agrees_with_trimesh_ray_casting_where_available():
    pytest.importorskip("rtree", reason="trimesh ray casting needs rtree (not installed)")
    from tacsim.probes import get_probe

    g = grid(60, 60, 0.13)
    mesh = get_probe("letters_t3").mesh
    h = heightfield(g, mesh).cpu().numpy()
    xx, yy = cell_xy(g)
    rng = np.random.default_rng(0)
    pick = rng.choice(xx.size, 40, replace=False)
    origins = np.c_[xx.ravel()[pick], yy.ravel()[pick], np.full(40, -1.0)]
    locs, rays, _ = mesh.ray.intersects_location(origins, np.tile([0, 0, 1.0], (40, 1)))
    for k in range(40):
        hits = locs[rays == k][:, 2]
        want = hits.min() if len(hits) else np.inf
        assert h.ravel()[pick[k]] == pytest.approx(want, abs=1e-4)
