"""`tacsim design`: measure variants of a sensor design on one seeded probe set; table, report and plots.

    tacsim design --sensor mini --vary gel.thickness_mm=1.5,3,4.5 --out out/design [--quick] [--workers 2]
    tacsim design --spec a.yaml b.yaml --out out/design --json
"""
import json
import sys
import time

from tacsim.cli import seed_arg
from tacsim.errors import UserError
from tacsim.progress import note


# measured per variant on this project's 2-core machine (docs/design.md), for the up-front estimate only
SECONDS_PER_VARIANT = {"quick": 4, "full": 120}


def _duration(seconds):
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def add_arguments(p):
    p.add_argument("--sensor", help="the base design: a sensor name or spec file (with --vary)")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2",
                   help="a spec field and its values (repeatable: every combination is a variant; 'none' is null, "
                        "'default' the base's value), e.g. gel.thickness_mm=1,2,3")
    p.add_argument("--spec", nargs="+", default=[], help="or: several spec files/names to compare as they are")
    p.add_argument("--out", required=True, help="folder for report.md, metrics.json, plots/, gallery.png")
    p.add_argument("--quick", action="store_true", help="coarser grid and camera (x0.4), fewer presses and frames")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of every random draw (same seed, same bytes)")
    p.add_argument("--workers", type=int, default=1, help="variants measured in parallel (one process each)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")


def _init(parent):
    import torch

    from tacsim import runtime

    runtime.adopt_parent_state(parent)
    runtime.ti_init(threads=1)
    torch.set_num_threads(1)


def _measure(item):
    from tacsim.design.metrics import measure

    return measure(*item)


def _measure_indexed(indexed):
    i, item = indexed
    return i, _measure(item)


def _measured(items, workers):
    """(index, result) of each (index, item) as it finishes: in this process, or in a pool of `workers`."""
    if workers == 1 or len(items) <= 1:
        yield from map(_measure_indexed, items)
        return
    from tacsim.runtime import parent_state, worker_context  # forked from a server that imported everything once

    with worker_context().Pool(min(workers, len(items)), initializer=_init, initargs=(parent_state(),)) as pool:
        yield from pool.imap_unordered(_measure_indexed, items)


def _done_path(out, variant, settings, force_range):
    """OUT/variants/<digest>.npz: one finished variant (its metrics and gallery images), keyed by everything
    that decides its numbers, so a rerun of the same command resumes and a changed one recomputes."""
    import hashlib

    key = repr((variant.name, variant.base, variant.overrides, settings.to_dict(), tuple(force_range)))
    return out / "variants" / f"{hashlib.sha1(key.encode()).hexdigest()[:16]}.npz"


def _save_done(path, result):
    import io

    import numpy as np

    from tacsim.io import atomic_write, json_default

    metrics, images = result
    buf = io.BytesIO()
    np.savez(buf, metrics=np.array(json.dumps(metrics, default=json_default)),
             **{f"image_{i}": img for i, img in enumerate(images.values())}, names=np.array(list(images)))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, buf.getvalue())


def _load_done(path):
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as d:
            names = d["names"].tolist()
            return json.loads(str(d["metrics"])), {n: d[f"image_{i}"] for i, n in enumerate(names)}
    except (OSError, ValueError, KeyError):
        return None   # cut short or foreign: measured again


def run(args):
    from tacsim.design.metrics import Settings
    from tacsim.design.report import table, write_report
    from tacsim.design.variants import build_variants
    from tacsim.io import output_path
    from tacsim.progress import tqdm
    from tacsim.sensors import load_spec

    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    out = output_path(args.out, kind="dir")   # before any work: a file or a link there fails now
    variants = build_variants(args.sensor, args.vary, args.spec)
    settings = Settings.quick(args.seed) if args.quick else Settings(seed=args.seed)
    base = args.sensor or args.spec[0]
    force_range = tuple(load_spec(base)["mechanics"]["force_range_N"])
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"--out {out}: cannot create the folder ({e.strerror or e})") from None
    paths = [_done_path(out, v, settings, force_range) for v in variants]
    done = {i: r for i, p in enumerate(paths) if p.exists() and (r := _load_done(p)) is not None}
    todo = [i for i in range(len(variants)) if i not in done]
    each = SECONDS_PER_VARIANT["quick" if args.quick else "full"] / max(1, min(args.workers, len(todo) or 1))
    note(f"design: {len(variants)} variant(s) of {base}, forces {force_range[0]:g}-{force_range[1]:g} N"
         f"{' (quick)' if args.quick else ''}; {len(done)} already measured in {out}/variants, {len(todo)} to go "
         f"(about {_duration(len(todo) * each)} at ~{SECONDS_PER_VARIANT['quick' if args.quick else 'full']} s "
         f"per variant on 2 cores); each is saved when it finishes, a rerun resumes")
    t0 = time.perf_counter()
    items = [(i, (variants[i], settings, force_range)) for i in todo]
    with tqdm(total=len(todo), desc="design variants", unit="variant") as bar:
        for i, result in _measured(items, args.workers):
            _save_done(paths[i], result)
            done[i] = result
            bar.update(1)
    ordered = [done[i] for i in range(len(variants))]
    results = [m for m, _ in ordered]
    summary = write_report(out, base, results, [imgs for _, imgs in ordered], settings, time.perf_counter() - t0)
    if args.json:
        print(json.dumps(summary, indent=1, default=float))
    else:
        print(table(results))
        print(f"report: {out}/report.md", file=sys.stderr)
    return 0
