"""Taichi kernels of the mesh z-buffer rasteriser (tacsim.probes.raster holds the Python side)."""
import taichi as ti

import tacsim.taichi_frontend  # noqa: F401  (before the kernels below: faster kernel building)


@ti.kernel
def transform_vertices(verts: ti.types.ndarray(dtype=ti.f32, ndim=2), pose: ti.types.matrix(3, 4, ti.f32),
                       x0: ti.f32, y0: ti.f32, inv_dx: ti.f32, out: ti.types.ndarray(dtype=ti.f32, ndim=2),
                       zbuf: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    """out[v] = (column, row, z): the posed vertex in grid-index units (cell centre (i, j) sits at (j, i));
    zbuf = +inf (filled here rather than by torch: one launch, and no torch thread pool woken up)."""
    for i in range(zbuf.shape[0]):
        for j in range(zbuf.shape[1]):
            zbuf[i, j] = ti.math.inf
    for v in range(verts.shape[0]):
        p = ti.Vector([verts[v, 0], verts[v, 1], verts[v, 2], 1.0])
        q = pose @ p
        out[v, 0] = (q[0] - x0) * inv_dx
        out[v, 1] = (q[1] - y0) * inv_dx
        out[v, 2] = q[2]


@ti.func
def edge_coeffs(p, q, up, vp, uq, vq):
    """Coefficients (su, sv, u0, v0, sign) of the edge function of the directed edge p->q,
    e(u, v) = sign * (su * (v - v0) - sv * (u - u0)), always taken from the endpoint with the smaller vertex
    id: the two triangles sharing an edge get bit-identical values of opposite sign, so a cell centre on a
    shared edge is never missed (watertight rasterisation)."""
    out = ti.Vector([uq - up, vq - vp, up, vp, 1.0])
    if q < p:
        out = ti.Vector([up - uq, vp - vq, uq, vq, -1.0])
    return out


@ti.func
def edge_at(e, u, v):
    return e[4] * (e[0] * (v - e[3]) - e[1] * (u - e[2]))


@ti.kernel
def rasterise(tv: ti.types.ndarray(dtype=ti.f32, ndim=2), faces: ti.types.ndarray(dtype=ti.i32, ndim=2),
              cull: ti.i32, zbuf: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    """zbuf[i, j] = min(zbuf[i, j], z of every triangle covering cell centre (i, j)).

    cull = +1 keeps only triangles whose projected winding is clockwise seen from +z (outward normal pointing
    -z for an outward-oriented closed mesh), -1 the opposite, 0 keeps all. atomic_min is order-independent,
    so the result does not depend on thread scheduling.
    """
    ny, nx = zbuf.shape[0], zbuf.shape[1]
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ua, va, za = tv[a, 0], tv[a, 1], tv[a, 2]
        ub, vb, zb = tv[b, 0], tv[b, 1], tv[b, 2]
        uc, vc, zc = tv[c, 0], tv[c, 1], tv[c, 2]
        area = (ub - ua) * (vc - va) - (vb - va) * (uc - ua)
        keep = area != 0.0 and (cull == 0 or cull * area < 0.0)
        j0 = ti.max(ti.ceil(ti.min(ua, ub, uc), ti.i32), 0)
        j1 = ti.min(ti.floor(ti.max(ua, ub, uc), ti.i32), nx - 1)
        i0 = ti.max(ti.ceil(ti.min(va, vb, vc), ti.i32), 0)
        i1 = ti.min(ti.floor(ti.max(va, vb, vc), ti.i32), ny - 1)
        if keep and j0 <= j1 and i0 <= i1:
            s = 1.0 if area > 0.0 else -1.0
            inv_area = 1.0 / area
            e_bc = edge_coeffs(b, c, ub, vb, uc, vc)
            e_ca = edge_coeffs(c, a, uc, vc, ua, va)
            e_ab = edge_coeffs(a, b, ua, va, ub, vb)
            for i in range(i0, i1 + 1):
                w = ti.cast(i, ti.f32)
                # This row's covered span from the three edge lines (float, +-1 cell of slack); the exact
                # edge tests below decide each cell, the span only keeps long thin triangles cheap.
                lo, hi = ti.cast(j0, ti.f32), ti.cast(j1, ti.f32)
                for k in ti.static(range(3)):
                    e = e_bc
                    if k == 1:
                        e = e_ca
                    if k == 2:
                        e = e_ab
                    slope = -s * e[4] * e[1]  # d(s * edge) / du
                    at0 = s * edge_at(e, 0.0, w)
                    if slope > 0.0:
                        lo = ti.max(lo, -at0 / slope - 1.0)
                    elif slope < 0.0:
                        hi = ti.min(hi, -at0 / slope + 1.0)
                    elif at0 < 0.0:
                        hi = lo - 1.0
                for j in range(ti.max(ti.cast(ti.ceil(lo), ti.i32), j0), ti.min(ti.cast(ti.floor(hi), ti.i32), j1) + 1):
                    u = ti.cast(j, ti.f32)
                    wa = edge_at(e_bc, u, w)
                    wb = edge_at(e_ca, u, w)
                    wc = edge_at(e_ab, u, w)
                    if s * wa >= 0.0 and s * wb >= 0.0 and s * wc >= 0.0:
                        z = (wa * za + wb * zb + wc * zc) * inv_area
                        ti.atomic_min(zbuf[i, j], z)
