# Small CPU pre-training I on tacsim gantry data of two sensors (`tacsim generate --sensor svelte` and
# `--sensor mini` into $TACSIM_DATA, default out/data). T3-tiny at 64x64: minutes on 2 cores.
#   t3 pretrain --config configs/tacsim_pretrain_mae.yaml [--set data.root=DIR]
run:
  name: tacsim_pretrain_mae
  out_dir: runs/tacsim_pretrain_mae
model:
  size: tiny
  img_size: 64
data:
  root: ${TACSIM_DATA:-out/data}
  batch_size: 32
  workers: 2
  datasets:
    - {folder: "*svelte*", sensor: svelte}
    - {folder: "*mini*", sensor: mini}
augment:
  crop_scale: [0.5, 1.0]
train:
  phase: mae
  steps: 300
  lr: 1.5e-3
  weight_decay: 0.05
  warmup_steps: 15
  precision: bf16
  checkpoint_every: 100
  eval_every: 0
  eval_batches: 10
  log_every: 5
