"""`tacsim generate`: simulate a data-collection protocol and write FoTa-format datasets.

Work is cut into numbered chunks (gantry: a run of press sequences; Franka: one trajectory of one tool and
init pose, giving both fingertips' datasets). A chunk depends only on (arguments, seed, chunk id), so
workers may finish chunks in any order, a rerun with the same arguments skips the chunks already committed
(resume after Ctrl-C or kill -9), and the same seed gives the same bytes whatever --workers is.
"""
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

from tacsim import __version__
from tacsim.errors import UserError
from tacsim.io import encode_jpeg
from tacsim.progress import note

GANTRY_CHUNK_SEQUENCES = 25
WORKER_MEMORY_GB = 0.8  # resident size of one worker (torch + Taichi + a sensor), measured ~0.8 GB


def add_arguments(p):
    p.add_argument("--sensor", nargs="+", required=True, help="sensor name(s) or spec file(s); one dataset each")
    p.add_argument("--protocol", choices=("gantry", "franka"), default="gantry")
    p.add_argument("--probes", type=int, default=6, help="gantry: use the first N probes (obj_idx 0..N-1)")
    p.add_argument("-n", "--frames", type=int, default=1000,
                   help="gantry: frames per sensor; franka: steps per trajectory x trajectories (see --steps)")
    p.add_argument("--out", default="out/data", help="root folder; datasets go to OUT/<dataset>/{train,val} "
                   "(default out/data: where the shipped t3 configs look, $TACSIM_DATA)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="worker processes (each simulates whole chunks)")
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of sequences/trajectories in val")
    p.add_argument("--shard-size", type=int, default=None,
                   help="samples per shard (default: auto, each split in >= 8 shards so loaders with up to 8 "
                        "workers get one each, at most FoTa's 10,000)")
    p.add_argument("--jpeg-quality", type=int, default=90)
    p.add_argument("--overwrite", action="store_true", help="replace a finished dataset with the same name")
    g = p.add_argument_group("gantry")
    g.add_argument("--approach-frames", type=int, default=0, help="frames at lower forces before each threshold")
    g.add_argument("--no-contact", type=float, default=0.0, help="share of no-contact frames (has_contact false)")
    g.add_argument("--no-rotate", action="store_true", help="keep the probe's in-plane angle at 0")
    g.add_argument("--force-range", type=float, nargs=2, metavar=("LO", "HI"), help="override the spec's range (N)")
    g.add_argument("--probe", action="append", metavar="PROBE",
                   help="press this probe (repeatable; obj_idx follows the order given): an analytic shape "
                        "(sphere:r=2, cylinder:r=3,l=10, ...), a library probe (name or obj_idx) or a mesh file; "
                        "default: the first --probes gantry probes")
    g.add_argument("--units", default="mm", help="units of mesh files given with --probe (mm, cm, m, in)")
    g.add_argument("--depth-range", type=float, nargs=2, metavar=("LO", "HI"),
                   help="depth-controlled presses, depth from first touch uniform in [LO, HI] mm (instead of forces)")
    f = p.add_argument_group("franka")
    f.add_argument("--tools", nargs="+", default=["screwdriver"], help="tool object names (tacsim.probes)")
    f.add_argument("--init-poses", type=int, nargs="+", default=[0], help="initial grasp variants")
    f.add_argument("--steps", type=int, default=20, help="steps per trajectory")
    f.add_argument("--grip-force", type=float, default=None, help="grip force (N); default: drawn per trajectory")


# --------------------------------------------------------------------------------------------- jobs
class GantryJob:
    """One sensor's gantry dataset: chunk c = sequences [c*K, (c+1)*K)."""

    def __init__(self, args, sensor_name):
        from tacsim.protocols.gantry import GantryParams

        self.args = args
        self.sensor_name = sensor_name
        from tacsim.protocols.gantry import probes_from_args

        self.probe_list = probes_from_args(args.probe, args.units) if getattr(args, "probe", None) else None
        self.params = GantryParams(n_probes=len(self.probe_list) if self.probe_list else args.probes,
                                   force_range_N=tuple(args.force_range) if args.force_range else None,
                                   depth_range_mm=tuple(args.depth_range) if getattr(args, "depth_range", None)
                                   else None, approach_frames=args.approach_frames,
                                   no_contact_fraction=args.no_contact, rotate=not args.no_rotate, seed=args.seed)
        self._gantry = None

    def setup(self):
        from tacsim.protocols.gantry import Gantry
        from tacsim.probes import gantry_probes
        from tacsim.sensors import load_sensor

        if self._gantry is None:
            self._gantry = Gantry(load_sensor(self.sensor_name), self.probe_list or gantry_probes(), self.params)
        return self._gantry

    def plan(self):
        """Sequences until the frame count is reached (placements are cheap: no simulation)."""
        g = self.setup()
        seqs, total = [], 0
        while total < self.args.frames:
            pl = g.placement(len(seqs))
            total += g.frames_per_sequence if pl.contact else 1
            seqs.append(len(seqs))
        self.n_sequences = len(seqs)
        self.excess = total - self.args.frames  # frames cut from the last sequence's approach
        k = GANTRY_CHUNK_SEQUENCES
        self.chunks = list(range((len(seqs) + k - 1) // k))
        g = self.setup()
        self.datasets = {f"cnc_{g.sensor.name}": self.meta()}
        return self.chunks

    def meta(self):
        g = self.setup()
        return {"tool": "tacsim", "tool_version": __version__, "protocol": "gantry", "sensor": g.sensor.name,
                "encoder": g.sensor.encoder, "sensor_spec": g.sensor.spec, "frames": self.args.frames,
                "seed": self.args.seed, "val_fraction": self.args.val_fraction, "jpeg_quality": self.args.jpeg_quality,
                "params": self.params.to_dict(), "force_range_N": list(g.force_range),
                "probes": [{"obj_idx": int(p.obj_idx), "name": p.name,
                            **({"spec": p.shape} if hasattr(p, "shape") else {})} for p in g.probes],
                "split": "by press sequence"}

    def extra_meta(self, dataset):
        from tacsim.protocols.gantry import LABEL_SCHEMA

        return {"label_schema": with_range(LABEL_SCHEMA, "obj_idx", [p.obj_idx for p in self.setup().probes])}

    def run_chunk(self, chunk):
        from tacsim.dataset.shards import assign_split

        g = self.setup()
        k = GANTRY_CHUNK_SEQUENCES
        name = f"cnc_{g.sensor.name}"
        out = []
        for seq in range(chunk * k, min((chunk + 1) * k, self.n_sequences)):
            split = assign_split(seq, self.args.seed, self.args.val_fraction)
            frames = list(g.frames(seq))
            if seq == self.n_sequences - 1 and self.excess:
                frames = frames[self.excess:]  # keep the threshold frame, drop early approach frames
            for image, labels in frames:
                key = f"{g.sensor.name}_s{seq:07d}_f{labels['frame']:02d}"
                out.append((name, key, split, encode_jpeg(image, self.args.jpeg_quality), labels))
        return out


class FrankaJob:
    """One sensor x tools x init poses: chunk = (tool, init pose, trajectory) -> left and right datasets."""

    def __init__(self, args, sensor_name):
        self.args = args
        self.sensor_name = sensor_name
        self._rigs = {}
        self._sensor = None

    def sensor(self):
        from tacsim.sensors import load_sensor

        if self._sensor is None:
            self._sensor = load_sensor(self.sensor_name)
        return self._sensor

    def plan(self):
        from tacsim.protocols.franka import INIT_POSES, dataset_name
        from tacsim.probes import tool_objects

        if self.args.steps <= 0:
            raise UserError(f"--steps {self.args.steps}: must be > 0")
        names = {t.name: t for t in tool_objects()}
        for t in self.args.tools:
            if t not in names:
                raise UserError(f"--tools {t!r}: unknown tool; available: {', '.join(sorted(names))}")
        for k in self.args.init_poses:
            if k not in INIT_POSES:
                raise UserError(f"--init-poses {k}: allowed values are {sorted(INIT_POSES)}")
        n_traj = max(1, -(-self.args.frames // self.args.steps))
        self.chunks = [(t, k, j) for t in self.args.tools for k in self.args.init_poses for j in range(n_traj)]
        s = self.sensor()
        self.datasets = {}
        for t in self.args.tools:
            for k in self.args.init_poses:
                for side in ("left", "right"):
                    self.datasets[dataset_name(t, s, k, side)] = self.meta(t, k, side, n_traj)
        return self.chunks

    def meta(self, tool, init_pose, side, n_traj):
        s = self.sensor()
        return {"tool": "tacsim", "tool_version": __version__, "protocol": "franka", "sensor": s.name,
                "encoder": s.encoder, "sensor_spec": s.spec, "object": tool, "init_pose": init_pose, "side": side,
                "trajectories": n_traj, "steps": self.args.steps, "seed": self.args.seed,
                "grip_force_N": self.args.grip_force, "val_fraction": self.args.val_fraction,
                "jpeg_quality": self.args.jpeg_quality, "split": "by trajectory"}

    def extra_meta(self, dataset):
        """The label schema and the rig's set-up (object and grasp poses, mounting), enough to recompute labels."""
        m = self.datasets[dataset]
        rig = self.rig(m["object"], m["init_pose"])
        return {"label_schema": with_range(FRANKA_LABEL_SCHEMA, "obj_idx", [rig.tool.obj_idx]), "rig": rig.metadata()}

    def rig(self, tool, init_pose):
        from tacsim.protocols.franka import FrankaRig

        key = (tool, init_pose)
        if key not in self._rigs:
            self._rigs[key] = FrankaRig(self.sensor(), tool, init_pose=init_pose,
                                        grip_force_N=self.args.grip_force, seed=self.args.seed)
        return self._rigs[key]

    def run_chunk(self, chunk):
        import numpy as np

        from tacsim.protocols.franka import dataset_name, press_step
        from tacsim.dataset.shards import assign_split

        tool, init_pose, traj = chunk
        rig = self.rig(tool, init_pose)
        s = self.sensor()
        split = assign_split(traj, self.args.seed, self.args.val_fraction)
        out = []
        for step in rig.trajectory(traj, self.args.steps):
            rng = np.random.default_rng([self.args.seed, rig.tool.obj_idx, init_pose, traj, step.step,
                                         0 if step.side == "left" else 1])
            sample = press_step(s, step, rng)
            key = f"t{traj:05d}_s{step.step:04d}_{step.side}"
            labels = dict(sample.labels, sensor=s.name)
            out.append((dataset_name(tool, s, init_pose, step.side), key, split,
                        encode_jpeg(sample.image, self.args.jpeg_quality), labels))
        return out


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
        "strain_warning": _key("bool", "strain above tacsim.limits.STRAIN_WARN: beyond small-strain elasticity"),
        "sensor": _key("string", "sensor name"),
    },
}


# --------------------------------------------------------------------------------------------- workers
_worker_job = None


def _worker_init(job_cls, args, sensor_name):
    global _worker_job
    import signal

    import torch

    # Ctrl-C reaches the whole process group: the parent reports it in one line and stops the pool; a worker's
    # own KeyboardInterrupt traceback would only add noise
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    # one process per core: K workers with 2 Taichi threads each oversubscribed the 2 cores (2 workers were no
    # faster than 1, measured)
    os.environ["TACSIM_TI_THREADS"] = "1"
    torch.set_num_threads(1)
    _worker_job = job_cls(args, sensor_name)
    _worker_job.plan()


def _worker_run(chunk):
    return chunk, _worker_job.run_chunk(chunk)


def chunk_id(job, chunk):
    return job.chunks.index(chunk) if isinstance(chunk, tuple) else chunk


def validate_args(args):
    from tacsim.limits import check_finite

    for opt, value in (("--val-fraction", args.val_fraction), ("--no-contact", args.no_contact),
                       ("--grip-force", args.grip_force), *(("--force-range", v) for v in args.force_range or ())):
        if value is not None:
            check_finite(opt, value)
    if args.grip_force is not None and args.grip_force <= 0:
        raise UserError(f"--grip-force {args.grip_force}: must be > 0 (N)")
    if args.frames <= 0:
        raise UserError(f"-n {args.frames}: the number of frames must be > 0")
    if args.workers <= 0:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    if not 0.0 <= args.val_fraction < 1.0:
        raise UserError(f"--val-fraction {args.val_fraction}: must be in [0, 1)")
    if not 1 <= args.jpeg_quality <= 100:
        raise UserError(f"--jpeg-quality {args.jpeg_quality}: must be 1..100")
    if args.shard_size is not None and not 1 <= args.shard_size <= 10000:
        raise UserError(f"--shard-size {args.shard_size}: must be 1..10000 (FoTa shards hold at most 10,000)")


def generate_one(args, sensor_name, log=note):
    """Generate the dataset(s) of one sensor; returns {dataset name: folder}."""
    from tacsim.dataset.shards import DatasetLock

    job_cls = GantryJob if args.protocol == "gantry" else FrankaJob
    job = job_cls(args, sensor_name)
    chunks = job.plan()
    locks = []
    try:
        for name in job.datasets:  # one run per dataset folder at a time
            locks.append(DatasetLock(args.out, name))
        return _generate_locked(args, job, chunks, sensor_name, log)
    finally:
        for lock in locks:
            lock.release()


def _generate_locked(args, job, chunks, sensor_name, log):
    from tacsim.dataset.shards import DatasetWriter
    from tacsim.progress import tqdm

    writers = {name: DatasetWriter(args.out, name, meta, shard_size=args.shard_size, overwrite=args.overwrite)
               for name, meta in job.datasets.items()}
    done = set.intersection(*(set(w.done_chunks()) for w in writers.values()))
    todo = [c for c in chunks if chunk_id(job, c) not in done]
    if done:
        log(f"resuming: {len(done)} of {len(chunks)} chunks already written")
    total = args.frames if args.protocol == "gantry" else None
    bar = tqdm(total=len(chunks), initial=len(chunks) - len(todo), unit="chunk", desc=f"{sensor_name}",
               dynamic_ncols=True, file=sys.stderr)
    n_frames = 0
    t0 = time.perf_counter()

    def commit(chunk, samples):
        nonlocal n_frames
        cid = chunk_id(job, chunk)
        for name, w in writers.items():
            w.write_chunk(cid, [(key, split, jpg, labels) for ds, key, split, jpg, labels in samples if ds == name])
        n_frames += len(samples)
        bar.update(1)
        bar.set_postfix(frames_per_s=f"{n_frames / (time.perf_counter() - t0):.1f}")

    if args.workers == 1 or len(todo) <= 1:
        for c in todo:
            commit(c, job.run_chunk(c))
    else:
        ctx = mp.get_context("spawn")  # Taichi and pybullet state must not be forked
        with ctx.Pool(args.workers, initializer=_worker_init, initargs=(type(job), args, sensor_name)) as pool:
            for c, samples in pool.imap_unordered(_worker_run, todo):
                commit(c, samples)
    bar.close()
    if todo:
        log(f"{sensor_name}: {n_frames} frames in {time.perf_counter() - t0:.1f} s "
            f"({n_frames / (time.perf_counter() - t0):.1f} frames/s, {args.workers} worker(s))")
    background = job.sensor().background() if hasattr(job, "sensor") else job.setup().sensor.background()
    out = {}
    for name, w in writers.items():
        w.finalize({"chunks": len(chunks), **job.extra_meta(name)}, background=background,
                   expected_chunks=len(chunks))
        out[name] = str(w.dir)
    return out


def worker_cap(requested, mem_per_worker_gb=WORKER_MEMORY_GB):
    """min(requested, usable cores, available memory / per-worker need); a note on stderr when it caps."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    avail_gb = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail_gb = int(line.split()[1]) / 2**20
    except (OSError, ValueError, IndexError):
        pass
    cap = cores if avail_gb is None else max(1, min(cores, int(avail_gb // mem_per_worker_gb)))
    if requested > cap:
        mem = "" if avail_gb is None else f", {avail_gb:.1f} GB available at ~{mem_per_worker_gb:g} GB per worker"
        note(f"--workers {requested}: using {cap} ({cores} usable core(s){mem})")
        return cap
    return requested


def run(args):
    validate_args(args)
    args.workers = worker_cap(args.workers)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {args.out}: exists and is not a folder")
    from tacsim.sensors import spec_path

    from tacsim.io import safe_name
    from tacsim.sensors import load_spec

    for s in args.sensor:  # unknown or invalid sensors fail before any work starts
        spec_path(s)
        # the name goes into folder names and sample keys (no dots: webdataset splits keys there)
        safe_name(load_spec(s)["name"], f"sensor {s}: name", dots=False)
    made = {}
    for s in args.sensor:
        made.update(generate_one(args, s))
    for name, path in made.items():
        print(f"{name}: {path}")
    return 0
