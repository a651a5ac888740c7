"""Milliseconds per height map from the Taichi z-buffer rasteriser, 2k-330k faces at 240x320 (and 480x640).

Meshes: icospheres (radius 4 mm) and the built-in gantry probes, pressed at random x/y/yaw. The first call per
mesh (upload + Taichi compile) is excluded; the table shows the best of `--repeats` runs of `--calls` calls.
Usage: python bench/bench_raster.py [--repeats 3] [--calls 20]
"""
import argparse
import os
import time
from types import SimpleNamespace

import numpy as np
import torch
import trimesh

from tacsim import runtime
from tacsim.probes import gantry_probes
from tacsim.probes.raster import heightfield, pose_matrix


def make_grid(ny, nx, dx):
    """The five SurfaceGrid attributes the rasteriser reads."""
    x = (torch.arange(nx, dtype=torch.float32) - (nx - 1) / 2) * dx
    y = (torch.arange(ny, dtype=torch.float32) - (ny - 1) / 2) * dx
    return SimpleNamespace(ny=ny, nx=nx, dx_mm=dx, x=x, y=y)


def time_mesh(grid, mesh, repeats, calls, rng):
    poses = [pose_matrix(*rng.uniform(-3, 3, 2), 0.0, rng.uniform(0, 360)) for _ in range(calls)]
    heightfield(grid, mesh, poses[0])  # upload + compile
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for pose in poses:
            h = heightfield(grid, mesh, pose)
        if h.is_cuda:
            torch.cuda.synchronize()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best * 1e3


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--calls", type=int, default=20)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    runtime.ti_init()
    meshes = [(f"icosphere s{s}", trimesh.creation.icosphere(subdivisions=s, radius=4.0)) for s in (3, 4, 5, 6, 7)]
    meshes += [(f"probe {p.name}", p.mesh) for p in gantry_probes()]
    print(f"arch={runtime.ti_init()}  cpus={os.cpu_count()}  load={os.getloadavg()[0]:.1f}  "
          f"best of {args.repeats} x {args.calls} calls")
    print(f"{'mesh':<22}{'faces':>9}{'240x320 ms':>13}{'480x640 ms':>13}")
    for name, mesh in meshes:
        t_small = time_mesh(make_grid(240, 320, 0.06), mesh, args.repeats, args.calls, rng)
        t_big = time_mesh(make_grid(480, 640, 0.03), mesh, args.repeats, args.calls, rng)
        print(f"{name:<22}{len(mesh.faces):>9}{t_small:>13.2f}{t_big:>13.2f}")


if __name__ == "__main__":
    main()
