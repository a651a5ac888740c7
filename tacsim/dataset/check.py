"""`tacsim check DIR [--json]`: validate a FoTa-format dataset, or every dataset under a folder.

Checks: every shard opens and is numbered 000000.. without gaps, holds <= 10,000 samples, each sample has
one .jpg that decodes and one .json dict; count.txt matches; the label keys required by the dataset's
label_schema (metadata.json), or by its family (gantry: x_mm, y_mm, z_mm, obj_idx; franka: pose keys) are
present and finite; keys are unique; metadata counts and image size agree. Exit status 1 on any problem.
"""
import json
import os
import sys
from pathlib import Path

from tacsim.errors import UserError
from tacsim.io import decode_jpeg, short_repr

MAX_LISTED = 50  # problems listed per dataset (the rest are counted)


def add_arguments(p):
    p.add_argument("dir", help="a dataset folder (holding train/ and val/) or a folder of datasets")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args):
    report = check_path(args.dir, progress=not args.json)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print_summary(report)
    return 0 if report["ok"] else 1


def family_of(path, metadata):
    fam = (metadata or {}).get("label_schema", {}) or {}
    if isinstance(fam, dict) and fam.get("family"):
        return fam["family"]
    name = str(path).lower()
    if "cnc" in name or "gantry" in name:
        return "gantry"
    if "panda" in name or "franka" in name:
        return "franka"
    return None


def required_keys(metadata, family):
    """(required key list, {key: type}) from metadata's label_schema, else the family's keys."""
    from tacsim.dataset.shards import FAMILY_KEYS

    schema = (metadata or {}).get("label_schema")
    if isinstance(schema, dict) and isinstance(schema.get("required"), list):
        types = schema.get("keys") if isinstance(schema.get("keys"), dict) else {}
        return list(schema["required"]), {k: v.get("type") for k, v in types.items() if isinstance(v, dict)}
    return list(FAMILY_KEYS.get(family, [])), {}


def key_ranges(metadata):
    """{key: (min, max)} from the label_schema's `min`/`max` entries (either may be missing), plus depth_mm below
    the gel thickness recorded in the generation's sensor spec (a press through the gel is out of range)."""
    schema = (metadata or {}).get("label_schema")
    keys = schema.get("keys") if isinstance(schema, dict) and isinstance(schema.get("keys"), dict) else {}
    out = {k: (v.get("min"), v.get("max")) for k, v in keys.items()
           if isinstance(v, dict) and ("min" in v or "max" in v)}
    gen = (metadata or {}).get("generation")
    try:
        h = float(gen["sensor_spec"]["gel"]["thickness_mm"])
    except (TypeError, KeyError, ValueError):
        h = None
    if h is not None:
        out["depth_mm"] = (out.get("depth_mm", (None, None))[0], h)
    return out


TYPE_OK = {
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "bool": lambda v: isinstance(v, bool),
}


def check_path(path, progress=True):
    from tacsim.dataset.shards import find_datasets

    root = Path(path)
    if not root.exists():
        raise UserError(f"{root}: no such folder")
    datasets = find_datasets(root)
    if not datasets:
        raise UserError(f"{root}: no dataset found (expected train/ or val/ folders with data-000000.tar "
                        f"and count.txt)")
    reports = [check_dataset(d, root, progress) for d in datasets]
    return {"root": str(root), "ok": all(r["n_problems"] == 0 for r in reports),
            "problems": sum(r["n_problems"] for r in reports), "datasets": reports}


