"""`tacsim generate` throughput: one frame's time split by stage (in this process, one thread), then the whole
command end to end (gantry plain and randomised, Franka; 1 and 2 workers), this version beside an older checkout.

    .venv/bin/python bench/bench_generate.py [--frames 240] [--sensor mini] [--old DIR] [--rounds 2] [--quick]

--old DIR: a checkout of an earlier commit (`git worktree add /tmp/tacsim-old <commit>`), run with the same
interpreter; its runs and this version's alternate, round after round, so a slower minute of this VM falls on both.
End to end, "wall" is the whole command (interpreter start, imports, planning, workers, shard assembly) and
"loop" the frames/s the command itself reports (from its first chunk request to its last chunk written).
"""
import argparse
import functools
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def stage_split(sensor_name, n):
    """ms per frame of each stage of a gantry frame, plain and randomised (one Taichi and one torch thread)."""
    import torch

    from tacsim import runtime
    from tacsim.dataset.jobs import GenerateParams, make_job
    from tacsim.dataset.shards import DatasetWriter
    from tacsim.io import encode_jpeg
    from tacsim.mechanics.engine import press
    from tacsim.protocols.gantry import probe_heightfield

    runtime.ti_init(threads=1)
    torch.set_num_threads(1)
    rows = []
    for randomize in (False, True):
        job = make_job(GenerateParams(sensor=sensor_name, frames=n, seed=0, randomize=randomize))
        g, rz = job.gantry, job.gantry.randomizer
        t = dict.fromkeys(("probe height field", "contact solve (press)", "randomised look (sensor_for)",
                           "render", "randomised camera (finish)", "JPEG encode", "shard write"), 0.0)
        out = tempfile.mkdtemp(prefix="tacsim_split_")
        writer = DatasetWriter(out, "split", {"tool": "bench"}, shard_size=n)
        for seq in range(-3, n):  # three warm-up frames (kernels compile, FFT spectra)
            s = seq % n
            pl, c0 = g.placement(s), time.perf_counter()
            probe = g.probes[pl.probe_index]
            sensor, stiff, drawn = g.sensor, 1.0, None
            z = probe_heightfield(sensor.grid, probe, pl.x, pl.y, pl.rot)
            c1 = time.perf_counter()
            if rz is not None:
                drawn = rz.draw(s)
                sensor, stiff = rz.sensor_for(drawn), drawn["stiffness"]
            c2 = time.perf_counter()
            res = press(sensor, z, force=pl.force / stiff)
            c3 = time.perf_counter()
            image = sensor.render(res, noise=drawn is None, rng=np.random.default_rng(s))
            c4 = time.perf_counter()
            if drawn is not None:
                image = rz.finish(image, drawn, np.random.default_rng(s))
            c5 = time.perf_counter()
            jpg = encode_jpeg(image, 90)
            c6 = time.perf_counter()
            if seq >= 0:
                writer.write_chunk(seq, [(f"k{seq:06d}", "train", jpg, {"force_N": pl.force}, {})])
            c7 = time.perf_counter()
            if seq >= 0:
                for key, dt in zip(t, (c1 - c0, c3 - c2, c2 - c1, c4 - c3, c5 - c4, c6 - c5, c7 - c6)):
                    t[key] += dt
        shutil.rmtree(out, ignore_errors=True)
        rows.append(("randomised" if randomize else "plain", {k: 1000 * v / n for k, v in t.items()}))
    print(f"\n## One frame's time split on {sensor_name} (ms per frame, {n} frames, one thread)")
    keys = list(rows[0][1])
    print(f"{'stage':32s}" + "".join(f"{name:>12s}" for name, _ in rows))
    for k in keys:
        print(f"{k:32s}" + "".join(f"{r[k]:>12.1f}" for _, r in rows))
    print(f"{'total':32s}" + "".join(f"{sum(r.values()):>12.1f}" for _, r in rows))


RATE = re.compile(r"(\d+) frames in ([\d.]+) s \(([\d.]+) frames/s")


# the top-level folders pyproject.toml maps into the tacsim package (package-dir)
MAPPED = ("sensors", "probes", "t3", "configs")


@functools.lru_cache(maxsize=None)
def import_root(root):
    """A folder whose `tacsim` package is the checkout at `root`, sub-packages included. PYTHONPATH=root alone
    is not enough: tacsim.sensors (sensors/), tacsim.t3 (t3/), ... are not under root/tacsim, so the editable
    install's finder would import them from this checkout instead and the comparison would mix two versions."""
    if os.path.realpath(root) == os.path.realpath(ROOT):
        return root
    shadow = os.path.join(tempfile.mkdtemp(prefix="tacsim_old_"), "tacsim")
    os.makedirs(shadow)
    for name in os.listdir(os.path.join(root, "tacsim")):
        os.symlink(os.path.join(root, "tacsim", name), os.path.join(shadow, name))
    for name in MAPPED:
        if os.path.isdir(os.path.join(root, name)) and not os.path.exists(os.path.join(shadow, name)):
            os.symlink(os.path.join(root, name), os.path.join(shadow, name))
    return os.path.dirname(shadow)


