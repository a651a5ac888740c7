# Small CPU pre-training II on tacsim gantry data: probe classification and 3D relative pose (pairs of presses
# with the same probe) for both sensors, from tacsim_pretrain_mae.
#   t3 pretrain --config configs/tacsim_pretrain_multitask.yaml
run:
  name: tacsim_pretrain_multitask
  out_dir: runs/tacsim_pretrain_multitask
model:
  size: tiny
  img_size: 64
  init: runs/tacsim_pretrain_mae/final
data:
  root: ${TACSIM_DATA:-out/data}
  batch_size: 32
  workers: 2
  datasets:
    - {folder: "*svelte*", sensor: svelte, task: cls_cnc}
    - {folder: "*mini*", sensor: mini, task: cls_cnc}
    - {folder: "*svelte*", sensor: svelte, task: pose_estimation_3d, pair_within: obj_idx}
    - {folder: "*mini*", sensor: mini, task: pose_estimation_3d, pair_within: obj_idx}
augment:
  crop_scale: [0.5, 1.0]
train:
  phase: multitask
  steps: 300
  lr: 1.0e-3
  weight_decay: 0.05
  warmup_steps: 15
  precision: bf16
  checkpoint_every: 100
  eval_every: 0
  eval_batches: 10
  log_every: 5
