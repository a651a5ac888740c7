"""Progress reporting: a tqdm bar on a terminal, plain periodic lines otherwise, nothing when quiet.

A redirected log full of carriage returns is unreadable, so when stderr is not a terminal a line
`desc: n/total unit (p%), rate unit/s, ETA t` is printed every TACSIM_PROGRESS_SECONDS (default 10) and at the
end. `set_quiet(True)` (the CLIs' --quiet) turns bars and notes off; errors are never silenced.
"""
import os
import sys
import time

_state = {"quiet": False}


def set_quiet(quiet):
    _state["quiet"] = bool(quiet)


def is_quiet():
    return _state["quiet"]


def note(msg):
    """An informational line on stderr (skipped under --quiet)."""
    if not _state["quiet"]:
        print(msg, file=sys.stderr, flush=True)


def _interval():
    try:
        return max(0.0, float(os.environ.get("TACSIM_PROGRESS_SECONDS", "10")))
    except ValueError:
        return 10.0


def _eta(seconds):
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else \
        f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


class PlainProgress:
    """tqdm's small interface (update, set_postfix, close, iteration, context manager) as periodic plain lines."""

    def __init__(self, iterable=None, total=None, desc="", unit="it", initial=0, disable=False, file=None,
                 interval=None, **_ignored):
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.total, self.desc, self.unit = total, desc, unit
        self.n = self.start = initial
        self.disable = disable
        self.file = file or sys.stderr
        self.interval = _interval() if interval is None else interval
        self.t0 = self.last = time.monotonic()
        self.postfix = ""
        self.closed = False

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update(1)
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def line(self):
        elapsed = max(time.monotonic() - self.t0, 1e-9)
        rate = (self.n - self.start) / elapsed
        text = f"{self.desc}: {self.n}" + (f"/{self.total}" if self.total else "") + f" {self.unit}"
        if self.total:
            text += f" ({100.0 * self.n / self.total:.0f}%)"
        text += f", {rate:.2f} {self.unit}/s, {elapsed:.0f}s elapsed"
        if self.total and rate > 0 and self.n < self.total:
            text += f", ETA {_eta((self.total - self.n) / rate)}"
        return text + (f", {self.postfix}" if self.postfix else "")

    def update(self, n=1):
        self.n += n
        now = time.monotonic()
        if not self.disable and now - self.last >= self.interval:
            self.last = now
            print(self.line(), file=self.file, flush=True)

    def set_postfix(self, ordered_dict=None, refresh=True, **kw):
        items = dict(ordered_dict or {}, **kw)
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_description(self, desc=None, refresh=True):
        self.desc = desc or ""

    def refresh(self):
        pass

    def close(self):
        # a closing line only for work long enough to have been reported (no noise from sub-second steps)
        if not self.closed and not self.disable and self.n > self.start and \
                time.monotonic() - self.t0 >= self.interval:
            print(self.line(), file=self.file, flush=True)
        self.closed = True

    @staticmethod
    def write(msg, file=None, **_ignored):
        print(msg, file=file or sys.stderr, flush=True)


def tqdm(iterable=None, **kw):
    """A tqdm bar when the output stream is a terminal, else PlainProgress; disabled under --quiet."""
    stream = kw.get("file") or sys.stderr
    kw["disable"] = kw.get("disable", False) or _state["quiet"]
    if kw["disable"] or not getattr(stream, "isatty", lambda: False)():
        return PlainProgress(iterable, **kw)
    from tqdm import tqdm as bar

    kw.setdefault("file", sys.stderr)  # bars never go to stdout: that is for the machine-readable output
    return bar(iterable, **kw)


def _write(msg, file=None, **kw):
    """A line that does not break a live bar (tqdm.write on a terminal, print otherwise)."""
    if getattr(sys.stderr, "isatty", lambda: False)() and not _state["quiet"]:
        from tqdm import tqdm as bar

        return bar.write(msg, file=file, **kw)
    print(msg, file=file or sys.stderr, flush=True)


tqdm.write = _write
