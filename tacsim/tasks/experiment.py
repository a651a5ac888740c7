"""`tacsim insertion` (`make insertion`): the T3 paper's insertion experiment (section 5.3) in simulation, end to end.

    tacsim insertion [--out out/insertion] [--checkpoint runs/tacsim_phase2/final] [--seeds 0 1 2] [--quick]

For each part: expert demonstrations (`tacsim.tasks.demos`), the three behaviour-cloned policies
(`tacsim.tasks.policy`: no touch, a T3 encoder from scratch, the tacsim-pretrained T3 encoder), each evaluated on
seeded test episodes whose seed differs from the demonstrations'; then OUT/REPORT.md (the table beside the
paper's result) and OUT/episode.gif (one test episode of the pre-trained policy: camera | left | right). Each
policy is cloned once per training seed (`--seeds`; one behaviour-cloned policy swings by tens of points between
seeds, so a comparison of arms needs several); the demonstrations and test episodes are the same for all. The
cloning and evaluation jobs run in `--workers` processes, each on one torch thread. Every stage is kept on disk
and skipped when done, so a stopped run resumes.
"""
from __future__ import annotations

import contextlib
import itertools
import json
import multiprocessing as mp
import time
from pathlib import Path

from tacsim.errors import UserError
from tacsim.tasks.insertion import PARTS

# default: demonstrations by an expert that misjudges the in-hand pose until its first jam (pose_error_mm, std;
# tacsim.tasks.demos): 40 demonstrations of the true expert alone, 300 steps, a 96 px camera (2026-12-22) gave no
# touch 34 %, scratch 22 % on toggle: the clones pushed on every jam until the part slid out of the hand.
# quick: the pipeline end to end in a couple of minutes, nothing learnt.
SCALES = {
    "default": {"episodes": 120, "pose_error_mm": 1.0, "steps": 400, "batch": 32, "test_episodes": 50,
                "max_steps": None},
    "quick": {"episodes": 2, "pose_error_mm": 1.0, "steps": 3, "batch": 4, "test_episodes": 1, "max_steps": 3},
}
CAMERA_PX = 64   # the side camera (its ResNet18 is most of a no-touch policy's training time at 96 px)
DEMO_SEED, TEST_SEED = 0, 1000
JOB_THREADS = 1   # torch threads per cloning / evaluation job: one job per core
ARMS = ("none", "scratch", "t3")
PAPER = ("The paper (real robot, 15 episodes per part, a human's demonstrations, an ImageNet ResNet18): the T3 encoder "
         "above scratch by 25 % and no touch by 53 % in success, on every part, with fewer steps; vision-only "
         "failed every test of the two harder parts")


def policy_name(part: str, arm: str, seed: int) -> str:
    """The folder (policies/) and evaluation file (evals/) name of one policy; seed 0 keeps the original name."""
    return f"{part}_{arm}" if seed == 0 else f"{part}_{arm}_seed{seed}"


