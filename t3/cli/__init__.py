"""`t3` command line: one sub-command per module; each module has add_arguments(parser, name) and run(args) -> int."""
import sys

from tacsim.cli import build_parser, run_command

DESCRIPTION = ("T3 (Transferable Tactile Transformers): pre-train, fine-tune, evaluate and use models on FoTa or "
               "tacsim data. Configs: t3 init-config; schema in configs/README.md.")

COMMANDS = {
    "pretrain": ("tacsim.t3.cli.train", "pre-train T3 (phase I: MAE, phase II: multi-task) from a YAML config"),
    "finetune": ("tacsim.t3.cli.train", "fine-tune T3 on one sensor-task pair from a YAML config"),
    "eval": ("tacsim.t3.cli.eval", "evaluate a checkpoint on a config's val splits"),
    "encode": ("tacsim.t3.cli.encode", "embed tactile images with a checkpoint (for a downstream policy)"),
    "attention": ("tacsim.t3.cli.attention", "attention-rollout maps of a checkpoint over tactile images (PNGs)"),
    "info": ("tacsim.t3.cli.info", "size, sensors, tasks and parameter counts of a checkpoint"),
    "init-config": ("tacsim.t3.cli.init_config", "write a shipped config (tacsim_pretrain_mae, ...) to configs/"),
}


def main(argv=None):
    return run_command(build_parser("t3", DESCRIPTION, COMMANDS, pass_name=True), argv)


if __name__ == "__main__":
    sys.exit(main())
