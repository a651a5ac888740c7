"""The `t3` YAML config: schema, defaults, validation and resolution into dataset specs.

Every problem is reported before training starts as one UserError naming the dotted key
(`data.datasets[2].sensor`) and what is allowed. The schema is documented in configs/README.md.
"""
from __future__ import annotations

import copy
import glob
import os
import re
from dataclasses import dataclass, field
from pathlib import Path


from tacsim.errors import UserError
from tacsim.io import load_yaml, parse_yaml
from tacsim.t3.labels import LabelFn, get_label_fn
from tacsim.t3.sampler import WEIGHTINGS
from tacsim.t3.tasks import LABEL_KINDS, MAE_TASK, TASKS, default_label, known_decoder

SIZES = ("tiny", "small", "medium", "large")
PHASES = ("mae", "multitask", "finetune")
DECODER_TYPES = tuple(LABEL_KINDS)


# ----------------------------------------------------------------------------------------------
# schema: key -> (types, default); REQUIRED marks keys without a default; nested dicts are sections
# ----------------------------------------------------------------------------------------------
REQUIRED = object()
NUM = (int, float)
JITTER_SCHEMA = {"brightness": (NUM, 0.4), "contrast": (NUM, 0.4), "saturation": (NUM, 0.5), "hue": (NUM, 0.3)}
AUGMENT_SCHEMA = {
    "random_crop": (bool, True),
    "crop_scale": (list, [0.08, 1.0]),
    "flips": (bool, True),
    "jitter": ((dict, type(None)), "JITTER"),
    "jitter_on": (str, "auto"),
}
DATASET_SCHEMA = {
    "folder": (str, REQUIRED),
    "name": ((str, type(None)), None),
    "sensor": (str, REQUIRED),
    "task": (str, MAE_TASK),
    "label": ((str, dict, type(None)), None),
    "weight": ((int, float, type(None)), None),
    "pair_within": ((str, type(None)), None),
    "train_split": (str, "train"),
    "train_limit": ((int, type(None)), None),
    "val_split": (str, "val"),
    "image_stats": ((dict, type(None)), None),
    "augment": ((dict, type(None)), None),
}
SCHEMA = {
    "run": {
        "name": ((str, type(None)), None),
        "out_dir": ((str, type(None)), None),
        "seed": (int, 0),
    },
    "model": {
        "size": (str, "tiny"),
        "img_size": (int, 224),
        "init": ((str, type(None)), None),
        "init_parts": (list, ["encoders", "trunk", "decoders"]),
        "encoders": ((list, type(None)), None),
        "sensor_map": (dict, {}),
        "decoders": (dict, {}),
    },
    "data": {
        "root": (str, "."),
        "datasets": (list, REQUIRED),
        "weighting": (str, "sqrt"),
        "batch_size": (int, 32),
        "workers": (int, 2),
        "prefetch": (int, 2),
        "image_stats_samples": (int, 100),
    },
    "augment": AUGMENT_SCHEMA,
    "train": {
        "phase": (str, REQUIRED),
        "steps": (int, REQUIRED),
        "lr": (NUM, 1e-4),
        "min_lr": (NUM, 1e-8),
        "warmup_steps": ((int, type(None)), None),
        "weight_decay": (NUM, 0.1),
        "betas": (list, [0.9, 0.999]),
        "eps": (NUM, 1e-6),
        "grad_accum": (int, 1),
        "grad_clip": ((int, float, type(None)), 1.0),
        "precision": (str, "bf16"),
        "compile": (bool, False),
        "mask_ratio": (NUM, 0.8),
        "freeze_encoder": (bool, False),
        "freeze_trunk": (bool, False),
        "unfreeze_at": ((int, type(None)), None),
        "nontrunk_lr_scale": (NUM, 1.0),
        "checkpoint_every": (int, 1000),
        "keep_checkpoints": (int, 2),
        "log_every": (int, 10),
        "eval_every": (int, 1000),
        "eval_batches": ((int, type(None)), 50),
        "eval_batch_size": ((int, type(None)), None),
        "recon_images": (int, 8),
        "time_limit_min": ((int, float, type(None)), None),
        "threads": ((int, type(None)), None),
        "export_original": (bool, False),
    },
}
TYPE_NAMES = {str: "a string", int: "an integer", float: "a number", bool: "true/false", list: "a list",
              dict: "a mapping", type(None): "null"}


