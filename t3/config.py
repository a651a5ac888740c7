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
from typing import Annotated, Literal, Optional, Union

from pydantic import model_validator


from tacsim.errors import UserError
from tacsim.io import load_yaml, parse_assignments, safe_name, set_dotted
from tacsim.schema import Field, FolderName, PlainName, Schema, check
from tacsim.t3.model import MASK_RATIO_RANGE, PATCH, SIZES, check_decoder_spec
from tacsim.t3.data.labels import LabelFn, get_label_fn
from tacsim.t3.data.sampler import PAIRINGS, WEIGHTINGS
from tacsim.t3.data.tasks import LABEL_KINDS, MAE_TASK, TASKS, default_label, known_decoder

PHASES = ("mae", "multitask", "finetune")
BACKGROUNDS = ("none", "median")
PARTS = ("encoders", "trunk", "decoders")


def _pair(item, lo_hi_doc):
    return Annotated[list[item], Field(min_length=2, max_length=2, description=lo_hi_doc)]


MAX_IMG_SIZE = 1024   # 4096 patch tokens: attention memory grows with its square
MAX_BATCH = 1024      # images per batch (the paper: 64-256 per GPU); larger ones run for minutes per step on a CPU
NORM_FROM_INIT = "init"   # norm_from: the init checkpoint's normalisation of the same task and encoder


class Jitter(Schema):
    """ColorJitter ranges; the defaults are the paper's."""
    brightness: float = Field(0.4, ge=0.0, le=10.0)
    contrast: float = Field(0.4, ge=0.0, le=10.0)
    saturation: float = Field(0.5, ge=0.0, le=10.0)
    hue: float = Field(0.3, ge=0.0, le=0.5)


class Augment(Schema):
    random_crop: bool = True
    crop_scale: _pair(Annotated[float, Field(gt=0.0, le=1.0)], "[lo, hi] with 0 < lo <= hi <= 1") = [0.08, 1.0]
    flips: bool = True
    jitter: Optional[Jitter] = Field(default_factory=Jitter, description="null for no colour jitter")
    jitter_on: Literal["auto", "loader", "device"] = "auto"

    @model_validator(mode="after")
    def _ordered(self):
        if self.crop_scale[0] > self.crop_scale[1]:
            raise ValueError(f"crop_scale {self.crop_scale}: needs lo <= hi")
        return self


class ImageStats(Schema):
    mean: _pair(float, "") = Field(min_length=3, max_length=3, description="[r, g, b] on the 0-1 scale")
    std: Annotated[list[Annotated[float, Field(gt=0.0)]], Field(min_length=3, max_length=3)] = Field(
        description="[r, g, b] on the 0-1 scale, > 0")


class DatasetEntry(Schema):
    folder: str = Field(description="a dataset folder under data.root (globs allowed)")
    name: Optional[str] = None
    sensor: PlainName = Field(description="sensor name: letters, digits, '_', '-'")
    task: str = MAE_TASK
    label: Union[str, dict, None] = None
    weight: Optional[float] = Field(None, gt=0.0)
    pair_within: Optional[str] = None
    pairing: Optional[Literal[PAIRINGS]] = Field(None, description="pose tasks: roll (default) or random")
    train_split: str = "train"
    train_limit: Optional[int] = Field(None, ge=2, description="train on a seeded subset of this many samples")
    val_split: str = "val"
    image_stats: Optional[ImageStats] = None
    norm_from: Optional[str] = Field(None, description="name of an earlier dataset entry of the same task whose "
                                     "image and target normalisation this one uses; init: those of the init "
                                     "checkpoint's dataset of the same task and encoder")
    background: Optional[Literal[BACKGROUNDS]] = Field(None, description="this dataset's data.background")
    augment: Optional[dict] = None


class RunSection(Schema):
    name: Optional[FolderName] = Field(None, description="a plain folder name under runs/ (letters, digits, '_', "
                                       "'+', '-', '.', no '/' or '..'); run.out_dir takes a path")
    out_dir: Optional[str] = None
    seed: int = Field(0, ge=0)


