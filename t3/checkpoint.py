"""T3 checkpoints: our format (safetensors + JSON, written atomically) and the released `t3_{size}/` layout.

Our format is a directory:
  model.safetensors   all weights (the model's state dict)
  checkpoint.json     {"format": "tacsim-t3", "version": 1, "architecture": {...}, "meta": {...}}
  train_state.pt      optional: optimizer / scheduler / RNG states from the trainer (torch.save of a dict)

The original layout (shared/FOTA_FORMAT.md) is a directory of plain pickled state dicts, one per component:
  trunk.pth, encoders/<encoder>.pth, decoders/<decoder>.pth
It stores no architecture: the size is named by the user and checked against the tensor shapes.
"""
import datetime
import hashlib
import json
import sys
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from tacsim.errors import UserError
from tacsim.io import json_default, write_dir_atomically
from tacsim.t3.model import (DEFAULT_IMG_SIZE, ENCODER_DEPTH, MAE_WIDTH, PATCH, SIZES, TRUNK_DEPTH, T3, build_t3,
                             resize_pos_embed)
from tacsim.t3.data.tasks import TASKS

FORMAT = "tacsim-t3"
VERSION = 1
WEIGHTS = "model.safetensors"
ARCH_FILE = "checkpoint.json"
TRAIN_STATE = "train_state.pt"

# Names used by the released weights (shared/FOTA_FORMAT.md).
FOTA_ENCODERS = ("gs_360_v2", "gs_green", "gs_black", "gs_tag", "digit", "mini", "wedge", "finray", "svelte",
                 "densetact")
FOTA_DECODERS = {name: task.decoder for name, task in TASKS.items()}   # the released decoders' specs
_POS_KEYS = ("pos_embed", "decoder_pos_embed")


def _resolve(path) -> Path:
    """The checkpoint directory; if a crash left only the renamed-away previous one, use that (with a warning)."""
    path = Path(path)
    if path.is_dir():
        return path
    leftovers = sorted(path.absolute().parent.glob(f".{path.name}.old-*")) if path.absolute().parent.is_dir() else []
    leftovers = [p for p in leftovers if (p / ARCH_FILE).exists() or (p / "trunk.pth").exists()]
    if leftovers:
        print(f"warning: {path} is missing (interrupted write?); using the previous copy {leftovers[-1]}",
              file=sys.stderr)
        return leftovers[-1]
    raise UserError(f"{path}: checkpoint directory not found")




# ----------------------------------------------------------------------------------------------------------
# our format
# ----------------------------------------------------------------------------------------------------------
def architecture(model: T3) -> dict:
    return {"size": model.size, "img_size": model.img_size, "encoders": dict(model.encoder_map),
            "decoders": {k: dict(v) for k, v in model.decoder_specs.items()}}


def save_checkpoint(path, model: T3, meta: dict, train_state: dict | None = None):
    """Write model weights + architecture + meta (+ train_state) to directory `path`, atomically."""
    doc = {"format": FORMAT, "version": VERSION, "architecture": architecture(model), "meta": meta or {},
           "written": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "torch": torch.__version__}
    text = json.dumps(doc, indent=1, default=json_default)  # fail before touching the disk
    weights = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}

    def write(tmp: Path):
        save_file(weights, str(tmp / WEIGHTS), metadata={"format": "pt"})
        if train_state is not None:
            torch.save(train_state, tmp / TRAIN_STATE)
        (tmp / ARCH_FILE).write_text(text)

    write_dir_atomically(Path(path), ARCH_FILE, write)


def weights_digest(path) -> str:
    """sha256 of a checkpoint's weights (every file but the optimizer state; either layout): what a run built on
    it records, so that work cached from another checkpoint of the same path is not reused."""
    folder = _resolve(path)
    h = hashlib.sha256()
    for file in sorted(f for f in folder.iterdir() if f.is_file() and f.name not in (ARCH_FILE, TRAIN_STATE)):
        h.update(file.name.encode())
        with open(file, "rb") as f:
            h.update(hashlib.file_digest(f, "sha256").digest())
    return h.hexdigest()


