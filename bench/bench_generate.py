"""End-to-end generation throughput (rasterisation, contact, optics, JPEG, shard write) of `tacsim generate`
for the gantry and Franka protocols with 1 and 2 workers.

    .venv/bin/python bench/bench_generate.py [--frames 300] [--sensor mini]

Each run writes a fresh dataset to a temporary folder; the time includes process start-up of the workers
and shard assembly (the figure a user sees), but not the parent's own imports.
"""
import argparse
import shutil
import sys
import tempfile
import time

from tacsim.cli import main as tacsim


def run(argv):
    out = tempfile.mkdtemp(prefix="tacsim_bench_")
    t0 = time.perf_counter()
    rc = tacsim(argv + ["--out", out])
    dt = time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    if rc:
        sys.exit(rc)
    return dt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--sensor", default="mini")
    ap.add_argument("--skip-franka", action="store_true")
    a = ap.parse_args()
    # warm the Taichi offline cache so compile time is not counted
    run(["generate", "--sensor", a.sensor, "--probes", "6", "-n", "10"])
    rows = []
    for workers in (1, 2):
        dt = run(["generate", "--sensor", a.sensor, "--probes", "6", "-n", str(a.frames), "--workers", str(workers)])
        rows.append(("gantry, 6 textured probes", workers, a.frames, dt))
    if not a.skip_franka:
        steps = 10
        for workers in (1, 2):
            n = a.frames // 2  # two sensors per step
            dt = run(["generate", "--protocol", "franka", "--sensor", a.sensor, "--tools", "screwdriver", "wrench",
                      "-n", str(max(steps, n // 2)), "--steps", str(steps), "--workers", str(workers)])
            frames = 2 * 2 * steps * max(1, -(-max(steps, n // 2) // steps))
            rows.append(("franka, 2 tools x 2 fingertips", workers, frames, dt))
    print(f"\n## End-to-end `tacsim generate` on {a.sensor}")
    print(f"{'protocol':34s}{'workers':>8s}{'frames':>8s}{'seconds':>9s}{'frames/s':>10s}")
    for name, w, n, dt in rows:
        print(f"{name:34s}{w:>8d}{n:>8d}{dt:>9.1f}{n / dt:>10.1f}")


if __name__ == "__main__":
    main()
