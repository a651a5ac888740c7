"""T3's data path: shards -> samples -> targets -> batches -> model input.

`fota` (a split's shards -> indexed sample bytes, image statistics) -> `images` (decode, background subtraction)
-> `labels` (a sample's json -> target; pose-pair targets) -> `batches` (SplitData, whole-batch dataset, the one
loader) -> `setup` (a config's datasets with their normalisation: DataSetup) -> `augment` (crops, flips, jitter,
model input) -> `tasks` (the task registry; the one batch -> inputs -> loss path). `sampler` picks which dataset
each batch comes from (and pose pairs by roll).
"""
