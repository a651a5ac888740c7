"""The generation job protocol: what `tacsim generate`'s runners (one process, a process pool, Ray tasks,
`--part I/N`) need from a data-collection protocol.

A job is built from a frozen `GenerateParams` (everything that decides the bytes written, nothing about how
the work is run) and cuts its work into chunks numbered 0..n_chunks-1. `run_chunk(i)` depends only on
(params, i), so any process may run any chunk, in any order, any number of times, with the same result.
"""
import abc
import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

from tacsim import __version__
from tacsim.dataset.fields import FORMATS, VIEWS, parse_fields
from tacsim.dataset.fields import encode as encode_fields
from tacsim.errors import UserError
from tacsim.io import encode_jpeg

GANTRY_CHUNK_SEQUENCES = 25
MAX_BATCH = 1024  # presses solved together (memory: ~B x 4 window-sized FFT buffers)
PROTOCOLS = ("gantry", "franka")


@dataclass(frozen=True)
class GenerateParams:
    """The arguments of one sensor's generation that decide its bytes (picklable: sent to every worker)."""
    sensor: str                      # sensor name or spec file
    overrides: tuple = ()            # ((dotted spec field, value), ...) from --set, applied to the spec
    protocol: str = "gantry"         # gantry | franka
    frames: int = 1000
    seed: int = 0
    val_fraction: float = 0.2
    shard_size: int | None = None   # None: auto (each split in >= 8 shards, at most 10,000 samples each)
    jpeg_quality: int = 90
    # gantry
    probes: int = 6
    approach_frames: int = 0
    no_contact: float = 0.0
    rotate: bool = True
    force_range: tuple | None = None
    probe: tuple | None = None       # --probe specs (shapes, library probes, mesh files); None: the first `probes`
    units: str = "mm"                # units of mesh files in `probe`
    depth_range: tuple | None = None  # depth-controlled presses (mm) instead of forces
    shear: int = 0                   # frames of rising tangential shift after each threshold (to gross slip)
    friction: float | None = None    # Coulomb mu of those frames (None: the spec's mechanics.friction)
    randomize: bool = False          # domain randomisation per press sequence (the spec's randomize: ranges)
    # franka
    tools: tuple = ("screwdriver",)
    init_poses: tuple = (0,)
    steps: int = 20
    grip_force: float | None = None
    # dense ground truth beside each image (tacsim.dataset.fields)
    fields: tuple = ()
    fields_format: str = "npy"
    fields_view: str = "grid"        # grid: the mechanics grid; image: sampled at every camera pixel (fields.VIEWS)
    batch: int | None = None         # > 1: gantry presses solved this many at a time (tacsim.mechanics.batch);
                                     # 0 or 1: one at a time; None: auto (GantryJob.batch)

    @classmethod
    def from_args(cls, args, sensor):
        """The parameters of `sensor` from `tacsim generate`'s parsed arguments."""
        from tacsim.io import parse_assignments

        overrides = tuple(parse_assignments(getattr(args, "set", None)).items())
        return cls(sensor=str(sensor), overrides=overrides, protocol=args.protocol, frames=args.frames, seed=args.seed,
                   val_fraction=args.val_fraction, shard_size=args.shard_size, jpeg_quality=args.jpeg_quality,
                   probes=args.probes, approach_frames=args.approach_frames, no_contact=args.no_contact,
                   rotate=not args.no_rotate, force_range=tuple(args.force_range) if args.force_range else None,
                   probe=tuple(args.probe) if args.probe else None, units=args.units,
                   depth_range=tuple(args.depth_range) if args.depth_range else None,
                   shear=args.shear, friction=args.friction, randomize=args.randomize,
                   tools=tuple(args.tools), init_poses=tuple(args.init_poses), steps=args.steps,
                   grip_force=args.grip_force, fields=parse_fields(args.fields) if args.fields else (),
                   fields_format=args.fields_format, fields_view=args.fields_view, batch=args.batch)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def validate(self):
        """UserError (naming the option) for values no protocol accepts; protocol-specific checks run in plan()."""
        from tacsim.limits import check_finite

        for opt, value in (("--val-fraction", self.val_fraction), ("--no-contact", self.no_contact),
                           ("--grip-force", self.grip_force), ("--friction", self.friction),
                           *(("--force-range", v) for v in self.force_range or ())):
            if value is not None:
                check_finite(opt, value)
        if self.grip_force is not None and self.grip_force <= 0:
            raise UserError(f"--grip-force {self.grip_force}: must be > 0 (N)")
        if self.randomize and self.protocol != "gantry":
            raise UserError("--randomize: only the gantry protocol randomises so far (use --protocol gantry)")
        if self.protocol not in PROTOCOLS:
            raise UserError(f"--protocol {self.protocol!r}: allowed values are {', '.join(PROTOCOLS)}")
        if self.frames <= 0:
            raise UserError(f"-n {self.frames}: the number of frames must be > 0")
        if not 0.0 <= self.val_fraction < 1.0:
            raise UserError(f"--val-fraction {self.val_fraction}: must be in [0, 1)")
        if not 1 <= self.jpeg_quality <= 100:
            raise UserError(f"--jpeg-quality {self.jpeg_quality}: must be 1..100")
        if self.fields_format not in FORMATS:
            raise UserError(f"--fields-format {self.fields_format!r}: allowed {', '.join(FORMATS)}")
        if self.fields_view not in VIEWS:
            raise UserError(f"--fields-view {self.fields_view!r}: allowed {', '.join(VIEWS)}")
        if self.batch is not None and not 0 <= self.batch <= MAX_BATCH:
            raise UserError(f"--batch {self.batch}: allowed 0..{MAX_BATCH} (0 or 1: one press at a time)")
        if (self.batch or 0) > 1 and self.protocol != "gantry":
            raise UserError("--batch: only the gantry protocol batches its presses (use --protocol gantry)")
        if self.shard_size is not None and not 1 <= self.shard_size <= 10000:
            raise UserError(f"--shard-size {self.shard_size}: must be 1..10000 (FoTa shards hold at most 10,000)")


