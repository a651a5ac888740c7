"""Demonstrations of the insertion task by the scripted expert, recorded at the policy rate into FoTa-layout
datasets: per part, `insertion_<part>_left` and `_right` (the two fingertip sensors' frames, as FoTa's Franka
sets are split by side) and `insertion_<part>_camera` (the side camera), one sample per policy step under the
same key in all three. Every sample's labels: the robot state (STATE_KEYS), the expert's action (action_x_mm, ..),
the episode and step, the episode's outcome, and what only the simulator knows (the true in-hand offset, the
contact state and force). One chunk per episode: an interrupted run resumes, episodes run in parallel workers.

pose_error_mm > 0: the robot is driven by an expert that misjudges the part's in-hand offset along the part
(zero-mean normal, this std, drawn per episode) until its first jam, and by the true expert after it, while every
label stays the true expert's action for the state reached (as DART, Laskey et al. 2017, labels perturbed
rollouts). The expert knows the true pose and never misses the holes, so without this the demonstrations show
no misaligned or jammed state, and a cloned policy never sees how to recover from one -- nor the tactile
frames of a jam, which are what it must read.
"""
from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import numpy as np

from tacsim.errors import UserError
from tacsim.tasks.insertion import MAX_STEPS, STATE_KEYS, InsertionEnv, expert_action, resolve_part

MODALITIES = ("left", "right", "camera")
ACTION_KEYS = ("action_x_mm", "action_y_mm", "action_z_mm")
JPEG_QUALITY = 90
VAL_FRACTION = 0.2
MAX_POSE_ERROR_MM = 5.0


def _number(doc):
    return {"type": "number", "doc": doc}


LABEL_SCHEMA = {
    "family": "insertion",
    "required": [*STATE_KEYS, *ACTION_KEYS, "episode", "step", "success"],
    "keys": {
        **{k: _number("robot state: hand position relative to the holes (mm), finger opening (mm)")
           for k in STATE_KEYS},
        **{k: _number("the expert's hand move this step (mm)") for k in ACTION_KEYS},
        "episode": {"type": "integer", "doc": "episode id (the train/val split is by episode)"},
        "step": {"type": "integer", "doc": "policy step within the episode"},
        "success": {"type": "bool", "doc": "the episode ended with the part seated"},
        "offset_x_mm": _number("true in-hand offset along the part (mm)"),
        "offset_z_mm": _number("true in-hand offset along the approach (mm)"),
        "depth_mm": _number("pin insertion depth (mm)"), "force_z_N": _number("board force on the part, z (N)"),
    },
}


def dataset_names(part: str) -> dict:
    return {m: f"insertion_{part}_{m}" for m in MODALITIES}


def episode_samples(env: InsertionEnv, episode: int, split_seed: int, pose_error_mm: float = 0.0) -> dict:
    """One expert episode -> {modality: [(key, split, jpg, labels)]}."""
    from tacsim.dataset.shards import assign_split
    from tacsim.io import encode_jpeg

    split = assign_split(episode, split_seed, VAL_FRACTION)
    error = np.zeros(3)   # drawn apart from the env's own draws
    error[0] = np.random.default_rng([split_seed, env.part_index, int(episode), 1]).normal(0.0, pose_error_mm)
    obs = env.reset(episode)
    steps, done = [], False
    while not done:
        action = expert_action(env)
        st = env.state
        labels = {**dict(zip(STATE_KEYS, map(float, obs["state"]))), **dict(zip(ACTION_KEYS, map(float, action))),
                  "episode": int(episode), "step": int(st.step), "part": env.part.name,
                  "offset_x_mm": float(st.offset_mm[0]), "offset_z_mm": float(st.offset_mm[2]),
                  "contact": st.contact.state, "depth_mm": float(st.contact.depth_mm),
                  "force_z_N": float(st.contact.force_N[2])}
        steps.append((obs, labels))
        if st.contact.state == "blocked":   # a jam: the misjudging expert now knows better
            error[:] = 0.0
        obs, done, info = env.step(expert_action(env, error) if error.any() else action)
    out = {m: [] for m in MODALITIES}
    for obs, labels in steps:
        labels.update(success=bool(info["success"]), episode_steps=int(info["step"]))
        key = f"ep{episode:05d}_s{labels['step']:02d}"
        frames = {"left": obs["tactile"]["left"], "right": obs["tactile"]["right"], "camera": obs["camera"]}
        for m in MODALITIES:
            out[m].append((key, split, encode_jpeg(frames[m], JPEG_QUALITY), labels))
    return out


