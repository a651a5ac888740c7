"""Batched presses (tacsim.mechanics.batch) on the GPU: frames/s of press + render at batch 1/16/64/256, beside
the single-press path, and the agreement of the two. One `device` run, well under 5 minutes:

    .venv/bin/python bench/bench_gpu.py [--sensor mini] [--batches 1 16 64 256] [--quick]

Runs on whatever `tacsim.runtime` picks (TACSIM_ARCH=auto: CUDA when torch sees a GPU, else the CPU), and says
which. Frames are rendered (Taichi) and JPEG-encoded as `tacsim generate` does; the timing is the steady state
after one warm-up batch of each size.
"""
import argparse
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sensor", default="mini")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64, 256])
    ap.add_argument("--quick", action="store_true", help="batches 1 and 4 only: a check that the bench runs")
    a = ap.parse_args()
    import torch

    from tacsim import runtime
    from tacsim.io import encode_jpeg
    from tacsim.mechanics.batch import press_batch
    from tacsim.mechanics.engine import press
    from tacsim.probes import gantry_probes
    from tacsim.protocols.gantry import Gantry, GantryParams, probe_heightfield
    from tacsim.sensors import load_sensor

    arch = runtime.ti_init()
    dev = runtime.device()
    name = torch.cuda.get_device_name(0) if str(dev).startswith("cuda") else "CPU"
    print(f"Taichi arch {arch}, torch device {dev} ({name}), torch {torch.__version__}")
    s = load_sensor(a.sensor)
    g = Gantry(s, gantry_probes(), GantryParams(n_probes=6, seed=0))
    batches = [1, 4] if a.quick else a.batches
    n_max = max(batches)
    placements = [g.placement(k) for k in range(2 * n_max)]
    zs = [probe_heightfield(s.grid, g.probes[p.probe_index], p.x, p.y, p.rot) for p in placements]
    fs = [p.force for p in placements]

    def frames(results, seeds):
        return [encode_jpeg(s.render(r, rng=np.random.default_rng(k)), 90) for r, k in zip(results, seeds)]

    def sync():
        if str(dev).startswith("cuda"):
            torch.cuda.synchronize()

    rows = []
    n_single = min(16, n_max)
    frames([press(s, z, force=f) for z, f in zip(zs[:2], fs[:2])], range(2))  # warm-up: kernels compile
    sync()
    t0 = time.perf_counter()
    single = [press(s, z, force=f) for z, f in zip(zs[:n_single], fs[:n_single])]
    sync()
    t_press = time.perf_counter() - t0
    frames(single, range(n_single))
    t_all = time.perf_counter() - t0
    rows.append(("single press", 1, n_single, n_single / t_press, n_single / t_all))
    for b in batches:
        press_batch(s, zs[n_max:n_max + b], fs[n_max:n_max + b])  # warm-up: this window size, FFT plans
        sync()
        t0 = time.perf_counter()
        res = press_batch(s, zs[:b], fs[:b])
        sync()
        t_press = time.perf_counter() - t0
        frames(res, range(b))
        t_all = time.perf_counter() - t0
        rows.append(("batched", b, b, b / t_press, b / t_all))
    check = press_batch(s, zs[:n_single], fs[:n_single])
    depth = max(abs(x.depth_mm - y.depth_mm) / max(x.depth_mm, 1e-9) for x, y in zip(single, check))
    grey = max(float(np.abs(s.render(x, noise=False).astype(int) - s.render(y, noise=False).astype(int)).max())
               for x, y in zip(single, check))
    print(f"\n## Presses of {a.sensor} ({s.grid.ny}x{s.grid.nx} grid, solve stride "
          f"{s.spec['mechanics'].get('solve_stride', 1)}), frictionless, force-controlled")
    print(f"{'path':14s}{'batch':>7s}{'presses':>9s}{'presses/s':>11s}{'frames/s (+render, JPEG)':>27s}")
    for path, b, n, pr, fr in rows:
        print(f"{path:14s}{b:>7d}{n:>9d}{pr:>11.1f}{fr:>27.1f}")
    print(f"\nbatched vs single on {n_single} presses: depth within {depth:.1e} (relative), noise-free frames "
          f"within {grey:.0f} grey level(s)")


if __name__ == "__main__":
    main()
