"""Interface friction: no-slip sphere contact against the finite-element reference, Cattaneo-Mindlin partial slip,
gross slip, twist, and the stick-shear field on thin gels (no backward ring)."""
import math

import numpy as np
import pytest
import torch

from flatgel import flat_gel
from tacsim.errors import UserError
from tacsim.mechanics import shapes
from tacsim.mechanics.engine import press
from tacsim.mechanics.fem import LayerFEM

R = 4.0


def sphere_gap(r):
    return R - np.sqrt(np.maximum(R * R - r * r, 0.0))


@pytest.mark.parametrize("h,depth", [(1.0, 0.3), (2.0, 0.5)])
def test_sphere_force_depth_matches_fem_frictionless_and_no_slip(h, depth):
    E, nu = 1.0, 0.49
    # FEM cells of 0.07 mm near the contact (0.05 before: 3x the time at h = 2); both forces move < 0.25 %
    fem = LayerFEM(E, nu, h, L=10 * h + 4, fine_to=3.0, h_fine=0.07, axisymmetric=True)
    f_free, _, _ = fem.probe(sphere_gap, depth)
    f_bond, _, _ = fem.probe(sphere_gap, depth, no_slip=True)
    assert f_bond > 1.05 * f_free  # the interface matters on thin, nearly incompressible gels
    s = flat_gel(128, 128, 0.05, E=E, nu=nu, h=h)
    probe = shapes.heightfield(s.grid, f"sphere:r={R}")
    free = press(s, probe, depth=depth, stride=1, large_strain=False)  # the linear kernel against the linear FEM
    bond = press(s, probe, depth=depth, stride=1, interface="no_slip", large_strain=False)
    assert bond.converged
    assert abs(free.force_N / f_free - 1) < 0.01
    assert abs(bond.force_N / f_bond - 1) < 0.02
    assert bond.slip_state == "stick" and bond.stick_ratio == 1.0


@pytest.fixture(scope="module")
def cattaneo():
    """A rigid paraboloid on an (incompressible: no normal-tangential coupling) half-space under a rising shear."""
    E, nu, mu, P = 1.0, 0.4999, 0.5, 0.5
    s = flat_gel(128, 128, 0.05, E=E, nu=nu, h=1e9)
    probe = shapes.heightfield(s.grid, "paraboloid:r=10")
    a = math.sqrt(press(s, probe, force=P).contact_area_mm2 / math.pi)
    G = E / (2 * (1 + nu))
    return s, probe, dict(E=E, nu=nu, mu=mu, P=P, a=a, G=G)


