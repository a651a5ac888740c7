"""One press of a rigid probe into a sensor's gel: contact solve, then the surface displacement fields."""
import math
from dataclasses import dataclass

import torch

from tacsim.mechanics.contact import NO_PROBE, ContactSolver, Layer
from tacsim.errors import UserError
from tacsim.limits import check_press_args, check_result

@dataclass
class PressResult:
    pressure: torch.Tensor      # MPa, [ny, nx]
    uz: torch.Tensor            # mm, normal displacement into the gel
    ux: torch.Tensor            # mm, in-plane surface displacement (x)
    uy: torch.Tensor            # mm, in-plane surface displacement (y)
    contact: torch.Tensor       # bool
    surface_z: torch.Tensor     # deformed surface height (mm), undeformed surface_z - uz
    probe_z: torch.Tensor       # probe underside at its final pose
    force_N: float
    depth_mm: float
    contact_area_mm2: float
    max_pressure_kPa: float
    probe_offset_mm: float
    iterations: int = 0
    converged: bool = True

    def summary(self):
        return {k: getattr(self, k) for k in ("force_N", "depth_mm", "contact_area_mm2", "max_pressure_kPa",
                                               "probe_offset_mm", "iterations", "converged")}


_solvers = {}
DEFAULT_TOL = 1e-3  # relative pressure change per CG iteration; the depth moved < 0.1 um beyond this (Hertz, dimples)


def layer_of(sensor):
    gel = sensor.gel
    return Layer(float(gel.E_MPa), float(gel.nu), float(gel.thickness_mm))


def solve_stride(sensor):
    """Contact solve on stride x stride blocks of the sensor grid (spec mechanics.solve_stride; 1 without a spec)."""
    spec = getattr(sensor, "spec", None) or {}
    return int(spec.get("mechanics", {}).get("solve_stride", 1))


def solver_for(sensor, tol=DEFAULT_TOL, stride=1):
    """One ContactSolver (and its cached FFT kernels) per gel and solve grid spacing."""
    layer = layer_of(sensor)
    dx = float(sensor.grid.dx_mm) * stride
    key = (dx, layer, tol)
    if key not in _solvers:
        _solvers[key] = ContactSolver(dx, layer, tol=tol)
    return _solvers[key]


BLOCK_GAP_CAP_MM = 10.0  # gaps are capped before block averaging so "no probe" does not swamp a partly covered block


def block_mean(a, stride):
    """Mean over stride x stride blocks: the gap at the block centre, consistent with interpolating the fields
    back bilinearly (a block minimum would sit the probe too high by ~slope x dx and lose the contact)."""
    if stride == 1:
        return a
    ny, nx = a.shape
    py, px = (-ny) % stride, (-nx) % stride
    a = torch.nn.functional.pad(a.clamp(max=BLOCK_GAP_CAP_MM)[None, None], (0, px, 0, py), value=BLOCK_GAP_CAP_MM)
    m = torch.nn.functional.avg_pool2d(a, stride)[0, 0]
    return torch.where(m >= BLOCK_GAP_CAP_MM, torch.full_like(m, NO_PROBE), m).contiguous()


def upsample(a, stride, shape):
    """Bilinear from block centres back to the cells (align_corners=False puts block centres right)."""
    if stride == 1:
        return a
    up = torch.nn.functional.interpolate(a[None, None], scale_factor=stride, mode="bilinear", align_corners=False)
    return up[0, 0, : shape[0], : shape[1]].contiguous()


def _no_contact(grid, probe_z, offset):
    z = torch.zeros_like(grid.surface_z)
    return PressResult(z, z.clone(), z.clone(), z.clone(), torch.zeros_like(z, dtype=torch.bool),
                       grid.surface_z.clone(), probe_z - offset, 0.0, 0.0, 0.0, 0.0, offset)


