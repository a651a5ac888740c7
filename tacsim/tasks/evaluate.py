"""Rollouts of an insertion policy (`tacsim.tasks.policy`) or of the expert: success rate and the steps of the
successful episodes over seeded, randomised test episodes (test seeds differ from the demonstrations')."""
from __future__ import annotations

import numpy as np

from tacsim.tasks.insertion import InsertionEnv, expert_action


def rollout(env: InsertionEnv, episode: int, choose, keep_frames: bool = False) -> dict:
    """One episode; choose(env, obs) -> action. -> {success, step, depth_mm, slipped_mm, lost, force_N[, frames]}."""
    obs = env.reset(episode)
    frames, done, info = [obs] if keep_frames else [], False, {}
    while not done:
        obs, done, info = env.step(choose(env, obs))
        if keep_frames:
            frames.append(obs)
    out = {"success": bool(info["success"]), "step": int(info["step"]), "depth_mm": float(info["depth_mm"]),
           "slipped_mm": float(info["slipped_mm"]), "lost": bool(info["lost"]),
           "force_N": float(np.linalg.norm(info["force_N"]))}   # the last contact force: every action shaped it
    if keep_frames:
        out["frames"] = frames
    return out


def evaluate(part: str, episodes: int, seed: int, policy_dir=None, sensor: str = "wedge", camera_px: int = 96,
             max_steps: int | None = None, progress: bool = True) -> dict:
    """Success rate and mean steps of successful episodes of a policy folder (None: the expert) on `episodes`
    test episodes drawn from `seed`, and each episode's outcome (per_episode: success, step, depth_mm,
    slipped_mm, lost, force_N: the last contact force)."""
    from tacsim.progress import tqdm

    if policy_dir is None:
        choose, touch, name = (lambda env, obs: expert_action(env)), False, "expert"
    else:
        from tacsim.tasks.policy import act, load_policy

        policy, inputs, record = load_policy(policy_dir)
        choose, touch, name = (lambda env, obs: act(policy, inputs, obs)), record["arm"] != "none", record["arm"]
        camera_px = record["camera_px"]
    results = []
    with InsertionEnv(part, sensor=sensor, camera_px=camera_px, tactile=touch, seed=seed, max_steps=max_steps) as env:
        for ep in tqdm(range(episodes), desc=f"eval {part}/{name}", unit="episode", disable=not progress):
            results.append(rollout(env, ep, choose))
    ok = [r for r in results if r["success"]]
    return {"part": part, "policy": name, "episodes": episodes, "seed": seed,
            "success": len(ok) / episodes, "steps_of_successes": float(np.mean([r["step"] for r in ok])) if ok
            else None, "lost": sum(r["lost"] for r in results),
            "per_episode": results}