class ModelSection(Schema):
    size: Literal[tuple(SIZES)] = "tiny"
    img_size: int = Field(224, ge=PATCH, le=MAX_IMG_SIZE, multiple_of=PATCH, description=f"a multiple of {PATCH}")
    init: Optional[str] = None
    init_parts: list[Literal[PARTS]] = list(PARTS)
    encoders: Optional[list[PlainName]] = None
    sensor_map: dict[PlainName, PlainName] = {}
    decoders: dict[str, dict] = {}


class DataSection(Schema):
    root: str = "."
    datasets: Annotated[list[DatasetEntry], Field(min_length=1, description="at least one {folder, sensor, task}")]
    weighting: Literal[WEIGHTINGS] = "sqrt"
    batch_size: int = Field(32, ge=1, le=MAX_BATCH)
    workers: int = Field(2, ge=0)
    prefetch: int = Field(2, ge=1)
    image_stats_samples: int = Field(100, ge=1)
    background: Literal[BACKGROUNDS] = Field("none", description=(
        "median: subtract the split's per-pixel median frame from every image before normalising (the fixed "
        "illumination pattern of a tactile sensor otherwise swamps a probe print); none: the paper's input"))


class TrainSection(Schema):
    phase: Literal[PHASES]
    steps: int = Field(ge=1)
    lr: float = Field(1e-4, gt=0.0)
    min_lr: float = Field(1e-8, ge=0.0)
    warmup_steps: Optional[int] = Field(None, ge=0)
    weight_decay: float = Field(0.1, ge=0.0)
    betas: _pair(Annotated[float, Field(ge=0.0, lt=1.0)], "two numbers in [0, 1)") = [0.9, 0.999]
    eps: float = Field(1e-6, gt=0.0)
    grad_accum: int = Field(1, ge=1)
    grad_clip: Optional[float] = Field(1.0, gt=0.0)
    precision: Literal["bf16", "fp32"] = "bf16"
    compile: bool = False
    mask_ratio: float = Field(0.8, ge=MASK_RATIO_RANGE[0], lt=MASK_RATIO_RANGE[1],
                              description="share of patches hidden in MAE (the paper's best: 0.8)")
    freeze_encoder: bool = False
    freeze_trunk: bool = False
    unfreeze_at: Optional[int] = Field(None, ge=1)
    nontrunk_lr_scale: float = Field(1.0, ge=0.0)
    checkpoint_every: int = Field(1000, ge=0)
    keep_checkpoints: int = Field(2, ge=1)
    log_every: int = Field(10, ge=1)
    eval_every: int = Field(1000, ge=0)
    eval_batches: Optional[int] = Field(50, ge=1)
    eval_batch_size: Optional[int] = Field(None, ge=1, le=MAX_BATCH)
    recon_images: int = Field(8, ge=0)
    time_limit_min: Optional[float] = Field(None, gt=0.0)
    threads: Optional[int] = Field(None, ge=1)
    export_original: bool = False


class ConfigFile(Schema):
    run: RunSection = Field(default_factory=RunSection)
    model: ModelSection = Field(default_factory=ModelSection)
    data: DataSection
    augment: Augment = Field(default_factory=Augment)
    train: TrainSection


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
    """`key.sub=value` overrides from the command line (values as tacsim.io.parse_value reads them)."""
    raw = copy.deepcopy(raw)
    for key, value in parse_assignments(overrides).items():
        set_dotted(raw, key, value)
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
    pairing: str | None = None       # pose tasks: "roll" | "random" (None for other tasks)
    norm_from: str | None = None     # an earlier dataset of the same task whose normalisation this one uses
    background: str = "none"         # "median": the split's median frame is subtracted (data.background)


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
        cfg.run["name"] = safe_name(path.stem, f"--config {path}: its file name, the default run.name,")
    if cfg.run["out_dir"] is None:
        cfg.run["out_dir"] = str(Path("runs") / cfg.run["name"])
    return cfg


