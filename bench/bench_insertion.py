"""Wall time of `tacsim insertion`'s cloning and evaluation stages: one job after another in one process (up to
2026-12-24) against the jobs in 2 worker processes (`run_all` now), on the same demonstrations, in one run. Also
checks that both give the same result for every policy.

    python bench/bench_insertion.py                  # 3 parts, arms none + scratch, a reduced scale (~30 min)
    python bench/bench_insertion.py --parts toggle   # one part (~10 min)
    python bench/bench_insertion.py --episodes 120 --steps 400 --test-episodes 50   # make insertion's scale
"""
import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")   # before torch loads (2 cores: spinning threads stall)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", nargs="+", default=["toggle", "usb", "vga"])
    ap.add_argument("--arms", nargs="+", default=["none", "scratch"], choices=["none", "scratch"])
    ap.add_argument("--episodes", type=int, default=60, help="demonstrations")
    ap.add_argument("--steps", type=int, default=200, help="cloning steps per policy")
    ap.add_argument("--test-episodes", type=int, default=25)
    ap.add_argument("--out", default=None, help="working folder (default: a temporary one)")
    args = ap.parse_args(argv)

    import torch

    from tacsim.tasks import demos, experiment
    from tacsim.tasks.evaluate import evaluate
    from tacsim.tasks.policy import train_policy

    scale = {**experiment.SCALES["default"], "episodes": args.episodes, "steps": args.steps,
             "test_episodes": args.test_episodes}
    experiment.SCALES["bench"] = scale
    out = Path(args.out or tempfile.mkdtemp(prefix="bench_insertion_"))
    t = time.time()
    for part in args.parts:
        demos.record(part, out / "demos", scale["episodes"], seed=experiment.DEMO_SEED, workers=2,
                     camera_px=experiment.CAMERA_PX, pose_error_mm=scale["pose_error_mm"])
    t_demos = time.time() - t
    jobs = [(part, arm) for part in args.parts for arm in args.arms]

    torch.set_num_threads(experiment.JOB_THREADS)
    t = time.time()
    sequential = {}
    for part, arm in jobs:   # the old order: clone, evaluate, clone, evaluate, ... in this process
        pdir = train_policy(arm, out / "demos", part, out / "sequential" / f"{part}_{arm}", steps=scale["steps"],
                            batch_size=scale["batch"])
        sequential[(part, arm)] = evaluate(part, scale["test_episodes"], experiment.TEST_SEED, policy_dir=pdir,
                                           max_steps=scale["max_steps"], progress=False)
    t_seq = time.time() - t

    run = out / "parallel"
    run.mkdir(exist_ok=True)
    if not (run / "demos").exists():
        (run / "demos").symlink_to(out / "demos")
    t = time.time()
    parallel = experiment.run_all(run, None, "bench", parts=tuple(args.parts), workers=2, arms=tuple(args.arms))
    t_par = time.time() - t
    same = all(json.dumps(sequential[j], sort_keys=True) == json.dumps(parallel[(*j, 0)], sort_keys=True)
               for j in jobs)
    print(f"parts {' + '.join(args.parts)}, arms {' + '.join(args.arms)}: {scale['episodes']} demonstrations per "
          f"part ({t_demos:.0f} s in all, 2 workers), {scale['steps']} cloning steps, {scale['test_episodes']} "
          f"test episodes per policy")
    print("| cloning + evaluation | wall s | success per part / arm |")
    print("|---|---|---|")
    for label, secs, res in (("one job after another, one process", t_seq, [sequential[j] for j in jobs]),
                             ("jobs in 2 worker processes (run_all)", t_par, [parallel[(*j, 0)] for j in jobs])):
        rates = " / ".join(f"{100 * r['success']:.0f} %" for r in res)
        print(f"| {label} | {secs:.0f} | {rates} |")
    print(f"identical per-episode results: {same}; speed-up {t_seq / t_par:.2f}x (run_all's time includes its GIF "
          "and report)")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
