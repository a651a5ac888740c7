"""Finite-strain finite-element reference: a nearly incompressible neo-Hookean layer pressed by a rigid probe
(tests and benches only; scikit-fem, like tacsim.mechanics.fem).

Total Lagrangian, mixed Taylor-Hood elements (P2 displacement, P1 pressure) so that nu -> 0.5 does not lock. The
energy per reference volume is the decoupled neo-Hookean one,
    W = mu/2 (J^(-2/3) I1 - 3) + p (J - 1) - p^2 / (2 kappa),     kappa = E / (3 (1 - 2 nu)),
stationary in the displacement u and the pressure p (kappa = inf at nu = 0.5: J = 1 held weakly). Linearised it is
exactly the linear FEM of tacsim.mechanics.fem (2 mu dev(eps):dev(eps) + kappa tr(eps)^2 = 2 mu eps:eps +
lambda tr(eps)^2), so at small strain the two agree to the mesh's accuracy; at large strain it stiffens in
compression the way silicone under a sphere does. Geometries: plane strain (x, z) and axisymmetric (r, z; the hoop
stretch 1 + u_r/r is the deformation gradient's third diagonal entry, integrals weighted by r).

Newton's method with the consistent tangent, the load (the probe's depth) in steps. Rigid circular probes (a
sphere about the axis, or a cylinder in plane strain) touch the surface nodes through a stiff penalty on the
deformed configuration's gap: frictionless (the penalty acts along the probe's normal) or no-slip (a node that
touches is tied to the probe point it met and moves with the probe after). A flat punch is a displacement
condition on the surface nodes under it.
"""
import math
import warnings
from dataclasses import dataclass

import numpy as np

from tacsim.mechanics.fem import layer_dofs, layer_mesh, solve_symmetric


@dataclass
class Press:
    """One converged load step of a probe press."""
    depth_mm: float          # probe travel from first touch
    force_N: float           # N (axisymmetric) or N/mm (plane strain), the probe pushing down
    contact_radius_mm: float  # contact edge in the reference (undeformed) coordinate
    contact_radius_deformed_mm: float  # the same edge where it sits now (r + u_r)
    x: np.ndarray            # surface nodes' reference x (or r), sorted
    ux: np.ndarray           # their in-plane displacement
    uz: np.ndarray           # their vertical displacement (up positive)
    newton_iterations: int


COMPONENTS = ((0, 0), (0, 1), (1, 0), (1, 1), (2, 2))  # the deformation gradient's entries that can be nonzero


def _components(grad, value, r, axi):
    """The COMPONENTS of a 2-component field's 3x3 gradient at the quadrature points, from its grad (2, 2, ...)
    and value (2, ...): the (x|r, z) block and the hoop entry u_r / r (0 in plane strain)."""
    hoop = value[0] / r if axi else np.zeros_like(value[0])
    return [grad[0, 0], grad[0, 1], grad[1, 0], grad[1, 1], hoop]