def validate(raw: dict, command: str | None = None, source: str = "<dict>") -> Config:
    """Validate a config dict (after YAML parsing) and resolve its datasets, decoders and encoders."""
    def fail(where, msg):
        raise UserError(f"{source}: field '{where}': {msg}")

    if not isinstance(raw, dict):
        raise UserError(f"{source}: the config must be a mapping with sections {', '.join(ConfigFile.model_fields)}")
    cfg = check(ConfigFile, _expand(raw), source).model_dump()
    m, d, t = cfg["model"], cfg["data"], cfg["train"]

    if command == "pretrain" and t["phase"] == "finetune":
        fail("train.phase", "'finetune' is run by `t3 finetune`; `t3 pretrain` takes mae or multitask")
    if command == "finetune" and t["phase"] != "finetune":
        fail("train.phase", f"{t['phase']!r} is run by `t3 pretrain`; `t3 finetune` takes finetune")
    if t["warmup_steps"] is None:
        t["warmup_steps"] = min(1000, t["steps"] // 20)
    if not t["warmup_steps"] < t["steps"]:
        fail("train.warmup_steps", f"{t['warmup_steps']}; allowed: 0 <= warmup < train.steps")
    if t["unfreeze_at"] is not None and not (t["freeze_encoder"] or t["freeze_trunk"]):
        fail("train.unfreeze_at", "set, but neither train.freeze_encoder nor train.freeze_trunk is true")

    # --- decoders declared in the config: the model's own rule ---
    decoders = {}
    for task, spec in m["decoders"].items():
        try:
            decoders[task] = check_decoder_spec(task, spec)
        except UserError as e:
            fail(f"model.decoders.{task}", str(e).split(": ", 1)[-1])

    # --- datasets ---
    root = Path(d["root"])
    if not root.is_dir():
        fail("data.root", f"{root} is not a folder")
    datasets, names = [], {}
    for i, e in enumerate(d["datasets"]):
        where = f"data.datasets[{i}]"
        pattern = root / e["folder"]
        if any(c in e["folder"] for c in "*?["):
            folders = sorted(Path(p) for p in glob.glob(str(pattern)) if (Path(p) / e["train_split"]).is_dir())
            if not folders:
                fail(f"{where}.folder", f"{pattern} matches no dataset folder (with {e['train_split']}/)")
        else:
            folders = [pattern]
            if not pattern.is_dir():
                fail(f"{where}.folder", f"{pattern} not found (a dataset folder with train/ and val/)")
            if not (pattern / e["train_split"]).is_dir():
                fail(f"{where}.folder", f"{pattern} has no {e['train_split']}/ split folder")
        task = e["task"]
        dec = decoders.get(task) or known_decoder(task)
        if dec is None and isinstance(e["label"], dict):
            # a regression label names its outputs: the decoder follows from it
            lab = get_label_fn(f"{where}.label", e["label"])
            if lab.kind in ("reg", "dense"):   # one value per key / per pixel
                dec = {"type": lab.kind, "out": lab.out}
        if dec is None:
            fail(f"{where}.task", f"{task!r} has no decoder; declare it as model.decoders.{task}: "
                            f"{{type: cls|reg|pose|dense|mae, out: N}} (known tasks: {sorted(TASKS)} "
                            f"and pose_estimation_6d_<sensor>)")
        decoders.setdefault(task, dec)
        label_spec = e["label"] if e["label"] is not None else default_label(task)
        if label_spec is None:
            if dec["type"] == "mae":
                label_spec = "none"
            else:
                fail(f"{where}.label", f"required for task {task!r} (a label function name or "
                                f"{{key: <json key>, kind: cls|reg}})")
        label = get_label_fn(f"{where}.label", label_spec)
        if label.kind not in LABEL_KINDS[dec["type"]]:
            fail(f"{where}.label", f"{label.name} gives {label.kind} labels but task {task!r} has a "
                            f"{dec['type']} decoder")
        if dec["type"] == "pose" and (label.kind == "pose3") != (dec["out"] == 3):
            fail(f"{where}.label", f"{label.name} makes {3 if label.kind == 'pose3' else 9} pose numbers "
                            f"but the decoder of {task!r} has out={dec['out']}")
        if dec["type"] == "cls" and label.out is not None and label.out > dec["out"]:
            fail(f"{where}.label", f"{label.name} has {label.out} classes but decoder {task!r} has out="
                            f"{dec['out']}")
        if dec["type"] == "reg" and label.out != dec["out"]:
            fail(f"{where}.label", f"{label.name} gives {label.out} value(s); decoder {task!r} has out="
                            f"{dec['out']}")
        if e["pair_within"] and dec["type"] != "pose":
            fail(f"{where}.pair_within", f"only for pose tasks (task {task!r} is {dec['type']})")
        if e["pairing"] and dec["type"] != "pose":
            fail(f"{where}.pairing", f"only for pose tasks (task {task!r} is {dec['type']})")
        pairing = (e["pairing"] or "roll") if dec["type"] == "pose" else None
        stats = e["image_stats"]
        if e["norm_from"] == NORM_FROM_INIT and not m["init"]:
            fail(f"{where}.norm_from", "init takes the normalisation of model.init's checkpoint: set model.init")
        if e["norm_from"] not in (None, NORM_FROM_INIT) and (e["norm_from"], task) not in names:
            fail(f"{where}.norm_from", f"{e['norm_from']!r} is not an earlier dataset of task {task!r}; allowed: "
                 f"{', '.join(repr(n) for n, t_ in names if t_ == task) or '(none)'}")
        if e["norm_from"] is not None and stats is not None:
            fail(f"{where}.norm_from", "give image_stats or norm_from, not both")
        background = e["background"] or d["background"]
        aug = dict(cfg["augment"])
        if e["augment"] is not None:  # this dataset's overrides of the global augment section
            aug = check(Augment, {**aug, **e["augment"]}, f"{source}: {where}.augment").model_dump()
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
                fail(f"{where}", f"dataset {name!r} with task {task!r} is already declared at {names[key]}; "
                                f"give it another name")
            names[key] = where
            datasets.append(DatasetSpec(name, folder, sensor, encoder, task, dec, label, e["weight"],
                                        e["pair_within"], e["train_split"], e["val_split"], stats, aug, where,
                                        e["train_limit"], pairing, e["norm_from"], background))

    # --- phase rules ---
    if t["phase"] == "mae":
        for ds in datasets:
            if ds.decoder["type"] != "mae":
                fail(f"{ds.where}.task", f"{ds.task!r} in train.phase mae (pre-training I is masked "
                                f"auto-encoding: task {MAE_TASK})")
    if t["phase"] == "finetune":
        pairs = sorted({(ds.encoder, ds.task) for ds in datasets})
        if len(pairs) != 1:
            fail("data.datasets", f"train.phase finetune trains one sensor-task pair; got {pairs}")

    # --- encoders ---
    needed = sorted({ds.encoder for ds in datasets})
    if m["encoders"] is not None:
        for ds in datasets:
            if ds.encoder not in m["encoders"]:
                fail(f"{ds.where}.sensor", f"{ds.sensor!r} has no encoder; model.encoders is "
                                f"{m['encoders']}: add it there or map the sensor to one of them with "
                                f"model.sensor_map.{ds.sensor}: <encoder>")
        encoders = list(m["encoders"])
    else:
        encoders = needed
    # model.init is what training starts from: `t3 eval --checkpoint` never reads it
    if command != "eval" and m["init"] is not None and not Path(m["init"]).exists():
        fail("model.init", f"{m['init']} not found (a t3 checkpoint folder or an original t3_<size>/); make it "
                           f"first (e.g. t3 pretrain, or make pretrain), or --set model.init=null to train from "
                           f"scratch")
    return Config(raw=cfg, datasets=datasets, decoders=decoders, encoders=encoders, sensor_map=dict(m["sensor_map"]),
                  source=source)
