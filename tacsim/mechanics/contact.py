"""Frictionless normal contact of a rigid probe on an elastic layer: FFT-accelerated conjugate gradients
(Polonsky & Keer 1999) with the bonded-layer influence kernel (tacsim.mechanics.layer_kernel).

Unknown: the contact pressure p >= 0 on a window of the gel's surface grid. Gap g = h0 - delta + u(p) >= 0,
p g = 0 (no interpenetration, no adhesion). Load control enforces sum(p) dA = F in every iteration and
returns the rigid approach delta; depth control prescribes delta. FFTs run in torch (CPU now, cuFFT on a GPU),
the pointwise work and reductions in Taichi kernels (tacsim.mechanics.contact_kernels) on the same tensors.
"""
import math
from dataclasses import dataclass

import numpy as np
import torch

from tacsim.mechanics import layer_kernel
from tacsim.mechanics.large_strain import stiffening
from tacsim.runtime import device, ti_cpu_threads, ti_init

NO_PROBE = 1.0e3  # gap value standing for "no probe above this cell" (mm); far beyond any reachable depth
# CG kernels as one serial task (contact_kernels) on a CPU: always with one Taichi thread, with several up to this
# many window cells (2 threads on the 2-core VM: serial 0.2 / 1.1 ms per iteration against parallel 0.7 / 1.7 ms on
# 80x80 / 240x320 windows; larger windows on more cores were not measured)
SERIAL_MAX_CELLS = 2 * 240 * 320


@dataclass(frozen=True)
class Layer:
    """Linear-elastic gel layer bonded to a rigid backing."""
    E: float        # Young's modulus, MPa
    nu: float       # Poisson's ratio
    h: float        # thickness, mm (>= layer_kernel.THICK_LAYER_MM: half-space)

    @property
    def estar(self):
        return self.E / (1.0 - self.nu ** 2)

    @property
    def winkler_k(self):
        """Stiffness per area (MPa/mm) of the thin-layer (constrained compression) limit: the stiffest response."""
        return self.E * (1.0 - self.nu) / (min(self.h, 50.0) * (1.0 + self.nu) * (1.0 - 2.0 * self.nu))


@dataclass
class ContactSolution:
    pressure: torch.Tensor      # [wy, wx] MPa on the window
    window: tuple               # (i0, i1, j0, j1) rows/cols of the grid
    approach: float             # rigid approach delta (mm) from first touch
    force: float                # N
    iterations: int
    converged: bool
    # the large-strain factor on the pressure at this depth and contact (tacsim.mechanics.large_strain): the
    # pressure and force here are the linear model's, whose displacements they give; a press reports them times it
    stiffening: float = 1.0


class Convolver:
    """Linear convolution of a window's pressure with the layer kernels via zero-padded FFTs (spectra cached)."""

    def __init__(self, dx, layer):
        self.dx = dx
        self.layer = layer
        self.dev = device()

    def _spec(self, src, dst, which):
        return layer_kernel.spectra(src, dst, self.dx, self.layer.E, self.layer.nu, self.layer.h,
                                    str(self.dev), which)

    def same(self, p):
        """u on the window itself (normal component)."""
        shape, spec = self._spec(tuple(p.shape), tuple(p.shape), ("n",))
        P = torch.fft.rfft2(p, s=shape)
        return torch.fft.irfft2(P * spec["n"], s=shape)[: p.shape[0], : p.shape[1]]

    def expand(self, p, dst_shape, which=("n", "x", "y")):
        """Displacements on a destination window centred on the source window (one forward FFT shared)."""
        shape, spec = self._spec(tuple(p.shape), tuple(dst_shape), which)
        P = torch.fft.rfft2(p, s=shape)
        return {k: torch.fft.irfft2(P * spec[k], s=shape)[: dst_shape[0], : dst_shape[1]] for k in which}


