"""`tacsim insertion` (`make insertion`): the T3 paper's insertion experiment (section 5.3) in simulation, end to end.

    tacsim insertion [--out out/insertion] [--checkpoint runs/tacsim_phase2/final] [--quick]

For each part: expert demonstrations (`tacsim.tasks.demos`), the three behaviour-cloned policies
(`tacsim.tasks.policy`: no touch, a T3 encoder from scratch, the tacsim-pretrained T3 encoder), each evaluated on
seeded test episodes whose seed differs from the demonstrations'; then OUT/REPORT.md (the table beside the
paper's result) and OUT/episode.gif (one test episode of the pre-trained policy: camera | left | right). Every
stage is kept on disk and skipped when done, so a stopped run resumes.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from tacsim.errors import UserError
from tacsim.tasks.insertion import PARTS

SCALES = {   # quick: the pipeline end to end in under a minute, nothing learnt
    "default": {"episodes": 40, "steps": 300, "batch": 32, "test_episodes": 50, "max_steps": None},
    "quick": {"episodes": 2, "steps": 3, "batch": 4, "test_episodes": 1, "max_steps": 3},
}
DEMO_SEED, TEST_SEED = 0, 1000
ARMS = ("none", "scratch", "t3")
PAPER = ("The paper (real robot, 15 episodes per part, a human's demonstrations, an ImageNet ResNet18): the T3 encoder "
         "above scratch by 25 % and no touch by 53 % in success, on every part, with fewer steps; vision-only "
         "failed every test of the two harder parts")


def run_all(out: Path, checkpoint: str | None, scale: str = "default", parts=tuple(PARTS), workers: int = 2,
            camera_px: int = 96) -> dict:
    from tacsim.progress import note
    from tacsim.tasks import demos
    from tacsim.tasks.evaluate import evaluate
    from tacsim.tasks.policy import train_policy

    s = SCALES[scale]
    if checkpoint is not None and not Path(checkpoint).exists():
        raise UserError(f"--checkpoint {checkpoint}: no such checkpoint (make pretrain writes "
                        "runs/tacsim_phase2/final)")
    arms = [a for a in ARMS if a != "t3" or checkpoint is not None]
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    results = {}
    for part in parts:
        demos.record(part, out / "demos", s["episodes"], seed=DEMO_SEED, workers=workers, camera_px=camera_px)
        for arm in arms:
            pdir = out / "policies" / f"{part}_{arm}"
            if not (pdir / "policy.json").exists():
                note(f"== behaviour cloning {part} / {arm}")
                train_policy(arm, out / "demos", part, pdir, steps=s["steps"], batch_size=s["batch"],
                             checkpoint=checkpoint if arm == "t3" else None)
            cache = out / "evals" / f"{part}_{arm}.json"
            if not cache.exists():
                note(f"== evaluate {part} / {arm}")
                res = evaluate(part, s["test_episodes"], TEST_SEED, policy_dir=pdir, max_steps=s["max_steps"])
                cache.parent.mkdir(parents=True, exist_ok=True)
                cache.write_text(json.dumps(res, indent=1))
            results[(part, arm)] = json.loads(cache.read_text())
    gif = out / "episode.gif"
    if not gif.exists():
        episode_gif(out / "policies" / f"{parts[-1]}_{arms[-1]}", parts[-1], gif, s["max_steps"])
    write_report(out, results, parts, arms, scale, time.time() - t0)
    return results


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


def write_report(out: Path, results: dict, parts, arms, scale: str, wall_s: float):
    lines = [f"# Insertion in simulation (scale `{scale}`)\n",
             f"Success rate and mean steps of the successful episodes over "
             f"{next(iter(results.values()))['episodes']} test episodes per part and policy (test seed {TEST_SEED}; "
             f"demonstrations from seed {DEMO_SEED}); wall time of this invocation {wall_s / 60:.1f} min.\n",
             "| part | " + " | ".join(arms) + " |", "|---|" + "---|" * len(arms)]
    for part in parts:
        cells = []
        for arm in arms:
            r = results[(part, arm)]
            steps = "-" if r["steps_of_successes"] is None else f"{r['steps_of_successes']:.1f}"
            cells.append(f"{100 * r['success']:.0f} % ({steps} steps)")
        lines.append(f"| {part} | " + " | ".join(cells) + " |")
    lines.append(f"\n{PAPER}.\n\n![one test episode](episode.gif)\n")
    (out / "REPORT.md").write_text("\n".join(lines))


def add_arguments(p):
    p.add_argument("--out", default="out/insertion", help="working folder: demos/, policies/, evals/, REPORT.md")
    p.add_argument("--checkpoint", default="runs/tacsim_phase2/final",
                   help="the tacsim-pretrained T3 of the t3 arm (make pretrain writes it); 'none' leaves that arm out")
    p.add_argument("--quick", action="store_true", help="a seconds-long pass through every stage (nothing learnt)")
    p.add_argument("--workers", type=int, default=2, help="processes recording demonstrations")


def run(args):
    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    ckpt = None if args.checkpoint == "none" else args.checkpoint
    run_all(Path(args.out), ckpt, "quick" if args.quick else "default", workers=args.workers)
    return 0
