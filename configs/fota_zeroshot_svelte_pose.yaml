# Zero-shot transfer (paper, Sec. 5.2 / Fig. 4d): GelSight Svelte gantry data through the Wedge encoder of a
# pre-trained model, 3D relative pose between two presses. Evaluate without training:
#   t3 eval --config configs/fota_zeroshot_svelte_pose.yaml --checkpoint runs/fota_pretrain_multitask/final
# or fine-tune with a little data (t3 finetune --config ...; model.init below).
run:
  name: fota_zeroshot_svelte_pose
  out_dir: runs/fota_zeroshot_svelte_pose
model:
  size: medium
  img_size: 224
  init: runs/fota_pretrain_multitask/final
  sensor_map: {svelte: wedge}
data:
  root: ${FOTA_ROOT:-data/FoundationTactile}
  batch_size: 64
  workers: 8
  datasets:
    - {folder: cnc/cnc_Svelte, sensor: svelte, task: pose_estimation_3d, pair_within: obj_idx}
train:
  phase: finetune
  steps: 2000
  lr: 1.0e-4
  precision: bf16
  eval_batches: null
