"""Tangential contact: the interface between probe and gel (frictionless / no-slip / Coulomb with partial slip).

Unknowns on the contact window: the tangential traction q = (qx, qy) the probe exerts on the gel. The gel
surface moves by u_t = T_p * p + T_q * q (layer kernels: in-plane from pressure "x", "y"; from shear traction
"xx", "xy", "yy") and its normal displacement gains Z_q * q ("zx", "zy"). The probe is shifted tangentially by
`shift` (mm). Relative slip w = shift - u_t. Conditions (Coulomb, |q| <= mu p):
    stick  (|q| < mu p):  w = 0
    slip   (|q| = mu p):  q parallel to w (the probe drags the gel along its relative motion)
Solved as the convex problem  min 1/2 q.T_q q - q.b  over |q_i| <= mu p_i  (b = shift - T_p p), whose optimality
conditions are exactly these (see solve_tangential). One-step (monotonic, proportional) loading: the
Cattaneo-Mindlin path. No-slip is mu = inf (stick everywhere).
"""
import dataclasses
import functools
import math
from dataclasses import dataclass

import torch

from tacsim.mechanics.contact import round_window

INTERFACES = ("frictionless", "no_slip", "coulomb")


@dataclass(frozen=True)
class Interface:
    kind: str = "frictionless"   # one of INTERFACES
    mu: float = math.inf         # Coulomb friction coefficient (coulomb only)

    @property
    def bound(self):
        return self.mu if self.kind == "coulomb" else math.inf


@dataclass
class Tangential:
    qx: torch.Tensor     # MPa on the window
    qy: torch.Tensor
    stick: torch.Tensor  # bool: contact cells in stick
    iterations: int      # CG iterations in all
    converged: bool


class ShearOperator:
    """Window convolutions with the tangential kernels (one forward FFT per traction component)."""

    def __init__(self, conv):
        self.conv = conv
        self._norms = {}

    def norm(self, shape):
        """Largest eigenvalue of the window operator, bounded by that of its circulant (zero-padded FFT) embedding:
        the max over wave numbers of the 2x2 symbol's largest eigenvalue."""
        if shape not in self._norms:
            _, spec = self.conv._spec(tuple(shape), tuple(shape), ("xx", "xy", "yy"))
            a, b, c = spec["xx"].abs(), spec["xy"].abs(), spec["yy"].abs()
            self._norms[shape] = float((0.5 * (a + c) + torch.sqrt(0.25 * (a - c) ** 2 + b * b)).max())
        return self._norms[shape]

    def _matrix(self, shape):
        """The 2x2 spectral matrix [[xx, xy], [xy, yy]] of the window (one batched FFT pair per application)."""
        key = ("m", shape)
        if key not in self._norms:
            fshape, spec = self.conv._spec(shape, shape, ("xx", "xy", "yy"))
            m = torch.stack([torch.stack([spec["xx"], spec["xy"]]), torch.stack([spec["xy"], spec["yy"]])])
            self._norms[key] = (fshape, m)
        return self._norms[key]

    def precondition(self, r):
        """Approximate inverse of the window operator on r [2, wy, wx]: the inverse of its 2x2 symbol per wave
        number (circulant preconditioner; exact for a window-filling contact up to the zero padding)."""
        wy, wx = r.shape[1:]
        key = ("inv", (wy, wx))
        if key not in self._norms:
            fshape, m = self._matrix((wy, wx))
            # the truncated kernel's symbol may dip below zero at some wave numbers (a half-space's 1/r tail):
            # keep the preconditioner symmetric positive definite
            a, b, c = m[0, 0].real, m[0, 1].real, m[1, 1].real
            floor = 1e-3 * float(torch.maximum(a.abs().max(), c.abs().max()))
            a, c = torch.clamp(a, min=floor), torch.clamp(c, min=floor)
            lim = 0.99 * torch.sqrt(a * c)
            b = torch.maximum(torch.minimum(b, lim), -lim)
            det = a * c - b * b
            self._norms[key] = (fshape, torch.stack([torch.stack([c, -b]), torch.stack([-b, a])]) / det)
        fshape, minv = self._norms[key]
        R = torch.fft.rfft2(r, s=fshape)
        return torch.fft.irfft2((minv * R[None]).sum(1), s=fshape)[:, :wy, :wx]

    def __call__(self, q):
        """In-plane displacement [2, wy, wx] of the traction q [2, wy, wx] (x, y components) on its window."""
        wy, wx = q.shape[1:]
        fshape, m = self._matrix((wy, wx))
        Q = torch.fft.rfft2(q, s=fshape)
        return torch.fft.irfft2((m * Q[None]).sum(1), s=fshape)[:, :wy, :wx]

    def pressure_in_plane(self, p):
        shape, spec = self.conv._spec(tuple(p.shape), tuple(p.shape), ("x", "y"))
        P = torch.fft.rfft2(p, s=shape)
        wy, wx = p.shape
        return (torch.fft.irfft2(P * spec["x"], s=shape)[:wy, :wx],
                torch.fft.irfft2(P * spec["y"], s=shape)[:wy, :wx])

    def normal_from_shear(self, qx, qy):
        shape, spec = self.conv._spec(tuple(qx.shape), tuple(qx.shape), ("zx", "zy"))
        Q = torch.fft.rfft2(qx, s=shape) * spec["zx"] + torch.fft.rfft2(qy, s=shape) * spec["zy"]
        return torch.fft.irfft2(Q, s=shape)[: qx.shape[0], : qx.shape[1]]


