"""Where a T3 encoder's tokens put a real print: frozen features of the 48 real GelSight R1.5 ball presses that
taxim ships, scored on the odd (held-out) half from fits on 8 presses of the even half (3 seeded draws, the same
draws as bench_transfer's `train_limit`).

Two read-outs of each encoder, neither trained end to end:
  soft-argmax  the patches' token moves from their tokens in the median frame, as a softmax over the 16 patches
               (temperature tau times the image's std of the moves), its weighted patch centre, then an affine map
               fitted on the 8 presses: how well the tokens say *where* the print is
  ridge        ridge regression from the pooled tokens (mean of the patches, the cls token) to (x, y) mm, the best
               of 5 penalties (chosen on the held-out presses, so optimistic)
beside the same soft-argmax on the pixels themselves and the mean of the 8 labels. Input as bench_transfer gives
a checkpoint: 240 x 320 frames, its background mode (the median frame subtracted), the centre box, 64 px, its
image normalisation; a random encoder (`random`) sees the median-subtracted frame normalised to 0.5 / 0.25.

    .venv/bin/python bench/bench_token_locality.py [--checkpoint NAME=DIR ...]   # default: runs/tacsim_phase1/final
"""
import argparse
import math
from pathlib import Path

import numpy as np
import torch
from PIL import Image

PENALTIES = (1e-2, 1e-1, 1.0, 10.0, 100.0)
TAUS = (0.05, 0.1, 0.2, 0.5)
SENSOR = "gelsight_r15"
COUNT, SEEDS = 8, (0, 1, 2)


def real_presses():
    """(frames uint8 [N, 240, 320, 3], their median frame, labels (x, y) mm [N, 2], train indices, test indices)."""
    from tacsim.dataset.real_presses import labels_mm
    from tacsim.sensors import calibrate as cal
    from tacsim.sensors import load_sensor

    presses = cal.load_presses("taxim:gelsight")
    sensor = load_sensor(SENSOR, {"camera.resolution": list(presses.frame.shape[:2])})
    frames = np.stack([np.asarray(Image.fromarray(np.clip(np.asarray(im), 0, 255).astype(np.uint8)).resize(
        (320, 240), Image.BILINEAR)) for im in presses.images])
    n = len(frames)
    return (frames, np.median(frames, axis=0).astype(np.float32), labels_mm(sensor, presses.centres),
            list(range(0, n, 2)), list(range(1, n, 2)))


def model_input(frames, background, mean, std, size=64):
    """The trainer's evaluation view of each frame: background subtracted, centre box, resized, normalised."""
    from tacsim.t3.data.augment import centre_box
    from tacsim.t3.data.images import subtract_background

    out = []
    for im in frames:
        a = subtract_background(im, background) if background is not None else im
        y0, x0, side, _ = centre_box(*a.shape[:2], size)
        a = Image.fromarray(a).crop((x0, y0, x0 + side, y0 + side)).resize((size, size), Image.BILINEAR)
        t = torch.tensor(np.asarray(a, np.float32) / 255).permute(2, 0, 1)
        out.append((t - torch.tensor(mean)[:, None, None]) / torch.tensor(std)[:, None, None])
    return torch.stack(out)


def draws(train):
    """The 3 seeded training subsets of bench_transfer's cells."""
    from tacsim.t3.studies.transfer import cell_pool

    return [cell_pool({"train": train}, COUNT, s) for s in SEEDS]


def rmse(pred, truth):
    return float(np.sqrt(np.mean(np.sum((pred - truth) ** 2, axis=1))))


def soft_argmax(moves, xy, train, test):
    """{tau: (mean, std) RMSE mm} of the affine map from the softmax-weighted patch centre."""
    g = math.isqrt(moves.shape[1])
    c = (np.arange(g) + 0.5) / g * 2 - 1
    centres = np.stack(np.meshgrid(c, c, indexing="xy"), -1).reshape(-1, 2)
    out = {}
    for tau in TAUS:
        z = moves / (moves.std(1, keepdims=True) + 1e-9) / (10 * tau)
        w = np.exp(z - z.max(1, keepdims=True))
        where = (w / w.sum(1, keepdims=True)) @ centres
        errs = []
        for idx in draws(train):
            fit = np.linalg.lstsq(np.c_[where[idx], np.ones(len(idx))], xy[idx], rcond=None)[0]
            errs.append(rmse(np.c_[where[test], np.ones(len(test))] @ fit, xy[test]))
        out[tau] = (np.mean(errs), np.std(errs))
    return out


