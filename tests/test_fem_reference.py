"""The finite-element reference (tacsim.mechanics.fem) against closed forms, and the layer kernels against it."""
import math

import numpy as np
import pytest
import torch
from scipy.special import j0, j1

from tacsim.mechanics import layer_kernel
from tacsim.mechanics.fem import LayerFEM

E = 1.0


def disk_load_layer(r, a, h, nu):
    """u_z(r) of a uniform unit pressure on a disk of radius a on the bonded layer (Hankel transform of the
    closed-form layer factor)."""
    estar = E / (1 - nu * nu)
    k = np.linspace(1e-6, 200 / a, 200001)
    return np.trapezoid(a * j1(k * a) * 2 * layer_kernel.layer_factor(k * h, nu) / (estar * k) * j0(k * r), k)


@pytest.mark.parametrize("h", [1.0, 2.0])
def test_axisymmetric_fem_matches_the_layer_closed_form(h):
    nu, a = 0.49, 1.0
    fem = LayerFEM(E, nu, h, L=10 * h, fine_to=a + h, h_fine=0.05, axisymmetric=True)
    s = fem.traction(pressure=lambda r: np.where(r < a, 1.0, 0.0))
    for r in (0.0, 0.5, 1.5, 2.5):
        i = int(np.argmin(abs(s.x - r)))
        ref = disk_load_layer(s.x[i], a, h, nu)
        assert abs(-s.uy[i] - ref) < 0.005 * disk_load_layer(0.0, a, h, nu), (r, -s.uy[i], ref)


def test_thick_fem_layer_matches_boussinesq():
    """A layer 20 radii thick: the centre-to-edge sag of a uniform disk load is Boussinesq's 2(1-nu^2)pa/E (1-2/pi)
    (the absolute level still feels the base)."""
    nu, a = 0.49, 1.0
    fem = LayerFEM(E, nu, 20.0, L=60.0, fine_to=2.0, h_fine=0.05, axisymmetric=True, growth=1.25)
    s = fem.traction(pressure=lambda r: np.where(r < a, 1.0, 0.0))
    sag = s.uy[np.argmin(abs(s.x - a))] - s.uy[0]
    assert abs(sag / (2 * (1 - nu * nu) * a / E * (1 - 2 / math.pi)) - 1) < 0.01


