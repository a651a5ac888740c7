"""Large strain: the fast layer model against the finite-strain (neo-Hookean) finite-element reference.

A rigid sphere of radius R pressed into a bonded gel layer of thickness h (frictionless), at nominal strains
depth / h up to 0.7. For each case: the force of the fast model (tacsim.mechanics.engine.press) with its
large-strain correction and without it (the linear layer kernel alone), of the linear FEM
(tacsim.mechanics.fem.LayerFEM) and of the finite-strain FEM
(tacsim.mechanics.fem_hyperelastic), the contact radius (the FEM's deformed edge against the fast model's
sqrt(area / pi)) and the surface shape (the deformed surface height along a radius, RMS difference over the
contact and 2 contact radii around it, as a fraction of the depth).

    python bench/bench_large_strain.py            # the table (~6 min on 2 cores)
    python bench/bench_large_strain.py --quick    # one case (~1 min)
"""
import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from flatgel import flat_gel  # noqa: E402  (the tests' bare flat gel: grid + material, no optics)

from tacsim.mechanics import shapes  # noqa: E402
from tacsim.mechanics.engine import press  # noqa: E402
from tacsim.mechanics.fem import LayerFEM  # noqa: E402
from tacsim.mechanics.fem_hyperelastic import HyperelasticLayer  # noqa: E402

E = 1.0
STRAINS = (0.1, 0.3, 0.5, 0.7)
# (sphere radius, thickness, nu): none of them on the correction's fitting grid (bench/fit_large_strain.py: R/h
# 0.5, 1, 2.5, 5, 10 at nu 0.45, 0.48, 0.49, 0.5), spheres of 1.5-10 mm on gels of 1-5 mm
CASES = [(4.0, 2.5, 0.485), (3.0, 1.5, 0.49), (8.0, 3.0, 0.48), (1.5, 1.0, 0.495), (6.0, 4.0, 0.46),
         (2.0, 3.0, 0.48), (10.0, 5.0, 0.47), (7.0, 1.0, 0.49)]
QUICK = [(4.0, 2.5, 0.485)]


def fem_mesh(R, h):
    """Cells of 1/25 of the largest contact radius (or h / 10) over 1.5 of it, graded beyond; the far side 8 h
    and 2 contact radii away. At R 5, h 2, strain 0.7: cells of 0.1 and 0.05 mm give forces 0.02 % apart."""
    a_max = math.sqrt(R * 0.7 * h) * 1.3
    return dict(L=8 * h + 2 * a_max, fine_to=1.5 * a_max, h_fine=min(a_max / 25, h / 10))


def surface_profile_rms(fe, fast, grid, depth):
    """RMS difference of the deformed surface height along +x (FE: nodes at X + u_x; fast: the grid's row
    through the centre) within 3 contact radii, over the depth."""
    xs_fe, zs_fe = fe.x + fe.ux, fe.uz
    row = grid.ny // 2
    x = grid.x.numpy()
    z_fast = -fast.uz[row].cpu().numpy()
    edge = 3 * fe.contact_radius_deformed_mm
    keep = (x >= 0) & (x <= edge)
    z_fe = np.interp(x[keep], xs_fe, zs_fe)
    return float(np.sqrt(np.mean((z_fast[keep] - z_fe) ** 2)) / depth)


