"""`tacsim generate`: simulate a data-collection protocol and write FoTa-format datasets.

Work is cut into numbered chunks (gantry: a run of press sequences; Franka: one trajectory of one tool and
init pose, giving both fingertips' datasets; see tacsim.dataset.jobs). A chunk depends only on (parameters,
chunk id), so workers may finish chunks in any order, a rerun with the same arguments skips the chunks already
committed (resume after Ctrl-C or kill -9), `--part I/N` runs every N-th chunk only (N array jobs together
write what one run writes), and the same seed gives the same bytes whatever --workers is.
"""
import os
import sys
import time
from pathlib import Path

from tacsim.cli import seed_arg
from tacsim.dataset.jobs import GenerateParams, init_worker, make_job, run_chunk_in_worker, surely_chunks
from tacsim.dataset.lock import take_lock
from tacsim.runtime import (adopt_parent_state, parent_state, sigint_ignored, start_worker_server,
                            stop_worker_server, worker_context)
from tacsim.errors import UserError
from tacsim.progress import note

WORKER_MEMORY_GB = 0.8  # resident size of one worker (torch + Taichi + a sensor), measured ~0.8 GB
PART_OPEN_WAIT_S = 120  # parts starting together take turns opening the dataset folder


def add_arguments(p):
    p.add_argument("--sensor", nargs="+", help="sensor name(s) or spec file(s); one dataset each")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec field of every --sensor, e.g. --set gel.E_MPa=0.2 (repeatable; the "
                        "dataset keeps the sensor's name unless you also --set name=...)")
    p.add_argument("--plan", help="a YAML plan of many datasets (sensors x protocols x probe sets x frames; "
                   "tacsim.dataset.plan) instead of --sensor; writes OUT/index.json")
    p.add_argument("--protocol", choices=("gantry", "franka"), default="gantry",
                   help="gantry: textured probes pressed to a force threshold; franka: a fingertip sensor exploring a tool")
    p.add_argument("--probes", type=int, default=6, help="gantry: use the first N probes (obj_idx 0..N-1)")
    p.add_argument("-n", "--frames", type=int, default=1000,
                   help="gantry: frames per sensor; franka: steps per trajectory x trajectories (see --steps)")
    p.add_argument("--out", default="out/data", help="root folder; datasets go to OUT/<dataset>/{train,val} "
                   "(default out/data: where the shipped t3 configs look, $TACSIM_DATA)")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of every random draw (same seed, same bytes)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (each simulates whole chunks)")
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of sequences/trajectories in val")
    p.add_argument("--shard-size", type=int, default=None,
                   help="samples per shard (default: auto, each split in >= 8 shards so loaders with up to 8 "
                        "workers get one each, at most FoTa's 10,000)")
    p.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality of the frames (1-100)")
    p.add_argument("--overwrite", action="store_true", help="replace a finished dataset with the same name")
    p.add_argument("--fields", metavar="F1,F2", help="dense ground truth per sample beside the .jpg: any of uz, "
                   "pressure, ux, uy (mechanics grid; tacsim.dataset.fields)")
    p.add_argument("--fields-view", choices=("grid", "image"), default="grid",
                   help="where --fields are sampled: the mechanics grid, or every camera pixel (the image's own "
                        "H x W: a dense target aligned with the frame, as t3's dense decoders read it)")
    p.add_argument("--fields-format", choices=("npy", "png16"), default="npy",
                   help="npy: float32 .npy entries; png16: 16-bit PNG, offset and scale in the json")
    p.add_argument("--batch", type=int, default=None, metavar="N",
                   help="gantry: solve up to N presses of a chunk (25 sequences) together, as one batch of torch "
                        "operations (tacsim.mechanics.batch, also the GPU path; the same frames within the solver "
                        "tolerance as one at a time, not the same bytes); 0: one press at a time; default: 25 "
                        "where the presses allow it (frictionless, force-controlled, one per sequence, without "
                        "--randomize), else one at a time")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="run the chunks as Ray tasks (pip install 'tacsim[ray]'): alone, a local Ray with --workers "
                        "CPUs; 'auto' or HOST:PORT joins a running cluster")
    p.add_argument("--part", metavar="I/N", help="only the chunks of part I of N (array jobs on a shared --out; "
                   "`tacsim merge OUT` or the same command without --part assembles them, byte-identical)")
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
    g.add_argument("--randomize", action="store_true",
                   help="domain randomisation per press sequence (optics, gel, camera, background, noise, markers) "
                        "from the spec's randomize: ranges; what was drawn goes into each label json")
    g.add_argument("--depth-range", type=float, nargs=2, metavar=("LO", "HI"),
                   help="depth-controlled presses, depth from first touch uniform in [LO, HI] mm (instead of forces)")
    g.add_argument("--shear", type=int, default=0, metavar="N", help="N frames after each threshold: the probe "
                   "shifts sideways (Coulomb friction) from stick through partial slip to gross slip")
    g.add_argument("--friction", type=float, default=None, metavar="MU",
                   help="friction coefficient of --shear frames (default: the spec's mechanics.friction, else 1)")
    f = p.add_argument_group("franka")
    f.add_argument("--tools", nargs="+", default=["screwdriver"], help="tool object names (tacsim.probes)")
    f.add_argument("--init-poses", type=int, nargs="+", default=[0], help="initial grasp variants")
    f.add_argument("--steps", type=int, default=20, help="steps per trajectory")
    f.add_argument("--grip-force", type=float, default=None, help="grip force (N); default: drawn per trajectory")


