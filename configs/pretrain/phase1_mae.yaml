# Phase I of the tacsim-pretrained T3-tiny (`make pretrain`): MAE with the print-weighted loss (t3/model.py
# mae_loss "print": each masked patch weighs its own print, so flat difference patches are not noise targets)
# over every image of configs/pretrain/data_plan.yaml, each sensor through its own encoder. The paper's
# architecture and mask ratio 0.8; 64x64 inputs with the median frame subtracted.
#   t3 pretrain --config configs/pretrain/phase1_mae.yaml
run:
  name: tacsim_phase1
  out_dir: runs/tacsim_phase1
model:
  size: tiny
  img_size: 64
  decoders:
    mae_recon_single: {type: mae, loss: print, masking: print}
data:
  root: ${TACSIM_PRETRAIN_DATA:-out/pretrain/data}
  background: median
  batch_size: 32
  workers: 1
  datasets:
    - {folder: "gantry/cnc_gelsight_r15", sensor: gelsight_r15}
    - {folder: "spheres/cnc_gelsight_r15", sensor: gelsight_r15}
    - {folder: "gantry/cnc_mini_nomarkers", sensor: mini_nomarkers}
    - {folder: "spheres/cnc_mini_nomarkers", sensor: mini_nomarkers}
    - {folder: "gantry/cnc_wedge", sensor: wedge}
    - {folder: "spheres/cnc_wedge", sensor: wedge}
    - {folder: "gantry/cnc_svelte", sensor: svelte}
    - {folder: "spheres/cnc_svelte", sensor: svelte}
    - {folder: "gantry/cnc_digit", sensor: digit}
    - {folder: "spheres/cnc_digit", sensor: digit}
    - {folder: "franka/screwdriver_Mini_nomarkers_Mini_nomarkers_init_pose_0_labeled_*", sensor: mini_nomarkers}
    - {folder: "franka/screwdriver_Wedge_Wedge_init_pose_0_labeled_*", sensor: wedge}
augment:
  crop_scale: [0.5, 1.0]
  jitter: {brightness: 0.1, contrast: 0.1, saturation: 0.1, hue: 0.02}
train:
  phase: mae
  steps: 600
  lr: 1.5e-3
  weight_decay: 0.05
  warmup_steps: 30
  precision: bf16
  checkpoint_every: 200
  eval_every: 0
  eval_batches: 4
  log_every: 20