def run(cases, log):
    rows = []
    for R, h, nu in cases:
        t0 = time.time()
        depths = [s * h for s in STRAINS]
        mesh = fem_mesh(R, h)
        # partial: a thin layer under a wide sphere may stop converging before strain 0.7 (the table says where)
        hyp = HyperelasticLayer(E, nu, h, axisymmetric=True, **mesh).press_circle(R, depths, partial=True)
        lin = LayerFEM(E, min(nu, 0.4999), h, axisymmetric=True, **mesh)  # its lambda is finite
        gap = lambda r: R - np.sqrt(np.maximum(R * R - r * r, 0.0))  # noqa: E731
        span = 2 * (mesh["fine_to"] + 2 * h)
        dx = min(0.05, math.sqrt(R * 0.1 * h) / 15)
        n = int(math.ceil(span / dx / 2)) * 2
        s = flat_gel(n, n, dx, E=E, nu=max(nu, 1e-3) if nu < 0.5 else 0.4999, h=h)
        probe = shapes.heightfield(s.grid, f"sphere:r={R}")
        for strain, fe in zip(STRAINS, hyp):
            d = fe.depth_mm
            f_lin = lin.probe(gap, d)[0] if d < R else math.nan  # its gap function ends at the sphere's equator
            fast = press(s, probe, depth=d, stride=1)
            linear = press(s, probe, depth=d, stride=1, large_strain=False)
            a_fast = math.sqrt(fast.contact_area_mm2 / math.pi)
            rows.append(dict(R=R, h=h, nu=nu, strain=strain, F_fe=fe.force_N, F_lin=f_lin, F_fast=fast.force_N,
                             F_fast_linear=linear.force_N,
                             a_fe=fe.contact_radius_deformed_mm, a_fast=a_fast,
                             shape=surface_profile_rms(fe, fast, s.grid, d)))
        for strain in STRAINS[len(hyp):]:
            rows.append(dict(R=R, h=h, nu=nu, strain=strain, F_fe=None))
        log(f"R {R} h {h} nu {nu}: {time.time() - t0:.0f} s")
    return rows


def speed(rounds=3):
    """ms per force-controlled press on the built-in `mini` (its six gantry probes at the centre, at 1.5 / 3.25 /
    5 N: strains up to ~0.5), with and without the correction, interleaved press by press (load hits both)."""
    from tacsim.probes import gantry_probes
    from tacsim.protocols.gantry import probe_heightfield
    from tacsim.sensors import load_sensor

    sensor = load_sensor("mini")
    fields = [probe_heightfield(sensor.grid, p, 0.0, 0.0, 0.0) for p in gantry_probes()]
    times = {True: [], False: []}
    strains = []
    for _ in range(rounds):
        for z in fields:
            for f in (1.5, 3.25, 5.0):
                for on in (False, True):
                    t = time.perf_counter()
                    res = press(sensor, z, force=f, large_strain=on)
                    times[on].append(time.perf_counter() - t)
                    if on:
                        strains.append(res.depth_mm / sensor.gel.thickness_mm)
    med = {k: float(np.median(v)) * 1e3 for k, v in times.items()}
    ratio = float(np.median(np.array(times[True]) / np.array(times[False])))
    return med, ratio, max(strains)


HEADER = ("| R mm | h mm | nu | strain | F finite-strain FEM (N) | linear FEM / it | fast, linear / it | "
          "**fast (corrected) / it** | contact radius fast / FEM | surface shape RMS / depth |\n"
          "|---|---|---|---|---|---|---|---|---|---|")


def table_row(r):
    if r["F_fe"] is None:
        return (f"| {r['R']:g} | {r['h']:g} | {r['nu']:g} | {r['strain']:.1f} | the finite-strain FEM did not "
                f"converge | | | | | |")
    return (f"| {r['R']:g} | {r['h']:g} | {r['nu']:g} | {r['strain']:.1f} | {r['F_fe']:.4g} | "
            f"{'n/a (depth > R)' if math.isnan(r['F_lin']) else format(r['F_lin'] / r['F_fe'] - 1, '+.1%')} | "
            f"{r['F_fast_linear'] / r['F_fe'] - 1:+.1%} | "
            f"**{r['F_fast'] / r['F_fe'] - 1:+.1%}** | {r['a_fast'] / r['a_fe'] - 1:+.1%} | {r['shape']:.3f} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one case")
    ap.add_argument("--json", metavar="PATH", help="also write the rows (numbers) to PATH")
    args = ap.parse_args(argv)
    print(HEADER, flush=True)
    rows = []
    for case in QUICK if args.quick else CASES:
        new = run([case], lambda m: print(m, file=sys.stderr, flush=True))
        rows += new
        print("\n".join(table_row(r) for r in new), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    med, ratio, top = speed(1 if args.quick else 3)
    print(f"\n| force-controlled press on mini (6 gantry probes x 1.5 / 3.25 / 5 N; strain up to {top:.2f}) | ms |"
          f"\n|---|---|\n| linear layer | {med[False]:.1f} |\n| with the large-strain correction | {med[True]:.1f} "
          f"(median ratio {ratio:.2f}) |")


if __name__ == "__main__":
    main()