# --------------------------------------------------------------------------------------------- runners
def validate_run_args(args):
    """Check the options that say how the work is run (the job's own: GenerateParams.validate); returns part."""
    if args.workers <= 0:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    part = parse_part(args.part) if args.part else None
    if part and args.overwrite:
        raise UserError("--overwrite with --part: it would delete the other parts' chunks; remove the old "
                        "dataset once before starting the parts")
    return part


def run_local(job, todo, workers):
    """Yield (chunk_id, samples) for the chunks in todo: in this process (with `job`), or in a pool of worker
    processes (each builds its own job from job.params)."""
    if workers == 1 or len(todo) <= 1:
        for c in todo:
            yield c, job.run_chunk(c)
        return
    with sigint_ignored():
        pool = worker_context().Pool(workers, initializer=_pool_init,
                                     initargs=(job.params, parent_state()))
    with pool:
        yield from pool.imap_unordered(_pool_run, [(job.params, c) for c in todo])


def prestart_workers(workers, ray, params_list):
    """Start the fork server now (returns at once) if a pool will surely run: its imports then overlap this
    process's planning. (Not for a job of one chunk, which runs here: the server would only hold the terminal.)"""
    if workers > 1 and not ray and any(surely_chunks(p) > 1 for p in params_list):
        start_worker_server()


def _pool_init(params, parent):
    import signal

    # Ctrl-C reaches the whole process group: the parent reports it in one line and stops the pool; a worker's
    # own KeyboardInterrupt traceback would only add noise
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    adopt_parent_state(parent)
    init_worker(params)


def _pool_run(item):
    return run_chunk_in_worker(*item)


def parse_part(text):
    """'I/N' -> (I, N) with 1 <= I <= N."""
    try:
        i, n = (int(v) for v in str(text).split("/"))
    except ValueError:
        raise UserError(f"--part {text!r}: expected I/N, e.g. 1/4 (part I of N, counted from 1)") from None
    if not 1 <= i <= n:
        raise UserError(f"--part {text}: need 1 <= I <= N")
    return i, n


def part_chunks(n_chunks, part=None):
    """The chunk ids of part (I, N): every N-th chunk from I-1, so parts get similar work; None: all."""
    if part is None:
        return list(range(n_chunks))
    i, n = part
    return list(range(i - 1, n_chunks, n))


def how_run(workers, ray):
    if ray and ray != "local":
        return f"Ray cluster at {ray}"
    return f"{workers} worker(s)" + (" on a local Ray" if ray else "")


def generate(params: GenerateParams, out, workers=1, overwrite=False, part=None, ray=None, log=note):
    """Generate the dataset(s) of one sensor under `out`; returns {dataset name: folder}. part=(I, N): only
    the chunks of part I of N, left unassembled in .parts/ (`tacsim merge`, or a run without part, finishes).
    ray: run the chunks as Ray tasks ('local' or a cluster address; tacsim.dataset.ray_launch).

    Locks (OUT/.<name>.lock): a whole run holds its datasets' locks throughout; a part holds its own
    (OUT/.<name>.part-I-of-N.lock) throughout and the dataset's only while opening the folder, so the N parts
    of an array job run side by side but never beside a whole run or a second copy of themselves."""
    from tacsim.dataset.shards import DatasetWriter

    locks = []
    try:
        job = make_job(params)
        if not overwrite and not part and all(DatasetWriter.complete_with(out, name, meta)
                                              for name, meta in job.datasets.items()):
            log(f"{', '.join(job.datasets)}: already complete with these arguments; nothing to do")
            return {name: Path(out) / name for name in job.datasets}
        prestart_workers(workers, ray, [params])
        for name in job.datasets:
            if part:
                locks.append(take_lock(out, f"{name}.part-{part[0]}-of-{part[1]}"))
            locks.append(take_lock(out, name, wait_s=PART_OPEN_WAIT_S if part else 0.0))
        writers = _open_writers(job, out, overwrite)
        if part:
            for lock in locks[1::2]:  # (part lock, dataset lock) per dataset: the folder is open, let others in
                lock.release()
        return _generate_locked(job, writers, out, workers, part, ray, log)
    except BaseException:  # a bad probe, a held lock, Ctrl-C: no server left holding the terminal
        stop_worker_server()
        raise
    finally:
        for lock in locks:
            lock.release()


