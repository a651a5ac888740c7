"""`t3 info DIR`: size, sensors/encoders, tasks/decoders and parameter counts of a checkpoint (ours or the original
t3_{size}/ layout). Weights are not loaded into a model: the architecture is built on torch's meta device."""
import json
import sys
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open

from tacsim.errors import UserError
from tacsim.t3.checkpoint import (ARCH_FILE, WEIGHTS, _resolve, build_from_architecture, inspect_original,
                                  is_original_layout, non_finite_tensors, read_checkpoint_json)
from tacsim.t3.model import DEFAULT_IMG_SIZE, ENCODER_DEPTH, PATCH, SIZES, TRUNK_DEPTH, build_t3, param_counts

PAPER_ENCODERS = 5  # the paper's parameter totals count five encoders plus the trunk


def add_arguments(p, name):
    p.add_argument("dir", nargs="?", help="checkpoint directory: ours (checkpoint.json + model.safetensors) or the "
                                          "original layout (trunk.pth, encoders/*.pth, decoders/*.pth)")
    p.add_argument("--checkpoint", metavar="DIR", help="the same, spelled as in t3 eval / t3 encode")
    p.add_argument("--size", choices=list(SIZES), help="original layout only: the size the weights were trained "
                                                       "with (heads are not stored); checked against the shapes")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")


def _meta_model(size, encoders, decoders, img_size):
    with torch.device("meta"):  # shapes only, no memory, no init cost
        return build_t3(size, encoders, decoders, img_size=img_size)


def _check_weights(root: Path, model) -> dict:
    """Compare the safetensors header (names, shapes) with the architecture, without reading the tensors."""
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    try:
        with safe_open(str(root / WEIGHTS), framework="pt") as f:
            given = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
            # one pass over the values too: a diverged run's NaN weights must not look healthy
            non_finite = sorted(k for k in f.keys() if k in expected and expected[k] == given[k]
                                and non_finite_tensors({k: f.get_tensor(k)}))
    except (FileNotFoundError, SafetensorError, OSError) as e:
        raise UserError(f"{root / WEIGHTS}: cannot read the weights ({e})") from None
    size_bytes = (root / WEIGHTS).stat().st_size
    return {"tensors": len(given), "bytes": size_bytes,
            "missing": sorted(set(expected) - set(given)), "unexpected": sorted(set(given) - set(expected)),
            "shape_mismatch": sorted(k for k in set(expected) & set(given) if expected[k] != given[k]),
            "non_finite": non_finite}


def describe(path, size=None) -> dict:
    """Everything `t3 info` prints, as a dict."""
    root = _resolve(path)
    if is_original_layout(root):
        found = inspect_original(root, size)
        source = ("named with --size; the tensor shapes fit" if size else
                  f"inferred from the tensor widths (D={found['width']}): heads are not stored, --size confirms")
        size = found["size"]
        img_size = found["img_size"] if isinstance(found["img_size"], int) else DEFAULT_IMG_SIZE
        model = _meta_model(size, found["encoders"], found["decoders"], img_size)
        info = {"dir": str(root), "format": "original t3 layout", "size": size, "size_source": source,
                "img_size": found["img_size"], "notes": found["notes"], "meta": {}}
    else:
        doc = read_checkpoint_json(root)
        arch = doc["architecture"]
        with torch.device("meta"):
            model = build_from_architecture(arch)
        notes = [f"--size {size} ignored: {ARCH_FILE} says {arch['size']}"] if size and size != arch["size"] else []
        size = arch["size"]
        info = {"dir": str(root), "format": "tacsim T3 checkpoint", "size": size, "size_source": ARCH_FILE,
                "img_size": arch["img_size"], "notes": notes, "meta": doc.get("meta", {}),
                "written": doc.get("written"), "weights": _check_weights(root, model),
                "train_state": (root / "train_state.pt").exists()}
    width, heads = SIZES[size]
    info.update({
        "width": width, "heads": heads, "encoder_blocks": ENCODER_DEPTH, "trunk_blocks": TRUNK_DEPTH, "patch": PATCH,
        "encoders": dict(model.encoder_map),
        "decoders": {k: dict(v) for k, v in model.decoder_specs.items()},
        "params": param_counts(model),
    })
    counts = info["params"]
    one_encoder = next(iter(counts["encoders"].values()), 0)
    info["params_paper_style"] = PAPER_ENCODERS * one_encoder + counts["trunk"]
    return info


def _m(n: int) -> str:
    return f"{n / 1e6:.2f}M" if n >= 10_000 else str(n)


def _print(info: dict):
    print(f"{info['dir']}: {info['format']}" + (f" (written {info['written']})" if info.get("written") else ""))
    print(f"size: {info['size']}  (D={info['width']}, {info['heads']} heads, {info['encoder_blocks']} encoder + "
          f"{info['trunk_blocks']} trunk blocks, patch {info['patch']}; {info['size_source']})")
    print(f"img_size: {info['img_size']}")
    print("sensors -> encoders:")
    for sensor, enc in sorted(info["encoders"].items()):
        print(f"  {sensor:<14} -> {enc}" + ("   (zero-shot: shares this encoder)" if sensor != enc else ""))
    print("decoders:" if info["decoders"] else "decoders: (none)")
    if info["decoders"]:
        print(f"  {'name':<28} {'type':<5} outputs")
        for name, spec in sorted(info["decoders"].items()):
            outs = f"{PATCH}x{PATCH}x3 pixels per patch" if spec["type"] == "mae" else str(spec["out"])
            print(f"  {name:<28} {spec['type']:<5} {outs}")
    p = info["params"]
    print("parameters:")
    rows = [(f"encoder {k}", v) for k, v in p["encoders"].items()] + [("trunk", p["trunk"])]
    rows += [(f"decoder {k}", v) for k, v in p["decoders"].items()] + [("total", p["total"])]
    for label, n in rows:
        print(f"  {label:<36} {_m(n):>9}")
    print(f"  {'(paper-style: 5 encoders + trunk)':<36} {_m(info['params_paper_style']):>9}")
    w = info.get("weights")
    if w is not None:
        ok = not (w["missing"] or w["unexpected"] or w["shape_mismatch"] or w["non_finite"])
        print(f"weights: {WEIGHTS}, {w['tensors']} tensors, {w['bytes'] / 1e6:.1f} MB, "
              + ("match the architecture" if ok else
                 f"DO NOT match: missing {len(w['missing'])}, unexpected {len(w['unexpected'])}, "
                 f"shape mismatches {len(w['shape_mismatch'])}, tensors with NaN/inf {len(w['non_finite'])}"))
        print(f"train state: {'yes' if info['train_state'] else 'no'}")
    meta = info.get("meta") or {}
    if meta:
        shown = ", ".join(f"{k}={meta[k]}" if isinstance(meta[k], (int, float, str)) else k for k in meta)
        print(f"meta: {shown}")
    for note in info["notes"]:
        print(f"note: {note}")


def run(args):
    if (args.dir is None) == (args.checkpoint is None):
        raise UserError("t3 info: give the checkpoint directory once (as DIR or --checkpoint DIR)")
    info = describe(args.dir or args.checkpoint, args.size)
    if args.json:
        print(json.dumps(info, indent=1, default=str))
    else:
        _print(info)
    w = info.get("weights")
    if w and w["non_finite"]:
        print(f"error: {info['dir']}: {len(w['non_finite'])} weight tensor(s) hold NaN or inf, e.g. "
              f"{w['non_finite'][0]}", file=sys.stderr)
    return 1 if w and (w["missing"] or w["unexpected"] or w["shape_mismatch"] or w["non_finite"]) else 0
