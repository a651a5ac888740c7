"""`t3 pretrain --config C [--resume]` and `t3 finetune --config C [--resume]` (one module, two names).

Under `torchrun --nproc-per-node K t3 pretrain ...` the same command trains with DDP."""
from tacsim.t3.config import load_config


def add_arguments(p, name):
    p.add_argument("--config", required=True, help="YAML config (schema: configs/README.md)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in run.out_dir from its newest checkpoint (step, optimizer, scheduler, "
                        "sampler)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set train.steps=200 --set data.root=out/data (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or notes")


def run(args):
    from tacsim.t3.train import train

    cfg = load_config(args.config, overrides=args.set, command=args.command)
    summary = train(cfg, resume=args.resume, quiet=args.quiet)
    return 0 if summary.get("finished") or summary.get("stopped_early") else 1
