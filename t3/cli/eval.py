"""`t3 eval --config C --checkpoint DIR [--json]`: evaluate a checkpoint on the config's val splits.

The checkpoint's per-dataset image and target normalisation are used; a dataset it never saw (e.g. a new
sensor mapped to an existing encoder with model.sensor_map, zero-shot) takes the target normalisation of a
dataset with the same task, and image statistics computed from its own train split."""
import json
import math
import sys

from tacsim.errors import UserError


def add_arguments(p, name):
    p.add_argument("--config", required=True, help="YAML config whose data.datasets are evaluated (val splits)")
    p.add_argument("--checkpoint", required=True, help="a t3 checkpoint folder (ours or the original t3_<size>/)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--batches", type=int, default=None,
                   help="at most this many batches per dataset (default: the whole val split)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")


def evaluate_checkpoint(cfg, checkpoint, max_batches=None, log=None):
    import torch

    from tacsim.t3 import checkpoint as ckpt
    from tacsim.t3.train.evaluate import evaluate
    from tacsim.t3.data.setup import DataSetup

    log = log or (lambda m: print(m, file=sys.stderr))
    model, meta, report = ckpt.load_any(checkpoint, size=cfg.model["size"], img_size=cfg.model["img_size"])
    for note in report.get("notes", []):
        log(f"note: {note}")
    for ds in cfg.datasets:
        if ds.encoder not in model.encoders:
            raise UserError(f"{ds.where}.sensor: {ds.sensor!r} -> encoder {ds.encoder!r} is not in {checkpoint} "
                            f"(encoders: {sorted(model.encoders)}); map it with model.sensor_map.{ds.sensor}: <encoder>")
        if ds.task not in model.decoders:
            raise UserError(f"{ds.where}.task: {ds.task!r} is not a decoder of {checkpoint} "
                            f"(decoders: {sorted(model.decoders)})")
    from tacsim.runtime import use_cuda

    device = torch.device("cuda" if use_cuda() else "cpu")  # --device / TACSIM_ARCH
    data = DataSetup(cfg, norms=meta, splits=("val",), log=log, device_type=device.type)
    rows = evaluate(model.to(device), cfg, data, device, precision=cfg.train["precision"],
                    max_batches=max_batches, recon_dir=None, log=log)
    return rows, data


def run(args):
    from tacsim.t3.config import load_config
    from tacsim.t3.train.evaluate import format_table

    cfg = load_config(args.config, overrides=args.set, command="eval")
    rows, _ = evaluate_checkpoint(cfg, args.checkpoint, args.batches)
    if args.json:
        finite = [{k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in r.items()}
                  for r in rows]  # NaN is not JSON: null, and the exit status says it
        print(json.dumps({"checkpoint": args.checkpoint, "config": args.config, "results": finite}, indent=1))
    else:
        print(format_table(rows, title=f"evaluation of {args.checkpoint} (val splits)"))
    bad = [(r.get("dataset"), k) for r in rows for k, v in r.items()
           if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        print(f"error: {args.checkpoint}: non-finite results ({', '.join(f'{d} {k}' for d, k in bad[:4])}): the "
              f"weights or the data give NaN/inf", file=sys.stderr)
        return 1
    return 0
