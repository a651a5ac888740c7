"""Contact mechanics against closed-form solutions (Hertz, Boussinesq punch, bonded-layer limits)."""
import math

import numpy as np
import pytest
import torch

from flatgel import flat_gel
from tacsim.mechanics import layer_kernel
from tacsim.mechanics import shapes
from tacsim.mechanics.engine import press

ESTAR = 0.3   # MPa
NU = 0.45
E = ESTAR * (1 - NU ** 2)


def half_space(ny=120, nx=120, dx=0.1):
    return flat_gel(ny, nx, dx, E=E, nu=NU, h=1e9)


@pytest.mark.parametrize("force", [0.3, 1.0, 2.1])
def test_hertz_sphere_on_half_space(force):
    R = 6.0
    s = half_space()
    res = press(s, shapes.heightfield(s.grid, f"paraboloid:r={R}"), force=force)
    d_hertz = (3 * force / (4 * ESTAR * math.sqrt(R))) ** (2 / 3)
    a_hertz = math.sqrt(R * d_hertz)
    assert res.converged
    assert abs(res.force_N / force - 1) < 1e-3
    assert abs(res.depth_mm / d_hertz - 1) < 0.02
    assert abs(math.sqrt(res.contact_area_mm2 / math.pi) / a_hertz - 1) < 0.02
    p0 = 2 * ESTAR * a_hertz / (math.pi * R) * 1e3
    assert abs(res.max_pressure_kPa / p0 - 1) < 0.05


def test_hertz_depth_control_gives_hertz_force():
    R, d = 6.0, 1.0
    s = half_space()
    res = press(s, shapes.heightfield(s.grid, f"paraboloid:r={R}"), depth=d)
    f_hertz = 4 / 3 * ESTAR * math.sqrt(R) * d ** 1.5
    assert abs(res.force_N / f_hertz - 1) < 0.02
    assert res.depth_mm == d


def test_flat_punch_boussinesq():
    a, d = 2.0, 0.1
    s = half_space(100, 100, 0.1)
    res = press(s, shapes.heightfield(s.grid, f"punch:r={a}"), depth=d)
    assert abs(res.force_N / (2 * ESTAR * a * d) - 1) < 0.02


def test_thinner_layer_is_stiffer_monotonically():
    forces = []
    for h in [1.0, 2.0, 4.0, 8.0, 1e9]:
        s = flat_gel(100, 100, 0.1, E=E, nu=NU, h=h)
        forces.append(press(s, shapes.heightfield(s.grid, "sphere:r=4"), depth=0.5).force_N)
    assert all(f1 > f2 for f1, f2 in zip(forces, forces[1:])), forces


def test_thick_layer_converges_to_half_space():
    s_thick = flat_gel(100, 100, 0.1, E=E, nu=NU, h=300.0)
    s_half = half_space(100, 100, 0.1)
    probe = shapes.heightfield(s_half.grid, "sphere:r=4")
    f_thick = press(s_thick, probe, depth=0.5).force_N
    f_half = press(s_half, probe, depth=0.5).force_N
    assert abs(f_thick / f_half - 1) < 0.01


def test_layer_factor_limits_and_numerical_solution():
    for nu in (0.3, 0.45, 0.49):
        s = np.array([1e-3, 0.1, 1.0, 3.0, 30.0])
        psi_n, psi_t = layer_kernel.transfer(s, nu)
        # the 4x4 Papkovich-Neuber solve reproduces the closed form of the bonded layer
        assert np.allclose(psi_n / (1 - nu), layer_kernel.layer_factor(s, nu), rtol=1e-9, atol=1e-12)
        assert abs(layer_kernel.layer_factor(30.0, nu) - 1) < 1e-9
        assert abs(psi_t[-1] / (-(1 - 2 * nu) / 2) - 1) < 1e-6
        # thin-layer limit: u = p h (1+nu)(1-2nu) / (E (1-nu)) for uniform pressure
        k, h, Em = 1e-3, 1.0, 1.0
        u = 2 * (1 - nu ** 2) / (Em * k) * layer_kernel.layer_factor(k * h, nu)
        assert abs(u / (h * (1 + nu) * (1 - 2 * nu) / (Em * (1 - nu))) - 1) < 1e-4


def test_halving_grid_spacing_changes_force_by_less_than_1_percent():
    forces = []
    for dx, n in [(0.1, 90), (0.05, 180)]:
        s = flat_gel(n, n, dx, E=E, nu=NU, h=2.0)
        forces.append(press(s, shapes.heightfield(s.grid, "sphere:r=4"), depth=0.4).force_N)
    assert abs(forces[1] / forces[0] - 1) < 0.01


