"""`tacsim` command line: one sub-command per module; each module has add_arguments(parser) and run(args) -> int."""
import argparse
import importlib
import os
import sys

from tacsim.errors import UserError

DESCRIPTION = ("Simulate camera-based tactile sensors and write labelled FoTa-format datasets. "
               "Machine-readable output (--json) goes to stdout alone; progress, notes and errors go to stderr.")

# sub-command -> module implementing it (modules keep heavy imports inside run()).
COMMANDS = {
    "sensors": ("tacsim.sensors.cli", "list the built-in sensors"),
    "press": ("tacsim.cli.press", "simulate one press and render its image"),
    "preview": ("tacsim.cli.preview", "render a gallery of presses for a person to look at"),
    "generate": ("tacsim.dataset.generate", "generate a FoTa-format dataset (gantry or franka protocol)"),
    "merge": ("tacsim.dataset.merge", "assemble datasets generated part-wise (generate --part I/N)"),
    "design": ("tacsim.design.cli", "compare sensor designs: metrics, report and plots per variant"),
    "check": ("tacsim.dataset.check", "validate a FoTa-format dataset"),
    "flat-filter": ("tacsim.dataset.flatfilter", "score frames for contact / no contact"),
    "calibrate": ("tacsim.sensors.calibrate_cli", "fit a sensor's appearance to real ball presses (writes a spec)"),
    "import": ("tacsim.dataset.real_frames", "a folder of real frames + a CSV of labels -> a FoTa-format dataset"),
    "insertion": ("tacsim.tasks.experiment", "the T3 paper's insertion experiment in simulation: demonstrations, "
                                             "behaviour cloning with and without a T3 encoder, evaluation"),
}


# commands that compute (Taichi / torch): they take --device, the same as TACSIM_ARCH
DEVICE_COMMANDS = {"press", "preview", "generate", "pretrain", "finetune", "eval", "encode"}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Shows each option's default, unless its help text already says it (or there is none worth showing)."""

    def _get_help_string(self, action):
        text = action.help or ""
        # by identity: a default of 0 is worth showing (0 == False)
        if (action.help == argparse.SUPPRESS or "default" in text or any(action.default is v for v in (None, False, argparse.SUPPRESS))
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)".lstrip()


MAX_SEED = 2 ** 63 - 1


def seed_arg(text):
    """argparse type of every --seed: an integer 0..2^63-1 (what numpy's generators take)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text[:40]!r} is not an integer; allowed 0..2^63-1") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"{text[:40]} is out of range; allowed 0..2^63-1")
    return value


class OneLineParser(argparse.ArgumentParser):
    """Bad command-line input is one `error:` line naming the command and the option, exit status 2 (argparse's
    usage block would make it several)."""

    def error(self, message):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser(prog, description, commands, pass_name=False):
    """A parser with one sub-command per entry of `commands` ({name: (module, help)}); a module that is not
    there yet is left out. pass_name: call add_arguments(p, name) (one module serving several commands).
    Every sub-command gets --quiet (no progress or notes) unless it defines its own."""
    from tacsim import __version__

    parser = OneLineParser(prog=prog, description=description, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"{prog} (tacsim) {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in commands.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            continue
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
        module.add_arguments(p, name) if pass_name else module.add_arguments(p)
        if "--quiet" not in p._option_string_actions:
            p.add_argument("-q", "--quiet", action="store_true", help="no progress bars or notes on stderr")
        if name in DEVICE_COMMANDS and "--device" not in p._option_string_actions:
            p.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None,
                           help="where to compute (default: $TACSIM_ARCH, else auto: cuda when available)")
        p.set_defaults(_run=module.run)
    return parser


MAX_ERROR_CHARS = 800


def bounded(text, limit=MAX_ERROR_CHARS):
    """One line of at most `limit` characters: an error message never carries an unbounded value."""
    text = " ".join(text.split("\n"))
    return text if len(text) <= limit else f"{text[:limit // 2 - 3]} ... {text[-(limit // 2 - 3):]}"


class Terminated(KeyboardInterrupt):
    """SIGTERM (what schedulers and containers send), raised like Ctrl-C so the same clean-up runs: worker pools
    are terminated by their `with` blocks instead of running on after the parent is gone."""


def _on_sigterm(signum, frame):
    raise Terminated()


def run_command(parser, argv=None):
    """Parse and run; bad input (UserError) becomes one `error: ...` line and exit status 2."""
    import signal
    import threading

    from tacsim.progress import set_quiet

    args = parser.parse_args(argv)
    set_quiet(getattr(args, "quiet", False))
    if getattr(args, "device", None):
        os.environ["TACSIM_ARCH"] = args.device  # one setting for Taichi and torch, read by tacsim.runtime
    own_sigterm = (threading.current_thread() is threading.main_thread()
                   and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL)
    if own_sigterm:
        signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return int(args._run(args) or 0)
    except UserError as e:
        print(f"error: {bounded(str(e))}", file=sys.stderr)
        return 2
    except OSError as e:  # a read-only or full --out, a file where a folder belongs...: the system's one line
        where = f"{bounded(str(e.filename), 200)}: " if e.filename else ""
        print(f"error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except Terminated:
        print("terminated (SIGTERM; a rerun of the same command resumes where it stopped)", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("interrupted (a rerun of the same command resumes where it stopped)", file=sys.stderr)
        return 130
    finally:
        if own_sigterm:   # called in-process (tests, scripts): the caller's handling comes back
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


def main(argv=None):
    return run_command(build_parser("tacsim", DESCRIPTION, COMMANDS), argv)


if __name__ == "__main__":
    sys.exit(main())