def check_dataset(ds, root, progress=True):
    from tacsim.progress import tqdm

    from tacsim.dataset.shards import MAX_SHARD_SIZE, META_FILE, PARTS_DIR, SHARD_RE, SPLITS, iter_samples, \
        list_shards, read_count

    rel = str(ds.relative_to(root)) if ds != root else ds.name
    problems, warnings = [], []
    n_problems = [0]
    by_split = {}   # split -> its own problem count (the table's status per row); None: the dataset's

    def problem(msg, split=None):
        n_problems[0] += 1
        by_split[split] = by_split.get(split, 0) + 1
        if len(problems) < MAX_LISTED:
            problems.append(msg)

    metadata = None
    if (ds / META_FILE).exists():
        try:
            metadata = json.loads((ds / META_FILE).read_text())
        except (OSError, ValueError) as e:
            problem(f"{META_FILE}: unreadable ({e})")
    else:  # real FoTa folders have none; a tacsim dataset always does
        warnings.append(f"no {META_FILE}: label schema, counts and image size not checked against it (a "
                        f"dataset written by tacsim has one)")
    if (ds / PARTS_DIR).exists():
        if metadata:
            warnings.append(f"{PARTS_DIR}/ present: leftover of a finished run")
        else:
            problem(f"{PARTS_DIR}/ present: unfinished run (rerun the same generate command to resume)")
    family = family_of(ds, metadata)
    required, types = required_keys(metadata, family)
    ranges = key_ranges(metadata)
    flagged = [0]  # samples with strain_warning (accepted, counted)
    if not required:
        warnings.append("no label schema or known family: only checked that labels are finite JSON")

    keys_seen, sizes, splits = set(), {}, {}
    for split in SPLITS:
        sdir = ds / split

        def split_problem(msg, split=split):
            problem(msg, split)

        if not sdir.is_dir():
            split_problem(f"{split}/: missing")
            continue
        shards = list_shards(sdir)
        count = read_count(sdir)
        if count is None:
            split_problem(f"{split}/count.txt: missing or its first line is not an integer")
        indices = [int(SHARD_RE.match(p.name).group(1)) for p in shards]
        if indices != list(range(len(indices))):
            split_problem(f"{split}/: shard numbers {indices[:8]}... are not 000000, 000001, ... without gaps")
        n = 0
        for shard in tqdm(shards, desc=f"check {rel}/{split}", unit="shard", disable=not progress, leave=False):
            where = f"{split}/{shard.name}"
            if shard.is_symlink():  # never read through a link: a dataset's shards are its own files
                split_problem(f"{where}: is a symbolic link (to {os.readlink(shard)}); not read")
                continue
            in_shard, readable = 0, True
            try:
                for key, members in iter_samples(shard):
                    in_shard += 1
                    check_sample(where, key, members, required, types, keys_seen, sizes, split_problem, ranges,
                                 flagged)
            except Exception as e:  # tarfile.ReadError, EOFError, zlib errors...: the shard is broken
                readable = False
                split_problem(f"{where}: cannot read the tar ({type(e).__name__}: {e})")
            if in_shard > MAX_SHARD_SIZE:
                split_problem(f"{where}: {in_shard} samples, more than {MAX_SHARD_SIZE} per shard")
            if in_shard == 0 and readable:
                split_problem(f"{where}: empty shard")
            n += in_shard
        if n == 0 and count == 0 and not shards:
            warnings.append(f"{split}/: no samples (a tiny run; t3 trains without evaluating it)")
        if count is not None and count != n:
            split_problem(f"{split}/count.txt says {count}, the shards hold {n} samples")
        if metadata and isinstance(metadata.get("splits"), dict):
            want = (metadata["splits"].get(split) or {}).get("count")
            if want is not None and want != n:
                split_problem(f"{META_FILE}: splits.{split}.count = {want}, the shards hold {n}")
        splits[split] = {"count": count, "samples": n, "shards": len(shards)}
    if flagged[0]:
        from tacsim.limits import STRAIN_WARN

        warnings.append(f"{flagged[0]} sample(s) with strain_warning (strain > {STRAIN_WARN:g}: beyond the validated "
                        f"mechanics; see docs/limits.md)")
    image_sizes = sorted(sizes)
    if len(image_sizes) > 1:
        warnings.append(f"several image sizes: {image_sizes}")
    if metadata and metadata.get("image_size") and image_sizes and list(image_sizes[0]) != metadata["image_size"]:
        problem(f"{META_FILE}: image_size {metadata['image_size']} but the images are {list(image_sizes[0])}")
    for split, s in splits.items():
        s["n_problems"] = by_split.get(split, 0)
    return {"dataset": rel, "path": str(ds), "family": family, "required_keys": required, "splits": splits,
            "n_dataset_problems": by_split.get(None, 0),
            "image_size": list(image_sizes[0]) if len(image_sizes) == 1 else [list(s) for s in image_sizes],
            "problems": problems, "n_problems": n_problems[0], "warnings": warnings, "strain_warnings": flagged[0]}