class HyperelasticFEM:
    """Bases and Newton solver of the mixed neo-Hookean problem on one scikit-fem triangle mesh. The element
    integrals are numpy contractions over tables of the shape functions at the quadrature points (scikit-fem's
    form assembly calls a Python function per pair of local shape functions: 10x slower here)."""

    def __init__(self, mesh, E, nu, axisymmetric=False):
        from skfem import Basis, ElementTriP1, ElementTriP2, ElementVector

        if not 0.0 < nu <= 0.5:
            raise ValueError(f"nu {nu}: 0 < nu <= 0.5")
        self.mesh, self.E, self.nu, self.axi = mesh, E, nu, axisymmetric
        self.mu = E / (2 * (1 + nu))
        self.inv_kappa = 3 * (1 - 2 * nu) / E   # 0 at nu = 0.5: incompressible
        self.bu = Basis(mesh, ElementVector(ElementTriP2()), intorder=4)
        self.bp = Basis(mesh, ElementTriP1(), intorder=4)
        self.nu_dofs, self.n = self.bu.N, self.bu.N + self.bp.N
        self.locs = self.bu.doflocs
        self.comp = np.arange(self.bu.N) % 2  # ElementVector interleaves the components
        with warnings.catch_warnings():  # scikit-fem 12 deprecates .value (the field is its value), 10-11 need it
            warnings.simplefilter("ignore", DeprecationWarning)
            r = np.asarray(self.bu.global_coordinates().value)[0]
            values_u = [(np.asarray(f.grad), np.asarray(f.value)) for (f,) in self.bu.basis]
            values_p = [np.asarray(f.value) for (f,) in self.bp.basis]
        self.dV = self.bu.dx * (r if axisymmetric else 1.0)  # (elements, points); the 2 pi of a ring left out
        # gradient COMPONENTS of each local displacement shape function (local, 5, elements, points) and the
        # pressure shape functions' values (local, elements, points)
        self.phi = np.array([_components(grad, value, r, axisymmetric) for grad, value in values_u])
        self.psi = np.array(values_p)
        self.udofs, self.pdofs = self.bu.element_dofs, self.bp.element_dofs + self.nu_dofs  # (local, elements)

    def _state(self, U):
        """At the quadrature points of the state U: the first Piola-Kirchhoff stress P, J F^-T (5, e, q) and the
        tangent dP/dF (5, 5, e, q) on COMPONENTS, and J, p (e, q)."""
        g = np.einsum("ie,iaeq->aeq", U[self.udofs], self.phi)
        F = np.zeros((3, 3) + g.shape[1:])
        for (i, j), gij in zip(COMPONENTS, g):
            F[i, j] = gij + (i == j)
        det2 = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
        J = det2 * F[2, 2]
        M = np.zeros_like(F)  # F^-1: the 2x2 block's inverse and the hoop entry's
        M[0, 0], M[1, 1], M[0, 1], M[1, 0] = F[1, 1] / det2, F[0, 0] / det2, -F[0, 1] / det2, -F[1, 0] / det2
        M[2, 2] = 1.0 / F[2, 2]
        p = np.einsum("ie,ieq->eq", U[self.pdofs], self.psi)
        I1 = np.einsum("ij...,ij...->...", F, F)
        c = self.mu * J ** (-2.0 / 3.0)
        P = np.array([c * (F[i, j] - I1 / 3 * M[j, i]) + p * J * M[j, i] for i, j in COMPONENTS])
        JMT = np.array([J * M[j, i] for i, j in COMPONENTS])
        # dP_ij/dF_kl of W_iso and of p (J - 1), derived from P above
        A = np.array([[c * ((i == k) * (j == l) - 2 / 3 * M[l, k] * F[i, j] + 2 / 9 * I1 * M[l, k] * M[j, i]
                            - 2 / 3 * F[k, l] * M[j, i] + I1 / 3 * M[l, i] * M[j, k])
                       + p * J * (M[l, k] * M[j, i] - M[j, k] * M[l, i])
                       for k, l in COMPONENTS] for i, j in COMPONENTS])
        return P, JMT, A, J, p

    def min_jacobian(self, U):
        """The smallest det F over the quadrature points (<= 0: an inverted element)."""
        g = np.einsum("ie,iaeq->aeq", U[self.udofs], self.phi)
        J = ((1 + g[0]) * (1 + g[3]) - g[1] * g[2]) * (1 + g[4])
        return float(J.min()) if np.isfinite(J).all() else -np.inf

    def assemble(self, U):
        """Tangent stiffness (sparse, n x n) and internal residual (n) at the state U."""
        import scipy.sparse as sp

        P, JMT, A, J, p = self._state(U)
        phi, psi, dV = self.phi, self.psi, self.dV
        kuu = np.einsum("iaeq,abeq,jbeq,eq->ije", phi, A, phi, dV, optimize=True)
        kup = np.einsum("iaeq,aeq,jeq,eq->ije", phi, JMT, psi, dV, optimize=True)
        kpp = -self.inv_kappa * np.einsum("ieq,jeq,eq->ije", psi, psi, dV, optimize=True)
        blocks = [(self.udofs, self.udofs, kuu), (self.udofs, self.pdofs, kup), (self.pdofs, self.udofs,
                  kup.transpose(1, 0, 2)), (self.pdofs, self.pdofs, kpp)]
        rows = np.concatenate([np.broadcast_to(a[:, None, :], k.shape).ravel() for a, b, k in blocks])
        cols = np.concatenate([np.broadcast_to(b[None, :, :], k.shape).ravel() for a, b, k in blocks])
        K = sp.csr_matrix((np.concatenate([k.ravel() for _, _, k in blocks]), (rows, cols)), shape=(self.n,) * 2)
        R = np.zeros(self.n)
        np.add.at(R, self.udofs, np.einsum("iaeq,aeq,eq->ie", phi, P, dV, optimize=True))
        np.add.at(R, self.pdofs, np.einsum("ieq,eq->ie", psi, (J - 1.0 - self.inv_kappa * p) * dV))
        return K, R

    def newton(self, U, fixed, values, contact=None, tol=1e-9, max_iter=30):
        """Equilibrium from the state U (the last load step's) with U[fixed] = values; contact(U) -> (nodal force
        vector f, its stiffness -df/dU as a sparse matrix) for the external load. Returns (U, iterations).

        The first iteration moves the fixed DOFs to their values through the tangent (a linear step that spreads
        the increment over the mesh): setting them directly inverted the P2 elements under a punch."""
        import scipy.sparse.linalg as spla

        with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            # a step that inverts an element gives NaNs or a singular tangent: the caller takes a smaller step
            warnings.simplefilter("ignore", spla.MatrixRankWarning)
            return self._newton(U, fixed, values, contact, tol, max_iter)

    def _newton(self, U, fixed, values, contact, tol, max_iter):
        U = U.copy()
        free = np.setdiff1d(np.arange(self.n), fixed)
        n_free_u = np.searchsorted(free, self.nu_dofs)  # the free displacement DOFs come first
        step = np.inf
        for it in range(1, max_iter + 1):
            K, R = self.assemble(U)
            if contact is not None:
                f, Kc = contact(U)
                R, K = R - f, K + Kc
            if not (np.isfinite(R).all() and np.isfinite(K.data).all()):
                break
            jump = values - U[fixed]
            rhs = -R[free] - K[free][:, fixed] @ jump
            dU = solve_symmetric(K[free][:, free], rhs)
            if not np.isfinite(dU).all():
                break
            # backtrack a step that would invert an element (J <= 0): a full Newton step can overshoot at the
            # start of a load step
            base, base_fixed = U[free].copy(), U[fixed].copy()
            for _ in range(6):
                U[fixed] = base_fixed + jump
                U[free] = base + dU
                if self.min_jacobian(U) > 0:
                    break
                dU, jump = dU / 2, jump / 2
            else:
                break
            step = np.abs(dU[:n_free_u]).max(initial=0.0)
            if it > 1 and step < tol * max(1.0, np.abs(U[: self.nu_dofs]).max()) and not jump.any():
                return U, it
        raise RuntimeError(f"Newton did not converge in {max_iter} iterations (last step {step:.2e} mm): "
                           "take smaller load steps or a finer mesh")


