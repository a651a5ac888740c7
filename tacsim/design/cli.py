"""`tacsim design`: measure variants of a sensor design on one seeded probe set; table, report and plots.

    tacsim design --sensor mini --vary gel.thickness_mm=1.5,3,4.5 --out out/design [--quick] [--workers 2]
    tacsim design --spec a.yaml b.yaml --out out/design --json
"""
import json
import multiprocessing as mp
import sys
import time

from tacsim.errors import UserError
from tacsim.progress import note


def add_arguments(p):
    p.add_argument("--sensor", help="the base design: a sensor name or spec file (with --vary)")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2",
                   help="a spec field and its values (repeatable: every combination is a variant; 'none' is null, "
                        "'default' the base's value), e.g. gel.thickness_mm=1,2,3")
    p.add_argument("--spec", nargs="+", default=[], help="or: several spec files/names to compare as they are")
    p.add_argument("--out", required=True, help="folder for report.md, metrics.json, plots/, gallery.png")
    p.add_argument("--quick", action="store_true", help="coarser grid and camera (x0.4), fewer presses and frames")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="variants measured in parallel (one process each)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")


def _init():
    import torch

    from tacsim import runtime

    runtime.ti_init(threads=1)
    torch.set_num_threads(1)


def _measure(item):
    from tacsim.design.metrics import measure

    return measure(*item)


def run(args):
    from tacsim.design.metrics import Settings
    from tacsim.design.report import table, write_report
    from tacsim.design.variants import build_variants
    from tacsim.sensors import load_spec

    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    variants = build_variants(args.sensor, args.vary, args.spec)
    settings = Settings.quick(args.seed) if args.quick else Settings(seed=args.seed)
    base = args.sensor or args.spec[0]
    force_range = tuple(load_spec(base)["mechanics"]["force_range_N"])
    note(f"design: {len(variants)} variant(s) of {base}, forces {force_range[0]:g}-{force_range[1]:g} N"
         f"{' (quick)' if args.quick else ''}")
    t0 = time.perf_counter()
    items = [(v, settings, force_range) for v in variants]
    if args.workers == 1 or len(items) == 1:
        done = []
        for i, item in enumerate(items):
            done.append(_measure(item))
            note(f"design: {i + 1}/{len(items)} {item[0].name} ({time.perf_counter() - t0:.0f} s)")
    else:
        with mp.get_context("spawn").Pool(min(args.workers, len(items)), initializer=_init) as pool:
            done = pool.map(_measure, items)
    results = [m for m, _ in done]
    summary = write_report(args.out, base, results, [imgs for _, imgs in done], settings, time.perf_counter() - t0)
    if args.json:
        print(json.dumps(summary, indent=1, default=float))
    else:
        print(table(results))
        print(f"report: {args.out}/report.md", file=sys.stderr)
    return 0
