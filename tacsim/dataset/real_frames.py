"""`tacsim import`: a folder of real tactile frames and a CSV of their labels -> a FoTa-layout dataset that
`tacsim check` validates and any T3 config reads beside tacsim datasets.

    tacsim import FOLDER --sensor SPEC --out OUT [--name NAME] [--csv labels.csv] [--background background.png]

FOLDER holds the frames (.png / .jpg / .bmp), `labels.csv` and the no-contact frame (`background.png`). The CSV
has a `file` column (names relative to FOLDER), optionally a `split` column (train / val; without it a seeded
--val fraction goes to val), and any label columns:
  numbers        stored as numbers (force, depth_mm, ...): a T3 `label: {keys: [force], kind: reg}`
  text           stored as strings (material, object, ...): `label: {key: material, kind: cls, classes: [...]}`;
                 metadata.json's label_schema lists each text column's values
  u, v           the contact's pixel centre -> x_mm, y_mm on the gel, through the sensor spec's camera at the
                 frames' resolution (or, with --mm-per-px, about the image centre; x right, y down as tacsim's)
  radius_px      the contact's radius in pixels -> contact_radius_mm the same way
Every row is checked before anything is written; a bad one is one line naming the row and the column.
"""
import csv
import math
from pathlib import Path

import numpy as np

from tacsim.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
SPLITS = ("train", "val")
PIXEL_COLUMNS = ("u", "v", "radius_px")


def add_arguments(p):
    p.add_argument("folder", help="the real frames, labels.csv and background.png (the no-contact frame)")
    p.add_argument("--sensor", required=True, help="built-in sensor name or spec .yaml of the sensor that took the "
                                                   "frames (its T3 encoder; its camera converts pixel labels)")
    p.add_argument("--out", required=True, help="dataset root: the dataset is written to OUT/NAME/{train,val}")
    p.add_argument("--name", help="dataset folder name (default: real_<folder name>)")
    p.add_argument("--csv", help="the label table (default: FOLDER/labels.csv)")
    p.add_argument("--background", help="the no-contact frame (default: FOLDER/background.png or .jpg)")
    p.add_argument("--val", type=float, default=0.2, help="fraction of the rows for val when the CSV has no split "
                                                          "column")
    p.add_argument("--seed", type=int, default=0, help="seed of the train/val draw")
    p.add_argument("--mm-per-px", type=float, help="convert u, v, radius_px with this scale about the image centre "
                                                   "instead of through the sensor's camera")
    p.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"), help="resize the frames (default: as read)")
    p.add_argument("--jpeg-quality", type=int, default=95, help="JPEG quality of the stored frames (1..100)")
    p.add_argument("--overwrite", action="store_true", help="replace a complete dataset of the same name")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")


def read_image(path, what):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"{what}: {path}: cannot decode the image (allowed: {', '.join(IMAGE_SUFFIXES)})")
    return img[..., ::-1].copy()


def read_table(path):
    """(columns, rows as dicts) of the CSV; a missing file, no `file` column or a ragged row is a UserError."""
    if not path.is_file():
        raise UserError(f"{path}: no such label table (a CSV with a `file` column; --csv names another)")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            columns = [c.strip() for c in (reader.fieldnames or [])]
            rows = []
            for n, row in enumerate(reader, start=2):
                if None in row or any(v is None for v in row.values()):   # too many cells / too few
                    cells = sum(v is not None for k, v in row.items() if k is not None) + len(row.get(None, []))
                    raise UserError(f"{path}: row {n}: {cells} cells where the header has {len(columns)}")
                rows.append({c.strip(): v.strip() for c, v in row.items()})
    except (UnicodeDecodeError, csv.Error) as e:
        raise UserError(f"{path}: not a readable CSV ({e})") from None
    if "file" not in columns:
        raise UserError(f"{path}: no `file` column (columns: {', '.join(columns) or 'none'}); allowed: file, split, "
                        f"u, v, radius_px and any label columns")
    if len(set(columns)) != len(columns):
        raise UserError(f"{path}: a column name appears twice ({', '.join(columns)})")
    if not rows:
        raise UserError(f"{path}: no rows")
    return columns, rows