def _type_name(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    return " or ".join(dict.fromkeys(TYPE_NAMES[t] for t in types))


def _is(value, types) -> bool:
    types = types if isinstance(types, tuple) else (types,)
    if isinstance(value, bool) and bool not in types:
        return False       # yaml's true is not an integer here
    return isinstance(value, types)


def _fill(where: str, given, schema: dict) -> dict:
    """Check keys/types of one section against its schema and fill defaults."""
    if given is None:
        given = {}
    if not isinstance(given, dict):
        raise UserError(f"{where or 'config'}: expected a mapping, got {type(given).__name__}")
    unknown = sorted(set(given) - set(schema))
    if unknown:
        raise UserError(f"{where + '.' if where else ''}{unknown[0]}: unknown key; allowed: {sorted(schema)}")
    out = {}
    for key, spec in schema.items():
        path = f"{where}.{key}" if where else key
        if isinstance(spec, dict):
            out[key] = _fill(path, given.get(key), spec)
            continue
        types, default = spec
        if key not in given:
            if default is REQUIRED:
                raise UserError(f"{path}: required ({_type_name(types)})")
            # the jitter default is the paper's ColorJitter ranges
            out[key] = ({k: v[1] for k, v in JITTER_SCHEMA.items()} if default == "JITTER"
                        else copy.deepcopy(default))
            continue
        value = given[key]
        if not _is(value, types):
            raise UserError(f"{path}: expected {_type_name(types)}, got {value!r}")
        out[key] = value
    return out


_ENV = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def _expand(value):
    """${VAR} and ${VAR:-default} in strings (e.g. data.root: ${FOTA_ROOT:-data/FoundationTactile})."""
    if isinstance(value, str):
        def sub(m):
            v = os.environ.get(m.group(1))
            if v is None:
                if m.group(2) is None:
                    raise UserError(f"environment variable {m.group(1)} is not set (used as ${{{m.group(1)}}})")
                return m.group(2)
            return v
        return _ENV.sub(sub, value)
    if isinstance(value, list):
        return [_expand(v) for v in value]
    if isinstance(value, dict):
        return {k: _expand(v) for k, v in value.items()}
    return value


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    """`key.sub=value` overrides from the command line (value parsed as YAML)."""
    raw = copy.deepcopy(raw)
    for item in overrides or []:
        if "=" not in item:
            raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. train.steps=100")
        key, value = item.split("=", 1)
        parts = key.strip().split(".")
        node = raw
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise UserError(f"--set {key}: {p} is not a section")
        node[parts[-1]] = parse_yaml(value, f"--set {key}")
    return raw


# ----------------------------------------------------------------------------------------------
# resolved config
# ----------------------------------------------------------------------------------------------
@dataclass
class DatasetSpec:
    name: str
    path: Path
    sensor: str
    encoder: str
    task: str
    decoder: dict
    label: LabelFn
    weight: float | None
    pair_within: str | None
    train_split: str
    val_split: str
    image_stats: dict | None
    augment: dict          # merged: global augment + this dataset's overrides
    where: str             # dotted path for messages
    train_limit: int | None = None   # train on a seeded random subset of this many samples


@dataclass
class Config:
    raw: dict                                  # validated, defaults filled (saved with checkpoints)
    datasets: list = field(default_factory=list)
    decoders: dict = field(default_factory=dict)
    encoders: list = field(default_factory=list)
    sensor_map: dict = field(default_factory=dict)
    source: str = "<dict>"

    @property
    def run(self):
        return self.raw["run"]

    @property
    def model(self):
        return self.raw["model"]

    @property
    def data(self):
        return self.raw["data"]

    @property
    def train(self):
        return self.raw["train"]

    @property
    def augment(self):
        return self.raw["augment"]

    @property
    def out_dir(self) -> Path:
        return Path(self.run["out_dir"])


def load_config(path, overrides=None, command: str | None = None) -> Config:
    path = Path(path)
    if not path.exists():
        raise UserError(f"--config {path}: no such file")
    raw = load_yaml(path, "config")
    cfg = validate(apply_overrides(raw or {}, overrides), command=command, source=str(path))
    if cfg.run["name"] is None:
        cfg.run["name"] = path.stem
    if cfg.run["out_dir"] is None:
        cfg.run["out_dir"] = str(Path("runs") / cfg.run["name"])
    return cfg


def _check_augment(where: str, aug: dict) -> dict:
    aug = _fill(where, aug, AUGMENT_SCHEMA)
    cs = aug["crop_scale"]
    if len(cs) != 2 or not all(_is(v, NUM) for v in cs) or not 0 < cs[0] <= cs[1] <= 1:
        raise UserError(f"{where}.crop_scale: two numbers 0 < lo <= hi <= 1, got {cs!r}")
    if aug["jitter"] is not None:
        aug["jitter"] = _fill(f"{where}.jitter", aug["jitter"], JITTER_SCHEMA)
        for k, v in aug["jitter"].items():
            hi = 0.5 if k == "hue" else 10
            if not 0 <= v <= hi:
                raise UserError(f"{where}.jitter.{k}: {v} out of range 0..{hi}")
    if aug["jitter_on"] not in ("auto", "loader", "device"):
        raise UserError(f"{where}.jitter_on: {aug['jitter_on']!r}; allowed: auto, loader, device")
    return aug


def validate(raw: dict, command: str | None = None, source: str = "<dict>") -> Config:
    """Validate a config dict (after YAML parsing) and resolve its datasets, decoders and encoders."""
    if not isinstance(raw, dict):
        raise UserError(f"{source}: the config must be a mapping with sections {sorted(SCHEMA)}")
    raw = _expand(raw)
    cfg = _fill("", raw, SCHEMA)
    m, d, t = cfg["model"], cfg["data"], cfg["train"]

    # --- scalars ---
    if m["size"] not in SIZES:
        raise UserError(f"model.size: {m['size']!r}; allowed: {', '.join(SIZES)}")
    if m["img_size"] < 32 or m["img_size"] % 16:
        raise UserError(f"model.img_size: {m['img_size']}; allowed: a multiple of 16, at least 32")
    for k in m["init_parts"]:
        if k not in ("encoders", "trunk", "decoders"):
            raise UserError(f"model.init_parts: {k!r}; allowed: encoders, trunk, decoders")
    if t["phase"] not in PHASES:
        raise UserError(f"train.phase: {t['phase']!r}; allowed: {', '.join(PHASES)}")
    if command == "pretrain" and t["phase"] == "finetune":
        raise UserError("train.phase: 'finetune' is run by `t3 finetune`; `t3 pretrain` takes mae or multitask")
    if command == "finetune" and t["phase"] != "finetune":
        raise UserError(f"train.phase: {t['phase']!r} is run by `t3 pretrain`; `t3 finetune` takes finetune")
    if d["weighting"] not in WEIGHTINGS:
        raise UserError(f"data.weighting: {d['weighting']!r}; allowed: {', '.join(WEIGHTINGS)}")
    if t["precision"] not in ("bf16", "fp32"):
        raise UserError(f"train.precision: {t['precision']!r}; allowed: bf16, fp32")
    for path, v, lo in (("train.steps", t["steps"], 1), ("data.batch_size", d["batch_size"], 1),
                        ("data.workers", d["workers"], 0), ("data.prefetch", d["prefetch"], 1),
                        ("train.grad_accum", t["grad_accum"], 1), ("train.checkpoint_every", t["checkpoint_every"], 0),
                        ("train.keep_checkpoints", t["keep_checkpoints"], 1), ("train.log_every", t["log_every"], 1),
                        ("train.eval_every", t["eval_every"], 0), ("train.recon_images", t["recon_images"], 0),
                        ("data.image_stats_samples", d["image_stats_samples"], 1)):
        if v < lo:
            raise UserError(f"{path}: {v}; must be at least {lo}")
    if not 0 < t["mask_ratio"] < 1:
        raise UserError(f"train.mask_ratio: {t['mask_ratio']}; allowed: 0 < ratio < 1 (the paper's best: 0.8)")
    if t["lr"] <= 0 or t["min_lr"] < 0 or t["nontrunk_lr_scale"] < 0 or t["weight_decay"] < 0:
        raise UserError("train.lr must be > 0; train.min_lr, train.nontrunk_lr_scale, train.weight_decay >= 0")
    if len(t["betas"]) != 2 or not all(_is(b, NUM) and 0 <= b < 1 for b in t["betas"]):
        raise UserError(f"train.betas: two numbers in [0, 1), got {t['betas']!r}")
    if t["warmup_steps"] is None:
        t["warmup_steps"] = min(1000, t["steps"] // 20)
    if not 0 <= t["warmup_steps"] < t["steps"]:
        raise UserError(f"train.warmup_steps: {t['warmup_steps']}; allowed: 0 <= warmup < train.steps")
    if t["unfreeze_at"] is not None and not (t["freeze_encoder"] or t["freeze_trunk"]):
        raise UserError("train.unfreeze_at: set, but neither train.freeze_encoder nor train.freeze_trunk is true")
    cfg["augment"] = _check_augment("augment", raw.get("augment"))

    # --- decoders declared in the config ---
    decoders = {}
    for task, spec in m["decoders"].items():
        where = f"model.decoders.{task}"
        if not isinstance(spec, dict):
            raise UserError(f"{where}: expected a mapping like {{type: cls, out: 6}}")
        unknown = sorted(set(spec) - {"type", "out"})
        if unknown:
            raise UserError(f"{where}.{unknown[0]}: unknown key; allowed: ['out', 'type']")
        if spec.get("type") not in DECODER_TYPES:
            raise UserError(f"{where}.type: {spec.get('type')!r}; allowed: {', '.join(DECODER_TYPES)}")
        if spec["type"] != "mae":
            out = spec.get("out")
            if not _is(out, int) or out < 1 or (spec["type"] == "pose" and out not in (3, 9)):
                allowed = "3 or 9" if spec["type"] == "pose" else "a positive integer"
                raise UserError(f"{where}.out: {out!r}; allowed: {allowed}")
        decoders[task] = dict(spec)
    for sensor, enc in m["sensor_map"].items():
        if not isinstance(enc, str):
            raise UserError(f"model.sensor_map.{sensor}: expected an encoder name (string), got {enc!r}")
    if m["encoders"] is not None and not all(isinstance(e, str) for e in m["encoders"]):
        raise UserError("model.encoders: expected a list of encoder names")

    # --- datasets ---
    if not d["datasets"]:
        raise UserError("data.datasets: empty; list at least one dataset {folder, sensor, task}")
    root = Path(d["root"])
    if not root.is_dir():
        raise UserError(f"data.root: {root} is not a folder")
    datasets, names = [], {}
    for i, entry in enumerate(d["datasets"]):
        where = f"data.datasets[{i}]"
        e = _fill(where, entry, DATASET_SCHEMA)
        d["datasets"][i] = e
        pattern = root / e["folder"]
        if any(c in e["folder"] for c in "*?["):
            folders = sorted(Path(p) for p in glob.glob(str(pattern)) if (Path(p) / e["train_split"]).is_dir())
            if not folders:
                raise UserError(f"{where}.folder: {pattern} matches no dataset folder (with {e['train_split']}/)")
        else:
            folders = [pattern]
            if not pattern.is_dir():
                raise UserError(f"{where}.folder: {pattern} not found (a dataset folder with train/ and val/)")
            if not (pattern / e["train_split"]).is_dir():
                raise UserError(f"{where}.folder: {pattern} has no {e['train_split']}/ split folder")
        task = e["task"]
        dec = decoders.get(task) or known_decoder(task)
        if dec is None and isinstance(e["label"], dict):
            # a regression label names its outputs: the decoder follows from it
            lab = get_label_fn(f"{where}.label", e["label"])
            if lab.kind == "reg":
                dec = {"type": "reg", "out": lab.out}
        if dec is None:
            raise UserError(f"{where}.task: {task!r} has no decoder; declare it as model.decoders.{task}: "
                            f"{{type: cls|reg|pose|mae, out: N}} (known tasks: {sorted(TASKS)} "
                            f"and pose_estimation_6d_<sensor>)")
        decoders.setdefault(task, dec)
        label_spec = e["label"] if e["label"] is not None else default_label(task)
        if label_spec is None:
            if dec["type"] == "mae":
                label_spec = "none"
            else:
                raise UserError(f"{where}.label: required for task {task!r} (a label function name or "
                                f"{{key: <json key>, kind: cls|reg}})")
        label = get_label_fn(f"{where}.label", label_spec)
        if label.kind not in LABEL_KINDS[dec["type"]]:
            raise UserError(f"{where}.label: {label.name} gives {label.kind} labels but task {task!r} has a "
                            f"{dec['type']} decoder")
        if dec["type"] == "pose" and (label.kind == "pose3") != (dec["out"] == 3):
            raise UserError(f"{where}.label: {label.name} makes {3 if label.kind == 'pose3' else 9} pose numbers "
                            f"but the decoder of {task!r} has out={dec['out']}")
        if dec["type"] == "cls" and label.out is not None and label.out > dec["out"]:
            raise UserError(f"{where}.label: {label.name} has {label.out} classes but decoder {task!r} has out="
                            f"{dec['out']}")
        if dec["type"] == "reg" and label.out != dec["out"]:
            raise UserError(f"{where}.label: {label.name} gives {label.out} value(s); decoder {task!r} has out="
                            f"{dec['out']}")
        if e["pair_within"] and dec["type"] != "pose":
            raise UserError(f"{where}.pair_within: only for pose tasks (task {task!r} is {dec['type']})")
        if e["train_limit"] is not None and e["train_limit"] < 2:
            raise UserError(f"{where}.train_limit: {e['train_limit']}; must be at least 2 (train samples used)")
        if e["weight"] is not None and e["weight"] <= 0:
            raise UserError(f"{where}.weight: {e['weight']}; must be > 0")
        stats = e["image_stats"]
        if stats is not None:
            if set(stats) != {"mean", "std"} or any(len(stats[k]) != 3 for k in stats) or min(stats["std"]) <= 0:
                raise UserError(f"{where}.image_stats: expected {{mean: [r, g, b], std: [r, g, b]}} on the 0-1 "
                                f"scale with std > 0")
        aug = dict(cfg["augment"])
        if e["augment"] is not None:
            aug = _check_augment(f"{where}.augment", {**{k: v for k, v in cfg["augment"].items()}, **e["augment"]})
        sensor = e["sensor"]
        encoder = m["sensor_map"].get(sensor, sensor)
        for folder in folders:
            name = e["name"] if e["name"] and len(folders) == 1 else None
            if name is None:
                try:
                    name = folder.relative_to(root).as_posix()
                except ValueError:
                    name = folder.as_posix()
                if e["name"]:
                    name = f"{e['name']}/{folder.name}"
            key = (name, task)
            if key in names:
                raise UserError(f"{where}: dataset {name!r} with task {task!r} is already declared at {names[key]}; "
                                f"give it another name")
            names[key] = where
            datasets.append(DatasetSpec(name, folder, sensor, encoder, task, dec, label, e["weight"],
                                        e["pair_within"], e["train_split"], e["val_split"], stats, aug, where,
                                        e["train_limit"]))

    # --- phase rules ---
    if t["phase"] == "mae":
        for ds in datasets:
            if ds.decoder["type"] != "mae":
                raise UserError(f"{ds.where}.task: {ds.task!r} in train.phase mae (pre-training I is masked "
                                f"auto-encoding: task {MAE_TASK})")
    if t["phase"] == "finetune":
        pairs = sorted({(ds.encoder, ds.task) for ds in datasets})
        if len(pairs) != 1:
            raise UserError(f"data.datasets: train.phase finetune trains one sensor-task pair; got {pairs}")

    # --- encoders ---
    needed = sorted({ds.encoder for ds in datasets})
    if m["encoders"] is not None:
        for ds in datasets:
            if ds.encoder not in m["encoders"]:
                raise UserError(f"{ds.where}.sensor: {ds.sensor!r} has no encoder; model.encoders is "
                                f"{m['encoders']}: add it there or map the sensor to one of them with "
                                f"model.sensor_map.{ds.sensor}: <encoder>")
        encoders = list(m["encoders"])
    else:
        encoders = needed
    if m["init"] is not None and not Path(m["init"]).exists():
        raise UserError(f"model.init: {m['init']} not found (a t3 checkpoint folder or an original t3_<size>/)")
    return Config(raw=cfg, datasets=datasets, decoders=decoders, encoders=encoders, sensor_map=dict(m["sensor_map"]),
                  source=source)
