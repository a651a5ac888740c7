"""Finite-element reference for the layer kernels and the contact solve (tests and benches only).

A linear-elastic layer 0 > y > -h (y up, free surface at y = 0) bonded to a rigid base at y = -h, solved with
mixed Taylor-Hood elements (P2 displacement, P1 pressure; scikit-fem) so that nu -> 0.5 does not lock:
    2 mu eps(u):eps(v) + p div v = t.v on the surface,   div u - p / lam = 0.
Two geometries: plane strain (x, y) on -L < x < L, and axisymmetric (r, y) on 0 < r < L (extra hoop strain u_r/r,
integrals weighted by r). The far side x = +-L (r = L) is clamped; keep L >> h so it does not matter.
Loads: a surface traction (normal pressure and/or a tangential traction as functions of x), or a rigid probe
pressed to a depth with a frictionless or a no-slip (bonded) interface (active-set iteration on the surface nodes).

scikit-fem is a test extra (`pip install -e .[test]`); nothing in the engine imports this module.
"""
import math
from dataclasses import dataclass

import numpy as np


def _graded(lo, hi, fine_to, h_fine, growth=1.15, h_max=None):
    """Points from lo to hi (lo < fine_to <= hi): spacing h_fine up to fine_to, then growing geometrically."""
    pts = list(np.arange(lo, fine_to, h_fine)) + [fine_to]
    step = h_fine
    while pts[-1] < hi - 1e-12:
        step = step * growth if h_max is None else min(step * growth, h_max)
        pts.append(min(hi, pts[-1] + step))
    if len(pts) > 2 and pts[-1] - pts[-2] < 0.3 * step:
        pts.pop(-2)
    return np.array(pts)


def layer_mesh(h, L, fine_to, h_fine, axisymmetric, growth=1.15):
    """The mesh of a layer 0 > y > -h over 0 < r < L (axisymmetric) or -L < x < L: spacing h_fine up to fine_to,
    graded beyond; vertically fine near the surface, coarser towards the base (at most 8 surface cells per step)."""
    from skfem import MeshTri

    half = _graded(0.0, L, fine_to, h_fine, growth)
    xs = half if axisymmetric else np.concatenate([-half[:0:-1], half])
    ys = -_graded(0.0, h, min(h, 4 * h_fine), h_fine, growth, h_max=max(h_fine, h / 6))[::-1]
    return MeshTri.init_tensor(xs, ys)


def layer_dofs(locs, comp, h, L, axisymmetric):
    """(surface x-DOFs, surface y-DOFs, both sorted by x; clamped DOFs: the base, the far side and, axisymmetric,
    u_r on the axis) of a layer_mesh's P2 displacement, from its DOF locations and components."""
    top = np.isclose(locs[1], 0.0)
    top_x, top_y = np.nonzero(top & (comp == 0))[0], np.nonzero(top & (comp == 1))[0]
    top_x, top_y = top_x[np.argsort(locs[0, top_x])], top_y[np.argsort(locs[0, top_y])]
    assert np.allclose(locs[0, top_x], locs[0, top_y])
    clamp = np.isclose(locs[1], -h) | np.isclose(np.abs(locs[0]), L)
    if axisymmetric:
        clamp |= np.isclose(locs[0], 0.0) & (comp == 0)  # u_r = 0 on the axis
    return top_x, top_y, np.nonzero(clamp)[0]


def solve_symmetric(A, b):
    """x with A x = b for a symmetric sparse A (every stiffness here: the linear and neo-Hookean tangents, penalty
    contact and ties). SuperLU in its symmetric mode (diagonal pivots, ordering of A + A^T) is 1.7-2.2x faster than
    spsolve's default on these meshes (5k-40k DOFs, measured); a factorisation whose residual is not small (a
    near-zero pivot of an indefinite tangent) falls back to the default's partial pivoting."""
    import scipy.sparse.linalg as spla

    A = A.tocsc()
    try:
        x = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                      options={"SymmetricMode": True}).solve(b)
        if np.isfinite(x).all() and np.linalg.norm(A @ x - b) <= 1e-9 * max(np.linalg.norm(b), 1e-300):
            return x
    except RuntimeError:  # an exactly singular pivot
        pass
    return spla.spsolve(A, b)