class Sample(NamedTuple):
    dataset: str      # the dataset (folder name) it belongs to
    key: str
    split: str        # train | val
    jpg: bytes
    labels: dict
    extras: dict = {}  # {'uz.npy': bytes, ...}: dense fields


def with_fields(params, sensor, res, labels):
    """(labels, extras) with the press's dense fields when params.fields asks for them."""
    if not params.fields:
        return labels, {}
    to_image = sensor.grid_to_pixels if params.fields_view == "image" else None
    extras, info = encode_fields(res, params.fields, params.fields_format, (sensor.grid.ny, sensor.grid.nx), to_image)
    return dict(labels, fields=info), extras


def fields_meta(params):
    """The generation meta's record of the fields (absent without --fields, so older runs keep their bytes)."""
    if not params.fields:
        return {}
    view = {"fields_view": "image"} if params.fields_view == "image" else {}   # grid runs keep their bytes
    return {"fields": list(params.fields), "fields_format": params.fields_format, **view}


class Job(abc.ABC):
    """One sensor's generation under one protocol. After construction: `datasets` ({name: generation meta}:
    the folders it writes, each with the meta its DatasetWriter records) and `n_chunks`."""

    def __init__(self, params: GenerateParams):
        self.params = params
        self._sensor = None
        self.datasets = {}
        self.n_chunks = 0
        self.plan()

    @property
    def sensor(self):
        from tacsim.sensors import load_sensor

        if self._sensor is None:
            self._sensor = load_sensor(self.params.sensor, dict(self.params.overrides) or None)
        return self._sensor

    @abc.abstractmethod
    def plan(self):
        """Check the protocol's parameters and set `datasets` and `n_chunks` (cheap: no simulation)."""

    @abc.abstractmethod
    def run_chunk(self, chunk_id) -> list[Sample]:
        """Simulate, render and encode one chunk."""

    @abc.abstractmethod
    def extra_meta(self, dataset) -> dict:
        """What metadata.json of `dataset` carries besides the generation meta (label_schema, rig, ...)."""

    def background(self):
        """The no-contact, noise-free image (background.png of every dataset)."""
        return self.sensor.background()


