"""Contact mechanics: validation against closed forms and a finite-element reference, and press speed at 240x320.

    .venv/bin/python bench/bench_mechanics.py [--quick] [--fem-only | --interface-only] [--old DIR]

Table 1: Hertz (sphere on a thick layer), Boussinesq flat punch, layer-thickness monotonicity, grid halving.
Table 2 (needs scikit-fem, the test extra): the layer kernels against plane-strain finite elements (strip loads,
normal and tangential, by nu and b/h), sphere force-depth frictionless and no-slip against axisymmetric finite
elements (by nu and a/h), Cattaneo-Mindlin partial slip on a half-space.
Table 3: force-controlled press time on `mini` by interface (frictionless / no-slip / Coulomb mu 0.5 and 1, with and
without a shear), against the frictionless press of the engine before friction (commit 0722a3e, checked out at
--old DIR: `git worktree add /tmp/tacsim-0722a3e 0722a3e`); each engine in a process of its own, cases interleaved
press by press so that machine load hits all alike.
Table 4: frames/s of force-controlled presses on a 240x320 sensor (the built-in `mini`), split into
mechanics (rasterise/analytic probe + contact solve + displacement fields), optics (render) and JPEG encoding.
"""
import argparse
import math
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from flatgel import flat_gel  # noqa: E402

from tacsim.mechanics import shapes  # noqa: E402
from tacsim.mechanics.engine import press  # noqa: E402


def row(*cols, widths=(34, 14, 14, 10)):
    print("  ".join(str(c).ljust(w) for c, w in zip(cols, widths)))


def validation():
    estar, nu = 0.3, 0.45
    E = estar * (1 - nu * nu)
    print("\n## Validation against closed-form solutions (grid 0.05 mm, 240x240)")
    row("case", "simulated", "closed form", "error")
    s = flat_gel(240, 240, 0.05, E=E, nu=nu, h=1e9)
    R = 6.0
    for F in (0.3, 1.0, 2.1):
        res = press(s, shapes.heightfield(s.grid, f"paraboloid:r={R}"), force=F)
        d = (3 * F / (4 * estar * math.sqrt(R))) ** (2 / 3)
        a = math.sqrt(R * d)
        row(f"Hertz R=6 F={F} N: depth (mm)", f"{res.depth_mm:.4f}", f"{d:.4f}", f"{res.depth_mm / d - 1:+.2%}")
        ar = math.sqrt(res.contact_area_mm2 / math.pi)
        row(f"Hertz R=6 F={F} N: radius (mm)", f"{ar:.4f}", f"{a:.4f}", f"{ar / a - 1:+.2%}")
    for a in (1.0, 2.0):
        res = press(s, shapes.heightfield(s.grid, f"punch:r={a}"), depth=0.1)
        f = 2 * estar * a * 0.1
        row(f"flat punch a={a} d=0.1: force (N)", f"{res.force_N:.4f}", f"{f:.4f}", f"{res.force_N / f - 1:+.2%}")
    print("\n## Layer thickness at equal depth (sphere r=4, depth 0.5 mm, E*=0.3 MPa, nu=0.45)")
    row("thickness h (mm)", "force (N)", "vs half-space")
    half = None
    for h in (1e9, 8.0, 4.0, 2.0, 1.0):
        g = flat_gel(160, 160, 0.075, E=E, nu=nu, h=h)
        f = press(g, shapes.heightfield(g.grid, "sphere:r=4"), depth=0.5).force_N
        half = half or f
        row("half-space" if h > 1e6 else h, f"{f:.4f}", f"x{f / half:.3f}")
    print("\n## Grid halving (sphere r=4, depth 0.4 mm, h=2 mm)")
    row("dx (mm)", "force (N)", "change")
    prev = None
    for dx, n in ((0.1, 90), (0.05, 180), (0.025, 360)):
        g = flat_gel(n, n, dx, E=E, nu=nu, h=2.0)
        f = press(g, shapes.heightfield(g.grid, "sphere:r=4"), depth=0.4).force_N
        row(dx, f"{f:.5f}", "" if prev is None else f"{f / prev - 1:+.3%}")
        prev = f


