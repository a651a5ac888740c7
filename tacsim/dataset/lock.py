"""One generating process per dataset folder: an flock'ed OUT/.<dataset>.lock holding the owner's pid."""
import os
import time
from pathlib import Path

from tacsim.errors import UserError
from tacsim.io import safe_name


class DatasetLock:
    """An exclusive lock on OUT/<dataset> for one generating process: OUT/.<dataset>.lock, flock'ed, holding the
    owner's pid. A second run on the same folder stops at once with "in use by pid N" instead of both writing.
    The kernel drops the lock when the process dies (kill -9 included), so a stale file never blocks a rerun;
    release() removes the file while still holding the lock, and a taker checks it locked the file that is
    still at the path (else it retries), so two runs can never both hold it."""

    def __init__(self, root, dataset_name):
        import fcntl

        name = safe_name(dataset_name, "dataset name")
        self.path = Path(root) / f".{name}.lock"
        self.fd = None
        for _ in range(20):
            try:
                Path(root).mkdir(parents=True, exist_ok=True)
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
            except OSError as e:
                raise UserError(f"{self.path}: cannot create the lock file for --out ({e.strerror or e})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise UserError(f"{Path(root) / name}: in use by pid {owner} (another tacsim generate writing the "
                                f"same dataset); wait for it to finish or use another --out") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path, follow_symlinks=False).st_ino
            except OSError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                self.fd = fd
                return
            os.close(fd)  # the previous owner removed that file meanwhile: take the new one
        raise UserError(f"{self.path}: could not take the lock (the file keeps changing)")

    def release(self):
        if self.fd is not None:
            try:
                self.path.unlink()  # while still locked, so no one can be holding the removed file
            except OSError:
                pass
            os.close(self.fd)
            self.fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    def __getstate__(self):
        raise TypeError("DatasetLock belongs to the process that took it")


def take_lock(out, name, wait_s=0.0):
    """DatasetLock(out, name), retried for up to wait_s while another process holds it."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return DatasetLock(out, name)
        except UserError as e:
            if "in use by pid" not in str(e) or time.monotonic() > deadline:
                raise
            time.sleep(0.2)
