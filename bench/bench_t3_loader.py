"""T3 loader throughput: images/s out of the one DataLoader (tar random access + JPEG decode + crop/resize/flip
+ colour jitter) at 0, 1 and 2 workers, and the cost of colour jitter per batch (batched torch vs OpenCV uint8,
with and without hue) -- the figures behind `augment.jitter_on: auto` (loader on CPU, device on GPU).

    .venv/bin/python bench/bench_t3_loader.py [--img 224] [--batches 12] [--n 512]

Source: a FoTa-layout dataset of 240x320 JPEGs (sensor-native size of several gantry sensors), training
geometry (random resized crop + flips) and the paper's jitter (brightness 0.4, contrast 0.4, saturation 0.5,
hue 0.3). Prints tables."""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_t3_train import write_tiny_dataset  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--img", type=int, default=224)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--batches", type=int, default=12)
    ap.add_argument("--n", type=int, default=512)
    args = ap.parse_args()
    from tacsim.t3.data import augment as A
    from tacsim.t3.data.batches import BatchDataset, LoaderEntry, SplitData, make_loader
    from tacsim.t3.data.images import decode_image
    from tacsim.t3.data.labels import LABELS
    from tacsim.t3.data.sampler import MixtureSampler

    tmp = Path(tempfile.mkdtemp(prefix="bench_t3_loader_"))
    os.environ.setdefault("TACSIM_CACHE", str(tmp / "cache"))
    write_tiny_dataset(tmp, args.n)
    split = SplitData("bench", tmp / "bench_ds" / "train", LABELS["obj_idx"])
    train_geo = A.Geometry(args.img, random_crop=True, hflip=0.5, vflip=0.5)

    # decode alone (one core)
    bufs = [split.reader.image_bytes(i) for i in range(64)]
    t0 = time.perf_counter()
    for b in bufs:
        decode_image(b)
    decode_rate = len(bufs) / (time.perf_counter() - t0)

    print(f"\nloader images/s: {args.n} JPEGs 240x320 -> {args.img}x{args.img}, batch {args.batch}, "
          f"{os.cpu_count()} cores (best of 3 runs of {args.batches} batches after 2 warm-up batches)")
    print(f"{'workers':>7s}  {'no jitter':>10s}  {'jitter (OpenCV, in loader)':>27s}  {'jitter off loader (uint8 out)':>30s}")
    for workers in (0, 1, 2):
        rates = []
        for jitter, on_loader in ((None, True), (A.PAPER_JITTER, True), (A.PAPER_JITTER, False)):
            ds = BatchDataset([LoaderEntry(split, train_geo, jitter, on_loader, (240, 320))])
            best = 0.0
            for rep in range(3):
                it = iter(make_loader(ds, MixtureSampler([np.arange(args.n)], [1.0], args.batch, seed=rep), workers))
                for _ in range(2):
                    next(it)
                t0 = time.perf_counter()
                for _ in range(args.batches):
                    next(it)
                best = max(best, args.batches * args.batch / (time.perf_counter() - t0))
                del it
            rates.append(best)
        print(f"{workers:7d}  {rates[0]:10.0f}  {rates[1]:27.0f}  {rates[2]:30.0f}")
    print(f"(JPEG decode alone, 240x320, one core: {decode_rate:.0f} img/s)")

    # colour jitter per batch: batched torch on the device (CPU here) vs OpenCV per image
    rng = np.random.default_rng(0)
    x = torch.rand(args.batch, 3, args.img, args.img)
    u8 = (x * 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()
    full = A.sample_jitter(args.batch, A.PAPER_JITTER, rng)
    nohue = {k: v for k, v in full.items() if k != "hue"}

    def best_ms(fn, reps=5):
        fn()
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return 1e3 * min(ts)

    rows = [("torch batched [B,3,S,S] (device path)", best_ms(lambda: A.apply_jitter(x.clone(), nohue)),
             best_ms(lambda: A.apply_jitter(x.clone(), full))),
            ("OpenCV uint8 per image (loader path)", best_ms(lambda: [A.jitter_uint8(u8[i], nohue, i)
                                                                      for i in range(args.batch)]),
             best_ms(lambda: [A.jitter_uint8(u8[i], full, i) for i in range(args.batch)]))]
    print(f"\ncolour jitter, ms per batch of {args.batch} at {args.img}x{args.img} "
          f"({torch.get_num_threads()} torch threads; best of 5)")
    print(f"{'implementation':40s} {'b+c+s':>8s} {'b+c+s+hue':>10s} {'hue share':>10s}")
    for name, a, b in rows:
        print(f"{name:40s} {a:8.1f} {b:10.1f} {100 * (b - a) / b:9.0f}%")


if __name__ == "__main__":
    main()