def round_window(i0, i1, n, multiple=16):
    """Grow [i0, i1) to a multiple of `multiple` cells (bounds the number of cached FFT kernels), clipped to [0, n)."""
    size = min(n, int(math.ceil((i1 - i0) / multiple) * multiple))
    c = (i0 + i1) // 2
    lo = max(0, min(c - size // 2, n - size))
    return lo, lo + size


def _window_for(h0, reach, pad=3):
    """Bounding box of cells whose gap is below `reach`, dilated by `pad` cells and rounded."""
    mask = h0 < reach
    rows = torch.nonzero(mask.any(1)).flatten()
    cols = torch.nonzero(mask.any(0)).flatten()
    if rows.numel() == 0:
        return None
    ny, nx = h0.shape
    i0, i1 = max(0, int(rows[0]) - pad), min(ny, int(rows[-1]) + 1 + pad)
    j0, j1 = max(0, int(cols[0]) - pad), min(nx, int(cols[-1]) + 1 + pad)
    return round_window(i0, i1, ny) + round_window(j0, j1, nx)


def winkler_approach(h0, force, dA, k):
    """Approach delta at which a Winkler foundation of stiffness k (MPa/mm) carries `force`: sum k (delta - h0)+ dA = F."""
    flat = h0.flatten()
    cap = 0.5 * NO_PROBE
    for c in (0.5, 2.0, 8.0):  # sort only the low cells: the contact set is far below the far-away ones
        low = flat[flat < c]
        if low.numel() and float(k * dA * (c - low.double()).sum()) >= force:
            cap = c
            break
    v = torch.sort(flat[flat < cap]).values.double().cpu().numpy()
    if v.size == 0:
        return 0.0
    csum = np.cumsum(v)
    n = np.arange(1, v.size + 1)
    # with the n lowest cells in contact: F = k dA (n delta - csum[n-1]) -> delta_n; valid if v[n-1] <= delta_n <= v[n]
    delta = (force / (k * dA) + csum) / n
    nxt = np.append(v[1:], np.inf)
    ok = np.nonzero((delta >= v) & (delta <= nxt))[0]
    return float(delta[ok[0]] if ok.size else delta[-1])


class ContactSolver:
    """Polonsky-Keer CG on a window around the probe; `solve(h0, force=...)` or `solve(h0, depth=...)`."""

    def __init__(self, dx, layer, tol=1e-4, max_iter=400, large_strain=True):
        ti_init()
        from tacsim.mechanics import contact_kernels as ck

        self.ck = ck
        self.dx = float(dx)
        self.layer = layer
        self.tol = tol
        self.max_iter = max_iter
        self.large_strain = large_strain
        self.conv = Convolver(self.dx, layer)
        self.dev = device()

    def solve(self, h0, force=None, depth=None, p0=None):
        """h0: [ny, nx] float32 gap geometry (probe underside minus gel surface, min 0, NO_PROBE where absent).
        Exactly one of force (N) / depth (mm, approach from first touch). p0: a pressure guess on the whole grid
        (e.g. the previous frame of a press sequence, scaled to this force) to start the CG from: the same
        solution within the tolerance in ~40 % fewer iterations (measured on gantry approach frames)."""
        if (force is None) == (depth is None):
            raise ValueError("give exactly one of force, depth")
        start, reach = self.start(h0, force, depth)
        for _attempt in range(6):
            win = _window_for(h0, reach)
            if win is None:
                return None
            i0, i1, j0, j1 = win
            sol = self._solve_window(h0, win, force, depth, start,
                                     None if p0 is None else p0[i0:i1, j0:j1].contiguous())
            delta = sol.approach
            # contact must not touch a window edge that is not the grid edge, nor exist outside the window
            if not self._needs_bigger(h0, sol, delta):
                return sol
            reach = max(reach * 1.5, 1.3 * delta + 2 * self.dx)
        return sol

    def start(self, h0, force=None, depth=None):
        """(start approach, reach) of a solve: the CG starts with the cells below the start approach in contact, and
        its first window holds the cells whose gap is below the reach (`_window_for`)."""
        if force is not None:
            # the start's approach; every cell below it lies inside any window searched, so it is final
            start = winkler_approach(h0, force, self.dx * self.dx, self.layer.winkler_k)
            # a softer layer penetrates deeper than the constrained-compression estimate: look further
            return start, 3.0 * start + 2 * self.dx
        return depth, 1.5 * depth + 2 * self.dx

    def stiffening(self, approach, area_mm2):
        """The large-strain factor of a contact at `approach` with `area_mm2` (1 without the correction)."""
        if not self.large_strain:
            return 1.0
        return stiffening(approach, area_mm2, self.layer.h, self.layer.nu)

    def _needs_bigger(self, h0, sol, delta):
        i0, i1, j0, j1 = sol.window
        ny, nx = h0.shape
        c = sol.pressure > 0
        edge = (c[0].any() and i0 > 0) or (c[-1].any() and i1 < ny) or \
               (c[:, 0].any() and j0 > 0) or (c[:, -1].any() and j1 < nx)
        if edge:
            return True
        outside = (h0 < delta).clone()
        outside[i0:i1, j0:j1] = False
        return bool(outside.any())

    def _solve_window(self, h0_full, win, force, depth, start, p0=None):
        """CG on one window, started from a uniform pressure over the cells below the `start` approach (or from
        the pressure p0 on the window: a re-solve after a small change of the gap, e.g. by the shear traction)."""
        ck = self.ck
        i0, i1, j0, j1 = win
        h0 = h0_full[i0:i1, j0:j1].contiguous()
        wy, wx = h0.shape
        dA = self.dx * self.dx
        f32 = dict(dtype=torch.float32, device=self.dev)
        inside = h0 < max(start, 1e-6)
        if not bool(inside.any()):
            inside = h0 <= h0.min()
        p = torch.where(inside, torch.full_like(h0, 1.0), torch.zeros_like(h0))
        if force is not None:
            p *= force / (dA * float(p.sum()))
        else:
            p *= self.layer.estar * max(depth, 1e-6) / (wx * self.dx)
        if p0 is not None and bool((p0 > 0).any()):
            p = p0.clone()
        S = torch.zeros((ck.N_PLANES, wy, wx), **f32)
        S[ck.H0] = h0
        S[ck.P] = p
        A = torch.zeros((wy + 1, ck.N_SCALARS), dtype=torch.float64, device=self.dev)
        sc = A[wy]
        sc[ck.MODE] = ck.MODE_LOAD if force is not None else ck.MODE_DEPTH
        sc[ck.LOAD] = force if force is not None else 0.0
        sc[ck.DEPTH] = depth if depth is not None else 0.0
        sc[ck.AREA] = dA
        threads = ti_cpu_threads()
        serial = threads is not None and (threads == 1 or wy * wx <= SERIAL_MAX_CELLS)
        converged = False
        it = 0
        for it in range(1, self.max_iter + 1):
            S[ck.U] = self.conv.same(S[ck.P])
            ck.gap_and_direction(S, A, serial)
            if force is not None and self.large_strain:
                # force control with the large-strain factor: the linear pressure carries force / s(depth, area),
                # s at the current estimate (it settles with the pressure: no extra solve)
                sc[ck.LOAD] = force / self.stiffening(float(sc[ck.SHIFT]), float(sc[ck.NCONT]) * dA)
            S[ck.R] = self.conv.same(S[ck.T])
            ck.step_and_project(S, A, serial)
            # from the uniform start the first step's change says nothing; from p0 it is a step off a solution
            if float(sc[ck.EPS]) < self.tol and (it > 1 or p0 is not None):
                converged = True
                break
        p = S[ck.P].clone()
        # the approach: mean (u + h0) over the final contact set
        u = self.conv.same(p)
        c = p > 0
        approach = float((u + h0)[c].double().mean()) if bool(c.any()) else 0.0
        if depth is not None:
            approach = float(depth)
        linear_force = float(p.double().sum()) * dA
        # force control: the factor the load was held with (the force is then the target exactly)
        stiff = force / linear_force if force is not None and self.large_strain and linear_force > 0 else \
            self.stiffening(approach, float(c.sum()) * dA)
        return ContactSolution(p, win, approach, linear_force, it, converged, stiff)