def _number(text):
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def column_kinds(table, columns, rows):
    """{column: "number" | "string"} of the label columns: a column is numeric when every cell parses as a finite
    number. A cell left empty is an error naming its row."""
    kinds = {}
    for c in columns:
        if c in ("file", "split"):
            continue
        for n, row in enumerate(rows, start=2):
            if row[c] == "":
                raise UserError(f"{table}: row {n}: column {c!r} is empty (every row needs every label)")
        numeric = all(_number(row[c]) is not None for row in rows)
        if c in PIXEL_COLUMNS and not numeric:
            n, row = next((n, r) for n, r in enumerate(rows, start=2) if _number(r[c]) is None)
            raise UserError(f"{table}: row {n}: column {c!r} = {row[c]!r} is not a finite number of pixels")
        kinds[c] = "number" if numeric else "string"
    if ("u" in kinds) != ("v" in kinds):
        raise UserError(f"{table}: columns u and v come together (the contact's pixel centre); found only "
                        f"{'u' if 'u' in kinds else 'v'}")
    if "radius_px" in kinds and "u" not in kinds:
        raise UserError(f"{table}: column radius_px needs u and v (the radius is converted at the centre)")
    return kinds


def to_mm(sensor, shape, u, v, r, mm_per_px):
    """(x_mm, y_mm, contact_radius_mm or None) arrays of pixel labels."""
    if mm_per_px is not None:
        H, W = shape
        x, y = (u - (W - 1) / 2) * mm_per_px, (v - (H - 1) / 2) * mm_per_px
        return x, y, (None if r is None else r * mm_per_px)
    from tacsim.dataset.real_presses import labels_mm, radii_mm

    centres = np.stack([u, v], axis=1)
    xy = labels_mm(sensor, centres)
    return xy[:, 0], xy[:, 1], (None if r is None else radii_mm(sensor, centres, r))


def plan(args):
    """Everything checked, nothing written: (sensor, background, [(file, split, labels)], label_schema)."""
    from tacsim.sensors import load_sensor

    folder = Path(args.folder)
    if not folder.is_dir():
        raise UserError(f"{args.folder}: no such folder of real frames")
    if not 0 <= args.val < 1:
        raise UserError(f"--val {args.val}: allowed: a fraction in [0, 1)")
    if args.mm_per_px is not None and not (math.isfinite(args.mm_per_px) and args.mm_per_px > 0):
        raise UserError(f"--mm-per-px {args.mm_per_px}: allowed: a positive number")
    if args.image_size is not None and not all(16 <= s <= 4096 for s in args.image_size):
        raise UserError(f"--image-size {args.image_size}: allowed: 16..4096 pixels per side")
    if not 1 <= args.jpeg_quality <= 100:
        raise UserError(f"--jpeg-quality {args.jpeg_quality}: allowed: 1..100")
    table = Path(args.csv) if args.csv else folder / "labels.csv"
    bg_path = Path(args.background) if args.background else next(
        (folder / f"background{s}" for s in (".png", ".jpg") if (folder / f"background{s}").is_file()), None)
    if bg_path is None or not bg_path.is_file():
        raise UserError(f"{bg_path or folder / 'background.png'}: no such no-contact frame (--background names one)")
    background = read_image(bg_path, "--background")
    columns, rows = read_table(table)
    kinds = column_kinds(table, columns, rows)

    files, splits, seen = [], [], {}
    for n, row in enumerate(rows, start=2):
        name = row["file"]
        path = folder / name
        if name == "" or Path(name).is_absolute() or ".." in Path(name).parts:
            raise UserError(f"{table}: row {n}: file {name!r}: allowed: a file name inside {folder}")
        if name in seen:
            raise UserError(f"{table}: row {n}: file {name!r} is also on row {seen[name]}")
        seen[name] = n
        if path.suffix.lower() not in IMAGE_SUFFIXES or not path.is_file():
            raise UserError(f"{table}: row {n}: file {name!r}: no such image in {folder} (allowed: "
                            f"{', '.join(IMAGE_SUFFIXES)})")
        if "split" in row and row["split"] not in SPLITS:
            raise UserError(f"{table}: row {n}: split {row['split']!r}; allowed: train, val")
        files.append(path)
        splits.append(row.get("split"))
    if "split" not in columns:
        rng = np.random.default_rng(args.seed)
        n_val = int(round(args.val * len(rows)))
        val = set(rng.choice(len(rows), n_val, replace=False).tolist()) if n_val else set()
        splits = ["val" if k in val else "train" for k in range(len(rows))]
    if "train" not in splits:
        raise UserError(f"{table}: no row is in train (a T3 fine-tune needs some)")

    sensor = load_sensor(args.sensor, {"camera.resolution": list(background.shape[:2])})
    labels = [{c: (float(row[c]) if kinds[c] == "number" else row[c]) for c in kinds} for row in rows]
    if "u" in kinds:
        u, v = (np.array([lab[c] for lab in labels]) for c in ("u", "v"))
        r = np.array([lab["radius_px"] for lab in labels]) if "radius_px" in kinds else None
        x, y, rad = to_mm(sensor, background.shape[:2], u, v, r, args.mm_per_px)
        for k, lab in enumerate(labels):
            lab.update(x_mm=float(x[k]), y_mm=float(y[k]))
            if rad is not None:
                lab["contact_radius_mm"] = float(rad[k])
        kinds.update(dict.fromkeys(["x_mm", "y_mm"] + (["contact_radius_mm"] if r is not None else []), "number"))
    schema = {"family": "real_frames", "required": sorted(kinds),
              "keys": {c: ({"type": "number", "min": min(lab[c] for lab in labels),
                            "max": max(lab[c] for lab in labels)} if kind == "number" else
                           {"type": "string", "classes": sorted({lab[c] for lab in labels})})
                       for c, kind in kinds.items()}}
    items = [(path, split, {**lab, "file": path.name, "sensor": sensor.name, "real": True})
             for path, split, lab in zip(files, splits, labels)]
    return sensor, background, items, schema