class HyperelasticLayer:
    """A layer 0 > z > -h bonded to a rigid base, its far side (|x| = L or r = L) clamped, pressed at x = 0 by a
    rigid circular probe (a sphere when axisymmetric, a cylinder in plane strain) or a flat punch. The mesh is the
    linear reference's (tacsim.mechanics.fem.LayerFEM): spacing h_fine up to fine_to, graded beyond."""

    def __init__(self, E, nu, h, L, fine_to, h_fine, axisymmetric=True, growth=1.15):
        self.h, self.L, self.axi = h, L, axisymmetric
        self.fem = HyperelasticFEM(layer_mesh(h, L, fine_to, h_fine, axisymmetric, growth), E, nu, axisymmetric)
        self.top_x, self.top_z, self.clamped = layer_dofs(self.fem.locs, self.fem.comp, h, L, axisymmetric)
        self.X = self.fem.locs[0, self.top_x]
        # penalty per surface node, in proportion to the node's own stiffness (E, times r where the integrals are
        # weighted by r): penetrations ~1e-5 of the cell size. One stiffness for all nodes (1e4 E L) left the nodes
        # near the axis 1e7 times stiffer than the gel there and Newton converged only linearly
        self.k_pen = 1e4 * E * (np.maximum(self.X, h_fine) if axisymmetric else np.ones_like(self.X))

    def _result(self, U, depth, force, in_contact, iters, gap=None):
        """A Press from the state U. gap: each surface node's deformed gap to a curved probe (a sphere or
        cylinder), which places the contact edge inside the node spacing."""
        ux, uz = U[self.top_x], U[self.top_z]
        edge = edge_def = 0.0
        if in_contact.any():
            k = int(np.nonzero(in_contact)[0].max())
            edge, edge_def = (_contact_edge(xs, k, gap) for xs in (self.X, self.X + ux))
        return Press(depth, force, edge, edge_def, self.X.copy(), ux.copy(), uz.copy(), iters)

    def _circle_step(self, radius, depth, U, active, anchor, no_slip, max_sets=60):
        """Equilibrium with the probe's centre at depth `depth` below first touch, from the converged state (U,
        active, anchor) of a shallower depth. Returns (U, active, anchor, contact z-forces, Newton iterations).

        The contact set is held fixed while Newton converges (switching nodes on and off inside Newton chattered:
        they sit ~1e-9 mm inside the probe), then updated the way the linear reference does: nodes the probe
        pulls on leave, nodes inside it join; a joining node under no-slip is tied to the probe point it met."""
        import scipy.sparse as sp

        n, X, ix, iz, k = self.fem.n, self.X, self.top_x, self.top_z, self.k_pen
        active, anchor = active.copy(), anchor.copy()
        centre = np.array([0.0, radius - depth])

        def geometry(U):
            rel = np.vstack([X + U[ix], U[iz]]) - centre[:, None]
            dist = np.hypot(*rel)
            return rel, dist, rel / dist

        def forces(U):
            rel, dist, nrm = geometry(U)
            if no_slip:  # a tie to the anchor: f = k (anchor - rel)
                fx, fz = k * (anchor[0] - rel[0]), k * (anchor[1] - rel[1])
            else:        # frictionless, bilateral while active: f = k (radius - dist) n
                fx, fz = k * (radius - dist) * nrm[0], k * (radius - dist) * nrm[1]
            return np.where(active, fx, 0.0), np.where(active, fz, 0.0)

        def contact(U):
            rel, dist, nrm = geometry(U)
            fx, fz = forces(U)
            if no_slip:
                kxx, kzz, kxz = k, k, np.zeros(X.size)
            else:  # -df/dx = k n n^T + k (dist - radius) (I - n n^T) / dist
                geo = k * (dist - radius) / dist
                kxx, kzz = k * nrm[0] ** 2 + geo * (1 - nrm[0] ** 2), k * nrm[1] ** 2 + geo * (1 - nrm[1] ** 2)
                kxz = (k - geo) * nrm[0] * nrm[1]
            w = active.astype(float)
            f = np.zeros(n)
            f[ix], f[iz] = fx, fz
            rows, cols = np.concatenate([ix, iz, ix, iz]), np.concatenate([ix, iz, iz, ix])
            vals = np.concatenate([w * kxx, w * kzz, w * kxz, w * kxz])
            return f, sp.csr_matrix((vals, (rows, cols)), shape=(n, n))

        # nodes the probe reaches in this step join up front (from their positions now): one set update per step
        # instead of one per node ring
        rel, dist, nrm = geometry(U)
        inside = ~active & (dist < radius)
        active |= inside
        anchor[:, inside] = radius * nrm[:, inside]
        seen, iters = set(), 0
        for _ in range(max_sets):
            U, it = self.fem.newton(U, self.clamped, np.zeros(self.clamped.size), contact)
            iters += it
            rel, dist, nrm = geometry(U)
            fx, fz = forces(U)
            pulling = active & (fx * nrm[0] + fz * nrm[1] < 0)   # the probe pulls: adhesion, let go
            inside = ~active & (dist < radius - 1e-9 * max(depth, 1e-3))
            new = active & ~pulling | inside
            if (not pulling.any() and not inside.any()) or new.tobytes() in seen:  # settled, or cycling at a node
                break
            seen.add(new.tobytes())
            active = new
            anchor[:, inside] = radius * nrm[:, inside]  # the probe point a joining node meets
        return U, active, anchor, forces(U)[1], iters

    def press_circle(self, radius, depths, no_slip=False, first_step=0.05, min_step=1e-4, partial=False):
        """A rigid sphere (axisymmetric) or cylinder (plane strain) of `radius`, lowered from first touch at the
        origin to each of the increasing `depths`. Returns one Press per depth. The load steps between them adapt:
        up to `first_step` mm, halved when Newton fails, grown after
        easy steps. A depth Newton cannot reach even in steps of min_step raises RuntimeError, or with
        partial=True ends the list (deep presses of small spheres, depth > ~R: the gel wraps the sphere)."""
        ring = 2 * math.pi if self.axi else 1.0
        U = np.zeros(self.fem.n)
        active, anchor = np.zeros(self.X.size, bool), np.zeros((2, self.X.size))
        rate = np.zeros(self.fem.n)  # dU / d(depth) over the last step: the next step starts extrapolated
        done, step, out = 0.0, first_step, []
        for target in depths:
            if target <= done:
                raise ValueError(f"depths must increase: {target} after {done}")
            while done < target:
                nxt = min(target, done + step)
                try:
                    got = self._circle_step(radius, nxt, U + rate * (nxt - done), active, anchor, no_slip)
                except RuntimeError:
                    step /= 2
                    if step < min_step:
                        if partial:
                            return out
                        raise RuntimeError(f"no convergence at depth {nxt:.4f} mm even in steps of {min_step} mm")
                    continue
                rate = (got[0] - U) / (nxt - done)
                U, active, anchor, fz, iters = got
                done = nxt
                step = min(2 * step, first_step) if iters <= 8 else step
            gap = np.hypot(self.X + U[self.top_x], U[self.top_z] - (radius - target)) - radius
            out.append(self._result(U, target, -float(fz.sum()) * ring, active, iters, gap))
        return out

    def press_punch(self, radius, depths, no_slip=False):
        """A rigid flat punch of `radius` (half-width in plane strain) pressed to each depth: the surface nodes
        under it move down by the depth (and keep their x with no_slip). Returns one Press per depth."""
        under = np.abs(self.X) <= radius + 1e-12
        fixed_base = [self.clamped, self.top_z[under]] + ([self.top_x[under]] if no_slip else [])
        fixed, first = np.unique(np.concatenate(fixed_base), return_index=True)
        ring = 2 * math.pi if self.axi else 1.0
        U, out = np.zeros(self.fem.n), []
        for depth in depths:
            vals = np.concatenate([np.zeros(self.clamped.size), np.full(under.sum(), -depth)]
                                  + ([np.zeros(under.sum())] if no_slip else []))[first]
            U, iters = self.fem.newton(U, fixed, vals)
            _, R = self.fem.assemble(U)
            force = float(R[self.top_z[under]].sum()) * ring  # reaction the punch supplies, down positive
            out.append(self._result(U, depth, -force, under, iters))
        return out


def _contact_edge(xs, k, gap=None):
    """The contact's edge between node k (the last in contact) and node k + 1, at positions xs. Outside the edge of
    a smooth contact the gap opens as (x - a)^(3/2): g^(2/3) of the next two nodes, extrapolated linearly to zero,
    places it (R 4, h 2.5, strains 0.1-0.5: within 0.5 % of the radius from node spacings of 0.19 to 0.05 mm, where
    the two nodes' midpoint was up to 3 % off on the coarser mesh). Without a gap (a flat punch, whose edge is a
    node) or past the mesh: the midpoint."""
    n = len(xs)
    k1 = min(k + 1, n - 1)
    mid = float(xs[k] + xs[k1]) / 2
    if gap is None or k + 2 >= n or not 0 < gap[k1] < gap[k + 2]:
        return mid
    q1, q2 = gap[k1] ** (2 / 3), gap[k + 2] ** (2 / 3)
    a = xs[k1] - q1 * (xs[k + 2] - xs[k1]) / (q2 - q1)
    return float(np.clip(a, xs[k], xs[k1]))
