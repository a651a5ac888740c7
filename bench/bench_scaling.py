"""Scaling of `tacsim generate`: frames/s with --workers 1 and 2 (process pool) and with 1 and 2 local Ray
workers (`--ray`), and the projected wall time for FoTa's 3M frames on N such machines (`--part I/N` array jobs
or a Ray cluster: chunks are independent, so throughput adds up per machine).

    .venv/bin/python bench/bench_scaling.py [--frames 200] [--sensor mini] [--skip-ray]
    .venv/bin/python bench/bench_scaling.py --dataset-time [--sensors mini svelte wedge digit densetact]

--dataset-time: instead, the "how long will my dataset take" table: steady frames/s of each sensor, plain and
`--randomize`, with 1 and 2 workers, and the hours that gives for 100k and 3M frames on one machine.

Each mode runs the same job's chunks through generate's own runners (tacsim.dataset.generate.run_local,
tacsim.dataset.ray_launch.run_ray). "wall" includes starting the workers (and Ray); "steady" counts only the
chunks finished after each worker's first one (what a long run sees). Writing the chunks and assembling the
shards is timed separately, as the merge pass (`tacsim generate --part` + `tacsim merge`).
"""
import argparse
import os
import shutil
import tempfile
import time

from tacsim.cli import main as tacsim
from tacsim.dataset.generate import run_local
from tacsim.dataset.jobs import GenerateParams, make_job

FOTA_FRAMES = 3_000_000
DATASET_SIZES = (100_000, FOTA_FRAMES)


def time_runner(results, workers):
    """(frames, wall s, steady frames/s or None) of an iterator of (chunk id, samples)."""
    t0 = time.perf_counter()
    stamps = []
    for _, samples in results:
        stamps.append((time.perf_counter() - t0, len(samples)))
    wall = stamps[-1][0]
    frames = sum(n for _, n in stamps)
    later = stamps[workers:]
    steady = sum(n for _, n in later) / (later[-1][0] - stamps[workers - 1][0]) if later else None
    return frames, wall, steady


def fmt_time(seconds):
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.1f} min"


def dataset_time(sensors, frames):
    """Steady frames/s per sensor x (plain, randomised) x (1, 2 workers), and hours for DATASET_SIZES."""
    rows = []
    for name in sensors:
        for randomize in (False, True):
            job = make_job(GenerateParams(sensor=name, probes=6, frames=frames, randomize=randomize))
            job.run_chunk(0)  # warms the Taichi offline cache and this process's caches
            todo = list(range(job.n_chunks))
            rates = []
            for workers in (1, 2):
                n, wall, steady = time_runner(run_local(job, todo, workers), workers)
                rates.append(steady or n / wall)
            rows.append((name, "randomised" if randomize else "plain", *rates))
    print(f"\nHow long will my dataset take: gantry, 6 probes, steady frames/s over {frames} frames per run; "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end\n")
    sizes = " | ".join(f"{n // 1000}k frames, 2 workers" if n < 10 ** 6 else f"{n // 10 ** 6}M frames, 2 workers"
                       for n in DATASET_SIZES)
    print(f"| sensor | look | frames/s, 1 worker | frames/s, 2 workers | {sizes} |\n|---|---|---|---|"
          + "---|" * len(DATASET_SIZES))
    for name, look, r1, r2 in rows:
        print(f"| {name} | {look} | {r1:.1f} | {r2:.1f} | " + " | ".join(fmt_time(n / r2) for n in DATASET_SIZES)
              + " |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--sensor", default="mini")
    ap.add_argument("--skip-ray", action="store_true")
    ap.add_argument("--dataset-time", action="store_true", help="the per-sensor 'how long' table instead")
    ap.add_argument("--sensors", nargs="+", default=["mini", "svelte", "wedge", "digit", "densetact"])
    a = ap.parse_args()
    if a.dataset_time:
        return dataset_time(a.sensors, a.frames)
    params = GenerateParams(sensor=a.sensor, probes=6, frames=a.frames)
    job = make_job(params)  # also warms the Taichi offline cache in this process
    job.run_chunk(0)
    todo = list(range(job.n_chunks))
    rows = []
    for workers in (1, 2):
        rows.append((f"--workers {workers}", *time_runner(run_local(job, todo, workers), workers)))
    if not a.skip_ray:
        from tacsim.dataset.ray_launch import run_ray

        for workers in (1, 2):
            rows.append((f"--ray, {workers} worker(s)", *time_runner(run_ray(job, todo, "local", workers), workers)))
    # chunk writing + shard assembly: part-wise generation, then the merge pass alone
    out = tempfile.mkdtemp(prefix="tacsim_scaling_")
    base = ["generate", "--sensor", a.sensor, "--probes", "6", "-n", str(a.frames), "--out", out]
    for i in (1, 2):
        assert tacsim(base + ["--part", f"{i}/2"]) == 0
    t0 = time.perf_counter()
    assert tacsim(["merge", out]) == 0
    merge_s = time.perf_counter() - t0
    shutil.rmtree(out)
    print(f"\n{a.sensor}, gantry, 6 probes, {a.frames} frames ({job.n_chunks} chunks) per mode; {os.cpu_count()} "
          f"cores, load average {os.getloadavg()[0]:.1f} at the end (other jobs share the machine: figures vary 2x+)\n")
    print("| mode | wall (s) | frames/s (wall) | frames/s (steady) |\n|---|---|---|---|")
    for name, frames, wall, steady in rows:
        print(f"| {name} | {wall:.1f} | {frames / wall:.1f} | {'-' if steady is None else f'{steady:.1f}'} |")
    print(f"\nmerge pass (`tacsim merge`, {a.frames} frames, one dataset): {merge_s:.2f} s "
          f"({a.frames / merge_s:.0f} frames/s; datasets merge independently, one per machine or process)")
    best = max(s for *_, s in rows if s is not None)
    print(f"\nprojected generation time for {FOTA_FRAMES:,} frames at {best:.1f} frames/s per machine (the best "
          f"steady rate above; chunks are independent, so N machines give N times the rate):\n")
    print("| machines | generation |\n|---|---|")
    for n in (1, 10, 100, 1000):
        print(f"| {n} | {fmt_time(FOTA_FRAMES / (best * n))} |")


if __name__ == "__main__":
    main()
