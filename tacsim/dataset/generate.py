"""`tacsim generate`: simulate a data-collection protocol and write FoTa-format datasets.

Work is cut into numbered chunks (gantry: a run of press sequences; Franka: one trajectory of one tool and
init pose, giving both fingertips' datasets). A chunk depends only on (arguments, seed, chunk id), so
workers may finish chunks in any order, a rerun with the same arguments skips the chunks already committed
(resume after Ctrl-C or kill -9), and the same seed gives the same bytes whatever --workers is.
"""
import multiprocessing as mp
import sys
import time

from tacsim.dataset.jobs import GenerateParams, init_worker, make_job, run_chunk_in_worker
from tacsim.errors import UserError


def add_arguments(p):
    p.add_argument("--sensor", nargs="+", required=True, help="sensor name(s) or spec file(s); one dataset each")
    p.add_argument("--protocol", choices=("gantry", "franka"), default="gantry")
    p.add_argument("--probes", type=int, default=6, help="gantry: use the first N probes (obj_idx 0..N-1)")
    p.add_argument("-n", "--frames", type=int, default=1000,
                   help="gantry: frames per sensor; franka: steps per trajectory x trajectories (see --steps)")
    p.add_argument("--out", default="out", help="root folder; datasets go to OUT/<dataset>/{train,val}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="worker processes (each simulates whole chunks)")
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of sequences/trajectories in val")
    p.add_argument("--shard-size", type=int, default=10000, help="samples per shard (FoTa: 10,000)")
    p.add_argument("--jpeg-quality", type=int, default=90)
    p.add_argument("--overwrite", action="store_true", help="replace a finished dataset with the same name")
    g = p.add_argument_group("gantry")
    g.add_argument("--approach-frames", type=int, default=0, help="frames at lower forces before each threshold")
    g.add_argument("--no-contact", type=float, default=0.0, help="share of no-contact frames (has_contact false)")
    g.add_argument("--no-rotate", action="store_true", help="keep the probe's in-plane angle at 0")
    g.add_argument("--force-range", type=float, nargs=2, metavar=("LO", "HI"), help="override the spec's range (N)")
    f = p.add_argument_group("franka")
    f.add_argument("--tools", nargs="+", default=["screwdriver"], help="tool object names (tacsim.probes)")
    f.add_argument("--init-poses", type=int, nargs="+", default=[0], help="initial grasp variants")
    f.add_argument("--steps", type=int, default=20, help="steps per trajectory")
    f.add_argument("--grip-force", type=float, default=None, help="grip force (N); default: drawn per trajectory")


# --------------------------------------------------------------------------------------------- runners
def validate_run_args(args):
    """Checks of the options that say how the work is run (the job's own are GenerateParams.validate)."""
    if args.workers <= 0:
        raise UserError(f"--workers {args.workers}: must be >= 1")


def run_local(job, todo, workers):
    """Yield (chunk_id, samples) for the chunks in todo: in this process (with `job`), or in a pool of worker
    processes (each builds its own job from job.params)."""
    if workers == 1 or len(todo) <= 1:
        for c in todo:
            yield c, job.run_chunk(c)
        return
    ctx = mp.get_context("spawn")  # Taichi and pybullet state must not be forked
    with ctx.Pool(workers, initializer=init_worker, initargs=(job.params,)) as pool:
        yield from pool.imap_unordered(_pool_run, [(job.params, c) for c in todo])


def _pool_run(item):
    return run_chunk_in_worker(*item)


def generate(params: GenerateParams, out, workers=1, overwrite=False, log=print):
    """Generate the dataset(s) of one sensor under `out`; returns {dataset name: folder}."""
    from tqdm import tqdm

    from tacsim.dataset.shards import DatasetWriter

    job = make_job(params)
    writers = {name: DatasetWriter(out, name, meta, shard_size=params.shard_size, overwrite=overwrite)
               for name, meta in job.datasets.items()}
    done = set.intersection(*(set(w.done_chunks()) for w in writers.values()))
    todo = [c for c in range(job.n_chunks) if c not in done]
    if done:
        log(f"resuming: {len(done)} of {job.n_chunks} chunks already written")
    bar = tqdm(total=job.n_chunks, initial=job.n_chunks - len(todo), unit="chunk", desc=params.sensor,
               dynamic_ncols=True, file=sys.stderr)
    n_frames = 0
    t0 = time.perf_counter()
    for cid, samples in run_local(job, todo, workers):
        for name, w in writers.items():
            w.write_chunk(cid, [(s.key, s.split, s.jpg, s.labels) for s in samples if s.dataset == name])
        n_frames += len(samples)
        bar.update(1)
        bar.set_postfix(frames_per_s=f"{n_frames / (time.perf_counter() - t0):.1f}")
    bar.close()
    if todo:
        log(f"{params.sensor}: {n_frames} frames in {time.perf_counter() - t0:.1f} s "
            f"({n_frames / (time.perf_counter() - t0):.1f} frames/s, {workers} worker(s))")
    background = job.background()
    made = {}
    for name, w in writers.items():
        w.finalize({"chunks": job.n_chunks, **job.extra_meta(name)}, background=background,
                   expected_chunks=job.n_chunks)
        made[name] = str(w.dir)
    return made


def run(args):
    validate_run_args(args)
    all_params = [GenerateParams.from_args(args, s) for s in args.sensor]
    for p in all_params:
        p.validate()
    from tacsim.sensors import spec_path

    for s in args.sensor:
        spec_path(s)  # unknown sensors fail before any work starts
    made = {}
    for p in all_params:
        made.update(generate(p, args.out, workers=args.workers, overwrite=args.overwrite))
    for name, path in made.items():
        print(f"{name}: {path}")
    return 0
