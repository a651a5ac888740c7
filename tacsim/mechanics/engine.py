"""One press of a rigid probe into a sensor's gel: contact solve, then the surface displacement fields."""
import math
from dataclasses import dataclass

import torch

from tacsim.mechanics.contact import NO_PROBE, ContactSolver, Layer
from tacsim.mechanics.friction import INTERFACES, Interface, solve_interface
from tacsim.errors import UserError
from tacsim.limits import check_finite, check_press_args, check_result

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
    shear_x: torch.Tensor = None    # MPa, tangential traction of the probe on the gel (x); None: frictionless, no shear
    shear_y: torch.Tensor = None
    stick: torch.Tensor = None      # bool, contact cells in stick
    shear_force_N: tuple = (0.0, 0.0)   # (Fx, Fy) the probe exerts on the gel
    twist_torque_Nmm: float = 0.0       # about z, at the contact's pressure centroid
    stick_ratio: float = 1.0            # stick area / contact area
    slip_state: str = "none"            # none (no contact or no tangential solve) | stick | partial | gross
    interface: str = "frictionless"
    solve_pressure: torch.Tensor = None  # MPa on the contact solve's grid (stride blocks): a warm start's guess

    def summary(self):
        out = {k: getattr(self, k) for k in ("force_N", "depth_mm", "contact_area_mm2", "max_pressure_kPa",
                                              "probe_offset_mm", "iterations", "converged", "twist_torque_Nmm",
                                              "stick_ratio", "slip_state", "interface")}
        out["shear_force_N"] = list(self.shear_force_N)
        return out


_solvers = {}
DEFAULT_TOL = 1e-3  # relative pressure change per CG iteration; the depth moved < 0.1 um beyond this (Hertz, dimples)


def layer_of(sensor):
    gel = sensor.gel
    return Layer(float(gel.E_MPa), float(gel.nu), float(gel.thickness_mm))


def solve_stride(sensor):
    """Contact solve on stride x stride blocks of the sensor grid (spec mechanics.solve_stride; 1 without a spec)."""
    spec = getattr(sensor, "spec", None) or {}
    return int(spec.get("mechanics", {}).get("solve_stride", 1))


def surface_radius(sensor):
    """The curved gel's smallest surface radius of curvature (mm: the dome's, or the finger's tighter one); None
    for a flat gel."""
    gel = (getattr(sensor, "spec", None) or {}).get("gel", {})
    if gel.get("shape") not in ("dome", "finger"):
        return None
    radii = [gel[k] for k in ("dome_radius_mm", "finger_radius_x_mm", "finger_radius_y_mm") if gel.get(k)]
    return min(radii) if radii else None


THICKNESS_STEP = 1.01  # local thicknesses are rounded to 1 % steps: one solver (FFT kernels) per step


def curved_layer_thickness(h, R, slope):
    """The flat layer equivalent to a curved gel of thickness h and surface radius R where the surface rises with
    gradient `slope` (tan of its tilt theta): h (1 + h / 2R) / cos(theta). The vertical thickness there is
    h / cos(theta), and a layer over a convex core is stiffer than a flat one by ~h / 2R. Against the
    curved-layer FEM (bench/bench_curved.py) it cut the flat model's error from +1..+14 % to -0.5..+2.5 % at the
    apexes and from +24..+44 % to +7..+9 % at the edge of the gantry area (slopes 21-40 deg)."""
    return h * (1 + h / (2 * R)) * math.sqrt(1 + slope * slope)


def layer_at(sensor, gap):
    """The flat layer a press with this gap (probe underside minus gel surface on the grid) is solved on: the
    gel's own, or on a curved gel (dome, finger) the curved_layer_thickness at the first-touch cell."""
    layer = layer_of(sensor)
    R = surface_radius(sensor)
    if R is None:
        return layer
    i, j = divmod(int(torch.argmin(gap)), sensor.grid.nx)
    z, dx = sensor.grid.surface_z, float(sensor.grid.dx_mm)
    (i0, i1), (j0, j1) = (max(i - 1, 0), min(i + 1, z.shape[0] - 1)), (max(j - 1, 0), min(j + 1, z.shape[1] - 1))
    gy = float(z[i1, j] - z[i0, j]) / (dx * max(i1 - i0, 1))  # the surface slope by central differences
    gx = float(z[i, j1] - z[i, j0]) / (dx * max(j1 - j0, 1))
    h = curved_layer_thickness(layer.h, R, math.hypot(gx, gy))
    h = layer.h * THICKNESS_STEP ** round(math.log(h / layer.h) / math.log(THICKNESS_STEP))
    return Layer(layer.E, layer.nu, h)


