"""`tacsim` command line: one sub-command per module; each module has add_arguments(parser) and run(args) -> int."""
import argparse
import importlib
import sys

from tacsim.errors import UserError

# sub-command -> module implementing it (modules keep heavy imports inside run()).
COMMANDS = {
    "sensors": ("tacsim.sensors.cli", "list the built-in sensors"),
    "press": ("tacsim.press_cli", "simulate one press and render its image"),
    "preview": ("tacsim.preview", "render a gallery of presses for a person to look at"),
    "generate": ("tacsim.generate", "generate a FoTa-format dataset (gantry or franka protocol)"),
    "check": ("tacsim.check", "validate a FoTa-format dataset"),
    "flat-filter": ("tacsim.flatfilter", "score frames for contact / no contact"),
}


def build_parser():
    parser = argparse.ArgumentParser(prog="tacsim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            continue  # a command whose module is not written yet
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
