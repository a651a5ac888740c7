"""`tacsim merge OUT [--json]`: assemble datasets written part-wise (`tacsim generate ... --part I/N`).

Every generate run records, in OUT/<dataset>/.parts/, what finishing the dataset needs besides its chunks
(finish.json: the chunk count and metadata.json's extra keys; background.png). So once every part has run
(N array jobs, N machines sharing a file system, or chunks copied into one .parts folder), merge needs no
arguments: it checks that no chunk is missing and writes the shards exactly as one single run would have.
"""
import io
import json
import re
import sys
from pathlib import Path

from tacsim.errors import UserError
from tacsim.io import atomic_write, canonical_json

FINISH_FILE = "finish.json"
BACKGROUND_PART = "background.png"


def add_arguments(p):
    p.add_argument("out", help="the --out folder of the part-wise runs (or one dataset folder in it)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")


def record_finish(writer, n_chunks, extra_meta, background):
    """Store in writer's .parts what finalize needs (idempotent: every part writes the same bytes)."""
    from PIL import Image

    record = {"expected_chunks": int(n_chunks),
              "extra_meta": canonical_json(extra_meta, f"{writer.dir}: extra_meta")}
    text = json.dumps(record, indent=1, sort_keys=True).encode()
    atomic_write(writer.parts / FINISH_FILE, lambda f: f.write(text))
    buf = io.BytesIO()
    Image.fromarray(background).save(buf, format="PNG")
    atomic_write(writer.parts / BACKGROUND_PART, lambda f: f.write(buf.getvalue()))


def pending_datasets(root):
    """Dataset folders at or under root that hold an unfinished, recorded run."""
    from tacsim.dataset.shards import PARTS_DIR

    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: not a folder")
    found = [p.parent.parent for p in root.rglob(f"{PARTS_DIR}/{FINISH_FILE}")]
    return sorted(set(found))


def missing_chunks(dataset_dir):
    from tacsim.dataset.shards import PARTS_DIR

    parts = Path(dataset_dir) / PARTS_DIR
    record = json.loads((parts / FINISH_FILE).read_text())
    done = {int(p.name[6:14]) for p in parts.glob("chunk-*.tar") if re.fullmatch(r"chunk-\d{8}\.tar", p.name)}
    return sorted(set(range(record["expected_chunks"])) - done)


def missing_message(dataset_dir, missing, expected=None):
    shown = ", ".join(map(str, missing[:20])) + (" ..." if len(missing) > 20 else "")
    of = f" of {expected}" if expected else ""
    return (f"{dataset_dir}: {len(missing)}{of} chunks not written yet (chunk ids {shown}; chunk c belongs to "
            f"part c % N + 1 of N): run those parts first")


def merge_dataset(dataset_dir, progress=False):
    """Finalize one recorded dataset folder; returns its metadata. UserError if chunks are missing."""
    import numpy as np
    from PIL import Image

    from tacsim.dataset.shards import PARTS_DIR, RUN_FILE, DatasetWriter

    dataset_dir = Path(dataset_dir)
    parts = dataset_dir / PARTS_DIR
    try:
        record = json.loads((parts / FINISH_FILE).read_text())
        run = json.loads((parts / RUN_FILE).read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"{parts}: unreadable record of the run ({e}); rerun one part to rewrite it") from None
    missing = missing_chunks(dataset_dir)
    if missing:
        raise UserError(missing_message(dataset_dir, missing, record["expected_chunks"]))
    writer = DatasetWriter(dataset_dir.parent, dataset_dir.name, run["meta"], shard_size=run["shard_size"])
    background = np.asarray(Image.open(parts / BACKGROUND_PART).convert("RGB"))
    return writer.finalize({"chunks": record["expected_chunks"], **record["extra_meta"]}, background=background,
                           expected_chunks=record["expected_chunks"], progress=progress)


def run(args):
    datasets = pending_datasets(args.out)
    if not datasets:
        raise UserError(f"{args.out}: no unfinished tacsim run to merge (no .parts/{FINISH_FILE} below it)")
    missing = {str(d): missing_chunks(d) for d in datasets}
    incomplete = {d: m for d, m in missing.items() if m}
    if incomplete:  # check all before writing any, so a merge is all or nothing
        d, m = next(iter(incomplete.items()))
        more = f" ({len(incomplete) - 1} more dataset(s) incomplete)" if len(incomplete) > 1 else ""
        raise UserError(missing_message(d, m) + more)
    from tacsim.dataset.lock import take_lock

    merged = []
    for d in datasets:
        with take_lock(d.parent, d.name):  # not beside a run still writing it
            meta = merge_dataset(d, progress=not args.json)
        merged.append({"dataset": meta["dataset"], "path": str(d),
                       "count": {s: v["count"] for s, v in meta["splits"].items()}})
        if not args.json:
            print(f"{meta['dataset']}: {d}")
    if args.json:
        print(json.dumps({"merged": merged}, indent=1))
    print(f"merged {len(merged)} dataset(s)", file=sys.stderr)
    return 0
