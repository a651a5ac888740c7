"""Curved gels (dome, finger): the error of the engine's flat-layer approximation against finite elements.

    .venv/bin/python bench/bench_curved.py        (needs scikit-fem, the test extra; ~5 min on 2 cores)

The engine solves a dome or finger gel as a flat layer of the spec's thickness over the x-y projection, with
vertical gaps and vertical displacements. The reference is a curved layer of the same thickness bonded to a
concentric rigid core (tacsim.mechanics.fem.CurvedLayerFEM), pressed vertically by a rigid cylinder (plane strain:
the finger's cross-section, and a proxy for a dome's) or, at a dome's apex, a sphere (axisymmetric). Two
references: contact linearised along the vertical (as the engine does; isolates the layer's curvature and the
slope) and along the probe's normal. Error = flat-layer force / curved-layer force - 1 at equal depth;
"engine (local h)": the flat layer of the thickness the engine now solves a curved gel's press on
(tacsim.mechanics.engine.curved_layer_thickness), against the vertical reference.
"""
import math

import numpy as np

from tacsim.mechanics.engine import curved_layer_thickness
from tacsim.mechanics.fem import CurvedLayerFEM, LayerFEM
from tacsim.sensors import load_spec

RP = 4.0      # probe radius (mm)
DEPTH = 0.3   # mm from first touch
E = 1.0       # the force ratios do not depend on E


def flat_approx(R, h, nu, x0, axisymmetric=False, h_layer=None):
    """A flat layer of h_layer (default h), vertical gap between the probe underside and the curved surface: the
    engine's model (its layer kernel is this FEM's to 0.1 %, docs/mechanics.md)."""
    fl = LayerFEM(E, nu, h if h_layer is None else h_layer, L=x0 + 14, fine_to=x0 + 3, h_fine=0.05, axisymmetric=axisymmetric)
    xs = fl.surface_x()
    surf = -(R - np.sqrt(np.maximum(R * R - xs * xs, 0.0)))
    under = np.where(np.abs(xs - x0) < RP, -np.sqrt(np.maximum(RP ** 2 - (xs - x0) ** 2, 0.0)), 1e3)
    g = under - surf
    g = g - g.min()
    return fl.probe(lambda x: np.interp(x, xs, g), DEPTH)[0]


def curved(R, h, nu, x0, axisymmetric=False):
    th0 = math.asin(min(x0 / R, 0.99))
    fem = CurvedLayerFEM(E, nu, R, h, theta_max_deg=min(85.0, math.degrees(th0 + 12.0 / R)), h_fine=0.05,
                         axisymmetric=axisymmetric, fine_from=th0 - 2.5 / R, fine_to=th0 + 2.5 / R)
    return fem.probe(RP, x0, DEPTH, vertical=True)[0], fem.probe(RP, x0, DEPTH)[0]


def row(*cols, widths=(14, 7, 6, 8, 7, 14, 14, 16, 16)):
    print("  ".join(str(c).ljust(w) for c, w in zip(cols, widths)))


def main():
    print(f"## Flat-layer approximation vs curved-layer FEM (probe r={RP} mm, depth {DEPTH} mm, nu from the spec)")
    row("sensor", "R mm", "h mm", "x0 mm", "slope", "err (vertical)", "err (normal)", "engine (local h)", "model")
    for name in ("gelsight_r15", "densetact", "gs_360", "finray_baby", "svelte"):
        spec = load_spec(name)
        gel = spec["gel"]
        R = gel.get("dome_radius_mm") or gel.get("finger_radius_x_mm")
        h, nu = gel["thickness_mm"], gel["nu"]
        edge = 0.5 * spec["mechanics"]["active_area_mm"][0]
        cases = [(0.0, False), (edge, False)]
        if gel["shape"] == "dome":
            cases.insert(0, (0.0, True))
        for x0, axi in cases:
            fv, fn = curved(R, h, nu, x0, axi)
            ff = flat_approx(R, h, nu, x0, axi)
            theta = math.asin(min(x0 / R, 0.99))
            # the engine's thickness at the contact (tacsim.mechanics.engine.layer_at; its smallest radius: a
            # finger's across x)
            fe = flat_approx(R, h, nu, x0, axi, curved_layer_thickness(h, R, math.tan(theta)))
            row(name, R, h, x0, f"{math.degrees(theta):.0f} deg", f"{ff / fv - 1:+.1%}", f"{ff / fn - 1:+.1%}",
                f"{fe / fv - 1:+.1%}", "axisym sphere" if axi else "plane-strain cyl")


if __name__ == "__main__":
    main()