def ridge(features, xy, train, test):
    """(mean, std) RMSE mm of the best penalty's ridge regression on standardised features."""
    best = None
    for lam in PENALTIES:
        errs = []
        for idx in draws(train):
            mu, sd = features[idx].mean(0), features[idx].std(0) + 1e-6
            x, y = (features[idx] - mu) / sd, xy[idx] - xy[idx].mean(0)
            w = x.T @ np.linalg.solve(x @ x.T + lam * np.eye(len(idx)), y)
            errs.append(rmse(((features[test] - mu) / sd) @ w + xy[idx].mean(0), xy[test]))
        if best is None or np.mean(errs) < best[0]:
            best = (np.mean(errs), np.std(errs))
    return best


def encoder_tokens(checkpoint, frames, median):
    """Tokens [N + 1, 1 + L, D] of the frames and (last) the median frame through a checkpoint's encoder and trunk
    (None: a randomly initialised T3-tiny)."""
    from tacsim.t3.checkpoint import load_any
    from tacsim.t3.cli.encode import image_norm_for
    from tacsim.t3.model import build_t3

    if checkpoint is None:
        torch.manual_seed(0)
        model, mean, std, background = build_t3("tiny", [SENSOR], {}, img_size=64), [0.5] * 3, [0.25] * 3, median
    else:
        model, meta, _ = load_any(checkpoint)
        mean, std, _, mode = image_norm_for(meta, SENSOR)
        background = None if mode == "none" else median
    x = model_input(np.concatenate([frames, median[None].astype(np.uint8)]), background, mean, std, model.img_size)
    model.eval()
    with torch.no_grad():
        return model.tokens(x, model.encoder_name(SENSOR)).float().numpy(), x


def row(name, cells):
    print(f"| {name} | " + " | ".join(cells) + " |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", action="append", metavar="NAME=DIR",
                    help="a T3 checkpoint to score (repeatable; default phase1=runs/tacsim_phase1/final)")
    args = ap.parse_args()
    from tacsim.t3.model.layers import patchify

    frames, median, xy, train, test = real_presses()
    arms = [("random init", None)]
    for spec in args.checkpoint or ["phase1=runs/tacsim_phase1/final"]:
        name, _, path = spec.partition("=")
        if not (Path(path) / "checkpoint.json").is_file():
            raise SystemExit(f"bench_token_locality: --checkpoint {spec}: no checkpoint.json in {path}")
        arms.append((name, path))
    print(f"Token locality on the real R1.5 presses: {len(test)} held out, fits on {COUNT} of {len(train)} "
          f"(seeds {list(SEEDS)}); RMSE mm, mean ± std over the draws")
    print("| features | " + " | ".join(f"soft-argmax tau {t}" for t in TAUS) + " | ridge, mean pool | ridge, cls |")
    print("|---|" + "---|" * (len(TAUS) + 2))
    fmt = lambda v: f"{v[0]:.2f} ± {v[1]:.2f}"  # noqa: E731
    pixels = None
    for name, path in arms:
        tokens, x = encoder_tokens(path, frames, median)
        if pixels is None:
            p = patchify(x).numpy()
            pixels = soft_argmax(np.linalg.norm(p[:-1] - p[-1:], axis=-1), xy, train, test)
            row("pixels (median frame subtracted)", [fmt(pixels[t]) for t in TAUS] + ["–", "–"])
        moves = np.linalg.norm(tokens[:-1, 1:] - tokens[-1:, 1:], axis=-1)
        sa = soft_argmax(moves, xy, train, test)
        row(name, [fmt(sa[t]) for t in TAUS] + [fmt(ridge(tokens[:-1, 1:].mean(1), xy, train, test)),
                                                  fmt(ridge(tokens[:-1, 0], xy, train, test))])
    means = [rmse(np.repeat(xy[idx].mean(0, keepdims=True), len(test), 0), xy[test]) for idx in draws(train)]
    row("mean of the 8 labels", [f"{np.mean(means):.2f} ± {np.std(means):.2f}"] + ["–"] * (len(TAUS) + 1))


if __name__ == "__main__":
    main()