def _open_writers(job, out, overwrite):
    from tacsim.dataset.merge import record_finish
    from tacsim.dataset.shards import DatasetWriter

    writers = {name: DatasetWriter(out, name, meta, shard_size=job.params.shard_size, overwrite=overwrite)
               for name, meta in job.datasets.items()}
    background = job.background()
    for name, w in writers.items():
        record_finish(w, job.n_chunks, job.extra_meta(name), background)
    return writers


def _generate_locked(job, writers, out, workers, part, ray, log):
    from tacsim.dataset.merge import merge_dataset
    from tacsim.progress import tqdm

    params = job.params
    done = set.intersection(*(set(w.done_chunks()) for w in writers.values()))
    mine = part_chunks(job.n_chunks, part)
    todo = [c for c in mine if c not in done]
    what = f"part {part[0]}/{part[1]}: " if part else ""
    if len(todo) < len(mine):
        log(f"{what}resuming: {len(mine) - len(todo)} of {len(mine)} chunks already written")
    bar = tqdm(total=len(mine), initial=len(mine) - len(todo), unit="chunk", desc=params.sensor,
               dynamic_ncols=True, file=sys.stderr)
    n_frames = 0
    t0 = time.perf_counter()
    if ray and todo:
        from tacsim.dataset.ray_launch import run_ray

        results = run_ray(job, todo, ray, workers)
    else:
        results = run_local(job, todo, workers)
    for cid, samples in results:
        for name, w in writers.items():
            w.write_chunk(cid, [(s.key, s.split, s.jpg, s.labels, s.extras) for s in samples if s.dataset == name])
        n_frames += len(samples)
        bar.update(1)
        bar.set_postfix(frames_per_s=f"{n_frames / (time.perf_counter() - t0):.1f}")
    bar.close()
    if todo:
        log(f"{what}{params.sensor}: {n_frames} frames in {time.perf_counter() - t0:.1f} s "
            f"({n_frames / (time.perf_counter() - t0):.1f} frames/s, {how_run(workers, ray)})")
    if part:
        left = job.n_chunks - len(set.intersection(*(set(w.done_chunks()) for w in writers.values())))
        log(f"{what}done; {left} chunk(s) of other parts still missing" if left else
            f"{what}done; every part is written: `tacsim merge {out}` assembles the shards")
        return {name: str(w.dir) for name, w in writers.items()}
    for w in writers.values():
        merge_dataset(w.dir)  # the path `tacsim merge` takes: one way to finish, so the bytes agree
    return {name: str(w.dir) for name, w in writers.items()}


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
    from tacsim.dataset import plan as plans

    part = validate_run_args(args)
    if (args.sensor is None) == (args.plan is None):
        raise UserError("give --sensor S [S ...] or --plan PLAN.yaml (one of them)")
    if args.plan:
        jobs = plans.expand(plans.load_plan(args.plan), args.plan, args.out)
    else:
        jobs = [(GenerateParams.from_args(args, s), Path(args.out), 0) for s in args.sensor]
    for p, _, _ in jobs:
        p.validate()
    args.workers = worker_cap(args.workers)
    from tacsim.io import output_path, safe_name

    out = output_path(args.out, kind="dir")   # never a link: nothing is written through one
    from tacsim.sensors import load_spec, spec_path

    for p, _, _ in jobs:  # unknown or invalid sensors fail before any work starts
        spec_path(p.sensor)
        # the name goes into folder names and sample keys (no dots: webdataset splits keys there)
        safe_name(load_spec(p.sensor, dict(p.overrides) or None)["name"], f"sensor {p.sensor}: name", dots=False)
    if args.plan:
        plans.check_names(jobs)
    prestart_workers(args.workers, args.ray, [p for p, _, _ in jobs])  # its imports overlap the planning
    made = []
    for p, folder, _ in jobs:
        made += generate(p, folder, workers=args.workers, overwrite=args.overwrite, part=part, ray=args.ray).items()
    for name, path in made:
        print(f"{name}: {path}")
    if args.plan and not part:
        index = plans.write_index(out, args.plan, jobs)
        note(f"{len(index['datasets'])} datasets, {index['total_frames']} frames: {out / plans.INDEX_FILE}")
    return 0
