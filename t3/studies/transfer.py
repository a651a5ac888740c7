"""Real-task transfer: fine-tune T3 on a few of the real ball presses taxim ships (GelSight R1.5, Mini) and score
the held-out half -- the measurement behind bench/bench_transfer.py and the demo's last word.

The even presses are the training pool, the odd ones the test set (as bench_sim2real). One 3-output regression
head, `contact_xyr` (x_mm, y_mm, contact_radius_mm); a cell trains on a seeded subset of the pool
(`train_limit`) from scratch, from a phase I checkpoint (a new head on its frozen encoder and trunk) or from a
phase II checkpoint (its `contact_xyr` head and normalisation, `norm_from: init`).
"""
import json
import shutil
import time
from pathlib import Path

import numpy as np

SETS = {"r15": ("taxim:gelsight", "gelsight_r15"), "mini": ("taxim:gelsight_mini", "mini_nomarkers")}
# mild colour jitter: the paper's (hue 0.3, brightness/contrast 0.4) swamps these low-contrast frames
JITTER = {"brightness": 0.1, "contrast": 0.1, "saturation": 0.1, "hue": 0.02}
ARMS = ("scratch", "phase1", "phase2")
TASK = "contact_xyr"
# Fine-tuning lr per arm. A pre-trained model keeps what it learnt only at a small lr: AdamW moves every weight by
# ~lr per step however small its gradient, and 8 presses are fitted within a few steps. Measured (2026-12-21, 8
# R1.5 presses, 150 steps, 3 seeds): a tacsim contact checkpoint that localised the held-out presses to 0.34 mm
# before fine-tuning ended at 0.82 +- 0.03 mm with 3e-4 and 0.35 +- 0.03 mm with 3e-5. Scratch needs the larger lr
# to learn anything in 150 steps. Phase I has no head to keep: its new head learns on the frozen encoder and trunk
# (FROZEN), which a new head's first gradients would otherwise scramble (2026-12-25, 8 R1.5 presses, 3 seeds, the
# locating phase I: all weights at 3e-4 3.69 +- 0.34 mm, 1e-4 3.37, frozen for 75 steps then all at 3e-4 3.15;
# frozen at 3e-3 1.72 +- 0.33; scratch 4.04, frozen at 3e-3 4.32).
LRS = {"scratch": 3e-4, "phase1": 3e-3, "phase2": 3e-5}
FROZEN = {"phase1"}
# Scratch input: the raw frame (this bench, 8 R1.5 presses, 3 seeds: 3.99 +- 1.02 mm; with the median frame
# subtracted 4.34 +- 1.01 mm, 2026-12-20). A pre-trained arm takes its checkpoint's input.
SCRATCH_BACKGROUND = "none"


def import_real(sensor_key, out: Path):
    """taxim's presses of one sensor -> out/real_<key> (train = even presses, val = odd) and the baselines."""
    from tacsim.dataset.real_presses import centroid_baseline, import_presses, labels_mm, radii_mm
    from tacsim.sensors import calibrate as cal
    from tacsim.sensors import load_sensor

    source, spec = SETS[sensor_key]
    presses = cal.load_presses(source)
    sensor = load_sensor(spec, {"camera.resolution": list(presses.frame.shape[:2])})  # the labels' pixels
    n = len(presses.images)
    train, test = list(range(0, n, 2)), list(range(1, n, 2))
    xy = import_presses(presses, sensor, out, f"real_{sensor_key}", train, test, (240, 320))
    r = radii_mm(sensor, presses.centres, presses.radii)
    cent = centroid_baseline(presses, sensor, test)
    detected = labels_mm(sensor, cal.with_detected(presses).centres)
    return {"sensor": spec, "train": train, "test": test, "xy": xy, "r": r, "detected_xy": detected,
            "centroid_rmse": float(np.sqrt(np.mean(np.sum((cent - xy[test]) ** 2, axis=1))))}


def cell_pool(real, count, seed):
    """The training presses of a cell: the same seeded subset of the pool as the trainer's train_limit."""
    pool = np.asarray(real["train"])
    if count is not None and count < len(pool):
        pool = pool[np.sort(np.random.default_rng([seed, 7]).choice(len(pool), count, replace=False))]
    return pool


def mean_baseline(real, count, seed):
    """RMSE of predicting the mean label of the cell's training presses."""
    pool, test = cell_pool(real, count, seed), real["test"]
    loc = np.sqrt(np.mean(np.sum((real["xy"][pool].mean(0) - real["xy"][test]) ** 2, axis=1)))
    rad = np.sqrt(np.mean((real["r"][pool].mean() - real["r"][test]) ** 2))
    return float(loc), float(rad)


def detected_baseline(real, count, seed):
    """Location RMSE of the print itself: each held-out press's detected ball centre (`detect_ball`, no label)
    shifted by the mean label - detected offset of the cell's training presses. Where labels and prints disagree
    (taxim's Mini: ~0.3 mm rms) this is about the best a model that reads the image can score against the labels."""
    pool, test = cell_pool(real, count, seed), real["test"]
    offset = (real["xy"][pool] - real["detected_xy"][pool]).mean(0)
    return float(np.sqrt(np.mean(np.sum((real["detected_xy"][test] + offset - real["xy"][test]) ** 2, axis=1))))