def solver_for(sensor, tol=DEFAULT_TOL, stride=1, large_strain=True, layer=None):
    """One ContactSolver (and its cached FFT kernels) per gel and solve grid spacing; `layer`: the flat layer to
    solve on (default: the sensor's gel)."""
    layer = layer_of(sensor) if layer is None else layer
    dx = float(sensor.grid.dx_mm) * stride
    key = (dx, layer, tol, bool(large_strain))
    if key not in _solvers:
        _solvers[key] = ContactSolver(dx, layer, tol=tol, large_strain=bool(large_strain))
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


def _upsample_window(a, window, stride, shape):
    """upsample(a, stride, shape) for an `a` that is zero outside the window (i0, i1, j0, j1): only the window and
    a one-block zero margin are interpolated (the same values; the rest of the grid is zero)."""
    ny, nx = a.shape
    i0, i1, j0, j1 = window
    r0, r1, c0, c1 = max(i0 - 1, 0), min(i1 + 1, ny), max(j0 - 1, 0), min(j1 + 1, nx)
    out = torch.zeros(shape, dtype=a.dtype, device=a.device)
    fy, fx = min(stride * r1, shape[0]) - stride * r0, min(stride * c1, shape[1]) - stride * c0
    part = upsample(a[r0:r1, c0:c1].contiguous(), stride, (fy, fx))
    out[stride * r0: stride * r0 + fy, stride * c0: stride * c0 + fx] = part
    return out


def _no_contact(grid, probe_z, offset):
    z = torch.zeros_like(grid.surface_z)
    return PressResult(z, z.clone(), z.clone(), z.clone(), torch.zeros_like(z, dtype=torch.bool),
                       grid.surface_z.clone(), probe_z - offset, 0.0, 0.0, 0.0, 0.0, offset)


def interface_of(sensor, interface=None, mu=None):
    """The probe-gel interface: the press argument, else the spec's mechanics.interface / mechanics.friction."""
    mech = (getattr(sensor, "spec", None) or {}).get("mechanics", {})
    kind = interface if interface is not None else mech.get("interface", "frictionless")
    if kind not in INTERFACES:
        raise UserError(f"press: interface {kind!r}: allowed: {', '.join(INTERFACES)}")
    if kind != "coulomb":
        return Interface(kind)
    mu = mu if mu is not None else mech.get("friction", 1.0)
    if not (math.isfinite(mu) and mu > 0):
        raise UserError(f"press: friction coefficient mu must be a finite number > 0, got {mu}")
    return Interface(kind, float(mu))


def press(sensor, probe_z, force=None, depth=None, shear=(0.0, 0.0), tol=DEFAULT_TOL, stride=None,
          interface=None, mu=None, twist_deg=0.0, warm=None, large_strain=True):
    """Press `probe_z` (underside height field on sensor.grid) into the gel, force- or depth-controlled.

    force: target normal force (N); depth: rigid approach from first touch (mm). shear: a tangential probe
    displacement (mm) applied after loading; twist_deg: a probe rotation about z (at the contact's pressure centroid).
    interface: "frictionless" (the normal load slides freely; a shear/twist is then carried under full stick, no
    normal-tangential coupling), "no_slip" (bonded from first touch) or "coulomb" (friction coefficient mu: stick
    and slip zones, gross slip when the shear exceeds mu x the normal force); default: the spec's
    mechanics.interface / mechanics.friction, else frictionless.
    tol: relative pressure change per iteration at which the contact solve stops, and per re-solve at which the
    normal-tangential alternation (no_slip, coulomb) stops.
    stride: solve the contact on stride x stride blocks (default: the spec's mechanics.solve_stride), ~4x
    faster per block size step. Blocks take the mean gap over them; the displacements are interpolated back
    to the grid and the gel then follows the probe's fine shape wherever it is in contact, so textures finer
    than a block still print into the image (their effect on the force-depth relation is averaged: a few %
    in depth for textures of ~2 blocks).
    warm: a PressResult of the same probe height field (the previous frame of a press sequence): its pressure,
    scaled to `force`, starts the contact solve (force control; the same result within `tol`, fewer iterations).
    large_strain: the pressure (and traction) of the linear layer times the stiffening the finite-strain
    reference measures at this depth (tacsim.mechanics.large_strain; the displacements stay the linear ones at
    that depth); False: the linear layer alone.
    """
    if (force is None) == (depth is None):
        raise UserError("press: give exactly one of force (N) or depth (mm)")
    check_finite("press: twist (deg)", twist_deg)
    iface = interface_of(sensor, interface, mu)
    setup = press_setup(sensor, probe_z, force, depth, shear, tol, stride, large_strain)
    if isinstance(setup, PressResult):
        return setup  # no contact
    solver, hc = setup.solver, setup.hc
    p0 = None
    if warm is not None and force is not None and warm.force_N > 0 and warm.solve_pressure is not None \
            and tuple(warm.solve_pressure.shape) == tuple(hc.shape):
        p0 = warm.solve_pressure * (force / warm.force_N)  # the linear pressure: the first CG step fixes its scale
    sol = solver.solve(hc, force=force, depth=depth, p0=p0)
    tang = None
    if iface.kind != "frictionless" or any(float(v) for v in shear) or twist_deg:
        shift = _probe_shift(sol, solver.dx, hc.shape, shear, twist_deg)
        sol, tang = solve_interface(solver, hc, sol, force, depth, shift, iface, tol=tol)
    return press_result(sensor, setup, sol, force, tang, iface)


