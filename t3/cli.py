"""`t3` command line: one sub-command per module; each module has add_arguments(parser) and run(args) -> int."""
import argparse
import importlib
import sys

from tacsim.errors import UserError

COMMANDS = {
    "pretrain": ("tacsim.t3.cmd_train", "pre-train T3 (phase I: MAE, phase II: multi-task) from a YAML config"),
    "finetune": ("tacsim.t3.cmd_train", "fine-tune T3 on one sensor-task pair from a YAML config"),
    "eval": ("tacsim.t3.cmd_eval", "evaluate a checkpoint on a config's val splits"),
    "encode": ("tacsim.t3.cmd_encode", "embed tactile images with a checkpoint (for a downstream policy)"),
    "info": ("tacsim.t3.cmd_info", "size, sensors, tasks and parameter counts of a checkpoint"),
}


def build_parser():
    parser = argparse.ArgumentParser(prog="t3", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            continue  # a command whose module is not written yet
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p, name)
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