def run_all(out: Path, checkpoint: str | None, scale: str = "default", parts=tuple(PARTS), workers: int = 2,
            camera_px: int = CAMERA_PX, arms=ARMS, seeds=(0,)) -> dict:
    """Every stage of the experiment for `arms` (the t3 arm only with a checkpoint), one policy per training
    seed in `seeds`. A t3 policy cloned from another checkpoint than `checkpoint` (weights_digest) is cloned and
    evaluated again. -> {(part, arm, seed): evaluation}"""
    import shutil

    from tacsim.progress import note
    from tacsim.t3.checkpoint import weights_digest
    from tacsim.tasks import demos

    s = SCALES[scale]
    if checkpoint is not None and not Path(checkpoint).exists():
        raise UserError(f"--checkpoint {checkpoint}: no such checkpoint (make pretrain writes "
                        "runs/tacsim_phase2/final)")
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise UserError(f"--seeds {' '.join(map(str, seeds))}: distinct training seeds >= 0 expected")
    if "t3" in arms and checkpoint is None and tuple(arms) != ARMS:
        raise UserError("--arms t3 needs --checkpoint (a tacsim-pretrained T3, e.g. runs/tacsim_phase2/final)")
    arms = [a for a in ARMS if a in arms and (a != "t3" or checkpoint is not None)]
    digest = None if checkpoint is None else weights_digest(checkpoint)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    for part in parts:   # the demonstrations first: their workers keep both cores busy
        demos.record(part, out / "demos", s["episodes"], seed=DEMO_SEED, workers=workers, camera_px=camera_px,
                     pose_error_mm=s["pose_error_mm"])
    # Cloning and evaluation run as jobs in `workers` processes (one torch thread each, as every published row was
    # made): a policy depends on its seed and demonstrations only, an episode on its seed and the policy, not on
    # the process. One after another in this process they left a core idle (~75 of the default's ~90 min).
    def submit(fn, *job_args):
        nonlocal pool
        if pool is None:   # forkserver: Taichi and pybullet are not fork-safe once initialised
            pool = stack.enter_context(mp.get_context("forkserver").Pool(workers, _init_job_worker))
        return pool.apply_async(fn, job_args)

    pool, todo, evals = None, [], []
    with contextlib.ExitStack() as stack:
        for seed in seeds:
            for part, arm in itertools.product(parts, arms):
                pdir = out / "policies" / policy_name(part, arm, seed)
                cache = out / "evals" / f"{policy_name(part, arm, seed)}.json"
                if (arm == "t3" and (pdir / "policy.json").exists()
                        and json.loads((pdir / "policy.json").read_text()).get("checkpoint_sha256") != digest):
                    note(f"{pdir}: cloned from another checkpoint than {checkpoint}; cloning it again")
                    shutil.rmtree(pdir)
                    cache.unlink(missing_ok=True)
                clone = None
                if not (pdir / "policy.json").exists():
                    note(f"== behaviour cloning {part} / {arm} (seed {seed})")
                    clone = submit(_clone, arm, out / "demos", part, pdir, s["steps"], s["batch"],
                                   checkpoint if arm == "t3" else None, seed)
                todo.append((part, arm, seed, pdir, cache, clone))
        for part, arm, seed, pdir, cache, clone in todo:   # each evaluation once its policy is there
            if clone is not None:
                clone.get()   # a worker's error surfaces here
            if not cache.exists():
                note(f"== evaluate {part} / {arm} (seed {seed})")
                evals.append((part, arm, seed, submit(_evaluate_into, cache, part, s["test_episodes"], TEST_SEED,
                                                      pdir, s["max_steps"])))
        for part, arm, seed, job in evals:
            res = job.get()
            note(f"evaluated {part} / {arm} (seed {seed}): success {res['success']:.0%} over {res['episodes']} "
                 "episodes")
    results = {(part, arm, seed): json.loads((out / "evals" / f"{policy_name(part, arm, seed)}.json").read_text())
               for seed in seeds for part in parts for arm in arms}
    gif = out / "episode.gif"
    if not gif.exists():
        episode_gif(out / "policies" / policy_name(parts[-1], arms[-1], seeds[0]), parts[-1], gif, s["max_steps"])
    write_report(out, results, parts, arms, seeds, scale, time.time() - t0)
    return results


def _init_job_worker():
    import torch

    from tacsim.runtime import ti_init

    ti_init()   # Taichi's default pool, as in the process that ran these jobs before
    torch.set_num_threads(JOB_THREADS)


def _clone(arm, demo_root, part, policy_dir, steps, batch_size, checkpoint, seed=0):
    """One policy's behaviour cloning (a worker's job)."""
    from tacsim.tasks.policy import train_policy

    return train_policy(arm, demo_root, part, policy_dir, steps=steps, batch_size=batch_size, checkpoint=checkpoint,
                        seed=seed)


def _evaluate_into(cache: Path, part, episodes, seed, policy_dir, max_steps) -> dict:
    """One policy's evaluation (a worker's job), written to `cache` atomically."""
    from tacsim.io import atomic_write
    from tacsim.tasks.evaluate import evaluate

    res = evaluate(part, episodes, seed, policy_dir=policy_dir, max_steps=max_steps, progress=False)
    cache.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(cache, json.dumps(res, indent=1))
    return res


