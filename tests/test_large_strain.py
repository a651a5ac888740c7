"""The fast model's large-strain correction against the finite-strain reference, and its consistency in the
engine (force and depth control, the batched path)."""
import math

import numpy as np
import pytest
from flatgel import flat_gel

from tacsim.mechanics import shapes
from tacsim.mechanics.batch import press_batch
from tacsim.mechanics.engine import press
from tacsim.mechanics.fem_hyperelastic import HyperelasticLayer
from tacsim.mechanics.large_strain import stiffening

# a case the fit never saw (bench/fit_large_strain.py fits R/h 0.5, 1, 2.5, 5, 10 at nu 0.45, 0.48, 0.49, 0.5)
E, NU, H, R = 1.0, 0.485, 2.5, 4.0


@pytest.fixture(scope="module")
def gel():
    g = flat_gel(200, 200, 0.08, E=E, nu=NU, h=H)
    return g, shapes.heightfield(g.grid, f"sphere:r={R}")


def test_fast_model_force_at_strain_half_is_within_3_percent_of_the_finite_strain_fem(gel):
    g, probe = gel
    depth = 0.5 * H
    fe = HyperelasticLayer(E, NU, H, L=14.0, fine_to=3.5, h_fine=0.15).press_circle(R, [0.6, depth],
                                                                                     first_step=0.3)[-1]
    fast = press(g, probe, depth=depth, stride=1)
    linear = press(g, probe, depth=depth, stride=1, large_strain=False)
    assert abs(fast.force_N / fe.force_N - 1) < 0.03
    assert fast.force_N > linear.force_N * 1.02  # the correction did the work: linear alone is further off
    assert abs(linear.force_N / fe.force_N - 1) > abs(fast.force_N / fe.force_N - 1)
    # the surface at that depth is the linear one's (the correction scales loads, not shapes), within 2 % of the
    # depth of the finite-strain surface along a radius
    row = g.grid.ny // 2
    x = g.grid.x.numpy()
    keep = (x >= 0) & (x < 3 * fe.contact_radius_deformed_mm)
    z_fe = np.interp(x[keep], fe.x + fe.ux, fe.uz)
    assert np.sqrt(np.mean((-fast.uz[row].numpy()[keep] - z_fe) ** 2)) < 0.02 * depth
    assert fast.uz.sub(linear.uz).abs().max() < 1e-6


def test_force_and_depth_control_agree_and_the_batch_matches(gel):
    g, probe = gel
    by_depth = press(g, probe, depth=1.5, stride=1)
    by_force = press(g, probe, force=by_depth.force_N, stride=1)
    assert by_force.force_N == pytest.approx(by_depth.force_N, rel=1e-3)
    assert by_force.depth_mm == pytest.approx(1.5, rel=2e-3)
    assert by_force.pressure.sum().item() * 0.08 ** 2 == pytest.approx(by_force.force_N, rel=1e-3)
    batched = press_batch(g, [probe], [by_depth.force_N])[0]
    assert batched.depth_mm == pytest.approx(by_force.depth_mm, rel=2e-3)
    assert batched.force_N == pytest.approx(by_force.force_N, rel=2e-3)


def test_stiffening_is_one_at_small_strain_and_on_a_half_space():
    assert stiffening(0.0, 1.0, 2.0, 0.49) == 1.0
    assert stiffening(1.0, 5.0, math.inf, 0.49) == 1.0
    assert abs(stiffening(0.02, 0.1 * math.pi, 2.0, 0.49) - 1) < 0.01