@functools.lru_cache(maxsize=16)
def shear_operator(conv):
    """One ShearOperator per convolver (per gel and grid spacing): its spectral matrices and bounds are kept."""
    return ShearOperator(conv)


def _support(p, multiple=8):
    """Rows and columns (r0, r1, c0, c1) of the window that hold the contact (p > 0), rounded to `multiple` cells
    (bounds the cached FFT kernels). The tangential unknowns live on the contact cells only, so the tangential
    problem is solved on this box: the same linear convolutions, on smaller FFTs."""
    rows = torch.nonzero((p > 0).any(1)).flatten()
    cols = torch.nonzero((p > 0).any(0)).flatten()
    if rows.numel() == 0:
        return 0, p.shape[0], 0, p.shape[1]
    return (round_window(int(rows[0]), int(rows[-1]) + 1, p.shape[0], multiple)
            + round_window(int(cols[0]), int(cols[-1]) + 1, p.shape[1], multiple))


def _dots(*pairs):
    """sum(a * b) for each pair, accumulated in float64, in one pass."""
    return torch.stack([(x * y).sum(0) for x, y in pairs]).double().sum((1, 2)).tolist()


def _cg(op, b, m, q0, tol, max_iter):
    """Preconditioned conjugate gradients for T_q q = b ([2, wy, wx]) on the cells where m (float mask) is 1
    (circulant preconditioner, see ShearOperator.precondition), from q0 (None: zero).
    Returns (q, iterations, converged)."""
    if q0 is None:
        q = torch.zeros_like(b)
        r = b * m
    else:
        q = q0 * m
        r = (b - op(q)) * m
    z = op.precondition(r) * m
    d = z.clone()
    rz, rr, bb = _dots((r, z), (r, r), (b * m, b))
    goal = tol * tol * max(bb, 1e-30)
    it = 0
    while it < max_iter and rr > goal and rz > 0:
        it += 1
        a = op(d) * m
        (dad,) = _dots((d, a))
        if dad <= 0:
            break
        alpha = rz / dad
        q = q + alpha * d
        r = r - alpha * a
        z = op.precondition(r) * m
        rz_new, rr = _dots((r, z), (r, r))
        d = z + (rz_new / rz) * d
        rz = rz_new
    return q, it, rr <= goal


def _project(q, bound, contact):
    """q [2, wy, wx] onto the friction disks |q| <= bound, zero off the contact."""
    mag = torch.sqrt((q * q).sum(0))
    return q * (torch.clamp(bound / torch.clamp(mag, min=1e-30), max=1.0) * contact)


def solve_tangential(op, p, b, mu, tol=3e-4, cg_tol=1e-3, max_cg=200, max_iter=2000, q0=None):
    """Tangential traction q [2, wy, wx] for pressure p (window), target displacements b [2, wy, wx] (shift
    minus the in-plane displacement from p) and friction bound mu (math.inf: no slip).

    No slip: conjugate gradients on the contact cells. Coulomb: projected gradient on the friction disks with
    Barzilai-Borwein steps (spectral projected gradient; Barzilai & Borwein 1988, Birgin, Martinez & Raydan 2000),
    kept within [1/L, 1e4/L] (L: the operator's largest eigenvalue, from the kernel spectrum), from zero or q0,
    until a step moves q by < tol (L1, relative to the bound's total). Measured against FISTA with restart (mini,
    6 presses): shear force within 0.2%, stick ratio within 1.2%, with half the operator applications. A cell
    sticks where |q| < mu p."""
    contact = p > 0
    if not bool(contact.any()):
        z = torch.zeros_like(p)
        return Tangential(z, z.clone(), contact, 0, True)
    m = contact.to(p.dtype)
    if not math.isfinite(mu):
        q, it, ok = _cg(op, b, m, q0, cg_tol, max_cg)
        q = q * m
        return Tangential(q[0], q[1], contact.clone(), it, ok)
    bound = mu * p
    L = op.norm(tuple(p.shape))
    q = _project(q0 if q0 is not None else torch.zeros_like(b), bound, m)
    scale = max(float(bound.double().sum()), 1e-30)
    converged = False
    g = (op(q) - b) * m
    step = 1.0 / L
    k = 0
    for k in range(1, max_iter + 1):
        new = _project(q - step * g, bound, m)
        h = (op(new) - b) * m
        s, y = new - q, h - g
        s2 = (s * s).sum(0)
        ss, sy, step_l1 = torch.stack([s2, (s * y).sum(0), torch.sqrt(s2)]).double().sum((1, 2)).tolist()
        change = step_l1 / scale
        q, g = new, h
        if change < tol:
            converged = True
            break
        # Barzilai-Borwein step, kept within [1/L, 1e4/L]
        step = min(max(ss / sy if sy > 0 else 1.0 / L, 1.0 / L), 1e4 / L)
    stick = contact & (torch.sqrt((q * q).sum(0)) < bound * (1.0 - 1e-3))
    return Tangential(q[0], q[1], stick, k, converged)


