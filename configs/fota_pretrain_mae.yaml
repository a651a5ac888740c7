# Pre-training I (paper, Sec. "Pre-training I"): masked auto-encoding over all of FoTa except the in-house
# gantry (cnc) data, which the paper keeps for fine-tuning and evaluation.
#   t3 pretrain --config configs/fota_pretrain_mae.yaml            (FOTA_ROOT=/path/to/FoundationTactile)
#   torchrun --nproc-per-node 8 $(which t3) pretrain --config configs/fota_pretrain_mae.yaml
run:
  name: fota_pretrain_mae
  out_dir: runs/fota_pretrain_mae
  seed: 0
model:
  size: medium            # tiny | small | medium | large (the paper's best trade-off: medium)
  img_size: 224
data:
  root: ${FOTA_ROOT:-data/FoundationTactile}
  weighting: sqrt         # batch-dataset weights proportional to sqrt(size), the paper's default
  batch_size: 64
  workers: 8
  datasets:
    - {folder: tvl, sensor: digit}
    - {folder: visgel_downsampled, sensor: gs_green, augment: {random_crop: false, flips: false}}
    - {folder: calandra17, sensor: gs_green}
    - {folder: touch_and_go, sensor: gs_tag}
    - {folder: yuan18, sensor: gs_green}
    - {folder: ycbsight_sim, sensor: gs_green}
    - {folder: objectfolder_real, sensor: gs_black}
    - {folder: tippur23_cylv0, sensor: gs_360_v2}
    - {folder: tippur23_cylv1, sensor: gs_360_v2}
    - {folder: "panda_warped/*_Mini_Mini_*", sensor: mini, name: panda_mini}
    - {folder: "panda_warped/*_Wedge_Wedge_*", sensor: wedge, name: panda_wedge}
    - {folder: "panda_warped/*_Digit_Digit_*", sensor: digit, name: panda_digit}
augment:
  random_crop: true
  crop_scale: [0.08, 1.0]
  flips: true
  jitter: {brightness: 0.4, contrast: 0.4, saturation: 0.5, hue: 0.3}
train:
  phase: mae
  mask_ratio: 0.8         # best of the paper's 8-ratio sweep
  steps: 100000
  lr: 1.0e-4
  min_lr: 1.0e-8
  weight_decay: 0.1
  eps: 1.0e-6
  warmup_steps: 1000
  precision: bf16
  grad_clip: 1.0
  checkpoint_every: 5000
  eval_every: 5000
  eval_batches: 50
