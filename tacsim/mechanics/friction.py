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
import math
from dataclasses import dataclass

import torch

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

    def precondition(self, rx, ry):
        """Approximate inverse of the window operator: the inverse of its 2x2 symbol per wave number (circulant
        preconditioner; exact for a window-filling contact up to the zero padding)."""
        wy, wx = rx.shape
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
        R = torch.fft.rfft2(torch.stack([rx, ry]), s=fshape)
        z = torch.fft.irfft2((minv * R[None]).sum(1), s=fshape)[:, :wy, :wx]
        return z[0], z[1]

    def __call__(self, qx, qy):
        wy, wx = qx.shape
        fshape, m = self._matrix((wy, wx))
        Q = torch.fft.rfft2(torch.stack([qx, qy]), s=fshape)
        u = torch.fft.irfft2((m * Q[None]).sum(1), s=fshape)[:, :wy, :wx]
        return u[0], u[1]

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


def _cg(op, bx, by, mask, x0, y0, tol, max_iter):
    """Preconditioned conjugate gradients for T_q q = b on the cells of `mask` (circulant preconditioner, see
    ShearOperator.precondition). x0, y0: the start (None: zero). Returns (qx, qy, iterations, converged)."""
    m = mask.float()
    if x0 is None:
        qx, qy = torch.zeros_like(bx), torch.zeros_like(bx)
        rx, ry = bx * m, by * m
    else:
        qx, qy = x0 * m, y0 * m
        ax, ay = op(qx, qy)
        rx, ry = (bx - ax) * m, (by - ay) * m
    zx, zy = op.precondition(rx, ry)
    zx, zy = zx * m, zy * m
    dx_, dy_ = zx.clone(), zy.clone()
    rz = float((rx * zx + ry * zy).double().sum())
    rr = float((rx * rx + ry * ry).double().sum())
    bb = float(((bx * bx + by * by) * m).double().sum())
    it = 0
    while it < max_iter and rr > tol * tol * max(bb, 1e-30) and rz > 0:
        it += 1
        ax, ay = op(dx_, dy_)
        ax, ay = ax * m, ay * m
        dad = float((dx_ * ax + dy_ * ay).double().sum())
        if dad <= 0:
            break
        alpha = rz / dad
        qx, qy = qx + alpha * dx_, qy + alpha * dy_
        rx, ry = rx - alpha * ax, ry - alpha * ay
        rr = float((rx * rx + ry * ry).double().sum())
        zx, zy = op.precondition(rx, ry)
        zx, zy = zx * m, zy * m
        rz_new = float((rx * zx + ry * zy).double().sum())
        beta = rz_new / rz
        dx_, dy_ = zx + beta * dx_, zy + beta * dy_
        rz = rz_new
    return qx, qy, it, rr <= tol * tol * max(bb, 1e-30)


def _project(qx, qy, bound, contact):
    mag = torch.sqrt(qx * qx + qy * qy)
    s = torch.where(mag > bound, bound / torch.clamp(mag, min=1e-30), torch.ones_like(mag)) * contact
    return qx * s, qy * s