class GantryJob(Job):
    """One sensor's gantry dataset: chunk c = press sequences [c*K, (c+1)*K)."""

    def plan(self):
        from tacsim.probes import gantry_probes
        from tacsim.protocols.gantry import Gantry, GantryParams, probes_from_args

        p = self.params
        probes = probes_from_args(list(p.probe), p.units) if p.probe else None
        self.gantry_params = GantryParams(n_probes=len(probes) if probes else p.probes, force_range_N=p.force_range,
                                          depth_range_mm=p.depth_range, approach_frames=p.approach_frames,
                                          no_contact_fraction=p.no_contact, rotate=p.rotate, seed=p.seed,
                                          shear_frames=p.shear, friction=p.friction)
        randomizer = None
        if p.randomize:
            from tacsim.sensors.randomize import Randomizer

            randomizer = Randomizer(self.sensor, p.seed)
        self.gantry = g = Gantry(self.sensor, probes or gantry_probes(), self.gantry_params, randomizer)
        if p.batch is None:
            # auto: a chunk's presses solved together where they can be (18-25 % more frames/s on `mini` with 2
            # workers, 8-16 % on svelte, wedge, gelsight_r15; docs/benchmarks.md); randomised sequences each have
            # their own gel and optics, and batched they ran slower in 2 of 3 runs
            self.batch = GANTRY_CHUNK_SEQUENCES if g.batchable and not p.randomize else 0
        elif p.batch > 1 and not g.batchable:
            raise UserError(f"--batch {p.batch}: batched presses are frictionless and force-controlled, one per "
                            "sequence; drop --approach-frames, --shear and --depth-range (or the spec's "
                            "mechanics.interface), or --batch")
        else:
            self.batch = p.batch
        n_seq, total = 0, 0  # sequences until the frame count is reached (placements draw, nothing simulated)
        while total < p.frames:
            total += g.frames_per_sequence if g.placement(n_seq).contact else 1
            n_seq += 1
        self.n_sequences = n_seq
        self.excess = total - p.frames  # frames cut from the last sequence's approach
        self.n_chunks = ceil_div(n_seq, GANTRY_CHUNK_SEQUENCES)
        self.name = f"cnc_{g.sensor.name}"
        self.datasets = {self.name: self.meta()}

    def meta(self):
        g, p = self.gantry, self.params
        return {"tool": "tacsim", "tool_version": __version__, "protocol": "gantry", "sensor": g.sensor.name,
                "encoder": g.sensor.encoder, "sensor_spec": g.sensor.spec, "frames": p.frames,
                "seed": p.seed, "val_fraction": p.val_fraction, "jpeg_quality": p.jpeg_quality,
                "params": self.gantry_params.to_dict(), "force_range_N": list(g.force_range),
                "probes": [{"obj_idx": int(pr.obj_idx), "name": pr.name,
                            **({"spec": pr.shape} if hasattr(pr, "shape") else {})} for pr in g.probes],
                "split": "by press sequence", **fields_meta(p), **({"batch": self.batch} if self.batch > 1 else {}),
                **({"randomize": g.sensor.spec["randomize"]} if p.randomize else {})}

    def extra_meta(self, dataset):
        from tacsim.protocols.gantry import LABEL_SCHEMA

        return {"label_schema": with_range(LABEL_SCHEMA, "obj_idx", [pr.obj_idx for pr in self.gantry.probes])}

    def run_chunk(self, chunk_id):
        from tacsim.dataset.shards import assign_split

        g, p = self.gantry, self.params
        k = GANTRY_CHUNK_SEQUENCES
        out = []
        sequences = range(chunk_id * k, min((chunk_id + 1) * k, self.n_sequences))
        if self.batch > 1:  # one press per sequence (checked in plan): group them by sequence
            batched = {}
            for image, labels, res in g.frames_batched(sequences, self.batch):
                batched.setdefault(labels["sequence"], []).append((image, labels, res))
        for seq in sequences:
            split = assign_split(seq, p.seed, p.val_fraction)
            frames = batched[seq] if self.batch > 1 else list(g.frames(seq, with_result=True))
            if seq == self.n_sequences - 1 and self.excess:
                frames = frames[self.excess:]  # keep the threshold frame, drop early approach frames
            for image, labels, res in frames:
                key = f"{g.sensor.name}_s{seq:07d}_f{labels['frame']:02d}"
                labels, extras = with_fields(p, g.sensor, res, labels)
                out.append(Sample(self.name, key, split, encode_jpeg(image, p.jpeg_quality), labels, extras))
        return out


