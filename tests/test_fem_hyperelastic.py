"""The finite-strain (neo-Hookean) finite-element reference: its tangent, an exact large-strain solution, and the
linear reference at small strain."""
import math

import numpy as np
import pytest

from tacsim.mechanics.fem import LayerFEM
from tacsim.mechanics.fem_hyperelastic import HyperelasticFEM, HyperelasticLayer


@pytest.mark.parametrize("axisymmetric", [False, True])
def test_tangent_is_the_derivative_of_the_residual(axisymmetric):
    from skfem import MeshTri

    fem = HyperelasticFEM(MeshTri.init_tensor(np.linspace(0.5, 2, 4), np.linspace(-1, 0, 3)), 1.0, 0.45,
                          axisymmetric)
    rng = np.random.default_rng(0)
    U, dU = 0.01 * rng.standard_normal(fem.n), 1e-6 * rng.standard_normal(fem.n)
    K, _ = fem.assemble(U)
    fd = (fem.assemble(U + dU)[1] - fem.assemble(U - dU)[1]) / 2
    assert np.abs(fd - K @ dU).max() < 1e-7 * np.abs(fd).max()


@pytest.mark.parametrize("axisymmetric", [False, True])
def test_frictionless_compression_is_exact_neo_hooke(axisymmetric):
    """A block between frictionless platens, incompressible: the homogeneous stretch lam gives the nominal
    stress mu (lam^-2 - lam) (a cylinder, uniaxial) or mu (lam^-3 - lam) (plane strain), to round-off, down to
    half the height (far past any linearisation: linear theory is 40-50 % off there)."""
    from skfem import MeshTri

    E, a, H = 0.3, 1.0, 1.0
    fem = HyperelasticFEM(MeshTri.init_tensor(np.linspace(0, a, 3), np.linspace(0, H, 3)), E, 0.5, axisymmetric)
    locs, comp = fem.locs, fem.comp
    bottom = np.nonzero(np.isclose(locs[1], 0) & (comp == 1))[0]
    top = np.nonzero(np.isclose(locs[1], H) & (comp == 1))[0]
    left = np.nonzero(np.isclose(locs[0], 0) & (comp == 0))[0]  # the axis, or a symmetry plane
    fixed = np.concatenate([bottom, left, top])
    U = np.zeros(fem.n)
    for lam in np.linspace(0.9, 0.5, 5):
        values = np.concatenate([np.zeros(bottom.size + left.size), np.full(top.size, (lam - 1) * H)])
        U, _ = fem.newton(U, fixed, values)
        force = -fem.assemble(U)[1][top].sum() * (2 * math.pi if axisymmetric else 1.0)
        area, power = (math.pi * a * a, 2) if axisymmetric else (a, 3)
        exact = fem.mu * (lam ** -power - lam) * area
        assert force == pytest.approx(exact, rel=1e-9)
    assert exact > 1.4 * 3 * fem.mu * (1 - lam) * area  # the linear answer (E strain area) is far below


E, NU, H, R = 1.0, 0.49, 2.0, 5.0


def sphere_gap(r):
    return R - np.sqrt(np.maximum(R * R - r * r, 0.0))


def test_small_strain_sphere_matches_the_linear_fem():
    """Depth 0.02 mm on 2 mm (strain 1 %): the finite-strain model reduces to the linear one on the same mesh
    (cells of 0.06 mm, ~5 across the contact radius), frictionless and no-slip."""
    mesh = dict(L=10.0, fine_to=0.8, h_fine=0.06)
    linear = LayerFEM(E, NU, H, axisymmetric=True, **mesh)
    layer = HyperelasticLayer(E, NU, H, **mesh)
    for no_slip in (False, True):
        f_lin, a_lin, s_lin = linear.probe(sphere_gap, 0.02, no_slip=no_slip)
        res = layer.press_circle(R, [0.01, 0.02], no_slip=no_slip)[-1]
        assert res.force_N == pytest.approx(f_lin, rel=0.005)
        assert res.contact_radius_mm == pytest.approx(a_lin, abs=mesh["h_fine"])
        assert np.abs(res.uz - s_lin.uy).max() < 0.005 * 0.02  # the surface shape too


def test_large_strain_stiffens_path_independent_and_no_slip_is_stiffer():
    """At strain 0.5 the neo-Hookean layer carries more than linear theory (silicone stiffens in compression),
    the force is the same in one load step or several (frictionless: path-independent), and no-slip is stiffer."""
    mesh = dict(L=12.0, fine_to=1.5, h_fine=0.15)
    layer = HyperelasticLayer(E, NU, H, **mesh)
    f_lin, _, _ = LayerFEM(E, NU, H, axisymmetric=True, **mesh).probe(sphere_gap, 1.0)
    one = layer.press_circle(R, [1.0], first_step=1.0)[-1]
    steps = layer.press_circle(R, [0.5, 1.0], first_step=0.25)[-1]
    assert one.force_N == pytest.approx(steps.force_N, rel=1e-6)
    assert steps.force_N > 1.02 * f_lin
    stuck = layer.press_circle(R, [1.0], no_slip=True, first_step=0.25)[-1]
    assert stuck.force_N > 1.1 * steps.force_N
    # the deformed contact edge is beyond the reference one (the surface is carried outward at large strain)
    assert steps.contact_radius_deformed_mm > steps.contact_radius_mm + 0.1


def test_small_strain_cylinder_and_flat_punch_match_the_linear_fem():
    """The other two probes at strain 1 %: a cylinder in plane strain (force per mm) and an axisymmetric flat
    punch of radius 1 mm, each against the linear FEM on its mesh."""
    mesh = dict(L=8.0, fine_to=0.6, h_fine=0.08)
    f_lin, _, _ = LayerFEM(E, NU, H, axisymmetric=False, **mesh).probe(sphere_gap, 0.02)
    cylinder = HyperelasticLayer(E, NU, H, axisymmetric=False, **mesh).press_circle(R, [0.01, 0.02])[-1]
    assert cylinder.force_N == pytest.approx(f_lin, rel=0.005)
    mesh = dict(L=10.0, fine_to=1.5, h_fine=0.1)
    f_lin, _, _ = LayerFEM(E, NU, H, axisymmetric=True, **mesh).probe(
        lambda r: np.where(r <= 1.0 + 1e-9, 0.0, 10.0), 0.02)
    punch = HyperelasticLayer(E, NU, H, **mesh).press_punch(1.0, [0.02])[-1]
    assert punch.force_N == pytest.approx(f_lin, rel=0.005)


def test_contact_edge_lies_inside_the_node_spacing():
    """The gap outside a smooth contact opens as (x - a)^(3/2): the edge is placed where that reaches zero, not at
    the midpoint of the last node in contact and the next (off by up to half a spacing)."""
    from tacsim.mechanics.fem_hyperelastic import _contact_edge

    xs = np.linspace(0.0, 2.0, 11)  # spacing 0.2
    for a in (1.03, 1.1, 1.17):
        gap = np.where(xs > a, 0.3 * np.clip(xs - a, 0, None) ** 1.5, 0.0)
        k = int(np.nonzero(xs <= a)[0].max())
        assert _contact_edge(xs, k, gap) == pytest.approx(a, abs=1e-9)
    assert _contact_edge(xs, 5) == pytest.approx(1.1)  # no gap (a punch): the midpoint