def strip_response(h, nu, b, dx, names):
    """Kernel response at the middle row of a long strip load |x| < b (plane strain in the middle)."""
    ny, nx = int(round(16 * h / dx)) | 1, (int(round((2 * b + 10 * h) / dx)) // 2) * 2
    x = (np.arange(nx) - (nx - 1) / 2) * dx
    q = torch.zeros((ny, nx))
    q[:, torch.from_numpy(np.abs(x) < b)] = 1.0
    shape, spec = layer_kernel.spectra((ny, nx), (ny, nx), dx, E, nu, h, "cpu", names)
    Q = torch.fft.rfft2(q, s=shape)
    return x, {k: torch.fft.irfft2(Q * spec[k], s=shape)[ny // 2, :nx].double().numpy() for k in names}


@pytest.mark.parametrize("h", [1.0, 2.0])
def test_tangential_and_normal_kernels_match_plane_strain_fem(h):
    nu, b = 0.49, 1.0
    fem = LayerFEM(E, nu, h, L=12 * h + b, fine_to=b + 2 * h, h_fine=0.05)
    shear = fem.traction(shear=lambda x: np.where(abs(x) < b, 1.0, 0.0))
    normal = fem.traction(pressure=lambda x: np.where(abs(x) < b, 1.0, 0.0))
    x, u = strip_response(h, nu, b, 0.05, ("xx", "zx", "n", "x"))
    fx, fz = np.interp(x, shear.x, shear.ux), np.interp(x, shear.x, -shear.uy)
    fn, fxp = np.interp(x, normal.x, -normal.uy), np.interp(x, normal.x, normal.ux)
    assert np.abs(u["xx"] - fx).max() < 0.03 * fx.max()     # tangential profile
    assert np.abs(u["zx"] - fz).max() < 0.03 * fx.max()     # normal displacement from the shear traction
    assert u["xx"].min() > 0 and fx.min() > 0               # no backward ring anywhere
    assert np.abs(u["n"] - fn).max() < 0.01 * fn.max()      # normal profile
    assert np.abs(u["x"] - fxp).max() < 0.01 * fn.max()     # in-plane displacement from the pressure


def test_tangential_transfer_limits():
    nu = 0.45
    s = np.array([1e-4, 40.0])
    psi_l, psi_zt, psi_s = layer_kernel.transfer_shear(s, nu)
    assert abs(psi_l[1] - (1 - nu)) < 1e-9 and abs(psi_s[1] - 1) < 1e-9    # half-space
    assert abs(psi_l[0] / s[0] - 1) < 1e-3 and abs(psi_s[0] / s[0] - 1) < 1e-3  # thin layer: simple shear u = q h / mu
    assert np.allclose(psi_zt, layer_kernel.transfer(s, nu)[1], rtol=1e-9, atol=1e-14)  # Betti reciprocity


def test_half_space_shear_kernel_is_cerruti_far_from_the_cell():
    """Far from a loaded cell the half-space kernel is Cerruti's point-force field times the cell area."""
    nu, dx = 0.3, 0.1
    mu = E / (2 * (1 + nu))
    Kxx, Kxy, Kyy = layer_kernel.shear_influence(41, 41, dx, E, nu, 1e9)
    c = 40
    for i, j in ((0, 30), (20, 25), (-15, 35)):
        X, Y = j * dx, i * dx
        r = math.hypot(X, Y)
        Q = dx * dx / (2 * math.pi * mu)
        assert Kxx[c + i, c + j] == pytest.approx(Q * ((1 - nu) / r + nu * X * X / r ** 3), rel=2e-3)
        assert Kyy[c + i, c + j] == pytest.approx(Q * ((1 - nu) / r + nu * Y * Y / r ** 3), rel=2e-3)
        assert Kxy[c + i, c + j] == pytest.approx(Q * nu * X * Y / r ** 3, rel=2e-3, abs=1e-9)


def test_curved_layer_fem_reduces_to_the_flat_layer_and_bounds_the_flat_model_on_a_finger():
    """The curved-layer FEM with a huge radius is the flat layer; on a finger (R = 14 mm, h = 2.5 mm, the
    finray_baby cross-section) a flat layer of the gel's thickness is too stiff at the apex and more so on the
    slope (why the engine takes a local thickness: the next test; bench/bench_curved.py has every curved sensor)."""
    from tacsim.mechanics.fem import CurvedLayerFEM

    # surface cells of 0.08 mm (0.05 before: 2x the time; the three ratios moved < 0.001): 0.07-0.09 all give these
    # numbers, while 0.0625 and 0.1 put one more node in contact at R = 1e4 (a 4 % jump of both models' force)
    nu, h, Rp, d, hf = 0.48, 2.5, 4.0, 0.2, 0.08

    def flat_model(R, x0):
        fl = LayerFEM(E, nu, h, L=x0 + 10, fine_to=x0 + 2.5, h_fine=hf)
        xs = fl.surface_x()
        under = np.where(np.abs(xs - x0) < Rp, -np.sqrt(np.maximum(Rp ** 2 - (xs - x0) ** 2, 0)), 1e3)
        g = under + (R - np.sqrt(np.maximum(R * R - xs * xs, 0)))
        return fl.probe(lambda x: np.interp(x, xs, g - g.min()), d)[0]

    def curved(R, x0):
        th0 = math.asin(x0 / R)
        fem = CurvedLayerFEM(E, nu, R, h, theta_max_deg=math.degrees(th0 + 10 / R), h_fine=hf,
                             fine_from=th0 - 2.5 / R, fine_to=th0 + 2.5 / R)
        return fem.probe(Rp, x0, d, vertical=True)[0]

    assert abs(curved(1e4, 0.0) / flat_model(1e4, 0.0) - 1) < 0.005
    apex = flat_model(14.0, 0.0) / curved(14.0, 0.0) - 1
    slope = flat_model(14.0, 5.0) / curved(14.0, 5.0) - 1   # 21 degrees
    assert 0.03 < apex < 0.2 and apex + 0.05 < slope < 0.4, (apex, slope)


def test_local_thickness_brings_a_dome_apex_within_3_percent_of_the_curved_layer_fem():
    """gs_360's dome (R 14, h 2.5 mm) pressed at its apex by a sphere (axisymmetric): the flat layer of the spec's
    thickness is ~7 % too stiff, the flat layer of the engine's local thickness within 3 %."""
    from tacsim.mechanics.engine import curved_layer_thickness
    from tacsim.mechanics.fem import CurvedLayerFEM

    nu, R, h, Rp, d, hf = 0.48, 14.0, 2.5, 4.0, 0.3, 0.08

    def flat(h_layer):
        fl = LayerFEM(E, nu, h_layer, L=12.0, fine_to=3.0, h_fine=hf, axisymmetric=True)
        xs = fl.surface_x()
        g = -np.sqrt(np.maximum(Rp ** 2 - xs ** 2, 0)) * (xs < Rp) + 1e3 * (xs >= Rp) + (R - np.sqrt(R * R - xs ** 2))
        return fl.probe(lambda x: np.interp(x, xs, g - g.min()), d)[0]

    fem = CurvedLayerFEM(E, nu, R, h, theta_max_deg=math.degrees(12 / R), h_fine=hf, axisymmetric=True,
                         fine_to=3.0 / R)
    curved = fem.probe(Rp, 0.0, d, vertical=True)[0]
    assert flat(h) / curved - 1 > 0.04
    assert abs(flat(curved_layer_thickness(h, R, 0.0)) / curved - 1) < 0.03


def test_engine_solves_a_curved_gel_on_its_local_thickness():
    from tacsim.mechanics.engine import layer_at
    from tacsim.sensors import load_sensor

    s = load_sensor("gs_360", overrides={"camera.resolution": [60, 80]})
    h, R = s.gel.thickness_mm, s.spec["gel"]["dome_radius_mm"]
    ny, nx = s.grid.ny, s.grid.nx

    def touching(sensor, i, j):  # a gap whose first touch is cell (i, j)
        gap = torch.ones((sensor.grid.ny, sensor.grid.nx))
        gap[i, j] = 0.0
        return gap

    apex = layer_at(s, touching(s, ny // 2, nx // 2)).h
    assert apex == pytest.approx(h * (1 + h / (2 * R)), rel=0.011)  # rounded to 1 % steps
    # on the flank: the vertical thickness h / cos(theta)
    assert layer_at(s, touching(s, ny // 2, nx // 8)).h > 1.05 * apex
    flat = load_sensor("mini", overrides={"camera.resolution": [60, 80]})
    assert layer_at(flat, touching(flat, 10, 10)).h == flat.gel.thickness_mm
