"""Fit the fast model's large-strain stiffening (tacsim.mechanics.large_strain) to the finite-strain FEM.

For spheres pressed into bonded layers (frictionless) over a grid of sphere radius / thickness R/h, Poisson ratio
nu and nominal strain depth / h, the ratio of the finite-strain FEM's force to the linear fast model's at the same
depth, fitted per nu as a polynomial in the strain and in the log of the fast model's own contact measure
a^2 / (depth h) (the engine knows the depth and the contact area of any probe, not a radius). Prints the
coefficients table that tacsim/mechanics/large_strain.py holds, and the fit's residuals.

    python bench/fit_large_strain.py --data /tmp/ls_fit.json     # ~15 min on 2 cores, then the fit
    python bench/fit_large_strain.py --data /tmp/ls_fit.json     # again: the fit only (the data is kept)
"""
import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_large_strain import E, fem_mesh, flat_gel, press, shapes  # noqa: E402

from tacsim.mechanics import large_strain  # noqa: E402
from tacsim.mechanics.fem_hyperelastic import HyperelasticLayer  # noqa: E402

STRAINS = tuple(np.round(np.arange(0.05, 0.751, 0.05), 3))
RATIOS = (0.5, 1.0, 2.5, 5.0, 10.0)   # sphere radius / thickness (the results depend on nothing else)


def collect(path):
    rows = json.loads(path.read_text()) if path.exists() else []
    done = {(r["nu"], r["ratio"]) for r in rows}
    for nu in large_strain.NUS:
        for ratio in RATIOS:
            if (nu, ratio) in done:
                continue
            t0 = time.time()
            h = 2.0
            R = ratio * h
            mesh = fem_mesh(R, h)
            layer = HyperelasticLayer(E, nu, h, axisymmetric=True, **mesh)
            fe_rows = layer.press_circle(R, [s * h for s in STRAINS], partial=True)
            span = 2 * (mesh["fine_to"] + 2 * h)
            dx = min(0.05, math.sqrt(R * 0.05 * h) / 12)
            n = int(math.ceil(span / dx / 2)) * 2
            gel = flat_gel(n, n, dx, E=E, nu=min(nu, 0.4999), h=h)
            probe = shapes.heightfield(gel.grid, f"sphere:r={R}")
            for strain, fe in zip(STRAINS, fe_rows):
                fast = press(gel, probe, depth=fe.depth_mm, stride=1, large_strain=False)
                rows.append(dict(nu=nu, ratio=ratio, strain=float(strain), F_fe=fe.force_N, F_fast=fast.force_N,
                                 area=fast.contact_area_mm2, depth=fe.depth_mm, h=h))
            path.write_text(json.dumps(rows, indent=1))  # resumable: each finished case is kept
            print(f"nu {nu} R/h {ratio}: {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    return rows


def fit(rows):
    coef, worst = {}, {}
    for nu in large_strain.NUS:
        sel = [r for r in rows if r["nu"] == nu]
        eps = np.array([r["strain"] for r in sel])
        shape = np.array([large_strain.contact_measure(r["area"], r["depth"], r["h"]) for r in sel])
        y = np.log(np.array([r["F_fe"] / r["F_fast"] for r in sel]))
        X = large_strain.features(eps, shape)
        c, *_ = np.linalg.lstsq(X, y, rcond=None)
        coef[nu] = c
        err = np.exp(X @ c - y) - 1
        worst[nu] = {"<=0.5": float(np.abs(err[eps <= 0.5 + 1e-9]).max()), "<=0.7": float(np.abs(err).max())}
    return coef, worst


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, type=Path, help="JSON of the FEM/fast rows (made if missing, resumed)")
    args = ap.parse_args(argv)
    coef, worst = fit(collect(args.data))
    print("COEFFICIENTS = {")
    for nu, c in coef.items():
        print(f"    {nu}: ({', '.join(f'{v:.6g}' for v in c)}),")
    print("}")
    print("| nu | worst fit error, strain <= 0.5 | worst, strain <= 0.7 |\n|---|---|---|")
    for nu, w in worst.items():
        print(f"| {nu} | {w['<=0.5']:.2%} | {w['<=0.7']:.2%} |")


if __name__ == "__main__":
    main()