_worker = {}


def _init_worker(kwargs):
    from tacsim.progress import set_quiet

    set_quiet(True)
    _worker["env"] = InsertionEnv(**kwargs)


def _run_episode(args):
    episode, split_seed, pose_error_mm = args
    return episode, episode_samples(_worker["env"], episode, split_seed, pose_error_mm)


def record(part: str, out, episodes: int, seed: int = 0, workers: int = 1, sensor: str = "wedge",
           camera_px: int = 96, pose_error_mm: float = 0.0, overwrite: bool = False) -> dict:
    """Record `episodes` expert episodes of one part (episode ids 0..episodes-1, drawn from `seed`) into the three
    datasets under `out`, driven by an expert that misjudges the in-hand pose by `pose_error_mm` (std; module
    docstring). -> {modality: dataset folder}. A rerun with the same arguments resumes."""
    from tacsim.dataset.shards import DatasetWriter
    from tacsim.progress import note, tqdm

    part_obj = resolve_part(part)
    if not (isinstance(episodes, int) and episodes >= 1):
        raise UserError(f"episodes={episodes!r}: must be an integer >= 1")
    if not (isinstance(workers, int) and workers >= 1):
        raise UserError(f"workers={workers!r}: must be an integer >= 1")
    if not (isinstance(pose_error_mm, (int, float)) and 0.0 <= pose_error_mm <= MAX_POSE_ERROR_MM):
        raise UserError(f"pose_error_mm={pose_error_mm!r}: must be a number in 0..{MAX_POSE_ERROR_MM:g} (mm)")
    env_args = {"part": part_obj.name, "sensor": sensor, "camera_px": camera_px, "seed": int(seed)}
    meta = {"task": "insertion", "expert": "true in-hand pose", "episodes": episodes,
            "pose_error_mm": float(pose_error_mm), **env_args}
    names = dataset_names(part_obj.name)
    paths = {m: Path(out) / names[m] for m in MODALITIES}
    if not overwrite and all(DatasetWriter.complete_with(out, names[m], {**meta, "modality": m})
                             for m in MODALITIES):
        note(f"insertion demos {part_obj.name}: already recorded with these arguments ({paths['left']})")
        return paths
    writers = {m: DatasetWriter(out, names[m], {**meta, "modality": m}, overwrite=overwrite) for m in MODALITIES}
    done = set.intersection(*(w.done_chunks() for w in writers.values()))
    todo = [(ep, int(seed), float(pose_error_mm)) for ep in range(episodes) if ep not in done]
    if done:
        note(f"insertion demos {part_obj.name}: resuming, {len(done)} of {episodes} episodes already written")
    bar = tqdm(total=len(todo), desc=f"demos {part_obj.name}", unit="episode")
    results = {"success": [], "steps": []}

    def commit(episode, samples):
        for m in MODALITIES:
            writers[m].write_chunk(episode, samples[m])
        first = samples["left"][0][3]
        results["success"].append(first["success"])
        results["steps"].append(first["episode_steps"])
        bar.update(1)

    if workers == 1 or len(todo) <= 1:
        with InsertionEnv(**env_args) as env:
            for ep, s, sigma in todo:
                commit(ep, episode_samples(env, ep, s, sigma))
            background = env.sensor.render(None, rng=0, noise=False)
    else:
        # forkserver: a clean interpreter per worker (Taichi and pybullet are not fork-safe once initialised)
        with mp.get_context("forkserver").Pool(min(workers, len(todo)), _init_worker, (env_args,)) as pool:
            for ep, samples in pool.imap_unordered(_run_episode, todo):
                commit(ep, samples)
        from tacsim.sensors import load_sensor

        background = load_sensor(sensor).render(None, rng=0, noise=False)
    bar.close()
    extra = {"label_schema": LABEL_SCHEMA,
             "insertion": {"part": part_obj.name, "pins": len(part_obj.pins), "max_steps": MAX_STEPS,
                           "state_keys": list(STATE_KEYS), "action_keys": list(ACTION_KEYS),
                           "pair_key": "the sample key: the same step in the left, right and camera datasets"}}
    for m in MODALITIES:
        writers[m].finalize(extra_meta=extra, background=background if m != "camera" else None,
                            expected_chunks=episodes, progress=False)
    if results["success"]:
        note(f"insertion demos {part_obj.name}: expert success {np.mean(results['success']):.0%} over "
             f"{len(results['success'])} new episodes, {np.mean(results['steps']):.1f} steps on average")
    return paths
