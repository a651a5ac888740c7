# Phase I of the tacsim-pretrained T3-tiny (`make pretrain`): MAE with the print-weighted loss (t3/model.py
# mae_loss "print": each masked patch weighs its own print, so flat difference patches are not noise targets)
# over every image of configs/pretrain/data_plan.yaml, each sensor through its own encoder. The paper's
# architecture and mask ratio 0.8; 64x64 inputs with the median frame subtracted. `locate: 3` adds the label-free
# print-locating pretext (each unmasked patch token -> its share of the print, times its x and y): without it the
# phase I tokens said less about where a real print is than untrained ones and a fine-tune on 8 real R1.5 presses
# sat at the mean (4.6-4.9 mm); with it, 1.7 mm (docs/t3.md, real-task transfer). At 600 steps and weight 1 its
# locator put the real R1.5 presses 2.3 mm off, at 1,500 steps and weight 3 1.0 mm (an affine map on 8 presses).
#   t3 pretrain --config configs/pretrain/phase1_mae.yaml
run:
  name: tacsim_phase1
  out_dir: runs/tacsim_phase1
model:
  size: tiny
  img_size: 64
  decoders:
    mae_recon_single: {type: mae, loss: print, masking: print, locate: 3}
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
  steps: 1500
  lr: 1.5e-3
  weight_decay: 0.05
  warmup_steps: 30
  precision: bf16
  checkpoint_every: 500
  eval_every: 0
  eval_batches: 4
  log_every: 20
