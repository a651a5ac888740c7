"""T3: Transferable Tactile Transformers (per-sensor encoders, shared trunk, per-task decoders).

The data path, top to bottom: `fota` (a split's shards -> indexed sample bytes, image statistics) -> `labels`
(a sample's json -> target; pose-pair targets) -> `batches` (SplitData, whole-batch dataset, the one loader)
-> `setup` (a config's datasets with their normalisation: DataSetup) -> `augment` (crops, flips, jitter,
model input) -> `tasks` (the task registry; the one batch -> inputs -> loss path) -> `model`.
Around it: `config` (the YAML schema), `sampler` (which dataset each batch comes from; pose pairs by roll), `train`
(the trainer), `cpu` (CPU training: freed memory kept),
`evaluate` (val metrics, MAE grids), `checkpoint` (our format and the released layout), `cli` + `cmd_*`.
"""