@pytest.mark.parametrize("ratio", [0.3, 0.6, 0.8])
def test_cattaneo_mindlin_stick_radius_and_tangential_compliance(cattaneo, ratio):
    s, probe, c = cattaneo
    mu, P, a, G, nu = c["mu"], c["P"], c["a"], c["G"], c["nu"]
    # the tangential approach that carries Q = ratio mu P (Mindlin)
    shift = 3 * mu * P * (2 - nu) / (16 * G * a) * (1 - (1 - ratio) ** (2 / 3))
    res = press(s, probe, force=P, shear=(shift, 0.0), interface="coulomb", mu=mu)
    Q = res.shear_force_N[0]
    assert res.converged and res.slip_state == "partial"
    assert abs(Q / (ratio * mu * P) - 1) < 0.03
    stick_radius = math.sqrt(float(res.stick.sum()) * s.grid.dx_mm ** 2 / math.pi)
    assert abs(stick_radius / a / (1 - Q / (mu * P)) ** (1 / 3) - 1) < 0.03
    # the traction never exceeds the friction bound, and the stick zone is a central disk
    qmag = torch.sqrt(res.shear_x ** 2 + res.shear_y ** 2)
    assert bool((qmag <= mu * res.pressure * (1 + 1e-4) + 1e-9).all())
    assert bool(res.stick[s.grid.ny // 2, s.grid.nx // 2])


def test_shear_sequence_goes_stick_partial_gross(cattaneo):
    s, probe, c = cattaneo
    mu, P = c["mu"], c["P"]
    states, forces = [], []
    for shift in (0.0, 0.02, 0.06, 0.12, 0.3):
        res = press(s, probe, force=P, shear=(shift, 0.0), interface="coulomb", mu=mu)
        states.append(res.slip_state)
        forces.append(res.shear_force_N[0])
    assert states[1:4] == ["partial"] * 3 and states[-1] == "gross"
    assert all(f1 < f2 for f1, f2 in zip(forces, forces[1:]))
    assert abs(forces[-1] / (mu * P) - 1) < 1e-3  # gross slip: Q = mu P


def test_twist_gross_slip_torque(cattaneo):
    s, probe, c = cattaneo
    mu, P = c["mu"], c["P"]
    res = press(s, probe, force=P, twist_deg=30.0, interface="coulomb", mu=mu)
    # only a core around the centre of rotation (below a cell here) may stick
    assert res.slip_state in ("partial", "gross") and res.stick_ratio < 0.03
    # torsional slip: every cell carries mu p along the circumference, T = mu sum p r dA (= 3 pi/16 mu P a)
    X = s.grid.x[None, :].expand(s.grid.ny, -1)
    Y = s.grid.y[:, None].expand(-1, s.grid.nx)
    r = torch.sqrt(X ** 2 + Y ** 2)
    expected = mu * float((res.pressure * r).double().sum()) * s.grid.dx_mm ** 2
    assert abs(res.twist_torque_Nmm / expected - 1) < 0.01
    assert abs(expected / (3 * math.pi / 16 * mu * P * c["a"]) - 1) < 0.03
    assert abs(res.shear_force_N[0]) < 1e-3 * mu * P and abs(res.shear_force_N[1]) < 1e-3 * mu * P


@pytest.mark.parametrize("h", [1.0, 2.0])
def test_stick_shear_moves_the_gel_forward_only(h):
    """Thin, nearly incompressible gel under a sheared stick contact: the surface moves with the probe under it and
    forward ahead of and behind it (the old normal-kernel shape dragged a ring backwards by 9-23%). Beside the
    contact (along y) a thin incompressible layer has a weak return flow (the material pushed ahead must go round):
    ~1% of the shift at h = 1 mm, also in a direct FFT of the layer's 3-D transfer functions."""
    s = flat_gel(128, 128, 0.05, E=0.3, nu=0.49, h=h)
    probe = shapes.heightfield(s.grid, "sphere:r=4")
    base = press(s, probe, force=0.5, stride=1)
    sheared = press(s, probe, force=0.5, stride=1, shear=(0.1, 0.0))
    du = sheared.ux - base.ux
    assert abs(float(du[base.contact].mean()) - 0.1) < 2e-3
    row = du[s.grid.ny // 2]
    assert float(row.min()) > 0
    assert float(du.min()) > -0.02 * 0.1


def test_interface_from_spec_and_bad_values():
    s = flat_gel(64, 64, 0.1, E=0.3, nu=0.45, h=2.0)
    s.spec = {"mechanics": {"interface": "coulomb", "friction": 0.8}}
    probe = shapes.heightfield(s.grid, "sphere:r=4")
    res = press(s, probe, force=0.3, shear=(1.0, 0.0))
    assert res.interface == "coulomb" and res.slip_state == "gross"
    assert abs(res.shear_force_N[0] / (0.8 * res.force_N) - 1) < 1e-3
    with pytest.raises(UserError, match="interface 'sticky'"):
        press(s, probe, force=0.3, interface="sticky")
    with pytest.raises(UserError, match="mu must be"):
        press(s, probe, force=0.3, interface="coulomb", mu=-1)
    with pytest.raises(UserError, match="finite"):
        press(s, probe, force=0.3, shear=(math.nan, 0))


def test_generate_shear_sequences_reach_gross_slip(small_spec, tmp_path):
    """`tacsim generate --shear N`: each press is followed by N frames of rising shift that end in gross slip, with
    the shear force rising to mu x the normal force; markers follow the gel (the image changes frame to frame)."""
    import json
    import tarfile

    from tacsim.cli import main as tacsim

    path = small_spec
    out = tmp_path / "data"
    assert tacsim(["generate", "--sensor", str(path), "--probes", "2", "-n", "12", "--out", str(out), "--seed", "1",
                   "--shear", "5", "--friction", "0.8", "--val-fraction", "0"]) == 0
    labels = []
    for tar in sorted((out / "cnc_mini_small").rglob("*.tar")):
        with tarfile.open(tar) as t:
            labels += [json.load(t.extractfile(m)) for m in t.getmembers() if m.name.endswith(".json")]
    by_seq = {}
    for lab in labels:
        by_seq.setdefault(lab["sequence"], []).append(lab)
    assert len(by_seq) == 2
    for seq in by_seq.values():
        seq.sort(key=lambda lab: lab["frame"])
        assert len(seq) == 6 and "slip_state" not in seq[0]
        shear = [math.hypot(lab["shear_x_N"], lab["shear_y_N"]) for lab in seq[1:]]
        assert all(a < b + 1e-9 for a, b in zip(shear, shear[1:]))
        assert seq[1]["slip_state"] in ("stick", "partial") and seq[-1]["slip_state"] == "gross"
        assert abs(shear[-1] / (0.8 * seq[-1]["force_N"]) - 1) < 0.01


def test_gel_surface_stays_continuous_from_stick_to_gross_slip():
    """Markers ride on (ux, uy): from stick to gross slip the in-plane field stays smooth (strain below 1; a
    torn field would jump by the slip, ~shift/dx = 5 here) and the contact keeps moving forward."""
    s = flat_gel(96, 96, 0.1, E=0.3, nu=0.48, h=2.0)
    probe = shapes.heightfield(s.grid, "sphere:r=4")
    for shift in (0.05, 0.2, 0.5):
        res = press(s, probe, force=0.5, shear=(shift, 0.0), interface="coulomb", mu=0.6)
        strain = max(float((res.ux[:, 1:] - res.ux[:, :-1]).abs().max()),
                     float((res.ux[1:] - res.ux[:-1]).abs().max())) / s.grid.dx_mm
        assert strain < 1.0, (shift, strain)  # measured 0.16, 0.35, 0.43
        assert float(res.ux[res.contact].mean()) > 0
    assert res.slip_state == "gross"


@pytest.mark.parametrize("kw", [dict(interface="no_slip"), dict(interface="coulomb", mu=0.5, shear=(0.02, 0.0))])
def test_alternation_stops_where_a_converged_one_ends(kw):
    """The normal-tangential alternation stops once the next re-solve would move the pressure by < tol / 3 (an
    estimate from how much the traction still changes): on a thin, nearly incompressible gel (strong coupling:
    no-slip +22% force at equal depth) that matches an alternation run to a 100x tighter tolerance. (With < tol
    the no-slip force was 0.14% low here.)"""
    s = flat_gel(96, 96, 0.05, E=1.0, nu=0.49, h=1.0)
    probe = shapes.heightfield(s.grid, f"sphere:r={R}", x=0.1, y=-0.05)
    fast = press(s, probe, depth=0.3, stride=1, **kw)
    tight = press(s, probe, depth=0.3, stride=1, tol=1e-5, **kw)
    assert fast.converged and tight.converged
    free = press(s, probe, depth=0.3, stride=1)
    assert fast.force_N > 1.05 * free.force_N  # the coupling is strong here
    assert abs(fast.force_N / tight.force_N - 1) < 1e-3  # measured: no-slip -0.04%, Coulomb -0.02%
    assert abs(fast.shear_force_N[0] - tight.shear_force_N[0]) < 1e-3 * max(abs(tight.shear_force_N[0]), 1e-3)
    du = float((fast.ux - tight.ux).pow(2).mean().sqrt() / tight.ux.pow(2).mean().sqrt())
    assert du < 1e-2