@dataclass
class Surface:
    """Surface displacements at the surface P2 nodes (sorted by x or r)."""
    x: np.ndarray
    ux: np.ndarray      # in-plane (x or r) displacement
    uy: np.ndarray      # vertical displacement, up positive (a pressed gel has uy < 0)


def _assemble(mesh, E, nu, axisymmetric):
    """Mixed P2/P1 stiffness [[A, B^T], [B, -C]] of a mesh, with its displacement and pressure bases."""
    from skfem import Basis, BilinearForm, ElementTriP1, ElementTriP2, ElementVector, asm
    from skfem.helpers import ddot, div, sym_grad
    import scipy.sparse as sp

    mu = E / (2 * (1 + nu))
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    bu = Basis(mesh, ElementVector(ElementTriP2()), intorder=4)
    bp = Basis(mesh, ElementTriP1(), intorder=4)
    axi = axisymmetric

    @BilinearForm
    def a(u, v, w):
        if axi:
            r = w.x[0]
            return 2 * mu * (ddot(sym_grad(u), sym_grad(v)) + u[0] * v[0] / r ** 2) * r
        return 2 * mu * ddot(sym_grad(u), sym_grad(v))

    @BilinearForm
    def b(u, q, w):
        if axi:
            r = w.x[0]
            return (div(u) + u[0] / r) * q * r
        return div(u) * q

    @BilinearForm
    def c(p, q, w):
        return p * q / lam * (w.x[0] if axi else 1.0)

    K = sp.bmat([[asm(a, bu), asm(b, bu, bp).T], [asm(b, bu, bp), -asm(c, bp)]], format="csr")
    return K, bu, bp


class LayerFEM:
    """One mesh + assembled mixed stiffness for a layer; solve for tractions or a rigid probe."""

    def __init__(self, E, nu, h, L, fine_to, h_fine, axisymmetric=False, growth=1.15):
        self.E, self.nu, self.h, self.L = E, nu, h, L
        self.axi = axisymmetric
        self.mu = E / (2 * (1 + nu))
        self.mesh = layer_mesh(h, L, fine_to, h_fine, axisymmetric, growth)
        self.K, self.bu, self.bp = _assemble(self.mesh, E, nu, axisymmetric)
        self.nu_dofs = self.bu.N
        # DOFs: P2 displacement components at their locations (ElementVector interleaves components)
        self.locs = self.bu.doflocs
        self.comp = np.arange(self.bu.N) % 2
        self.top_x, self.top_y, self.clamped = layer_dofs(self.locs, self.comp, h, L, axisymmetric)

    def surface_x(self):
        return self.locs[0, self.top_x]

    def _solve(self, f, fixed, values):
        n = self.K.shape[0]
        fixed = np.asarray(fixed)
        free = np.setdiff1d(np.arange(n), fixed)
        x = np.zeros(n)
        x[fixed] = values
        rhs = f - self.K[:, fixed] @ values
        x[free] = solve_symmetric(self.K[free][:, free], rhs[free])
        return x

    def _surface(self, x):
        return Surface(self.surface_x(), x[self.top_x], x[self.top_y])

    def traction(self, pressure=None, shear=None):
        """Surface displacements for a normal pressure p(x) (pushing into the gel) and a tangential traction q(x)
        (along +x). Functions of x (or r); keep their discontinuities on mesh nodes."""
        from skfem import FacetBasis, LinearForm, asm

        fb = FacetBasis(self.mesh, self.bu.elem, facets=self.mesh.facets_satisfying(lambda x: np.isclose(x[1], 0.0)),
                        intorder=6)
        axi = self.axi

        @LinearForm
        def load(v, w):
            X = w.x[0]
            t0 = shear(X) if shear is not None else 0.0 * X
            t1 = -pressure(X) if pressure is not None else 0.0 * X
            return (t0 * v[0] + t1 * v[1]) * (X if axi else 1.0)

        f = np.zeros(self.K.shape[0])
        f[: self.nu_dofs] = asm(load, fb)
        x = self._solve(f, self.clamped, np.zeros(self.clamped.size))
        return self._surface(x)

    def probe(self, gap, depth, no_slip=False, max_iter=60):
        """Rigid probe with undeformed gap gap(x) >= 0 (0 at first touch) pressed to `depth`: frictionless or
        no-slip interface (contact nodes then keep u_x = 0). Returns (force, contact radius/half-width, Surface).
        Force: N for axisymmetric (integrated over 2 pi r), N/mm for plane strain."""
        xs = self.surface_x()
        g = gap(xs)
        active = g < depth * 0.5  # start from the Hertz-like half-depth set
        seen = {active.tobytes()}
        for _ in range(max_iter):
            idx = np.nonzero(active)[0]
            fixed = [self.clamped, self.top_y[idx]]
            vals = [np.zeros(self.clamped.size), -(depth - g[idx])]
            if no_slip:
                fixed.append(self.top_x[idx])
                vals.append(np.zeros(idx.size))
            fixed = np.concatenate(fixed)
            vals = np.concatenate(vals)
            fixed, first = np.unique(fixed, return_index=True)
            vals = vals[first]
            x = self._solve(np.zeros(self.K.shape[0]), fixed, vals)
            react = self.K @ x  # nodal reactions; at the surface y-DOFs: the force the probe exerts (negative = push)
            ry = -react[self.top_y]
            uy = x[self.top_y]
            new = active.copy()
            new[active & (ry < -1e-9 * np.abs(ry).max())] = False   # adhesive (pulling) nodes leave
            new[~active & (uy > g - depth + 1e-7 * depth)] = True   # nodes above the probe's underside join
            key = new.tobytes()
            if np.array_equal(new, active) or key in seen:  # settled, or cycling between two sets at one node
                break
            seen.add(key)
            active = new
        force = float(ry[active].sum()) * (2 * math.pi if self.axi else 1.0)
        edge = float(xs[active].max()) if active.any() else 0.0
        return force, edge, self._surface(x)