def read_checkpoint_json(path) -> dict:
    """Parsed and checked checkpoint.json of one of our checkpoints."""
    path = _resolve(path)
    file = path / ARCH_FILE
    if not file.exists():
        hint = " (this looks like the original t3 layout: use import_original / --size)" if (path / "trunk.pth").exists() else ""
        raise UserError(f"{path}: no {ARCH_FILE}; not a tacsim T3 checkpoint{hint}")
    try:
        doc = json.loads(file.read_text())
    except json.JSONDecodeError as e:
        raise UserError(f"{file}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise UserError(f"{file}: 'format' must be {FORMAT!r}, got {doc.get('format') if isinstance(doc, dict) else doc!r}")
    if doc.get("version") != VERSION:
        raise UserError(f"{file}: 'version' {doc.get('version')!r} is not supported (this tacsim reads {VERSION})")
    arch = doc.get("architecture")
    missing = [k for k in ("size", "img_size", "encoders", "decoders") if not isinstance(arch, dict) or k not in arch]
    if missing:
        raise UserError(f"{file}: 'architecture' lacks {missing}")
    return doc


def non_finite_tensors(state: dict) -> list:
    """Names of the floating-point tensors holding NaN or inf (a diverged run's weights)."""
    return [k for k, v in state.items() if torch.is_floating_point(v) and not bool(torch.isfinite(v).all())]


def check_finite_state(state: dict, where: str):
    bad = non_finite_tensors(state)
    if bad:
        raise UserError(f"{where}: {len(bad)} tensor(s) hold NaN or inf (a diverged run?), e.g. {bad[0]}; "
                        f"use an earlier checkpoint")


def _load_weights_file(file: Path) -> dict:
    """All tensors of a safetensors file (UserError for a missing, truncated or non-finite one)."""
    try:
        state = load_file(str(file))
    except (FileNotFoundError, SafetensorError, OSError) as e:
        raise UserError(f"{file}: cannot read the weights ({_first_line(e)})") from None
    check_finite_state(state, str(file))
    return state


def build_from_architecture(arch: dict) -> T3:
    return build_t3(arch["size"], arch["encoders"], arch["decoders"], img_size=int(arch["img_size"]))


def load_checkpoint(path, map_location="cpu"):
    """-> (model, meta). The model is in eval mode on map_location; meta is what save_checkpoint was given."""
    path = _resolve(path)
    doc = read_checkpoint_json(path)
    with torch.device("meta"):  # no weight initialisation: every tensor comes from the file (checked below)
        model = build_from_architecture(doc["architecture"])
    state = _load_weights_file(path / WEIGHTS)
    missing, unexpected = _diff_keys(model.state_dict(), state)
    if missing or unexpected:
        raise UserError(f"{path / WEIGHTS}: weights do not match {ARCH_FILE}: missing {_short(missing)}, "
                        f"unexpected {_short(unexpected)}")
    _put_state(model, state, str(path / WEIGHTS), assign=True)
    return model.to(map_location).eval(), doc.get("meta", {})


def load_train_state(path) -> dict | None:
    """The trainer's optimizer/scheduler/RNG states saved with the checkpoint, or None when it has none."""
    file = _resolve(path) / TRAIN_STATE
    if not file.exists():
        return None
    # tensors, numbers, strings and lists only (the RNG is reseeded from (seed, step, rank) every step): the
    # safe unpickler reads it
    try:
        return torch.load(file, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - e.g. a train state of an older version holding numpy RNG states
        raise UserError(f"{file}: cannot read this train state ({_first_line(e)}); start a new run with "
                        f"model.init: {_resolve(path)} instead of --resume") from None


# ----------------------------------------------------------------------------------------------------------
# components: one state dict per encoder / trunk / decoder (the original layout's files)
# ----------------------------------------------------------------------------------------------------------
def _components(model: T3) -> dict:
    """{relative file name: module} in the original layout."""
    parts = {"trunk.pth": model.trunk}
    parts.update({f"encoders/{name}.pth": m for name, m in model.encoders.items()})
    parts.update({f"decoders/{name}.pth": m for name, m in model.decoders.items()})
    return parts


def _diff_keys(expected: dict, given: dict):
    return sorted(set(expected) - set(given)), sorted(set(given) - set(expected))


def _short(keys, n=6):
    keys = list(keys)
    return "[]" if not keys else "[" + ", ".join(keys[:n]) + (f", ... {len(keys) - n} more" if len(keys) > n else "") + "]"


def _first_line(err) -> str:
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    return " ".join(lines[:3])


def _adapt_positions(module: torch.nn.Module, state: dict, label: str, interpolated: list) -> dict:
    """Interpolate pos_embed / decoder_pos_embed of another image size to the module's grid."""
    own = module.state_dict()
    state = dict(state)
    for key in _POS_KEYS:
        if key in state and key in own and state[key].shape != own[key].shape:
            if state[key].ndim != 3 or state[key].shape[2] != own[key].shape[2]:
                raise UserError(f"{label}: {key} has shape {tuple(state[key].shape)}, the model wants "
                                f"{tuple(own[key].shape)}; the widths differ, so the size does not match")
            grid = int(round((own[key].shape[1] - 1) ** 0.5))
            old_grid = int(round((state[key].shape[1] - 1) ** 0.5))
            state[key] = resize_pos_embed(state[key], grid)
            interpolated.append(f"{label}:{key} {old_grid}x{old_grid} -> {grid}x{grid} patches")
    return state


def _put_state(module, state: dict, label: str, assign: bool):
    """Load a component's (key-checked) tensors; assign=True hands them over to a meta-built module (no copies)."""
    own = module.state_dict()
    state = {k: v.to(own[k].dtype) if v.is_floating_point() else v for k, v in state.items()}
    try:
        module.load_state_dict(state, strict=assign, assign=assign)
    except RuntimeError as e:
        raise UserError(f"{label}: tensor shapes do not match the model ({_first_line(e)})") from None


def _load_component(module, state: dict, label: str, report: dict):
    state = _adapt_positions(module, state, label, report["interpolated"])
    try:
        result = module.load_state_dict(state, strict=False)
    except RuntimeError as e:
        raise UserError(f"{label}: tensor shapes do not match the model ({_first_line(e)})") from None
    report["missing"] += [f"{label}:{k}" for k in result.missing_keys]
    report["unexpected"] += [f"{label}:{k}" for k in result.unexpected_keys]


def export_original(model: T3, out_dir):
    """Write the model in the released layout: trunk.pth, encoders/<enc>.pth, decoders/<dec>.pth (plain state dicts).
    An MAE decoder's `locate` map (a tacsim pretext, not in the released layout) is left out."""
    parts = {rel: {k: v.detach().cpu().clone() for k, v in m.state_dict().items() if not k.startswith("locator.")}
             for rel, m in _components(model).items()}

    def write(tmp: Path):
        for rel, state in parts.items():
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            torch.save(state, tmp / rel)

    write_dir_atomically(Path(out_dir), "trunk.pth", write)


def _read_pth(file: Path) -> dict:
    try:
        # plain tensors only: the safe unpickler suffices, and it refuses anything that could run code
        state = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the user's input problem
        raise UserError(f"{file}: cannot read this state dict ({_first_line(e)})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UserError(f"{file}: expected a plain state dict of tensors")
    check_finite_state(state, str(file))
    return state


def _blocks_in(state: dict, prefix: str = "blocks.") -> int:
    return len({k[len(prefix):].split(".")[0] for k in state if k.startswith(prefix)})


def _infer_decoder(name: str, state: dict, width: int, file: Path, notes: list) -> dict:
    if "decoder_embed.weight" in state:
        got = tuple(state["decoder_embed.weight"].shape)
        if got != (MAE_WIDTH, width):
            raise UserError(f"{file}: decoder_embed.weight is {got}, a size with D={width} needs ({MAE_WIDTH}, {width})")
        return {"type": "mae", "norm_pix": True}
    if "conv_layers.0.conv1.weight" in state and "output_fc.5.weight" in state:
        got = state["conv_layers.0.conv1.weight"].shape[1]
        if got != width:
            raise UserError(f"{file}: conv_layers take {got} channels, a size with D={width} needs {width}")
        return {"type": "pose", "out": int(state["output_fc.5.weight"].shape[0])}
    if "model.0.weight" in state and "model.8.weight" in state:
        got = state["model.0.weight"].shape[1]
        if got != width:
            raise UserError(f"{file}: model.0 takes {got} inputs, a size with D={width} needs {width}")
        out = int(state["model.8.weight"].shape[0])
        kind = FOTA_DECODERS.get(name, {}).get("type", "cls")
        if name not in FOTA_DECODERS and not name.startswith("cls_"):
            notes.append(f"decoder {name!r}: an MLP head; assumed a classifier on the cls token (pass "
                         f"decoder_specs={{{name!r}: {{'type': 'reg', 'out': {out}}}}} for a pooled regressor)")
        return {"type": kind, "out": out}
    raise UserError(f"{file}: not a T3 decoder state dict (no decoder_embed, conv_layers/output_fc or model.0..8 keys)")


def inspect_original(dir_path, size: str | None = None) -> dict:
    """Read a released-layout folder and infer its architecture from the tensor shapes.

    -> {"dir", "width", "fits": [sizes with that width], "size" (named or the one that fits), "encoders": [...],
        "decoders": {name: spec}, "img_size" (of the weights), "states": {rel file: state}, "notes": [...]}"""
    root = _resolve(dir_path)
    trunk_file = root / "trunk.pth"
    if not trunk_file.exists():
        raise UserError(f"{root}: no trunk.pth; not a checkpoint in the original t3 layout "
                        f"(trunk.pth, encoders/*.pth, decoders/*.pth)")
    states = {"trunk.pth": _read_pth(trunk_file)}
    trunk = states["trunk.pth"]
    if "norm.weight" not in trunk:
        raise UserError(f"{trunk_file}: no norm.weight; not a T3 trunk")
    width = int(trunk["norm.weight"].shape[0])
    fits = [s for s, (d, _) in SIZES.items() if d == width]
    if size is not None:
        if size not in SIZES:
            raise UserError(f"size {size!r} is unknown; allowed: {', '.join(SIZES)}")
        if SIZES[size][0] != width:
            found = f" (that is size {fits[0]})" if fits else ""
            raise UserError(f"{root}: the weights have width D={width}{found}, but size {size!r} has "
                            f"D={SIZES[size][0]}; name the size the weights were trained with")
    elif not fits:
        raise UserError(f"{trunk_file}: width D={width} matches no T3 size "
                        f"({', '.join(f'{s}={d}' for s, (d, _) in SIZES.items())})")
    if _blocks_in(trunk) != TRUNK_DEPTH:
        raise UserError(f"{trunk_file}: {_blocks_in(trunk)} trunk blocks, T3 has {TRUNK_DEPTH}")
    notes, encoders, img_sizes = [], [], set()
    for file in sorted((root / "encoders").glob("*.pth")):
        state = states[f"encoders/{file.name}"] = _read_pth(file)
        proj = state.get("patch_embed.proj.weight")
        if proj is None or "pos_embed" not in state:
            raise UserError(f"{file}: no patch_embed.proj.weight / pos_embed; not a T3 encoder")
        if tuple(proj.shape) != (width, 3, PATCH, PATCH):
            raise UserError(f"{file}: patch_embed.proj.weight is {tuple(proj.shape)}, a size with D={width} needs "
                            f"({width}, 3, {PATCH}, {PATCH})")
        if _blocks_in(state) != ENCODER_DEPTH:
            raise UserError(f"{file}: {_blocks_in(state)} encoder blocks, T3 has {ENCODER_DEPTH}")
        img_sizes.add(int(round((state["pos_embed"].shape[1] - 1) ** 0.5)) * PATCH)
        encoders.append(file.stem)
        if file.stem not in FOTA_ENCODERS:
            notes.append(f"encoder {file.stem!r} is not one of the released sensor names")
    if not encoders:
        raise UserError(f"{root / 'encoders'}: no <encoder>.pth files")
    decoders = {}
    for file in sorted((root / "decoders").glob("*.pth")):
        state = states[f"decoders/{file.name}"] = _read_pth(file)
        decoders[file.stem] = _infer_decoder(file.stem, state, width, file, notes)
        known = FOTA_DECODERS.get(file.stem)
        if known and known.get("out") != decoders[file.stem].get("out"):
            notes.append(f"decoder {file.stem!r}: {decoders[file.stem]['out']} outputs (the released one has {known['out']})")
    return {"dir": str(root), "width": width, "fits": fits, "size": size or fits[0], "encoders": encoders,
            "decoders": decoders, "img_size": min(img_sizes) if len(img_sizes) == 1 else sorted(img_sizes),
            "states": states, "notes": notes}


def import_original(dir_path, size: str, img_size: int = DEFAULT_IMG_SIZE, decoder_specs: dict | None = None,
                    strict: bool = True):
    """Load a released `t3_{size}/` folder. -> (model, report).

    size must be named (the heads are not stored) and is checked against the shapes; decoder types/outputs are read
    from the tensors (decoder_specs overrides them by name). Position embeddings are interpolated to img_size.
    strict: missing or unexpected keys raise UserError; otherwise they are only reported."""
    return _import_found(inspect_original(dir_path, size), size, img_size, decoder_specs, strict)


def _import_found(found: dict, size: str, img_size: int, decoder_specs: dict | None, strict: bool):
    specs = dict(found["decoders"])
    for name, spec in (decoder_specs or {}).items():
        if name not in specs:
            raise UserError(f"decoder_specs: {name!r} has no decoders/{name}.pth in {found['dir']}; "
                            f"present: {', '.join(specs) or '(none)'}")
        specs[name] = spec
    build = lambda: build_t3(size, found["encoders"], specs, img_size=img_size)  # noqa: E731
    with torch.device("meta"):  # shapes first: no weight initialisation for tensors about to be replaced
        model = build()
    report = {"size": size, "img_size": img_size, "encoders": found["encoders"], "decoders": model.decoder_specs,
              "missing": [], "unexpected": [], "interpolated": [], "notes": list(found["notes"])}
    states = {}
    for rel, module in _components(model).items():
        state = _adapt_positions(module, found["states"][rel], rel, report["interpolated"])
        own = module.state_dict()
        report["missing"] += [f"{rel}:{k}" for k in own if k not in state]
        report["unexpected"] += [f"{rel}:{k}" for k in state if k not in own]
        states[rel] = {k: v for k, v in state.items() if k in own}
    if strict and (report["missing"] or report["unexpected"]):
        raise UserError(f"{found['dir']}: strict load failed: missing keys {_short(report['missing'])}, "
                        f"unexpected keys {_short(report['unexpected'])}")
    complete = not report["missing"]
    if not complete:  # some tensors stay at their initial values: build a normally initialised model
        model = build()
    for rel, module in _components(model).items():
        _put_state(module, states[rel], rel, assign=complete)
    return model.eval(), report


# ----------------------------------------------------------------------------------------------------------
# any checkpoint
# ----------------------------------------------------------------------------------------------------------
def is_original_layout(path) -> bool:
    p = Path(path)
    return (p / "trunk.pth").exists() and not (p / ARCH_FILE).exists()


def load_any(path, size: str | None = None, img_size: int | None = None, map_location="cpu"):
    """Our checkpoint or the original layout -> (model, meta, report). For the original layout without `size`,
    the size whose width fits the shapes is used and the report says so."""
    root = _resolve(path)
    if not is_original_layout(root):
        model, meta = load_checkpoint(root, map_location)
        return model, meta, {"kind": "tacsim", "notes": []}
    notes = []
    found = inspect_original(root, size)
    if size is None:
        size = found["size"]
        notes.append(f"size {size!r} inferred from the tensor widths (heads are not stored; --size confirms it)")
    if img_size is None:  # the weights' own input size, unless their encoders disagree
        img_size = found["img_size"] if isinstance(found["img_size"], int) else DEFAULT_IMG_SIZE
    model, report = _import_found(found, size, img_size, None, strict=True)
    report["kind"] = "original"
    report["notes"] = notes + report["notes"]
    return model.to(map_location), {}, report


def load_weights_into(model: T3, path, strict: bool = False) -> dict:
    """Copy every component that `model` and the checkpoint at `path` share (by file/component name) into `model`.

    For fine-tuning from a phase-I/II checkpoint with other decoders or another img_size (positions interpolated).
    strict: every component of `model` must be found. -> {"loaded", "skipped", "interpolated", "missing", "unexpected"}"""
    root = _resolve(path)
    if is_original_layout(root):
        states = inspect_original(root, model.size)["states"]
    else:
        doc = read_checkpoint_json(root)
        if doc["architecture"]["size"] != model.size:
            raise UserError(f"{root}: a {doc['architecture']['size']!r} checkpoint cannot initialise a "
                            f"{model.size!r} model")
        flat = _load_weights_file(root / WEIGHTS)
        states = {}
        for key, tensor in flat.items():
            top, rest = key.split(".", 1)
            if top == "trunk":
                states.setdefault("trunk.pth", {})[rest] = tensor
            else:
                name, sub = rest.split(".", 1)
                states.setdefault(f"{top}/{name}.pth", {})[sub] = tensor
    report = {"loaded": [], "skipped": [], "interpolated": [], "missing": [], "unexpected": []}
    for rel, module in _components(model).items():
        if rel in states:
            _load_component(module, states[rel], rel, report)
            report["loaded"].append(rel)
        else:
            report["skipped"].append(rel)
    if strict and (report["skipped"] or report["missing"] or report["unexpected"]):
        raise UserError(f"{root}: components not found {report['skipped']}, missing keys "
                        f"{_short(report['missing'])}, unexpected keys {_short(report['unexpected'])}")
    return report