class FrankaJob(Job):
    """One sensor x tools x init poses: chunk = one (tool, init pose, trajectory) -> left and right datasets."""

    def plan(self):
        from tacsim.probes import tool_objects
        from tacsim.protocols.franka import INIT_POSES, dataset_name

        p = self.params
        self._rigs = {}
        if p.randomize:
            raise UserError("--randomize: only the gantry protocol randomises so far (use --protocol gantry)")
        if p.steps <= 0:
            raise UserError(f"--steps {p.steps}: must be > 0")
        names = {t.name for t in tool_objects()}
        for t in p.tools:
            if t not in names:
                raise UserError(f"--tools {t!r}: unknown tool; available: {', '.join(sorted(names))}")
        for k in p.init_poses:
            if k not in INIT_POSES:
                raise UserError(f"--init-poses {k}: allowed values are {sorted(INIT_POSES)}")
        n_traj = franka_trajectories(p)
        self.chunks = [(t, k, j) for t in p.tools for k in p.init_poses for j in range(n_traj)]
        self.n_chunks = len(self.chunks)
        s = self.sensor
        for t in p.tools:
            for k in p.init_poses:
                for side in ("left", "right"):
                    self.datasets[dataset_name(t, s, k, side)] = self.meta(t, k, side, n_traj)

    def meta(self, tool, init_pose, side, n_traj):
        s, p = self.sensor, self.params
        return {"tool": "tacsim", "tool_version": __version__, "protocol": "franka", "sensor": s.name,
                "encoder": s.encoder, "sensor_spec": s.spec, "object": tool, "init_pose": init_pose, "side": side,
                "trajectories": n_traj, "steps": p.steps, "seed": p.seed,
                "grip_force_N": p.grip_force, "val_fraction": p.val_fraction,
                "jpeg_quality": p.jpeg_quality, "split": "by trajectory", **fields_meta(p)}

    def extra_meta(self, dataset):
        """The label schema and the rig's set-up (object and grasp poses, mounting), enough to recompute labels."""
        m = self.datasets[dataset]
        rig = self.rig(m["object"], m["init_pose"])
        return {"label_schema": with_range(FRANKA_LABEL_SCHEMA, "obj_idx", [rig.tool.obj_idx]), "rig": rig.metadata()}

    def rig(self, tool, init_pose):
        from tacsim.protocols.franka import FrankaRig

        key = (tool, init_pose)
        if key not in self._rigs:
            self._rigs[key] = FrankaRig(self.sensor, tool, init_pose=init_pose,
                                        grip_force_N=self.params.grip_force, seed=self.params.seed)
        return self._rigs[key]

    def run_chunk(self, chunk_id):
        import numpy as np

        from tacsim.dataset.shards import assign_split
        from tacsim.protocols.franka import dataset_name, press_step

        p = self.params
        tool, init_pose, traj = self.chunks[chunk_id]
        rig = self.rig(tool, init_pose)
        s = self.sensor
        split = assign_split(traj, p.seed, p.val_fraction)
        out = []
        for step in rig.trajectory(traj, p.steps):
            rng = np.random.default_rng([p.seed, rig.tool.obj_idx, init_pose, traj, step.step,
                                         0 if step.side == "left" else 1])
            sample = press_step(s, step, rng)
            key = f"t{traj:05d}_s{step.step:04d}_{step.side}"
            labels, extras = with_fields(p, s, sample.result, dict(sample.labels, sensor=s.name))
            out.append(Sample(dataset_name(tool, s, init_pose, step.side), key, split,
                              encode_jpeg(sample.image, p.jpeg_quality), labels, extras))
        return out


