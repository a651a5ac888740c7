"""Taichi initialisation and the torch device that goes with it (cuda when Taichi runs on cuda)."""
import contextlib
import os
import sys

_state = {"arch": None, "cpu_threads": None}


def ti_init(threads=None):
    """Initialise Taichi once. TACSIM_ARCH = cpu | cuda | auto (default: cuda if available, else cpu).
    threads: Taichi's CPU thread pool size (generate's workers: 1, one core each); None: TACSIM_TI_THREADS if
    set, else Taichi's default (all cores). Only the first call initialises; later calls return the arch."""
    import taichi as ti

    if _state["arch"] is not None:
        return _state["arch"]
    want = os.environ.get("TACSIM_ARCH", "auto").lower()
    if want not in ("cpu", "cuda", "auto"):
        from tacsim.errors import UserError

        raise UserError(f"TACSIM_ARCH={want!r}: allowed values are cpu, cuda, auto")
    arch = "cpu"
    if want in ("cuda", "auto"):
        import torch

        if torch.cuda.is_available():
            arch = "cuda"
        elif want == "cuda":
            from tacsim.errors import UserError

            raise UserError("TACSIM_ARCH=cuda but no CUDA device is available")
    kw = {}
    if threads is None and os.environ.get("TACSIM_TI_THREADS"):
        threads = int(os.environ["TACSIM_TI_THREADS"])
    if arch == "cpu" and threads:
        kw["cpu_max_num_threads"] = int(threads)
    # Taichi prints "[Taichi] Starting on arch=..." on stdout, which --json owns; on stderr it would be a second
    # line beside every one-line error. The arch is runtime.device() / TACSIM_ARCH.
    with stdout_silenced():
        ti.init(arch=ti.cuda if arch == "cuda" else ti.cpu, default_fp=ti.f32, log_level=ti.WARN,
                offline_cache=True, random_seed=0, **kw)
    if arch == "cpu":
        # torch's OpenMP workers spin after each op and starve Taichi's thread pool on a small machine:
        # measured 5-10x slower presses with 2 torch threads than with 1 beside Taichi on 2 cores.
        import torch

        torch.set_num_threads(int(os.environ.get("TACSIM_TORCH_THREADS", "1")))
    _state["arch"] = arch
    if arch == "cpu":
        _state["cpu_threads"] = int(threads) if threads else os.cpu_count()   # Taichi's default: every core
    return arch


def ti_cpu_threads():
    """Taichi's CPU thread pool size (None on a GPU or before `ti_init`)."""
    return _state["cpu_threads"]


@contextlib.contextmanager
def stdout_silenced():
    """Drop everything written to stdout meanwhile (Python prints and C/C++ writes to fd 1); stderr is kept."""
    sys.stdout.flush()
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        try:
            saved = os.dup(1)
        except OSError:  # no fd 1 (embedded use): the Python-level redirect only
            yield
            return
        try:
            os.dup2(null.fileno(), 1)
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def use_cuda():
    """Whether torch work goes to CUDA, by TACSIM_ARCH (what --device sets): cpu -> no; cuda -> yes (UserError
    when there is none); auto (default) -> when a CUDA device is available."""
    import torch

    want = os.environ.get("TACSIM_ARCH", "auto").lower()
    if want not in ("cpu", "cuda", "auto"):
        from tacsim.errors import UserError

        raise UserError(f"TACSIM_ARCH={want!r}: allowed values are cpu, cuda, auto")
    if want == "cuda" and not torch.cuda.is_available():
        from tacsim.errors import UserError

        raise UserError("--device cuda (TACSIM_ARCH=cuda): no CUDA device is available")
    return want != "cpu" and torch.cuda.is_available()


def device():
    """The torch device whose tensors Taichi kernels read and write in place."""
    import torch

    return torch.device("cuda" if ti_init() == "cuda" else "cpu")


def worker_context():
    """The multiprocessing context of the worker pool: a fork server where the platform has one (it imports
    tacsim.dataset.preload once and forks every worker from there), else spawn. Never a fork of this process:
    its Taichi runtime (and a Franka job's pybullet) must not be forked; each worker initialises its own."""
    import multiprocessing as mp

    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["tacsim.dataset.preload"])
    return ctx


def start_worker_server():
    """Start the fork server of `worker_context` now, in the background (returns at once; no-op without one)."""
    if worker_context().get_start_method() == "forkserver":
        from multiprocessing import forkserver

        with sigint_ignored():
            forkserver.ensure_running()


def stop_worker_server():
    """End the fork server (after an error, when no pool used it: it would hold stdout/stderr open until its
    imports end). multiprocessing reaps it and starts a new one if a later pool in this process needs one."""
    from multiprocessing import forkserver

    pid = getattr(forkserver._forkserver, "_forkserver_pid", None)
    if pid:
        import signal

        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def parent_state():
    """What a pool initialiser passes to `adopt_parent_state` in each worker: this process's folder and environment."""
    return os.getcwd(), dict(os.environ)


def adopt_parent_state(state):
    """In a worker: take the parent's folder and environment (relative spec paths, TACSIM_* settings), as a spawned
    worker would have; one forked from the fork server has those of when the server started."""
    cwd, environ = state
    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(environ)


@contextlib.contextmanager
def sigint_ignored():
    """Processes started meanwhile begin with SIGINT ignored (kept across exec, so Python installs no
    KeyboardInterrupt handler in them): a Ctrl-C while they are still importing would otherwise print one traceback
    per process. The parent reports the Ctrl-C and stops the pool."""
    import signal

    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