def declared_fields(members):
    """The entry names ('uz.npy', 'pressure.png', ...) a sample's json declares under 'fields'."""
    try:
        fields = json.loads(members.get("json", b"{}")).get("fields") or {}
        return {f"{n}.{'npy' if m.get('format') == 'npy' else 'png'}" for n, m in fields.items()}
    except (ValueError, AttributeError, TypeError):
        return set()


def check_sample(where, key, members, required, types, keys_seen, sizes, problem, ranges, flagged):
    from tacsim.dataset.shards import is_finite_number

    name = f"{where}: sample {key!r}"
    if key in keys_seen:
        problem(f"{name}: duplicate key")
    keys_seen.add(key)
    declared = declared_fields(members)  # dense fields (generate --fields) the sample's json lists
    for ext in sorted(declared - set(members)):
        problem(f"{name}: its json lists field entry .{ext} but the shard has none")
    extra = sorted(set(members) - {"jpg", "json"} - declared)
    if extra:
        problem(f"{name}: unexpected members {extra} (a key with a dot, or extra files)")
    if "jpg" not in members:
        problem(f"{name}: no .jpg")
    else:
        img = decode_jpeg(members["jpg"])
        if img is None:
            problem(f"{name}: .jpg does not decode")
        else:
            sizes[img.shape[:2]] = sizes.get(img.shape[:2], 0) + 1
    if "json" not in members:
        problem(f"{name}: no .json")
        return
    try:
        labels = json.loads(members["json"])
    except ValueError as e:
        problem(f"{name}: .json does not parse ({e})")
        return
    if not isinstance(labels, dict):
        problem(f"{name}: .json is not a dict")
        return
    for k in required:
        if k not in labels:
            problem(f"{name}: label key {k!r} missing")
    for k, v in labels.items():
        kind = types.get(k) or ("number" if k in required else None)
        if kind in TYPE_OK and not TYPE_OK[kind](v):
            problem(f"{name}: label key {k!r} = {v!r} is not a {kind}")
        elif isinstance(v, float) and not is_finite_number(v):
            problem(f"{name}: label key {k!r} = {v!r} is not finite")
        elif k in (ranges or {}) and is_finite_number(v):
            lo, hi = ranges[k]
            if (lo is not None and v < lo) or (hi is not None and (v >= hi if k == "depth_mm" else v > hi)):
                allowed = f"< {hi:g} mm (the gel thickness)" if k == "depth_mm" else f"{lo}..{hi}"
                problem(f"{name}: label key {k!r} = {short_repr(v)} is out of range; allowed: {allowed}")
    if flagged is not None and labels.get("strain_warning") is True:
        flagged[0] += 1


def print_summary(report, out=None):
    out = out or sys.stdout
    rows = [("dataset", "split", "samples", "count.txt", "shards", "image HxW", "status")]
    for r in report["datasets"]:
        size = "x".join(map(str, r["image_size"])) if r["image_size"] and isinstance(r["image_size"][0], int) \
            else ("mixed" if r["image_size"] else "-")
        def status(n):
            return "ok" if not n else f"{n} problem(s)"

        for split, s in r["splits"].items():   # each split row counts its own problems
            rows.append((r["dataset"], split, str(s["samples"]), str(s["count"]), str(s["shards"]), size,
                         status(s["n_problems"])))
        rest = r["n_problems"] - sum(s["n_problems"] for s in r["splits"].values())
        if rest or not r["splits"]:   # metadata.json, missing splits, .parts/: the dataset's own row
            rows.append((r["dataset"], "(dataset)", "-", "-", "-", size, status(rest)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)), file=out)
    for r in report["datasets"]:
        for w in r["warnings"]:
            print(f"warning: {r['dataset']}: {w}", file=out)
        for p in r["problems"]:
            print(f"problem: {r['dataset']}/{p}", file=out)
        if r["n_problems"] > len(r["problems"]):
            print(f"problem: {r['dataset']}: ... and {r['n_problems'] - len(r['problems'])} more", file=out)
    n = len(report["datasets"])
    total = sum(s["samples"] for r in report["datasets"] for s in r["splits"].values())
    verdict = "OK" if report["ok"] else f"FAILED ({report['problems']} problem(s))"
    print(f"{n} dataset(s), {total} samples: {verdict}", file=out)