def press(sensor, probe_z, force=None, depth=None, shear=(0.0, 0.0), tol=DEFAULT_TOL, stride=None):
    """Press `probe_z` (underside height field on sensor.grid) into the gel, force- or depth-controlled.

    force: target normal force (N); depth: rigid approach from first touch (mm). shear: a tangential probe
    displacement (mm) applied after loading, under full stick in the contact area.
    stride: solve the contact on stride x stride blocks (default: the spec's mechanics.solve_stride), ~4x
    faster per block size step. Blocks take the mean gap over them; the displacements are interpolated back
    to the grid and the gel then follows the probe's fine shape wherever it is in contact, so textures finer
    than a block still print into the image (their effect on the force-depth relation is averaged: a few %
    in depth for textures of ~2 blocks).
    """
    if (force is None) == (depth is None):
        raise UserError("press: give exactly one of force (N) or depth (mm)")
    check_press_args(sensor, force, depth, shear)  # finite numbers; a prescribed depth inside the gel
    target = force if force is not None else depth
    if not (math.isfinite(target) and target >= 0):
        raise UserError(f"press: {'force' if force is not None else 'depth'} must be a finite number >= 0, got {target}")
    grid = sensor.grid
    probe_z = probe_z.to(grid.surface_z.device, torch.float32)
    if tuple(probe_z.shape) != (grid.ny, grid.nx):
        raise UserError(f"press: probe height field has shape {tuple(probe_z.shape)}, the sensor grid is {(grid.ny, grid.nx)}")
    gap = torch.where(grid.gel_mask, probe_z - grid.surface_z, torch.full_like(probe_z, math.inf))
    first = float(gap.min())
    if not math.isfinite(first):
        return _no_contact(grid, probe_z, 0.0)  # the probe is nowhere above the gel
    if target == 0:
        return _no_contact(grid, probe_z, first)
    h0 = (gap - first).clamp(max=NO_PROBE).contiguous()
    stride = solve_stride(sensor) if stride is None else int(stride)
    solver = solver_for(sensor, tol, stride)
    hc = block_mean(h0, stride)
    sol = solver.solve(hc, force=force, depth=depth)
    coarse_shape = hc.shape
    uz, ux, uy = (upsample(f, stride, h0.shape) for f in _fields(solver, sol, coarse_shape, shear))
    pc = torch.zeros(coarse_shape, dtype=torch.float32, device=h0.device)
    i0, i1, j0, j1 = sol.window
    pc[i0:i1, j0:j1] = sol.pressure
    offset = first + sol.approach
    final_probe = probe_z - offset
    if stride == 1:
        p = pc
    else:
        # the gel cannot be above the probe: where the interpolated surface would cut into it, it takes the
        # probe's fine shape; the block pressures are spread over those cells, keeping the total force
        surf = torch.minimum(grid.surface_z - uz, final_probe)
        uz = torch.where(grid.gel_mask, grid.surface_z - surf, uz)
        touching = grid.gel_mask & (final_probe <= surf + 1e-4)
        p = pc.repeat_interleave(stride, 0).repeat_interleave(stride, 1)[: h0.shape[0], : h0.shape[1]] * touching
        total = float(p.double().sum())
        if total > 0:
            p = p * (sol.force / (total * grid.dx_mm ** 2))
    dA = grid.dx_mm ** 2
    contact = p > 0
    return check_result(sensor, PressResult(
        pressure=p, uz=uz, ux=ux, uy=uy, contact=contact, surface_z=grid.surface_z - uz,
        probe_z=final_probe, force_N=sol.force, depth_mm=sol.approach,
        contact_area_mm2=float(contact.sum()) * dA, max_pressure_kPa=float(p.max()) * 1e3,
        probe_offset_mm=offset, iterations=sol.iterations, converged=sol.converged), force)


def _fields(solver, sol, shape, shear):
    """uz, ux, uy on the whole solve grid (`shape`) from the window's pressure: one zero-padded FFT convolution
    over the grid (its kernel spectrum is cached per sensor), so the fields have no cut-off anywhere."""
    i0, i1, j0, j1 = sol.window
    p = torch.zeros(shape, dtype=torch.float32, device=sol.pressure.device)
    p[i0:i1, j0:j1] = sol.pressure
    f = solver.conv.expand(p, shape)
    sx, sy = float(shear[0]), float(shear[1])
    if sx or sy:
        unit = _stick_unit_field(solver, sol, shape)
        f["x"] = f["x"] + sx * unit
        f["y"] = f["y"] + sy * unit
    return [f[k].contiguous() for k in ("n", "x", "y")]


def _stick_unit_field(solver, sol, shape, iters=60, tol=1e-5):
    """In-plane displacement field for a unit tangential probe shift under full stick.

    Tangential traction q on the contact set such that the surface there moves with the probe (u_t = 1).
    Kernel: the layer's normal kernel scaled by the ratio of the half-space Cerruti response, averaged over
    direction, to the Boussinesq response, (2 - nu) / (2 (1 - nu)) — an isotropic approximation.
    """
    nu = solver.layer.nu
    ratio = (2.0 - nu) / (2.0 * (1.0 - nu))
    cm = (sol.pressure > 0).float()

    def apply(q):
        return solver.conv.same(q) * ratio * cm

    b = cm.clone()
    q = torch.zeros_like(b)
    r = b.clone()
    d = r.clone()
    rr = float((r * r).sum())
    for _ in range(iters):
        Ad = apply(d)
        alpha = rr / max(float((d * Ad).sum()), 1e-30)
        q = q + alpha * d
        r = r - alpha * Ad
        rr_new = float((r * r).sum())
        if rr_new < tol * tol * float(cm.sum()):
            break
        d = r + (rr_new / rr) * d
        rr = rr_new
    i0, i1, j0, j1 = sol.window
    q_full = torch.zeros(shape, dtype=torch.float32, device=q.device)
    q_full[i0:i1, j0:j1] = q
    return solver.conv.expand(q_full, shape, which=("n",))["n"] * ratio