@dataclass
class PressSetup:
    """A press before its contact solve: the gap on the solve grid and what turns the solution into a result."""
    probe_z: torch.Tensor   # probe underside on the sensor grid (float32, the grid's device)
    first: float            # first-touch height offset (mm)
    h0: torch.Tensor        # gap from first touch on the sensor grid
    hc: torch.Tensor        # the gap on the solve grid (stride x stride blocks)
    stride: int
    solver: ContactSolver


def press_setup(sensor, probe_z, force=None, depth=None, shear=(0.0, 0.0), tol=DEFAULT_TOL, stride=None,
                large_strain=True):
    """Check a press's arguments and build its gap on the solve grid (a PressSetup), or the PressResult itself
    when there is no contact (the probe nowhere above the gel, or a zero target)."""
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
    return PressSetup(probe_z, first, h0, block_mean(h0, stride), stride,
                      solver_for(sensor, tol, stride, large_strain, layer_at(sensor, gap)))


def press_result(sensor, setup, sol, force=None, tang=None, iface=Interface("frictionless")):
    """The PressResult of a solved press: the displacement fields on the sensor grid, the pressure and labels."""
    grid, solver, stride, h0 = sensor.grid, setup.solver, setup.stride, setup.h0
    coarse_shape = setup.hc.shape
    uz, ux, uy = (upsample(f, stride, h0.shape) for f in _fields(solver, sol, coarse_shape, tang, iface))
    pc = torch.zeros(coarse_shape, dtype=torch.float32, device=h0.device)
    i0, i1, j0, j1 = sol.window
    pc[i0:i1, j0:j1] = sol.pressure
    offset = setup.first + sol.approach
    final_probe = setup.probe_z - offset
    stiff = sol.stiffening  # the fields above are the linear solution's at this depth; its loads are stiffened
    force_N = sol.force * stiff
    linear_pc, pc = pc, pc * stiff
    if stride == 1:
        p = pc
    else:
        # the gel cannot be above the probe: where the interpolated surface would cut into it, it takes the
        # probe's fine shape; the block pressures are spread over those cells, keeping the total force
        surf = torch.minimum(grid.surface_z - uz, final_probe)
        uz = torch.where(grid.gel_mask, grid.surface_z - surf, uz)
        touching = grid.gel_mask & (final_probe <= surf + 1e-4)
        p = _upsample_window(pc, sol.window, stride, h0.shape).clamp(min=0) * touching
        total = float(p.double().sum())
        if total > 0:
            p = p * (force_N / (total * grid.dx_mm ** 2))
    dA = grid.dx_mm ** 2
    contact = p > 0
    res = PressResult(
        pressure=p, uz=uz, ux=ux, uy=uy, contact=contact, surface_z=grid.surface_z - uz,
        probe_z=final_probe, force_N=force_N, depth_mm=sol.approach,
        contact_area_mm2=float(contact.sum()) * dA, max_pressure_kPa=float(p.max()) * 1e3,
        probe_offset_mm=offset, iterations=sol.iterations, converged=sol.converged, interface=iface.kind,
        solve_pressure=linear_pc)
    if tang is not None:
        _shear_labels(res, sol, tang, solver.dx, coarse_shape, stride, h0.shape, stiff)
    return check_result(sensor, res, force)


