"""`tacsim` command line: one sub-command per module; each module has add_arguments(parser) and run(args) -> int."""
import argparse
import importlib
import sys

from tacsim.errors import UserError

# sub-command -> module implementing it (modules keep heavy imports inside run()).
COMMANDS = {
    "sensors": ("tacsim.sensors.cli", "list the built-in sensors"),
    "press": ("tacsim.cli.press", "simulate one press and render its image"),
    "preview": ("tacsim.cli.preview", "render a gallery of presses for a person to look at"),
    "generate": ("tacsim.dataset.generate", "generate a FoTa-format dataset (gantry or franka protocol)"),
    "merge": ("tacsim.dataset.merge", "assemble datasets generated part-wise (generate --part I/N)"),
    "check": ("tacsim.dataset.check", "validate a FoTa-format dataset"),
    "flat-filter": ("tacsim.dataset.flatfilter", "score frames for contact / no contact"),
}


def build_parser(prog, description, commands, pass_name=False):
    """A parser with one sub-command per entry of `commands` ({name: (module, help)}); a module that is not
    there yet is left out. pass_name: call add_arguments(p, name) (one module serving several commands)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in commands.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p, name) if pass_name else module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def run_command(parser, argv=None):
    """Parse and run; bad input (UserError) becomes one `error: ...` line and exit status 2."""
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted (a rerun of the same command resumes where it stopped)", file=sys.stderr)
        return 130


def main(argv=None):
    return run_command(build_parser("tacsim", __doc__.splitlines()[0], COMMANDS), argv)


if __name__ == "__main__":
    sys.exit(main())