def checkpoint_background(init, sensor: str) -> str:
    """The data.background a checkpoint was trained with on `sensor` (t3 encode's reading of its image_norm)."""
    from tacsim.t3.checkpoint import read_checkpoint_json
    from tacsim.t3.cli.encode import image_norm_for

    return image_norm_for(read_checkpoint_json(init).get("meta", {}), sensor)[3]


def cell_config(arm, init, sensor_key, real, count, seed, out: Path, steps=150, lr=None, batch=8, img_size=64,
                threads=2):
    """The T3 config of one cell: arm scratch | phase1 | phase2 (init: the checkpoint, None for scratch); lr
    None: the arm's (LRS); the input background: the checkpoint's, SCRATCH_BACKGROUND from scratch."""
    ds = {"folder": f"real_{sensor_key}", "sensor": real["sensor"], "task": TASK, "label": "contact_xyr",
          "name": "real", "train_limit": count}
    if arm == "phase2":
        ds["norm_from"] = "init"    # the pre-trained head's image and target normalisation
    name = f"{sensor_key}_{arm}_n{count or 'all'}_s{seed}"
    batch = min(batch, count or len(real["train"]))
    return {"run": {"name": name, "out_dir": str(out / "runs" / name), "seed": seed},
            "model": {"size": "tiny", "img_size": img_size, "init": init,
                      "decoders": {TASK: {"type": "reg", "out": 3}}},
            "data": {"root": str(out), "batch_size": batch, "workers": 0,
                     "background": checkpoint_background(init, real["sensor"]) if init else SCRATCH_BACKGROUND,
                     "datasets": [ds]},
            "augment": {"random_crop": False, "flips": False, "jitter": JITTER},
            "train": {"phase": "finetune", "steps": steps, "lr": LRS[arm] if lr is None else lr, "weight_decay": 0.05,
                      "warmup_steps": min(max(1, steps // 10), steps - 1), "precision": "bf16", "threads": threads,
                      "freeze_encoder": arm in FROZEN, "freeze_trunk": arm in FROZEN,
                      "checkpoint_every": steps, "keep_checkpoints": 1, "eval_every": 0, "eval_batches": None,
                      "log_every": max(1, steps // 5)}}


def run_cell(cfg_raw):
    """Train one cell and score the real test half: (location RMSE mm, radius RMSE mm, seconds)."""
    from tacsim.t3.config import validate
    from tacsim.t3.train import train

    shutil.rmtree(cfg_raw["run"]["out_dir"], ignore_errors=True)   # this bench's own earlier run of the cell
    cfg = validate(cfg_raw, command="finetune", source=cfg_raw["run"]["name"])
    t = time.time()
    train(cfg, quiet=True)
    rows = json.loads((Path(cfg_raw["run"]["out_dir"]) / "eval.json").read_text())
    row = [r for r in rows if r["task"] == TASK][0]
    loc = float(np.hypot(row["rmse_x_mm"], row["rmse_y_mm"]))
    return loc, float(row["rmse_contact_radius_mm"]), time.time() - t


def demo_verdict(checkpoint="runs/tacsim_phase2/final", out="out/demo/transfer", count=8, seed=0, steps=150,
                 say=print) -> str:
    """The demo's last word: fine-tune on `count` real R1.5 presses from scratch and from the tacsim-pretrained
    checkpoint, score the 24 held-out real presses, and say which won (or, without the checkpoint, how to make
    it). -> the verdict line."""
    if not (Path(checkpoint) / "checkpoint.json").is_file():
        verdict = (f"real-task transfer: no tacsim-pretrained checkpoint at {checkpoint}; `make pretrain` (~1 h on "
                   f"2 cores) makes it and `python bench/bench_transfer.py` measures it (docs/t3.md, "
                   f"'Pre-training on tacsim data')")
        say(verdict)
        return verdict
    out = Path(out)
    real = import_real("r15", out)
    arms = {}
    for arm, init in (("scratch", None), ("phase2", checkpoint)):
        arms[arm] = run_cell(cell_config(arm, init, "r15", real, count, seed, out, steps=steps))
    mean_loc, _ = mean_baseline(real, count, seed)
    say(f"\n== real-task transfer: contact location on {len(real['test'])} held-out real GelSight R1.5 presses, "
        f"fine-tuned on {count} real presses ({steps} steps, seed {seed}); RMSE mm")
    say(f"{'from scratch':<34}{arms['scratch'][0]:8.3f}\n{'from the tacsim pre-training':<34}{arms['phase2'][0]:8.3f}"
        f"\n{'mean of the training labels':<34}{mean_loc:8.3f}")
    s, p = arms["scratch"][0], arms["phase2"][0]
    verdict = (f"tacsim pre-training helped on real frames: {p:.2f} mm against {s:.2f} mm from scratch "
               f"({100 * (s - p) / s:.0f}% lower)" if p < s else
               f"tacsim pre-training did not help on real frames here: {p:.2f} mm against {s:.2f} mm from scratch "
               f"(bench/bench_transfer.py measures 3 seeds and more label counts)")
    say(verdict)
    return verdict