def _centroid(sol, dx, shape):
    """Pressure centroid (x, y) in mm, grid-centred coordinates, and the window's cell-centre coordinates."""
    i0, i1, j0, j1 = sol.window
    ny, nx = shape
    ys = (torch.arange(i0, i1, dtype=torch.float32, device=sol.pressure.device) - (ny - 1) / 2) * dx
    xs = (torch.arange(j0, j1, dtype=torch.float32, device=sol.pressure.device) - (nx - 1) / 2) * dx
    Y, X = torch.meshgrid(ys, xs, indexing="ij")
    w = sol.pressure.double()
    tot = float(w.sum())
    if tot <= 0:
        return 0.0, 0.0, X, Y
    return float((w * X).sum()) / tot, float((w * Y).sum()) / tot, X, Y


def _probe_shift(sol, dx, shape, shear, twist_deg):
    """Tangential probe displacement on the window: the shear plus a small rotation about the pressure centroid."""
    sx, sy = float(shear[0]), float(shear[1])
    if not twist_deg:
        return sx, sy
    cx, cy, X, Y = _centroid(sol, dx, shape)
    th = math.radians(float(twist_deg))
    return sx - th * (Y - cy), sy + th * (X - cx)


def _shear_labels(res, sol, tang, dx, shape, stride, fine_shape, stiff=1.0):
    dA = dx * dx
    qx, qy = tang.qx.double() * stiff, tang.qy.double() * stiff
    res.shear_force_N = (float(qx.sum()) * dA, float(qy.sum()) * dA)
    cx, cy, X, Y = _centroid(sol, dx, shape)
    res.twist_torque_Nmm = float(((X - cx).double() * qy - (Y - cy).double() * qx).sum()) * dA
    contact = sol.pressure > 0
    n = int(contact.sum())
    res.stick_ratio = float(tang.stick.sum()) / n if n else 1.0
    res.slip_state = "none" if n == 0 else ("stick" if res.stick_ratio >= 1.0 else
                                            "gross" if res.stick_ratio == 0.0 else "partial")
    i0, i1, j0, j1 = sol.window
    fi0, fj0 = i0 * stride, j0 * stride  # each block's value to its cells: only the window's blocks are nonzero
    fi1, fj1 = min(i1 * stride, fine_shape[0]), min(j1 * stride, fine_shape[1])
    full = []
    for a in (tang.qx * stiff, tang.qy * stiff, tang.stick.float()):
        f = torch.zeros(fine_shape, dtype=torch.float32, device=a.device)
        f[fi0:fi1, fj0:fj1] = a.repeat_interleave(stride, 0).repeat_interleave(stride, 1)[: fi1 - fi0, : fj1 - fj0]
        full.append(f)
    res.shear_x, res.shear_y = full[0], full[1]
    res.stick = (full[2] > 0.5) & res.contact
    res.iterations += tang.iterations
    res.converged = res.converged and tang.converged


def _fields(solver, sol, shape, tang, iface):
    """uz, ux, uy on the whole solve grid (`shape`) from the window's pressure and tangential traction: one
    zero-padded FFT convolution per source over the grid (kernel spectra cached per sensor), so the fields have no
    cut-off anywhere. Frictionless interface: the traction's normal displacement is left out (no coupling)."""
    i0, i1, j0, j1 = sol.window

    def full(a):
        f = torch.zeros(shape, dtype=torch.float32, device=a.device)
        f[i0:i1, j0:j1] = a
        return f

    if tang is None:
        f = solver.conv.expand(full(sol.pressure), shape)
        return [f[k].contiguous() for k in ("n", "x", "y")]
    # sum the three sources' contributions in Fourier space: one batched forward and one inverse FFT of three
    coupled = iface.kind != "frictionless"
    names = ("n", "x", "y", "xx", "xy", "yy") + (("zx", "zy") if coupled else ())
    fshape, spec = solver.conv._spec(tuple(shape), tuple(shape), names)
    P, QX, QY = torch.fft.rfft2(torch.stack([full(a) for a in (sol.pressure, tang.qx, tang.qy)]), s=fshape)
    UZ = P * spec["n"] + (QX * spec["zx"] + QY * spec["zy"] if coupled else 0)
    UX = P * spec["x"] + QX * spec["xx"] + QY * spec["xy"]
    UY = P * spec["y"] + QX * spec["xy"] + QY * spec["yy"]
    u = torch.fft.irfft2(torch.stack([UZ, UX, UY]), s=fshape)[:, : shape[0], : shape[1]]
    return [f.contiguous() for f in u]