def fem_tables():
    from tacsim.mechanics import layer_kernel
    from tacsim.mechanics.fem import LayerFEM

    E = 1.0
    print("\n## Layer kernels vs plane-strain finite elements (Taylor-Hood P2/P1, strip load |x| < b, grid 0.05 mm)")
    print("max profile error / max displacement; tangential: u_x under a shear traction, normal: u_z under pressure")
    row("nu, h (mm), b/h", "tangential", "normal", "min u_x / max", widths=(20, 12, 12, 14))
    for nu in (0.45, 0.49):
        for h, b in ((2.0, 1.0), (1.0, 1.0), (1.0, 2.0)):
            fem = LayerFEM(E, nu, h, L=12 * h + b, fine_to=b + 2 * h, h_fine=0.05)
            sh = fem.traction(shear=lambda x: np.where(abs(x) < b, 1.0, 0.0))
            no = fem.traction(pressure=lambda x: np.where(abs(x) < b, 1.0, 0.0))
            dx = 0.05
            ny, nx = int(round(16 * h / dx)) | 1, (int(round((2 * b + 10 * h) / dx)) // 2) * 2
            x = (np.arange(nx) - (nx - 1) / 2) * dx
            q = torch.zeros((ny, nx))
            q[:, torch.from_numpy(np.abs(x) < b)] = 1.0
            shape, spec = layer_kernel.spectra((ny, nx), (ny, nx), dx, E, nu, h, "cpu", ("xx", "n"))
            Q = torch.fft.rfft2(q, s=shape)
            ut = torch.fft.irfft2(Q * spec["xx"], s=shape)[ny // 2, :nx].double().numpy()
            un = torch.fft.irfft2(Q * spec["n"], s=shape)[ny // 2, :nx].double().numpy()
            ft, fn = np.interp(x, sh.x, sh.ux), np.interp(x, no.x, -no.uy)
            row(f"{nu}, {h}, {b / h:g}", f"{np.abs(ut - ft).max() / ft.max():.2%}",
                f"{np.abs(un - fn).max() / fn.max():.2%}", f"{ut.min() / ut.max():+.3f}", widths=(20, 12, 12, 14))
    print("\n## Sphere r=4 force at equal depth vs axisymmetric finite elements (E=1 MPa; engine grid 0.05 mm)")
    row("nu, h, depth (a/h)", "FEM free N", "engine", "FEM no-slip N", "engine", "no-slip/free",
        widths=(22, 11, 9, 14, 9, 12))
    R = 4.0

    def gap(r):
        return R - np.sqrt(np.maximum(R * R - r * r, 0.0))
    for nu in (0.45, 0.49):
        for h, d in ((4.0, 0.8), (2.0, 0.5), (1.0, 0.3), (1.0, 0.6)):
            fem = LayerFEM(E, nu, h, L=10 * h + 4, fine_to=3.0, h_fine=0.05, axisymmetric=True)
            ff, a, _ = fem.probe(gap, d)
            fb, _, _ = fem.probe(gap, d, no_slip=True)
            g = flat_gel(128, 128, 0.05, E=E, nu=nu, h=h)
            probe = shapes.heightfield(g.grid, f"sphere:r={R}")
            ef = press(g, probe, depth=d, stride=1, large_strain=False).force_N  # linear vs linear FEM
            eb = press(g, probe, depth=d, stride=1, interface="no_slip", large_strain=False).force_N
            row(f"{nu}, {h}, {d} ({a / h:.2f})", f"{ff:.4f}", f"{ef / ff - 1:+.2%}", f"{fb:.4f}", f"{eb / fb - 1:+.2%}",
                f"x{fb / ff:.3f}", widths=(22, 11, 9, 14, 9, 12))
    print("\n## Cattaneo-Mindlin: paraboloid r=10 on a half-space (nu=0.4999), P=0.5 N, mu=0.5, grid 0.05 mm")
    row("Q/(mu P) target", "Q/(mu P)", "c/a", "(1-Q/muP)^(1/3)", "error", widths=(16, 10, 8, 16, 8))
    nu, mu, P = 0.4999, 0.5, 0.5
    g = flat_gel(128, 128, 0.05, E=E, nu=nu, h=1e9)
    probe = shapes.heightfield(g.grid, "paraboloid:r=10")
    a = math.sqrt(press(g, probe, force=P).contact_area_mm2 / math.pi)
    G = E / (2 * (1 + nu))
    for ratio in (0.3, 0.6, 0.8, 0.95):
        shift = 3 * mu * P * (2 - nu) / (16 * G * a) * (1 - (1 - ratio) ** (2 / 3))
        res = press(g, probe, force=P, shear=(shift, 0.0), interface="coulomb", mu=mu)
        Qr = res.shear_force_N[0] / (mu * P)
        c = math.sqrt(float(res.stick.sum()) * 0.05 ** 2 / math.pi) / a
        th = (1 - Qr) ** (1 / 3)
        row(ratio, f"{Qr:.4f}", f"{c:.4f}", f"{th:.4f}", f"{c / th - 1:+.2%}", widths=(16, 10, 8, 16, 8))


INTERFACE_CASES = [  # (label, engine, press keywords); "old": the engine at --old (before friction existed)
    ("frictionless", "old", {}),
    ("frictionless", "now", {}),
    ("frictionless, shear 0.1 mm", "now", dict(shear=[0.1, 0.0])),
    ("no_slip", "now", dict(interface="no_slip")),
    ("no_slip, shear 0.1 mm", "now", dict(interface="no_slip", shear=[0.1, 0.0])),
    ("coulomb mu=0.5", "now", dict(interface="coulomb", mu=0.5)),
    ("coulomb mu=1.0", "now", dict(interface="coulomb", mu=1.0)),
    ("coulomb mu=0.5, shear 0.1 mm", "now", dict(interface="coulomb", mu=0.5, shear=[0.1, 0.0])),
    ("coulomb mu=1.0, shear 0.1 mm", "now", dict(interface="coulomb", mu=1.0, shear=[0.1, 0.0])),
]


def _import_checkout(root):
    """press, shapes and load_sensor of the checkout at `root`. Another checkout's tacsim (e.g. commit 0722a3e,
    before friction: tacsim/engine.py, sensors/ beside it) is imported under its own name in place of the
    installed one, so each engine runs in a process of its own."""
    import importlib
    import importlib.util

    here = os.path.realpath(os.path.join(os.path.dirname(__file__), ".."))
    if os.path.realpath(root) != here:
        sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__]  # the installed tree
        for name, sub in (("tacsim", "tacsim"), ("tacsim.sensors", "sensors"), ("tacsim.probes", "probes")):
            spec = importlib.util.spec_from_file_location(name, os.path.join(root, sub, "__init__.py"),
                                                          submodule_search_locations=[os.path.join(root, sub)])
            mod = importlib.util.module_from_spec(spec)
            sys.modules[name] = mod
            spec.loader.exec_module(mod)
    old_layout = os.path.exists(os.path.join(root, "tacsim", "engine.py"))
    pkg = "tacsim" if old_layout else "tacsim.mechanics"
    engine = importlib.import_module(f"{pkg}.engine")
    from tacsim.sensors import load_sensor
    return engine.press, importlib.import_module(f"{pkg}.shapes"), load_sensor


def press_worker(root):
    """Serve timed presses on `mini`: one JSON line in ({"x", "y", "force", "kw"}), one out ({"ms", "iterations"})."""
    import json

    press_fn, shp, load_sensor = _import_checkout(root)
    sensor = load_sensor("mini")
    print(json.dumps({"ready": root}), flush=True)
    for line in sys.stdin:
        job = json.loads(line)
        probe = shp.heightfield(sensor.grid, "sphere:r=5", x=job["x"], y=job["y"])
        t0 = time.perf_counter()
        res = press_fn(sensor, probe, force=job["force"], **job["kw"])
        ms = 1e3 * (time.perf_counter() - t0)
        print(json.dumps({"ms": ms, "iterations": res.iterations}), flush=True)


def interface_speed(n_frames, rounds, old_root):
    """Each engine in a worker process of its own (pinned to one core, one thread), driven in lockstep: every
    press is timed inside its worker, the cases of one draw run back to back (order alternating), so load from
    other jobs falls on all alike. Ratios are medians of per-draw ratios to the old frictionless press."""
    import json
    import subprocess

    from tacsim.sensors import load_sensor

    here = os.path.realpath(os.path.join(os.path.dirname(__file__), ".."))
    roots = {"now": here}
    if old_root:
        roots["old"] = os.path.realpath(old_root)
    cases = [c for c in INTERFACE_CASES if c[1] in roots]
    env = dict(os.environ, TACSIM_TI_THREADS="1", TACSIM_TORCH_THREADS="1", OMP_NUM_THREADS="1",
               OMP_WAIT_POLICY="PASSIVE")
    core = sorted(os.sched_getaffinity(0))[-1]
    workers = {}
    for name, root in roots.items():
        w = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker", root], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, env=env, cwd="/")
        os.sched_setaffinity(w.pid, {core})
        workers[name] = w

    def reply(w):  # an old Taichi prints its banner on stdout: the replies are the JSON lines
        while True:
            line = w.stdout.readline()
            if not line:
                raise SystemExit("bench: a press worker died (see its error above)")
            if line.startswith("{"):
                return json.loads(line)

    def run(engine, x, y, f, kw):
        w = workers[engine]
        w.stdin.write(json.dumps(dict(x=x, y=y, force=f, kw=kw)) + "\n")
        w.stdin.flush()
        return reply(w)

    for w in workers.values():
        reply(w)
    sensor = load_sensor("mini")
    lo, hi = sensor.force_range_N
    for _, engine, kw in cases:  # warm-up: kernels compiled, spectra cached
        run(engine, 0.0, 0.0, lo, kw)
    rng = np.random.default_rng(0)
    draws = [(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(lo, hi)) for _ in range(n_frames)]
    times = [[] for _ in cases]
    its = [[] for _ in cases]
    for r in range(rounds):
        for k, (x, y, f) in enumerate(draws):
            order = list(enumerate(cases))
            for i, (_, engine, kw) in (order if (k + r) % 2 == 0 else order[::-1]):
                out = run(engine, x, y, f, kw)
                times[i].append(out["ms"])
                its[i].append(out["iterations"])
    for w in workers.values():
        w.stdin.close()
        w.wait()
    base_name = "0722a3e frictionless" if old_root else "frictionless now"
    base = np.array(times[0])
    print(f"\n## Force-controlled press on `mini` by interface (sphere r=5, {n_frames} draws x {rounds} rounds, "
          f"forces {lo}-{hi} N, stride 2; one thread, each engine in its own process on core {core}; "
          f"load average {os.getloadavg()[0]:.1f})")
    print(f"ratio: median over draws of ms / ms of the {base_name} press on the same draw"
          + ("" if old_root else " (no --old checkout given: the engine before friction is not in this table)"))
    row("interface", "engine", "median ms", f"x {base_name}", "iterations", widths=(30, 8, 10, 24, 10))
    for (label, engine, _), t, n in zip(cases, times, its):
        t = np.array(t)
        row(label, "0722a3e" if engine == "old" else "now", f"{np.median(t):.1f}", f"x{np.median(t / base):.2f}",
            f"{np.mean(n):.0f}", widths=(30, 8, 10, 24, 10))


def speed(n_frames):
    import cv2

    from tacsim.probes import raster
    from tacsim.probes import gantry_probes
    from tacsim.sensors import load_sensor

    sensor = load_sensor("mini")
    rng = np.random.default_rng(0)
    lo, hi = sensor.force_range_N
    xmin, xmax, ymin, ymax = sensor.grid.active_xy_mm
    probes = gantry_probes()
    cases = [("sphere r=5 (smooth)", lambda x, y, r: shapes.heightfield(sensor.grid, "sphere:r=5", x=x, y=y)),
             ("dimples r=4 (textured field)",
              lambda x, y, r: shapes.heightfield(sensor.grid, "dimples:r=4,pitch=1,depth=0.2", x=x, y=y, rot=r))]
    for p in probes:
        cases.append((f"gantry probe {p.name} (mesh)",
                      lambda x, y, r, m=p.mesh: raster.heightfield(sensor.grid, m, raster.pose_matrix(x, y, 0, r))))
    print(f"\n## Force-controlled presses on `mini` ({sensor.grid.ny}x{sensor.grid.nx} grid, "
          f"{sensor.image_size[0]}x{sensor.image_size[1]} image), {n_frames} frames each, torch threads "
          f"{torch.get_num_threads()}")
    print("  ".join(s.ljust(w) for s, w in zip(("probe", "mech ms", "optics ms", "jpeg ms", "frames/s", "CG it"),
                                                 (32, 9, 10, 8, 9, 6))))
    for name, make in cases:
        sensor.render(press(sensor, make(0.0, 0.0, 0.0), force=lo), rng=rng)  # warm-up: kernels compiled, caches
        tm = to = tj = 0.0
        its = []
        for _ in range(n_frames):
            x, y = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
            t0 = time.perf_counter()
            res = press(sensor, make(x, y, rng.uniform(0, 360)), force=rng.uniform(lo, hi))
            t1 = time.perf_counter()
            img = sensor.render(res, rng=rng)
            t2 = time.perf_counter()
            cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
            t3 = time.perf_counter()
            tm += t1 - t0
            to += t2 - t1
            tj += t3 - t2
            its.append(res.iterations)
        n = n_frames
        fps = n / (tm + to + tj)
        print("  ".join(s.ljust(w) for s, w in zip(
            (name, f"{1e3 * tm / n:.1f}", f"{1e3 * to / n:.1f}", f"{1e3 * tj / n:.1f}", f"{fps:.1f}",
             f"{np.mean(its):.0f}"), (32, 9, 10, 8, 9, 6))))


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        press_worker(sys.argv[2])
        sys.exit(0)
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer frames, no validation table")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--fem-only", action="store_true", help="only the finite-element and interface tables")
    ap.add_argument("--interface-only", action="store_true", help="only the press-speed-by-interface table")
    ap.add_argument("--rounds", type=int, default=3, help="rounds over the draws in the interface table")
    ap.add_argument("--old", metavar="DIR", help="a checkout of the engine before friction, for the interface "
                    "table's baseline: git worktree add /tmp/tacsim-0722a3e 0722a3e")
    a = ap.parse_args()
    if a.old and not os.path.isdir(os.path.join(a.old, "tacsim")):
        print(f"bench_mechanics: --old {a.old}: not a tacsim checkout (no tacsim/ folder in it)", file=sys.stderr)
        sys.exit(2)
    only = a.interface_only
    if not a.quick and not a.fem_only and not only:
        validation()
    if not a.quick and not only:
        fem_tables()
    interface_speed(5 if a.quick else a.frames, 1 if a.quick else a.rounds, a.old)
    if not a.fem_only and not only:
        speed(5 if a.quick else a.frames)