def solve_tangential(op, p, bx, by, mu, tol=3e-4, cg_tol=1e-3, max_cg=200, max_iter=2000, q0=None):
    """Tangential traction for pressure p (window), target displacements b = (bx, by) (shift minus the in-plane
    displacement from p) and friction bound mu (math.inf: no slip).

    No slip: conjugate gradients on the contact cells. Coulomb: projected gradient on the friction disks with
    Barzilai-Borwein steps (spectral projected gradient; Barzilai & Borwein 1988, Birgin, Martinez & Raydan 2000),
    kept within [1/L, 1e4/L] (L: the operator's largest eigenvalue, from the kernel spectrum), from zero or q0.
    Measured against FISTA with restart (mini, 6 presses): shear force within 0.2%, stick ratio within 1.2%, with
    half the operator applications. A cell sticks where |q| < mu p."""
    contact = p > 0
    if not bool(contact.any()):
        z = torch.zeros_like(p)
        return Tangential(z, z.clone(), contact, 0, True)
    if not math.isfinite(mu):
        x0, y0 = (q0[0], q0[1]) if q0 is not None else (None, None)
        qx, qy, it, ok = _cg(op, bx, by, contact, x0, y0, cg_tol, max_cg)
        return Tangential(qx * contact, qy * contact, contact.clone(), it, ok)
    x0 = q0[0] * contact if q0 is not None else torch.zeros_like(p)
    y0 = q0[1] * contact if q0 is not None else torch.zeros_like(p)
    bound = mu * p
    L = op.norm(tuple(p.shape))
    qx, qy = _project(x0, y0, bound, contact)
    scale = max(float((bound * contact).double().sum()), 1e-30)
    converged = False
    ux, uy = op(qx, qy)
    gx, gy = (ux - bx) * contact, (uy - by) * contact
    step = 1.0 / L
    k = 0
    for k in range(1, max_iter + 1):
        nx_, ny_ = _project(qx - step * gx, qy - step * gy, bound, contact)
        sx, sy = nx_ - qx, ny_ - qy
        ux, uy = op(nx_, ny_)
        hx, hy = (ux - bx) * contact, (uy - by) * contact
        ss = float((sx * sx + sy * sy).double().sum())
        sy_ = float((sx * (hx - gx) + sy * (hy - gy)).double().sum())
        change = float(torch.sqrt(sx * sx + sy * sy).double().sum()) / scale
        qx, qy, gx, gy = nx_, ny_, hx, hy
        if change < tol:
            converged = True
            break
        # Barzilai-Borwein step, kept within [1/L, 1e4/L]
        step = min(max(ss / sy_ if sy_ > 0 else 1.0 / L, 1.0 / L), 1e4 / L)
    stick = contact & (torch.sqrt(qx * qx + qy * qy) < bound * (1.0 - 1e-3))
    return Tangential(qx, qy, stick, k, converged)


def solve_interface(solver, h0, sol, force, depth, shift, interface, tol=1e-3, max_couple=8):
    """Tangential traction and, for a no-slip or Coulomb interface, the normal contact re-solved with the normal
    displacement the traction causes (alternating until the pressure changes by < tol, L1-relative).

    shift: (sx, sy) probe displacement (mm) on the window, floats or tensors (a twist gives a field).
    frictionless: the normal load slides freely (no traction from it, no coupling); a nonzero shift is then
    applied under full stick (the probe grips after loading). Returns (ContactSolution, Tangential)."""
    op = ShearOperator(solver.conv)
    i0, i1, j0, j1 = sol.window
    coupled = interface.kind != "frictionless"
    bound = interface.bound if coupled else math.inf
    p = sol.pressure
    sx = torch.as_tensor(shift[0], dtype=p.dtype, device=p.device).expand_as(p)
    sy = torch.as_tensor(shift[1], dtype=p.dtype, device=p.device).expand_as(p)

    def tangential(p, prev):
        q0 = (prev.qx, prev.qy) if prev is not None else None
        if coupled:
            tx, ty = op.pressure_in_plane(p)
            return solve_tangential(op, p, sx - tx, sy - ty, bound, q0=q0)
        return solve_tangential(op, p, sx, sy, bound, q0=q0)

    tang = tangential(p, None)
    if not coupled:
        return sol, tang
    base = h0[i0:i1, j0:j1]
    normal_its, tang_its, ok = sol.iterations, tang.iterations, sol.converged and tang.converged
    for _ in range(max_couple):
        h0c = h0.clone()
        h0c[i0:i1, j0:j1] = base + op.normal_from_shear(tang.qx, tang.qy)
        new = solver._solve_window(h0c, sol.window, force, depth, sol.approach, p0=sol.pressure)
        change = float((new.pressure - sol.pressure).abs().double().sum()) / max(float(sol.pressure.double().sum()), 1e-30)
        sol = new
        tang = tangential(sol.pressure, tang)
        normal_its += sol.iterations
        tang_its += tang.iterations
        if change < tol:
            break
    else:
        ok = False  # the normal-tangential alternation did not settle
    sol = dataclasses.replace(sol, iterations=normal_its, converged=ok and sol.converged)
    return sol, dataclasses.replace(tang, iterations=tang_its, converged=tang.converged)
