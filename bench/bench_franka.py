"""Franka protocol throughput: the robot part (IK, accept/reject, rasterising both sides) per tool, and the
press + render per side that follows it, for comparison.

    .venv/bin/python bench/bench_franka.py [--sensor mini] [--steps 40] [--press-steps 4] [--repeats 2]
                                           [--tools box,screwdriver,key,wrench] [--translation 3] [--rotation 3,15,3]

Prints one row per tool: accepted steps/s of the robot part (each step = both sensors), where the time goes
(IK, rasteriser, the rest: FK, gap checks, bookkeeping), the rejections, and press+render ms per sample.
Timings are the best of --repeats runs.
"""
import argparse
import time

import numpy as np
import torch

from tacsim.protocols import franka
from tacsim.protocols.franka_robot import PandaRobot
from tacsim.probes import tool_objects
from tacsim.sensors import load_sensor


class Timer:
    """Accumulates the wall time spent in one method of one object."""

    def __init__(self, obj, name):
        self.total = 0.0
        inner = getattr(obj, name)

        def timed(*a, **kw):
            t = time.perf_counter()
            try:
                return inner(*a, **kw)
            finally:
                self.total += time.perf_counter() - t

        setattr(obj, name, timed)


def per_axis(text):
    values = [float(v) for v in text.split(",")]
    return values[0] if len(values) == 1 else values


def robot_run(rig, traj_id, n_steps):
    ik = Timer(rig.robot, "solve_ik")
    raster = Timer(rig, "_heightfield")
    before = dict(rig.stats)
    t = time.perf_counter()
    steps = list(rig.trajectory(traj_id, n_steps))
    wall = time.perf_counter() - t
    # Undo the wrappers so the next run times afresh.
    del rig.robot.solve_ik, rig._heightfield
    rejected = {r: rig.stats[r] - before[r] for r in franka.REJECT_REASONS}
    return steps, wall, ik.total, raster.total, rejected


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensor", default="mini")
    ap.add_argument("--tools", default="box,screwdriver,key,wrench,puzzle_piece")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--press-steps", type=int, default=4, help="steps pressed+rendered per tool (0: skip)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch intra-op threads (1: no contention on small arrays; 0: torch's default)")
    ap.add_argument("--translation", default="3", help="mm, one value or x,y,z of the grasp frame")
    ap.add_argument("--rotation", default=",".join(map(str, franka.ROTATION_DEG)), help="deg, one value or x,y,z")
    args = ap.parse_args()
    if args.torch_threads > 0:
        torch.set_num_threads(args.torch_threads)

    sensor = load_sensor(args.sensor)
    tools = {t.name: t for t in tool_objects()}
    t = time.perf_counter()
    PandaRobot().close()
    print(f"pybullet Panda load: {1000 * (time.perf_counter() - t):.0f} ms; sensor {sensor.name} grid "
          f"{sensor.grid.ny}x{sensor.grid.nx} at {sensor.grid.dx_mm} mm; torch threads {torch.get_num_threads()}\n")
    header = (f"{'tool':<14}{'faces':>7}{'init s':>8}{'steps/s':>9}{'ms/step':>9}{'IK ms':>8}{'raster ms':>11}"
              f"{'other ms':>10}{'rejected':>10}{'press+render ms/side':>22}")
    print(header)
    print("-" * len(header))
    for name in args.tools.split(","):
        tool = tools[name]
        t = time.perf_counter()
        rig = franka.FrankaRig(sensor, tool, init_pose=0, seed=0, translation_mm=per_axis(args.translation),
                               rotation_deg=per_axis(args.rotation))
        init_s = time.perf_counter() - t
        list(rig.trajectory(999, 2))  # warm-up: kernels compiled, mesh uploaded
        best = None
        for r in range(args.repeats):
            steps, wall, ik, raster, rejected = robot_run(rig, r, args.steps)
            if best is None or wall < best[1]:
                best = (steps, wall, ik, raster, rejected)
        steps, wall, ik, raster, rejected = best
        n = args.steps
        press_ms = float("nan")
        if args.press_steps > 0:
            rng = np.random.default_rng(0)
            sample_steps = steps[: 2 * args.press_steps]
            franka.press_step(sensor, sample_steps[0], rng)  # warm-up
            t = time.perf_counter()
            for s in sample_steps:
                franka.press_step(sensor, s, rng)
            press_ms = 1000 * (time.perf_counter() - t) / len(sample_steps)
        print(f"{name:<14}{len(tool.mesh.faces):>7}{init_s:>8.2f}{n / wall:>9.1f}{1000 * wall / n:>9.1f}"
              f"{1000 * ik / n:>8.1f}{1000 * raster / n:>11.1f}{1000 * (wall - ik - raster) / n:>10.1f}"
              f"{sum(rejected.values()):>10}{press_ms:>22.1f}")
        rig.close()
    print("\nsteps/s: accepted exploration steps per second of the robot part (each = both sensors' height "
          "fields);\nraster ms: both sides together; press+render: one sample (one side), force-controlled.")


if __name__ == "__main__":
    main()