def test_force_control_is_consistent_with_depth_control():
    s = flat_gel(120, 120, 0.1, E=0.5, nu=NU, h=2.0)
    probe = shapes.heightfield(s.grid, "cylinder:r=3,l=6", rot=30)
    for target in (0.3, 2.1, 5.0):
        res = press(s, probe, force=target)
        back = press(s, probe, depth=res.depth_mm)
        assert abs(res.force_N / target - 1) < 0.01
        assert abs(back.force_N / target - 1) < 0.01


def test_complementarity_no_penetration_no_adhesion():
    s = flat_gel(100, 100, 0.1, E=0.5, nu=NU, h=2.0)
    res = press(s, shapes.heightfield(s.grid, "dimples:r=3,pitch=1,depth=0.2"), force=2.0)
    gap = res.probe_z - res.surface_z  # probe underside minus deformed surface
    assert float(res.pressure.min()) >= 0
    assert float(gap[res.contact].abs().max()) < 5e-3      # touching where pressed
    assert float(gap[~res.contact].min()) > -5e-3           # nowhere inside the probe
    # dimples (0.2 mm deep) at this load are not all filled: some cells under the probe stay free
    under = torch.isfinite(res.probe_z)
    assert bool((under & ~res.contact).any())


def test_in_plane_displacement_directions():
    s = half_space(100, 100, 0.1)
    probe = shapes.heightfield(s.grid, "sphere:r=4")
    res = press(s, probe, force=1.0)
    j = s.grid.nx // 2
    right = res.ux[s.grid.ny // 2, j + 25]
    left = res.ux[s.grid.ny // 2, j - 25]
    assert right < 0 < left  # half-space, nu < 0.5: the surface is drawn towards the load
    sheared = press(s, probe, force=1.0, shear=(0.2, 0.0))
    du = sheared.ux - res.ux
    assert abs(float(du[res.contact].mean()) - 0.2) < 0.01   # stick: contact area moves with the probe
    assert 0 < float(du[s.grid.ny // 2, j + 40]) < 0.2       # decaying outside it


def test_same_input_same_bits():
    s = flat_gel(100, 100, 0.1, E=0.5, nu=NU, h=2.0)
    probe = shapes.heightfield(s.grid, "cone:r=3,angle=70", x=0.7, y=-0.3)
    a = press(s, probe, force=1.3)
    b = press(s, probe, force=1.3)
    assert torch.equal(a.uz, b.uz) and torch.equal(a.pressure, b.pressure) and a.depth_mm == b.depth_mm


def test_serial_cg_kernels_give_the_parallel_kernels_bits():
    # on a CPU the CG kernels run as one serial task (3x faster on a solve window); the same arithmetic in the
    # same order, so the same bits, in load and in depth control
    from tacsim.mechanics import contact_kernels as ck
    from tacsim.runtime import ti_init

    ti_init()
    g = torch.Generator().manual_seed(3)
    for mode in (ck.MODE_LOAD, ck.MODE_DEPTH):
        S = torch.rand((ck.N_PLANES, 37, 53), generator=g) - 0.3   # some p <= 0: a contact set and a free set
        A = torch.zeros((38, ck.N_SCALARS), dtype=torch.float64)
        A[37, ck.MODE], A[37, ck.LOAD], A[37, ck.AREA], A[37, ck.DEPTH], A[37, ck.G_OLD] = mode, 2.0, 0.01, 0.2, 1.5
        runs = []
        for serial in (False, True):
            s, a = S.clone(), A.clone()
            for _ in range(3):
                ck.gap_and_direction(s, a, serial)
                s[ck.R] = s[ck.T] * 0.7 + 0.1
                ck.step_and_project(s, a, serial)
            runs.append((s, a))
        assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])
        assert float(runs[0][1][37, ck.EPS]) > 0 and float(runs[0][1][37, ck.NCONT]) > 0


def test_no_contact_and_bad_input():
    from tacsim.errors import UserError

    s = half_space(60, 60, 0.1)
    absent = torch.full((60, 60), math.inf)
    res = press(s, absent, force=1.0)
    assert res.force_N == 0 and float(res.uz.abs().max()) == 0
    with pytest.raises(UserError, match="exactly one"):
        press(s, absent)
    with pytest.raises(UserError, match="force"):
        press(s, shapes.heightfield(s.grid, "sphere:r=2"), force=-1)
    with pytest.raises(UserError, match="unknown shape"):
        shapes.heightfield(s.grid, "blob:r=2")
    with pytest.raises(UserError, match="allowed for sphere"):
        shapes.heightfield(s.grid, "sphere:r=2,q=3")


@pytest.mark.parametrize("spec,depth_tol", [("sphere:r=4", 0.01), ("cylinder:r=3,l=6", 0.01),
                                             ("dimples:r=3,pitch=0.8,depth=0.15,dimple_r=0.25", 0.05)])
def test_block_solve_matches_full_grid_and_keeps_fine_texture(spec, depth_tol):
    s = flat_gel(160, 160, 0.05, E=0.5, nu=NU, h=2.0)
    probe = shapes.heightfield(s.grid, spec, x=0.3, y=-0.2)
    full = press(s, probe, force=2.0, stride=1)
    block = press(s, probe, force=2.0, stride=2)
    assert abs(block.force_N / full.force_N - 1) < 1e-3
    assert abs(block.depth_mm / full.depth_mm - 1) < depth_tol
    # the block solve's contact area is low (measured: -3.3% sphere, -2.9% cylinder, -1.2% dimples; README)
    assert -0.05 < block.contact_area_mm2 / full.contact_area_mm2 - 1 < 0.005
    # the dimples (0.25 mm, 5 cells) still show in the deformed surface: it follows the probe where touching
    gap = block.probe_z - block.surface_z
    assert float(gap[block.contact].abs().max()) < 1e-3
    assert bool((torch.isfinite(block.probe_z) & ~block.contact).any())


@pytest.mark.parametrize("stride,shape,window", [(2, (60, 80), (10, 42, 24, 56)), (3, (40, 53), (0, 16, 37, 53)),
                                                   (4, (30, 30), (5, 30, 0, 12))])
def test_window_upsample_equals_the_full_grid_upsample(stride, shape, window):
    """The block pressure is interpolated back on its window only (a press's cost); the values are the full
    grid's, at the window's edges and at the grid's."""
    from tacsim.mechanics.engine import _upsample_window, upsample

    i0, i1, j0, j1 = window
    a = torch.zeros(shape)
    a[i0:i1, j0:j1] = torch.rand((i1 - i0, j1 - j0), generator=torch.Generator().manual_seed(stride)) + 0.1
    fine = (shape[0] * stride - 1, shape[1] * stride - 2)
    full = upsample(a, stride, fine)
    win = _upsample_window(a, window, stride, fine)
    if stride == 2:
        assert torch.equal(win, full)  # halves are exact in binary: the same bits
    assert float((win - full).abs().max()) <= 1e-5 * float(full.abs().max())  # float rounding of 1/stride
    assert float(full[win == 0].abs().max()) == 0


def test_every_analytic_shape_parses_and_touches_at_zero():
    s = half_space(61, 61, 0.1)  # odd: a cell centre sits under the probe axis
    for name, (required, optional) in shapes.SHAPES.items():
        spec = name + (":" + ",".join(f"{k}=2" for k in sorted(required)) if required else "")
        z = shapes.heightfield(s.grid, spec)
        assert float(z.min()) == pytest.approx(0.0, abs=1e-6), spec


def test_warm_started_solves_agree_with_cold_solves_in_fewer_iterations(small_spec):
    """Issue 19: an approach frame's solve starts from the previous frame's pressure (scaled to its force): the same
    press within the solver tolerance, in fewer CG iterations; and a gantry sequence with approach frames uses it."""
    from tacsim.probes import gantry_probes
    from tacsim.protocols.gantry import Gantry, GantryParams, probe_heightfield
    from tacsim.sensors import load_sensor

    s = load_sensor(small_spec)
    g = Gantry(s, gantry_probes(), GantryParams(n_probes=6, seed=1, approach_frames=3))
    cold_iters = warm_iters = 0
    for seq in range(4):
        pl = g.placement(seq)
        z = probe_heightfield(s.grid, g.probes[pl.probe_index], pl.x, pl.y, pl.rot)
        prev = None
        for level in pl.forces(3):
            cold = press(s, z, force=level)
            warm = press(s, z, force=level, warm=prev)
            assert warm.force_N == pytest.approx(cold.force_N, rel=1e-5)
            assert warm.depth_mm == pytest.approx(cold.depth_mm, rel=2e-3)
            assert float((warm.uz - cold.uz).abs().max()) <= 2e-3 * float(cold.uz.abs().max())
            if prev is not None:
                cold_iters, warm_iters = cold_iters + cold.iterations, warm_iters + warm.iterations
            prev = warm
        frames = list(g.frames(seq))
        assert [lab["depth_mm"] for _, lab in frames] == pytest.approx(
            [press(s, z, force=f).depth_mm for f in pl.forces(3)], rel=2e-3)
    assert warm_iters < 0.8 * cold_iters, (warm_iters, cold_iters)
