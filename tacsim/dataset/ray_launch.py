"""`tacsim generate ... --ray [ADDRESS]`: a job's chunks as Ray tasks (optional extra: pip install tacsim[ray]).

Each task runs one chunk in a Ray worker process; the worker keeps its Taichi runtime and job (sensor, probes,
robot) between the chunks it runs (tacsim.dataset.jobs.worker_job). Results come back to this process, which
commits each chunk exactly once, atomically, in whatever order they finish: a chunk whose worker died is run
again by Ray (max_retries) and, since a chunk is a pure function of (parameters, id), gives the same bytes.
"""
import contextlib
import os

from tacsim.errors import UserError

MAX_RETRIES = 3            # runs of a chunk whose worker process died before Ray gives up
IN_FLIGHT_PER_CPU = 2      # chunks submitted ahead per cluster CPU (bounds the results held in memory)
LOCAL_OBJECT_STORE = 256 * 2**20  # bytes; a local run only passes chunk results (a few MB) through it


def _import_ray():
    try:
        import ray
    except ModuleNotFoundError:
        raise UserError("--ray: Ray is not installed; pip install 'tacsim[ray]' (or pip install ray)") from None
    return ray


def connect(address, workers):
    """ray.init for `--ray ADDRESS`: 'local' starts a private Ray with `workers` CPUs in this process;
    'auto' or HOST:PORT / ray://HOST:PORT joins a running cluster. Returns True when this call started Ray."""
    ray = _import_ray()
    if ray.is_initialized():
        return False
    try:
        if address == "local":
            # Ray starts its workers at niceness 15 (made for a cluster's driver to keep its share); here they do
            # all the work, and beside any other job at niceness 0 they got ~3 % of a core: beside two busy
            # processes the Ray test took 54 s (20 s at niceness 0, 13 s alone). A RAY_worker_niceness the user set
            # is kept.
            with _env_default("RAY_worker_niceness", "0"):
                ray.init(num_cpus=workers, include_dashboard=False, object_store_memory=LOCAL_OBJECT_STORE,
                         log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise UserError(f"--ray {address}: cannot start or reach Ray ({str(e).splitlines()[0]})") from None
    return True


@contextlib.contextmanager
def _env_default(name, value):
    """os.environ[name] = value unless set, for the processes started meanwhile; as it was afterwards."""
    was_set = name in os.environ
    os.environ.setdefault(name, value)
    try:
        yield
    finally:
        if not was_set:
            os.environ.pop(name, None)


def _run_chunk(params, chunk_id):
    from tacsim.dataset.jobs import _worker, init_worker, run_chunk_in_worker, worker_key

    if worker_key(params) not in _worker:
        init_worker(params)  # first chunk in this worker process: Taichi, one thread, the job
    return run_chunk_in_worker(params, chunk_id)


def run_ray(job, todo, address="local", workers=1):
    """Yield (chunk_id, samples) for the chunks in todo, run as Ray tasks, as they finish."""
    ray = _import_ray()
    started = connect(address, workers)
    try:
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_run_chunk)
        params = ray.put(job.params)
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        pending, queue, seen = {}, list(todo), set()
        while queue or pending:
            while queue and len(pending) < IN_FLIGHT_PER_CPU * cpus:
                c = queue.pop(0)
                pending[task.remote(params, c)] = c
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                c = pending.pop(ref)
                try:
                    cid, samples = ray.get(ref)
                except ray.exceptions.RayTaskError as e:  # the chunk itself failed (not a dead worker)
                    cause = e.cause if isinstance(getattr(e, "cause", None), UserError) else None
                    if cause is not None:
                        raise cause from None
                    raise
                except ray.exceptions.WorkerCrashedError:
                    raise UserError(f"--ray: chunk {c}: its worker died {MAX_RETRIES + 1} times; see the Ray "
                                    f"logs (a rerun resumes with the chunks already written)") from None
                if cid not in seen:  # a chunk is committed once, whatever Ray did to get it
                    seen.add(cid)
                    yield cid, samples
    finally:
        if started:
            ray.shutdown()