class CurvedLayerFEM:
    """A curved gel: the layer R - h < rho < R of a cylinder (plane strain, the cross-section of a finger) or of a
    sphere (axisymmetric about the apex: a dome), bonded at rho = R - h, apex at (0, 0), the far ends (polar angle
    +-theta_max) clamped. A rigid cylinder/sphere probe of radius Rp moves vertically; frictionless contact along
    the probe's normal (penalty on the normal gap, active set)."""

    def __init__(self, E, nu, R, h, theta_max_deg, h_fine, axisymmetric=False, fine_from=None, fine_to=None):
        from skfem import MeshTri

        self.E, self.nu, self.R, self.h, self.axi = E, nu, R, h, axisymmetric
        tmax = math.radians(theta_max_deg)
        # surface spacing h_fine over [fine_from, fine_to] (polar angle, rad), graded elsewhere
        lo, hi = (fine_from if fine_from is not None else -tmax), (fine_to if fine_to is not None else tmax)
        if axisymmetric:
            lo = 0.0
        d = h_fine / R
        mid = np.arange(lo, hi, d)
        right = list(hi + np.cumsum(d * 1.15 ** np.arange(1, 200)))
        right = [t for t in right if t < tmax - 0.5 * d] + [tmax]
        ts = list(mid) + [hi] + right[:-1] + [tmax] if hi < tmax else list(mid) + [tmax]
        if not axisymmetric:
            left = list(lo - np.cumsum(d * 1.15 ** np.arange(1, 200)))
            left = [t for t in left if t > -tmax + 0.5 * d]
            ts = [-tmax] + left[::-1] + ts
        ts = np.unique(np.round(ts, 12))
        rs = R - _graded(0.0, h, min(h, 4 * h_fine), h_fine, 1.15, h_max=max(h_fine, h / 6))[::-1]
        m = MeshTri.init_tensor(ts, rs)
        t, r = m.p
        m = MeshTri(np.vstack([r * np.sin(t), r * np.cos(t) - R]), m.t)  # (x or r_axi, z), apex at the origin
        self.mesh = m
        self.K, self.bu, self.bp = _assemble(m, E, nu, axisymmetric)
        locs = self.bu.doflocs
        comp = np.arange(self.bu.N) % 2
        rho = np.hypot(locs[0], locs[1] + R)
        theta = np.arctan2(locs[0], locs[1] + R)
        top = np.isclose(rho, R)
        self.top_x = np.nonzero(top & (comp == 0))[0]
        self.top_y = np.nonzero(top & (comp == 1))[0]
        order_x, order_y = np.argsort(locs[0, self.top_x]), np.argsort(locs[0, self.top_y])
        self.top_x, self.top_y = self.top_x[order_x], self.top_y[order_y]
        self.surf = locs[:, self.top_x]  # surface node positions (x, z)
        clamp = np.isclose(rho, R - h) | np.isclose(np.abs(theta), tmax)
        if axisymmetric:
            clamp |= np.isclose(locs[0], 0.0) & (comp == 0)
        self.clamped = np.nonzero(clamp)[0]

    def probe(self, Rp, x0, depth, vertical=False, max_iter=40):
        """Rigid cylinder (plane strain; force per unit length, N/mm) or sphere (axisymmetric, x0 = 0; N) of radius
        Rp, its lowest point above x = x0, lowered vertically by `depth` from first touch. Returns the force
        along -z (the probe pushing down) and the contact's x-extent. vertical: gaps and constraints along z (as the
        engine does) instead of along the probe's normal."""
        import scipy.sparse as sp

        X, Z = self.surf
        # the probe centre above x0 at the height where it first touches the surface (min over nodes of clearance)
        zc0 = np.max(Z + np.sqrt(np.maximum(Rp * Rp - (X - x0) ** 2, 0.0)) * (np.abs(X - x0) < Rp)
                     - 1e9 * (np.abs(X - x0) >= Rp))
        zc = zc0 - depth
        dxc, dzc = X - x0, Z - zc
        dist = np.hypot(dxc, dzc)
        nx_, nz_ = dxc / dist, dzc / dist      # probe normal at each node (outward from the probe)
        gn = dist - Rp                          # normal gap before deformation (< 0: inside the probe)
        if vertical:  # the engine's linearisation: vertical gap to the probe's underside, vertical displacement
            under = np.where(np.abs(dxc) < Rp, zc - np.sqrt(np.maximum(Rp * Rp - dxc ** 2, 0.0)), np.inf)
            gn = np.minimum(under - Z, 1e3)
            nx_, nz_ = np.zeros_like(X), -np.ones_like(X)
        k_pen = 1e4 * self.E * (max(np.abs(X).max(), 1.0))
        n = self.K.shape[0]
        free = np.setdiff1d(np.arange(n), self.clamped)
        active = gn < 0
        force = 0.0
        seen = {active.tobytes()}
        for _ in range(max_iter):
            # penalty k (n.u + gn)^2 / 2 on the active nodes: stiffness k n n^T, load -k gn n
            ii = np.concatenate([self.top_x, self.top_x, self.top_y, self.top_y])
            jj = np.concatenate([self.top_x, self.top_y, self.top_x, self.top_y])
            w = active.astype(float) * k_pen
            vv = np.concatenate([w * nx_ * nx_, w * nx_ * nz_, w * nz_ * nx_, w * nz_ * nz_])
            Kp = self.K + sp.csr_matrix((vv, (ii, jj)), shape=(n, n))
            f = np.zeros(n)
            f[self.top_x] = -w * gn * nx_
            f[self.top_y] = -w * gn * nz_
            u = np.zeros(n)
            u[free] = solve_symmetric(Kp[free][:, free], f[free])
            un = u[self.top_x] * nx_ + u[self.top_y] * nz_
            lam = -k_pen * (un + gn)            # contact pressure force at each node (> 0: compressive)
            lam[~active] = 0.0
            force = float((lam * -nz_ * active).sum()) * (2 * math.pi if self.axi else 1.0)
            new = active.copy()
            new[active & (lam < 0)] = False
            new[~active & (un + gn < -1e-7 * depth)] = True
            key = new.tobytes()
            if np.array_equal(new, active) or key in seen:
                break
            seen.add(key)
            active = new
        xs = X[active]
        return force, (float(xs.min()), float(xs.max())) if xs.size else (x0, x0)