def episode_gif(policy_dir: Path, part: str, path: Path, max_steps=None):
    """One test episode as a GIF: the side camera | left | right fingertip frames, one frame per step."""
    import numpy as np
    from PIL import Image

    from tacsim.tasks.evaluate import rollout
    from tacsim.tasks.insertion import InsertionEnv
    from tacsim.tasks.policy import act, load_policy

    policy, inputs, record = load_policy(policy_dir)
    with InsertionEnv(part, camera_px=record["camera_px"], seed=TEST_SEED, max_steps=max_steps) as env:
        res = rollout(env, 0, lambda e, obs: act(policy, inputs, obs), keep_frames=True)
    frames = []
    for obs in res["frames"]:
        h = 160
        tiles = [Image.fromarray(obs["camera"]).resize((h, h))]
        tiles += [Image.fromarray(obs["tactile"][s]).resize((h * 4 // 3, h)) for s in ("left", "right")]
        frames.append(Image.fromarray(np.concatenate([np.asarray(t) for t in tiles], axis=1)))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=500, loop=0)


def write_report(out: Path, results: dict, parts, arms, seeds, scale: str, wall_s: float):
    import numpy as np

    s = SCALES[scale]
    n = next(iter(results.values()))["episodes"]
    if len(seeds) == 1:
        how = (f"Success rate ± its binomial standard error, mean steps of the successful episodes and the episodes "
               f"that lost the part, over {n} test episodes per part and policy (test seed {TEST_SEED}); each "
               f"policy one training seed ({seeds[0]})")
    else:
        how = (f"Success rate, mean ± std over the training seeds {', '.join(map(str, seeds))} (each seed's rate "
               f"in brackets), each over {n} test episodes (test seed {TEST_SEED}); mean steps of the successful "
               f"episodes and the episodes that lost the part over all seeds")
    lines = [f"# Insertion in simulation (scale `{scale}`)\n",
             f"{how}; cloned in {s['steps']} steps from {s['episodes']} demonstrations (seed {DEMO_SEED}, pose error "
             f"{s['pose_error_mm']:g} mm until the first jam). Wall time of this invocation {wall_s / 60:.1f} min.\n",
             "| part | " + " | ".join(arms) + " |", "|---|" + "---|" * len(arms)]
    for part in parts:
        cells = []
        for arm in arms:
            rs = [results[(part, arm, seed)] for seed in seeds]
            rates = np.array([r["success"] for r in rs])
            wins = [e["step"] for r in rs for e in r["per_episode"] if e["success"]]
            steps = f"{np.mean(wins):.1f}" if wins else "-"
            lost = sum(r["lost"] for r in rs)
            if len(rs) == 1:
                p = rates[0]
                rate = f"{100 * p:.0f} ± {100 * (p * (1 - p) / rs[0]['episodes']) ** 0.5:.0f} %"
            else:
                rate = (f"{100 * rates.mean():.0f} ± {100 * rates.std(ddof=1):.0f} % "
                        f"({' / '.join(f'{100 * x:.0f}' for x in rates)})")
            cells.append(f"{rate} ({steps} steps, {lost} lost)")
        lines.append(f"| {part} | " + " | ".join(cells) + " |")
    lines.append(f"\n{PAPER}.\n\n![one test episode](episode.gif)\n")
    (out / "REPORT.md").write_text("\n".join(lines))


def add_arguments(p):
    p.add_argument("--out", default="out/insertion", help="working folder: demos/, policies/, evals/, REPORT.md")
    p.add_argument("--checkpoint", default="runs/tacsim_phase2/final",
                   help="the tacsim-pretrained T3 of the t3 arm (make pretrain writes it); 'none' leaves that arm out")
    p.add_argument("--quick", action="store_true", help="a seconds-long pass through every stage (nothing learnt)")
    p.add_argument("--workers", type=int, default=2,
                   help="processes recording demonstrations, then cloning and evaluating the policies (one core each)")
    p.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS),
                   help="the policies to clone and evaluate (default: all; e.g. --arms t3 after a new checkpoint)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0],
                   help="training seeds: one policy of every arm per seed, the report's cells their mean ± std "
                        "(default: 0; the demonstrations and test episodes are the same for every seed)")


def run(args):
    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    ckpt = None if args.checkpoint == "none" else args.checkpoint
    run_all(Path(args.out), ckpt, "quick" if args.quick else "default", workers=args.workers, arms=tuple(args.arms),
            seeds=tuple(args.seeds))
    return 0