def run(args):
    import json

    import cv2

    from tacsim.dataset.shards import DatasetWriter
    from tacsim.io import encode_jpeg, output_path, safe_name
    from tacsim.progress import note

    name = args.name or safe_name(f"real_{Path(args.folder).resolve().name}", "--name")
    output_path(args.out, kind="dir")
    sensor, background, items, schema = plan(args)

    def sized(img, path):
        if img.shape != background.shape:
            raise UserError(f"{path}: size {img.shape[1]}x{img.shape[0]} differs from the no-contact frame's "
                            f"{background.shape[1]}x{background.shape[0]}")
        if args.image_size is None:
            return img
        return cv2.resize(img, (args.image_size[1], args.image_size[0]), interpolation=cv2.INTER_AREA)

    frames = [sized(read_image(path, "file"), path) for path, _, _ in items]   # every frame decodes first
    meta = {"tool": "tacsim import", "folder": str(Path(args.folder).resolve()), "sensor": args.sensor,
            "n": len(items), "seed": args.seed, "val": args.val, "mm_per_px": args.mm_per_px,
            "image_size": args.image_size, "jpeg_quality": args.jpeg_quality}
    writer = DatasetWriter(args.out, name, meta, overwrite=args.overwrite)
    writer.write_chunk(0, [(f"real_{k:05d}", split, encode_jpeg(img, args.jpeg_quality), lab)
                           for k, ((_, split, lab), img) in enumerate(zip(items, frames))])
    writer.finalize(extra_meta={"sensor": sensor.name, "encoder": sensor.encoder, "label_schema": schema},
                    background=sized(background, "--background"), progress=False)
    counts = {s: sum(1 for _, split, _ in items if split == s) for s in SPLITS}
    result = {"dataset": str(writer.dir), "sensor": sensor.name, "encoder": sensor.encoder, **counts,
              "labels": schema["keys"]}
    note(f"imported {len(items)} real frames ({counts['train']} train, {counts['val']} val) -> {writer.dir}; "
         f"labels: {', '.join(schema['required'])}; in a T3 config: folder {name}, sensor {sensor.name}")
    if args.json:
        print(json.dumps(result))
    return 0