JOBS = {"gantry": GantryJob, "franka": FrankaJob}


def ceil_div(a, b):
    return -(-a // b)


def franka_trajectories(params: GenerateParams) -> int:
    """Trajectories per (tool, init pose) of a Franka job: enough of `steps` steps for the frames asked."""
    return max(1, ceil_div(params.frames, max(params.steps, 1)))


def surely_chunks(params: GenerateParams) -> int:
    """A lower bound on the chunks of a job, from its parameters alone (no planning): whether a worker pool will
    be needed is known before the sensor is built."""
    if params.protocol == "franka":
        return franka_trajectories(params) * len(params.tools) * len(params.init_poses)
    per_sequence = params.approach_frames + 1 + params.shear  # the most frames one sequence records
    return ceil_div(ceil_div(params.frames, per_sequence), GANTRY_CHUNK_SEQUENCES)


def make_job(params: GenerateParams) -> Job:
    params.validate()
    return JOBS[params.protocol](params)


def with_range(schema, key, values):
    """A copy of a label schema whose `key` entry has min/max (checked by `tacsim check`)."""
    import copy

    out = copy.deepcopy(schema)
    out["keys"][key].update(min=int(min(values)), max=int(max(values)))
    return out


def _key(type_, doc):
    return {"type": type_, "doc": doc}


FRANKA_LABEL_SCHEMA = {
    "family": "franka",
    "required": ["x_mm", "y_mm", "z_mm", "quat_x", "quat_y", "quat_z", "quat_w", "obj_idx", "obj_name", "side",
                 "step", "trajectory", "force_N"],
    "keys": {
        **{k: _key("number", "object position in the sensor frame (mm)") for k in ("x_mm", "y_mm", "z_mm")},
        **{k: _key("number", "object orientation in the sensor frame (unit quaternion x, y, z, w; w >= 0)")
           for k in ("quat_x", "quat_y", "quat_z", "quat_w")},
        "obj_idx": _key("integer", "tool object id"), "obj_name": _key("string", "tool object name"),
        "side": _key("string", "left | right fingertip"), "step": _key("integer", "step within the trajectory"),
        "trajectory": _key("integer", "trajectory id (the train/val split is by trajectory)"),
        "init_pose": _key("integer", "initial grasp variant"), "force_N": _key("number", "grip force (N)"),
        "contact_area_mm2": _key("number", "contact area (mm^2)"), "depth_mm": _key("number", "indentation (mm)"),
        "strain": _key("number", "nominal strain depth_mm / gel thickness (tacsim.limits)"),
        "strain_warning": _key("bool", "strain above tacsim.limits.STRAIN_WARN: beyond the validated mechanics"),
        "sensor": _key("string", "sensor name"),
    },
}


# ------------------------------------------------------------------------------------ worker processes
_worker = {}  # params -> job, one per worker process, reused across the chunks it runs


def init_worker(params: GenerateParams):
    """Set up a worker process: one Taichi thread and one torch thread (a worker per core: K workers with 2
    Taichi threads each oversubscribed the 2 cores, 2 workers were no faster than 1, measured), then the job."""
    import torch

    from tacsim import runtime

    runtime.ti_init(threads=1)
    torch.set_num_threads(1)
    return worker_job(params)


def worker_key(params: GenerateParams) -> str:
    """The key of a worker's job: overrides may hold lists (--set camera.resolution=[120,160]), not hashable."""
    return repr(params)


def worker_job(params: GenerateParams) -> Job:
    key = worker_key(params)
    if key not in _worker:
        _worker.clear()
        _worker[key] = make_job(params)
    return _worker[key]


def run_chunk_in_worker(params: GenerateParams, chunk_id):
    """(chunk_id, samples) for a worker process already set up with init_worker (pool or Ray)."""
    return chunk_id, worker_job(params).run_chunk(chunk_id)
