"""T3: Transferable Tactile Transformers (per-sensor encoders, shared trunk, per-task decoders).

One sub-package per role:
  data/      shards -> samples -> targets -> batches -> model input (fota, images, labels, batches, setup,
             augment, tasks, sampler)
  model/     the network: layers (patch embedding, attention, encoder, trunk), heads (task decoders), mae
             (masking, reconstruction targets and losses), network (T3, build_t3)
  train/     the trainer, its loop helpers, evaluation, CPU settings, plots, attention panels
  cli/       the `t3` command line, one module per sub-command
  studies/   comparisons of runs (the demo, real-task transfer)
  config.py  the YAML schema;  checkpoint.py  our checkpoint format and the released weights' layout
"""