def _l1_change(new, old):
    """sum |new - old| / sum |old| (0 where old is all zero)."""
    den = float(old.abs().double().sum())
    return float((new - old).abs().double().sum()) / den if den > 0 else 0.0


def solve_interface(solver, h0, sol, force, depth, shift, interface, tol=1e-3, max_couple=8):
    """Tangential traction and, for a no-slip or Coulomb interface, the normal contact re-solved with the normal
    displacement the traction causes, alternating until the pressure changes by < tol (L1-relative) or the next
    re-solve would change it by less (estimated from how much the traction still moves).

    shift: (sx, sy) probe displacement (mm) on the window, floats or tensors (a twist gives a field).
    frictionless: the normal load slides freely (no traction from it, no coupling); a nonzero shift is then
    applied under full stick (the probe grips after loading). Returns (ContactSolution, Tangential)."""
    op = shear_operator(solver.conv)
    i0, i1, j0, j1 = sol.window
    coupled = interface.kind != "frictionless"
    bound = interface.bound if coupled else math.inf
    p = sol.pressure
    sx = torch.as_tensor(shift[0], dtype=p.dtype, device=p.device).expand_as(p)
    sy = torch.as_tensor(shift[1], dtype=p.dtype, device=p.device).expand_as(p)

    def tangential(p, prev):
        """The tangential solve on the contact's box, returned on the window."""
        r0, r1, c0, c1 = _support(p)
        box = (slice(r0, r1), slice(c0, c1))
        pb, b = p[box], torch.stack([sx[box], sy[box]])
        if coupled:
            b = b - torch.stack(op.pressure_in_plane(pb))
        q0 = torch.stack([prev.qx[box], prev.qy[box]]) if prev is not None else None
        t = solve_tangential(op, pb, b, bound, q0=q0)
        out = []
        for a in (t.qx, t.qy, t.stick):
            f = torch.zeros_like(p, dtype=a.dtype)
            f[box] = a
            out.append(f)
        return dataclasses.replace(t, qx=out[0], qy=out[1], stick=out[2])

    tang = tangential(p, None)
    if not coupled:
        return sol, tang
    base = h0[i0:i1, j0:j1]
    normal_its, tang_its, ok = sol.iterations, tang.iterations, sol.converged and tang.converged
    dq_prev = 1.0  # the first re-solve responds to all of q (q - 0, relative size 1)
    for _ in range(max_couple):
        h0c = h0.clone()
        h0c[i0:i1, j0:j1] = base + op.normal_from_shear(tang.qx, tang.qy)
        new = solver._solve_window(h0c, sol.window, force, depth, sol.approach, p0=sol.pressure)
        change = _l1_change(new.pressure, sol.pressure)
        sol = new
        new_tang = tangential(sol.pressure, tang)
        normal_its += sol.iterations
        tang_its += new_tang.iterations
        # the next re-solve responds to the change of q alone (the alternation is linear in q up to the slip
        # zone's shift): it would move the pressure by about change * dq / dq_prev. The changes shrink
        # geometrically, so the rest of the alternation adds up to about that; asking for tol / 3 keeps a thin,
        # nearly incompressible gel's depth-controlled no-slip force within 0.04% of a fully converged one
        # (tests/test_friction.py), as close as stopping on change < tol one re-solve later
        dq = _l1_change(torch.stack([new_tang.qx, new_tang.qy]), torch.stack([tang.qx, tang.qy]))
        tang = new_tang
        if change < tol or change * dq / max(dq_prev, 1e-30) < tol / 3:
            break
        dq_prev = dq
    else:
        ok = False  # the normal-tangential alternation did not settle
    sol = dataclasses.replace(sol, iterations=normal_its, converged=ok and sol.converged)
    return sol, dataclasses.replace(tang, iterations=tang_its, converged=tang.converged)
