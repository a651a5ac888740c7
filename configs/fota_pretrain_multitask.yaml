# Pre-training II (paper, Sec. "Pre-training II"): supervised multi-task learning on FoTa's labelled datasets,
# starting from pre-training I. The MAE decoder of phase I is carried along in the checkpoint.
#   t3 pretrain --config configs/fota_pretrain_multitask.yaml
run:
  name: fota_pretrain_multitask
  out_dir: runs/fota_pretrain_multitask
model:
  size: medium
  img_size: 224
  init: runs/fota_pretrain_mae/final
data:
  root: ${FOTA_ROOT:-data/FoundationTactile}
  weighting: sqrt
  batch_size: 64
  workers: 8
  datasets:
    - {folder: visgel_downsampled, sensor: gs_green, task: variance_estimation,
       augment: {random_crop: false, flips: false, jitter: null}}
    - {folder: touch_and_go, sensor: gs_tag, task: cls_touch_and_go}
    - {folder: calandra17, sensor: gs_green, task: cls_calandra17}
    - {folder: yuan18, sensor: gs_green, task: cls_yuan18_textile_type}
    - {folder: yuan18, sensor: gs_green, task: cls_yuan18_smoothness}
    - {folder: yuan18, sensor: gs_green, task: cls_yuan18_fuzziness}
    - {folder: objectfolder_real, sensor: gs_black, task: cls_objectfolder}
    # 6D relative pose between two images of one trajectory folder (geometry kept, no crops or flips)
    - {folder: "panda_warped/*_Mini_Mini_*", sensor: mini, task: pose_estimation_6d_mini, name: panda_mini}
    - {folder: "panda_warped/*_Wedge_Wedge_*", sensor: wedge, task: pose_estimation_6d_wedge, name: panda_wedge}
    - {folder: "panda_warped/*_Digit_Digit_*", sensor: digit, task: pose_estimation_6d_digit, name: panda_digit}
train:
  phase: multitask
  steps: 100000
  lr: 1.0e-4
  weight_decay: 0.1
  eps: 1.0e-6
  warmup_steps: 1000
  precision: bf16
  checkpoint_every: 5000
  eval_every: 5000
  eval_batches: 50