def run_command(root, argv):
    """(wall seconds, frames, the command's own frames/s) of `python -m tacsim generate argv` run from `root`."""
    out = tempfile.mkdtemp(prefix="tacsim_bench_")
    path = import_root(root)   # also the working folder: `python -m` puts it first on sys.path
    env = dict(os.environ, PYTHONPATH=path)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "tacsim", "generate", *argv, "--out", out], cwd=path, env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    if r.returncode:
        sys.exit(f"bench_generate: {root}: tacsim generate {' '.join(argv)} failed:\n{r.stderr[-2000:]}")
    m = RATE.findall(r.stderr)
    frames = sum(int(f) for f, _, _ in m)
    loop_s = sum(float(s) for _, s, _ in m)
    return wall, frames, frames / loop_s


def end_to_end(cases, engines, rounds):
    """cases: (label, argv, whether an older checkout has the options too)."""
    results = {(c[0], e): [] for c in cases for e in engines if c[2] or e == "now"}
    for _ in range(rounds):
        for label, argv, _old_too in cases:
            for engine, root in engines.items():
                if (label, engine) in results:
                    results[(label, engine)].append(run_command(root, argv))
    print("\n## End-to-end `tacsim generate` (median of rounds; wall includes start-up and shard assembly)")
    print(f"{'case':44s}{'engine':>8s}{'frames':>8s}{'wall s':>9s}{'frames/s wall':>15s}{'frames/s loop':>15s}")
    for label, _, _ in cases:
        for engine in engines:
            if (label, engine) not in results:
                continue
            r = np.array(results[(label, engine)])
            wall, frames, loop = np.median(r[:, 0]), int(r[0, 1]), np.median(r[:, 2])
            print(f"{label:44s}{engine:>8s}{frames:>8d}{wall:>9.1f}{frames / wall:>15.1f}{loop:>15.1f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--sensor", default="mini")
    ap.add_argument("--old", metavar="DIR", help="a checkout of an earlier commit to compare with")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--skip-franka", action="store_true")
    ap.add_argument("--only", metavar="TEXT", help="only the end-to-end cases whose label contains TEXT")
    ap.add_argument("--quick", action="store_true", help="small sizes: a check that the bench runs")
    a = ap.parse_args()
    if a.old and not os.path.isdir(os.path.join(a.old, "tacsim")):
        sys.exit(f"bench_generate: --old {a.old}: not a tacsim checkout (no tacsim/ folder in it)")
    n = 12 if a.quick else a.frames
    if not a.only:
        stage_split(a.sensor, min(n, 60))
    engines = {"now": ROOT, **({"old": os.path.realpath(a.old)} if a.old else {})}
    base = ["--sensor", a.sensor, "-n", str(n), "--seed", "0"]
    # the defaults as a user runs them (since 0.3.3 a plain gantry run batches its presses), then one press at a
    # time (`--batch 0`, which 0.2.0 and later also take)
    cases = [(f"gantry {a.sensor}, 1 worker", base + ["--workers", "1"], True),
             (f"gantry {a.sensor}, 2 workers", base + ["--workers", "2"], True),
             (f"gantry {a.sensor} --batch 0, 2 workers", base + ["--workers", "2", "--batch", "0"], True),
             (f"gantry {a.sensor} --randomize, 2 workers", base + ["--workers", "2", "--randomize"], True),
             (f"gantry {a.sensor} --randomize --batch 25, 2 workers",
              base + ["--workers", "2", "--randomize", "--batch", "25"], False)]
    if not a.skip_franka and not a.quick:
        steps = 10  # n frames: 2 tools x 2 fingertips x trajectories of `steps` steps
        cases.append((f"franka {a.sensor}, 2 tools, 2 workers",
                      ["--protocol", "franka", "--sensor", a.sensor, "--tools", "screwdriver", "wrench",
                       "-n", str(max(steps, n // 4)), "--steps", str(steps), "--workers", "2", "--seed", "0"], True))
    if a.only:
        cases = [c for c in cases if a.only in c[0]]
    end_to_end(cases, engines, 1 if a.quick else a.rounds)


if __name__ == "__main__":
    main()
